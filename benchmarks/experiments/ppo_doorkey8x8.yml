# The paper's claim that PPO finds no success on DoorKey-8x8 within 3M frames (section 5.1, Figure 3),
# checked at the paper's budget: PPO alone, 3M frames, evaluated every 100k frames on 30 episodes.
# Run it under each profile: kgrl's PPO is SB3's, the paper's is torch-ac's (--profile paper).
#   kgrl reproduce benchmarks/experiments/ppo_doorkey8x8.yml --profile paper --out runs/reproduce
#   kgrl reproduce benchmarks/experiments/ppo_doorkey8x8.yml --out runs/reproduce
title: "PPO on DoorKey-8x8 to 3M frames"
seeds: 3
eval_points: 30
eval_curve_episodes: 30
metric: return
threshold: 0.9
cells:
  - {id: ppo, label: PPO, env: MiniGrid-DoorKey-8x8-v0, method: rl, timesteps: 3000000}
