# PPO-KGRL with its attention's dot products (eq. 1) against cosine similarity, the rest as the profile has it.
# Under kgrl's profile on Empty-5x5 the dot-product agents reach 0.9 within 15k frames, and on some seeds fall
# to 0 before 50k: the scores u.k grow without bound, the attention's softmax saturates, one update moves a set
# of states to the inner policy, and the saturated softmax gives no gradient back. Cosine scores lie in [-1, 1].
# DoorKey-8x8 asks whether bounded scores cost sample efficiency where the knowledge matters most.
# Under the paper profile (beta = 1) the cosine cells are cosine with the mask's softmax unscaled; the authors'
# code has cosine with beta norm (benchmarks/experiments/paper_profile_doorkey8x8.yml, cell authors-code).
#   kgrl reproduce benchmarks/experiments/attention_similarity.yml --only empty --out runs/reproduce
#   kgrl reproduce benchmarks/experiments/attention_similarity.yml --out runs/reproduce   # DoorKey-8x8 too
#   kgrl reproduce benchmarks/experiments/attention_similarity.yml --profile paper --only empty --out runs/reproduce
title: "PPO-KGRL: dot-product against cosine attention"
seeds: 3
eval_points: 20
eval_curve_episodes: 10
metric: return
threshold: 0.9
cells:
  - {id: empty-kg3-dot, label: "KG3, dot", env: MiniGrid-Empty-5x5-v0, method: kgrl, knowledge: [go_to_goal]}
  - {id: empty-kg3-cosine, label: "KG3, cosine", env: MiniGrid-Empty-5x5-v0, method: kgrl, knowledge: [go_to_goal],
     config: {policy_kwargs: {similarity: cosine}}}
  - {id: empty-all-dot, label: "KG1+KG2+KG3, dot", env: MiniGrid-Empty-5x5-v0, method: kgrl,
     knowledge: [get_key, open_door, go_to_goal]}
  - {id: empty-all-cosine, label: "KG1+KG2+KG3, cosine", env: MiniGrid-Empty-5x5-v0, method: kgrl,
     knowledge: [get_key, open_door, go_to_goal], config: {policy_kwargs: {similarity: cosine}}}
  - {id: doorkey8-all-dot, label: "KG1+KG2+KG3, dot", env: MiniGrid-DoorKey-8x8-v0, method: kgrl,
     knowledge: [get_key, open_door, go_to_goal]}
  - {id: doorkey8-all-cosine, label: "KG1+KG2+KG3, cosine", env: MiniGrid-DoorKey-8x8-v0, method: kgrl,
     knowledge: [get_key, open_door, go_to_goal], config: {policy_kwargs: {similarity: cosine}}}
