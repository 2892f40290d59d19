# How each method copes as the knowledge gets worse (kgrl.knowledge.quality: the rules made noisy, random
# or adversarial), on DoorKey-5x5: DoorKey-8x8 at 3 seeds does not fit a 2-core machine's day.
# PPO takes no knowledge: one cell. MULTIPOLAR's cells come last. About 28M frames: a day on 2 cores.
# Resumable; the report puts every cell's curve and final return side by side:
#   kgrl reproduce benchmarks/experiments/knowledge_quality_doorkey.yml --out runs/reproduce
#   kgrl report runs/reproduce --experiment knowledge_quality_doorkey
title: "Knowledge of every quality on DoorKey-5x5"
seeds: 3
eval_points: 20
eval_curve_episodes: 10
metric: return
threshold: 0.9
cells:
  - {id: dk5-ppo, label: PPO, group: DoorKey-5x5, env: MiniGrid-DoorKey-5x5-v0, method: rl, timesteps: 300000}
  - {id: dk5-kgrl-perfect, label: PPO-KGRL (perfect), group: DoorKey-5x5, env: MiniGrid-DoorKey-5x5-v0,
     method: kgrl, knowledge: ["get_key", "open_door", "go_to_goal"], timesteps: 300000}
  - {id: dk5-ppo-bc-perfect, label: PPO-BC (perfect), group: DoorKey-5x5, env: MiniGrid-DoorKey-5x5-v0,
     method: rl+bc, knowledge: ["get_key", "open_door", "go_to_goal"], timesteps: 300000}
  - {id: dk5-kogun-perfect, label: PPO-KoGuN (perfect), group: DoorKey-5x5, env: MiniGrid-DoorKey-5x5-v0,
     method: kogun, knowledge: ["get_key", "open_door", "go_to_goal"], timesteps: 300000}
  - {id: dk5-a2t-perfect, label: PPO-A2T (perfect), group: DoorKey-5x5, env: MiniGrid-DoorKey-5x5-v0,
     method: a2t, knowledge: ["get_key", "open_door", "go_to_goal"], timesteps: 300000}
  - {id: dk5-jsrl-perfect, label: PPO-JSRL (perfect), group: DoorKey-5x5, env: MiniGrid-DoorKey-5x5-v0,
     method: jsrl, knowledge: ["get_key", "open_door", "go_to_goal"], timesteps: 300000}
  - {id: dk5-kgrl-noisy25, label: PPO-KGRL (noisy25), group: DoorKey-5x5, env: MiniGrid-DoorKey-5x5-v0,
     method: kgrl, knowledge: ["noisy(get_key,0.25)", "noisy(open_door,0.25)", "noisy(go_to_goal,0.25)"], timesteps: 300000}
  - {id: dk5-ppo-bc-noisy25, label: PPO-BC (noisy25), group: DoorKey-5x5, env: MiniGrid-DoorKey-5x5-v0,
     method: rl+bc, knowledge: ["noisy(get_key,0.25)", "noisy(open_door,0.25)", "noisy(go_to_goal,0.25)"], timesteps: 300000}
  - {id: dk5-kogun-noisy25, label: PPO-KoGuN (noisy25), group: DoorKey-5x5, env: MiniGrid-DoorKey-5x5-v0,
     method: kogun, knowledge: ["noisy(get_key,0.25)", "noisy(open_door,0.25)", "noisy(go_to_goal,0.25)"], timesteps: 300000}
  - {id: dk5-a2t-noisy25, label: PPO-A2T (noisy25), group: DoorKey-5x5, env: MiniGrid-DoorKey-5x5-v0,
     method: a2t, knowledge: ["noisy(get_key,0.25)", "noisy(open_door,0.25)", "noisy(go_to_goal,0.25)"], timesteps: 300000}
  - {id: dk5-jsrl-noisy25, label: PPO-JSRL (noisy25), group: DoorKey-5x5, env: MiniGrid-DoorKey-5x5-v0,
     method: jsrl, knowledge: ["noisy(get_key,0.25)", "noisy(open_door,0.25)", "noisy(go_to_goal,0.25)"], timesteps: 300000}
  - {id: dk5-kgrl-noisy50, label: PPO-KGRL (noisy50), group: DoorKey-5x5, env: MiniGrid-DoorKey-5x5-v0,
     method: kgrl, knowledge: ["noisy(get_key,0.5)", "noisy(open_door,0.5)", "noisy(go_to_goal,0.5)"], timesteps: 300000}
  - {id: dk5-ppo-bc-noisy50, label: PPO-BC (noisy50), group: DoorKey-5x5, env: MiniGrid-DoorKey-5x5-v0,
     method: rl+bc, knowledge: ["noisy(get_key,0.5)", "noisy(open_door,0.5)", "noisy(go_to_goal,0.5)"], timesteps: 300000}
  - {id: dk5-kogun-noisy50, label: PPO-KoGuN (noisy50), group: DoorKey-5x5, env: MiniGrid-DoorKey-5x5-v0,
     method: kogun, knowledge: ["noisy(get_key,0.5)", "noisy(open_door,0.5)", "noisy(go_to_goal,0.5)"], timesteps: 300000}
  - {id: dk5-a2t-noisy50, label: PPO-A2T (noisy50), group: DoorKey-5x5, env: MiniGrid-DoorKey-5x5-v0,
     method: a2t, knowledge: ["noisy(get_key,0.5)", "noisy(open_door,0.5)", "noisy(go_to_goal,0.5)"], timesteps: 300000}
  - {id: dk5-jsrl-noisy50, label: PPO-JSRL (noisy50), group: DoorKey-5x5, env: MiniGrid-DoorKey-5x5-v0,
     method: jsrl, knowledge: ["noisy(get_key,0.5)", "noisy(open_door,0.5)", "noisy(go_to_goal,0.5)"], timesteps: 300000}
  - {id: dk5-kgrl-random, label: PPO-KGRL (random), group: DoorKey-5x5, env: MiniGrid-DoorKey-5x5-v0,
     method: kgrl, knowledge: ["noisy(get_key,1)", "noisy(open_door,1)", "noisy(go_to_goal,1)"], timesteps: 300000}
  - {id: dk5-ppo-bc-random, label: PPO-BC (random), group: DoorKey-5x5, env: MiniGrid-DoorKey-5x5-v0,
     method: rl+bc, knowledge: ["noisy(get_key,1)", "noisy(open_door,1)", "noisy(go_to_goal,1)"], timesteps: 300000}
  - {id: dk5-kogun-random, label: PPO-KoGuN (random), group: DoorKey-5x5, env: MiniGrid-DoorKey-5x5-v0,
     method: kogun, knowledge: ["noisy(get_key,1)", "noisy(open_door,1)", "noisy(go_to_goal,1)"], timesteps: 300000}
  - {id: dk5-a2t-random, label: PPO-A2T (random), group: DoorKey-5x5, env: MiniGrid-DoorKey-5x5-v0,
     method: a2t, knowledge: ["noisy(get_key,1)", "noisy(open_door,1)", "noisy(go_to_goal,1)"], timesteps: 300000}
  - {id: dk5-jsrl-random, label: PPO-JSRL (random), group: DoorKey-5x5, env: MiniGrid-DoorKey-5x5-v0,
     method: jsrl, knowledge: ["noisy(get_key,1)", "noisy(open_door,1)", "noisy(go_to_goal,1)"], timesteps: 300000}
  - {id: dk5-kgrl-adversarial, label: PPO-KGRL (adversarial), group: DoorKey-5x5, env: MiniGrid-DoorKey-5x5-v0,
     method: kgrl, knowledge: ["adversarial(get_key)", "adversarial(open_door)", "adversarial(go_to_goal)"], timesteps: 300000}
  - {id: dk5-ppo-bc-adversarial, label: PPO-BC (adversarial), group: DoorKey-5x5, env: MiniGrid-DoorKey-5x5-v0,
     method: rl+bc, knowledge: ["adversarial(get_key)", "adversarial(open_door)", "adversarial(go_to_goal)"], timesteps: 300000}
  - {id: dk5-kogun-adversarial, label: PPO-KoGuN (adversarial), group: DoorKey-5x5, env: MiniGrid-DoorKey-5x5-v0,
     method: kogun, knowledge: ["adversarial(get_key)", "adversarial(open_door)", "adversarial(go_to_goal)"], timesteps: 300000}
  - {id: dk5-a2t-adversarial, label: PPO-A2T (adversarial), group: DoorKey-5x5, env: MiniGrid-DoorKey-5x5-v0,
     method: a2t, knowledge: ["adversarial(get_key)", "adversarial(open_door)", "adversarial(go_to_goal)"], timesteps: 300000}
  - {id: dk5-jsrl-adversarial, label: PPO-JSRL (adversarial), group: DoorKey-5x5, env: MiniGrid-DoorKey-5x5-v0,
     method: jsrl, knowledge: ["adversarial(get_key)", "adversarial(open_door)", "adversarial(go_to_goal)"], timesteps: 300000}
  - {id: dk5-multipolar-perfect, label: PPO-MULTIPOLAR (perfect), group: DoorKey-5x5, env: MiniGrid-DoorKey-5x5-v0,
     method: multipolar, knowledge: ["get_key", "open_door", "go_to_goal"], timesteps: 300000}
  - {id: dk5-multipolar-noisy25, label: PPO-MULTIPOLAR (noisy25), group: DoorKey-5x5, env: MiniGrid-DoorKey-5x5-v0,
     method: multipolar, knowledge: ["noisy(get_key,0.25)", "noisy(open_door,0.25)", "noisy(go_to_goal,0.25)"], timesteps: 300000}
  - {id: dk5-multipolar-noisy50, label: PPO-MULTIPOLAR (noisy50), group: DoorKey-5x5, env: MiniGrid-DoorKey-5x5-v0,
     method: multipolar, knowledge: ["noisy(get_key,0.5)", "noisy(open_door,0.5)", "noisy(go_to_goal,0.5)"], timesteps: 300000}
  - {id: dk5-multipolar-random, label: PPO-MULTIPOLAR (random), group: DoorKey-5x5, env: MiniGrid-DoorKey-5x5-v0,
     method: multipolar, knowledge: ["noisy(get_key,1)", "noisy(open_door,1)", "noisy(go_to_goal,1)"], timesteps: 300000}
  - {id: dk5-multipolar-adversarial, label: PPO-MULTIPOLAR (adversarial), group: DoorKey-5x5, env: MiniGrid-DoorKey-5x5-v0,
     method: multipolar, knowledge: ["adversarial(get_key)", "adversarial(open_door)", "adversarial(go_to_goal)"], timesteps: 300000}
