# Why PPO-KGRL under the paper profile does not learn DoorKey-8x8 in 1M frames, where kgrl's profile does:
# the paper profile's MiniGrid changes, one at a time, and the authors' code's attention.
# - paper: the paper profile as it is (dot products, beta = 1, torch-ac's PPO).
# - beta-norm: the same with the mask's softmax scaled by |u||k_g| (beta: norm), as the authors' MiniGrid
#   code scales it.
# - sb3-ppo: the same with SB3's PPO update (ppo_semantics: sb3), beta = 1 kept.
# - authors-code: beta norm and cosine similarity together, as the authors' MiniGrid code has them
#   (Pascalson/KGRL, minigrid-kgrl/models/kian_model.py), with torch-ac's PPO.
# Run it under the paper profile (each cell changes the settings its label names):
#   kgrl reproduce benchmarks/experiments/paper_profile_doorkey8x8.yml --profile paper --out runs/reproduce
title: "PPO-KGRL on DoorKey-8x8 under the paper profile, one setting changed at a time"
seeds: 3
eval_points: 20
eval_curve_episodes: 10
metric: return
threshold: 0.9
cells:
  - {id: beta-norm, label: "paper profile, beta norm", env: MiniGrid-DoorKey-8x8-v0, method: kgrl,
     knowledge: [get_key, open_door, go_to_goal], config: {policy_kwargs: {beta: norm}}}
  - {id: sb3-ppo, label: "paper profile, SB3's PPO", env: MiniGrid-DoorKey-8x8-v0, method: kgrl,
     knowledge: [get_key, open_door, go_to_goal], config: {ppo_semantics: sb3}}
  - {id: paper, label: "paper profile", env: MiniGrid-DoorKey-8x8-v0, method: kgrl,
     knowledge: [get_key, open_door, go_to_goal]}
  - {id: authors-code, label: "paper profile, beta norm and cosine", env: MiniGrid-DoorKey-8x8-v0, method: kgrl,
     knowledge: [get_key, open_door, go_to_goal], config: {policy_kwargs: {beta: norm, similarity: cosine}}}
