# PPO and PPO-KGRL on DoorKey-8x8 to 3M frames. The paper gives no per-env MiniGrid budget, but its text
# says PPO finds "no success within 3M frames" on DoorKey-8x8 (section 5.1), so 3M is the least budget
# that its DoorKey-8x8 verdicts can be checked at. Evaluated every 100k frames on 30 episodes.
# Run it under each profile:
#   kgrl reproduce benchmarks/experiments/doorkey8x8_3m.yml --out runs/reproduce
#   kgrl reproduce benchmarks/experiments/doorkey8x8_3m.yml --profile paper --out runs/reproduce
#   kgrl reproduce benchmarks/experiments/doorkey8x8_3m.yml --profile authors --out runs/reproduce
title: "PPO and PPO-KGRL on DoorKey-8x8 to 3M frames"
seeds: 3
eval_points: 30
eval_curve_episodes: 30
metric: return
threshold: 0.9
cells:
  - {id: ppo, label: PPO, env: MiniGrid-DoorKey-8x8-v0, method: rl, timesteps: 3000000}
  - {id: kgrl, label: PPO-KGRL (KG1+KG2+KG3), env: MiniGrid-DoorKey-8x8-v0, method: kgrl,
     knowledge: [get_key, open_door, go_to_goal], timesteps: 3000000}
