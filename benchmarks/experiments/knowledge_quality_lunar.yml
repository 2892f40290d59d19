# How each method copes as the knowledge gets worse (kgrl.knowledge.quality: the controller made noisy or
# adversarial), on LunarLanderContinuous-v3 with its landing controller (lunar_lander_land). Its actions are in
# [-1, 1], the noisy controller's random action's default range. 200 is a landing, the env's "solved".
# SAC takes no knowledge: one cell. 2M steps: days on 2 cores (SAC updates at every step).
# Resumable; the report puts every cell's curve and final return side by side:
#   kgrl reproduce benchmarks/experiments/knowledge_quality_lunar.yml --out runs/reproduce
#   python -m benchmarks knowledge_quality report --out runs/reproduce
title: "Knowledge of every quality on LunarLanderContinuous-v3"
seeds: 3
eval_points: 20
eval_curve_episodes: 10
metric: return
threshold: 200
cells:
  - {id: lunar-sac, label: SAC, group: LunarLander, env: LunarLanderContinuous-v3, algo: sac, method: rl, timesteps: 50000}
  - {id: lunar-kgrl-perfect, label: SAC-KGRL (perfect), group: LunarLander, env: LunarLanderContinuous-v3, algo: sac,
     method: kgrl, knowledge: ["lunar_lander_land"], timesteps: 50000}
  - {id: lunar-sac-bc-perfect, label: SAC-BC (perfect), group: LunarLander, env: LunarLanderContinuous-v3, algo: sac,
     method: rl+bc, knowledge: ["lunar_lander_land"], timesteps: 50000, config: {demo_steps: 50000}}
  - {id: lunar-residual-perfect, label: SAC-residual (perfect), group: LunarLander, env: LunarLanderContinuous-v3, algo: sac,
     method: residual, knowledge: ["lunar_lander_land"], timesteps: 50000}
  - {id: lunar-jsrl-perfect, label: SAC-JSRL (perfect), group: LunarLander, env: LunarLanderContinuous-v3, algo: sac,
     method: jsrl, knowledge: ["lunar_lander_land"], timesteps: 50000}
  - {id: lunar-kgrl-noisy50, label: SAC-KGRL (noisy50), group: LunarLander, env: LunarLanderContinuous-v3, algo: sac,
     method: kgrl, knowledge: ["noisy(lunar_lander_land,0.5)"], timesteps: 50000}
  - {id: lunar-sac-bc-noisy50, label: SAC-BC (noisy50), group: LunarLander, env: LunarLanderContinuous-v3, algo: sac,
     method: rl+bc, knowledge: ["noisy(lunar_lander_land,0.5)"], timesteps: 50000, config: {demo_steps: 50000}}
  - {id: lunar-residual-noisy50, label: SAC-residual (noisy50), group: LunarLander, env: LunarLanderContinuous-v3, algo: sac,
     method: residual, knowledge: ["noisy(lunar_lander_land,0.5)"], timesteps: 50000}
  - {id: lunar-jsrl-noisy50, label: SAC-JSRL (noisy50), group: LunarLander, env: LunarLanderContinuous-v3, algo: sac,
     method: jsrl, knowledge: ["noisy(lunar_lander_land,0.5)"], timesteps: 50000}
  - {id: lunar-kgrl-adversarial, label: SAC-KGRL (adversarial), group: LunarLander, env: LunarLanderContinuous-v3, algo: sac,
     method: kgrl, knowledge: ["adversarial(lunar_lander_land)"], timesteps: 50000}
  - {id: lunar-sac-bc-adversarial, label: SAC-BC (adversarial), group: LunarLander, env: LunarLanderContinuous-v3, algo: sac,
     method: rl+bc, knowledge: ["adversarial(lunar_lander_land)"], timesteps: 50000, config: {demo_steps: 50000}}
  - {id: lunar-residual-adversarial, label: SAC-residual (adversarial), group: LunarLander, env: LunarLanderContinuous-v3, algo: sac,
     method: residual, knowledge: ["adversarial(lunar_lander_land)"], timesteps: 50000}
  - {id: lunar-jsrl-adversarial, label: SAC-JSRL (adversarial), group: LunarLander, env: LunarLanderContinuous-v3, algo: sac,
     method: jsrl, knowledge: ["adversarial(lunar_lander_land)"], timesteps: 50000}
