# Why PPO-BC reaches 0.9 on DoorKey-8x8 far sooner under the paper profile than under kgrl's: the two
# profiles' PPO-BC configs differ only in ppo_semantics (torch_ac against sb3; their attention settings aside,
# which PPO-BC drops), and torch_ac is four of kgrl's PPO options (kgrl.experiments.build.TORCH_AC_PPO).
# Each cell turns on one of them under kgrl's profile; "sb3" and "torch-ac" are the two profiles' PPO-BC.
# The budget is 200k frames, twice the frames at which the paper profile's PPO-BC reaches 0.9 on all three
# seeds (docs/results/fig3_x1_part2/fig3_x1_paper.md), so a setting that closes the gap shows
# within it. Evaluations every 25k frames, 30 episodes.
#   kgrl reproduce benchmarks/experiments/ppo_bc_doorkey8x8.yml --seeds 3 --out runs/reproduce
title: "PPO-BC on DoorKey-8x8: torch-ac's PPO semantics one at a time"
seeds: 3
eval_points: 8
eval_curve_episodes: 30
metric: return
threshold: 0.9
cells:
  - {id: sb3, label: "SB3's PPO (kgrl profile)", env: MiniGrid-DoorKey-8x8-v0, method: rl+bc,
     knowledge: [get_key, open_door, go_to_goal], timesteps: 200000}
  - {id: no-adv-norm, label: "advantages not normalised", env: MiniGrid-DoorKey-8x8-v0, method: rl+bc,
     knowledge: [get_key, open_door, go_to_goal], timesteps: 200000,
     config: {algo_kwargs: {normalize_advantage: false}}}
  - {id: value-clip, label: "torch-ac's clipped value loss", env: MiniGrid-DoorKey-8x8-v0, method: rl+bc,
     knowledge: [get_key, open_door, go_to_goal], timesteps: 200000, config: {algo_kwargs: {value_loss: torch_ac}}}
  - {id: rl-starter-init, label: "rl-starter-files' init", env: MiniGrid-DoorKey-8x8-v0, method: rl+bc,
     knowledge: [get_key, open_door, go_to_goal], timesteps: 200000, config: {algo_kwargs: {init: rl_starter}}}
  - {id: no-truncation-bootstrap, label: "time-limit ends as terminal", env: MiniGrid-DoorKey-8x8-v0,
     method: rl+bc, knowledge: [get_key, open_door, go_to_goal], timesteps: 200000,
     config: {algo_kwargs: {bootstrap_truncated: false}}}
  - {id: torch-ac, label: "torch-ac's PPO (all four)", env: MiniGrid-DoorKey-8x8-v0, method: rl+bc,
     knowledge: [get_key, open_door, go_to_goal], timesteps: 200000, config: {ppo_semantics: torch_ac}}
