# How each method copes as the knowledge gets worse (kgrl.knowledge.quality: the rules made noisy, random
# or adversarial), on Pendulum-v1 with its swing-up controller.
# SAC takes no knowledge: one cell. -200 is a swung-up, held pendulum. 0.8M steps: hours on 2 cores.
# Resumable; the report puts every cell's curve and final return side by side:
#   kgrl reproduce benchmarks/experiments/knowledge_quality_pendulum.yml --out runs/reproduce
#   kgrl report runs/reproduce --experiment knowledge_quality_pendulum
title: "Knowledge of every quality on Pendulum-v1"
seeds: 3
eval_points: 20
eval_curve_episodes: 10
metric: return
threshold: -200
cells:
  - {id: pendulum-sac, label: SAC, group: Pendulum, env: Pendulum-v1, algo: sac, method: rl, timesteps: 20000}
  - {id: pendulum-kgrl-perfect, label: SAC-KGRL (perfect), group: Pendulum, env: Pendulum-v1, algo: sac,
     method: kgrl, knowledge: ["pendulum_swing_up"], timesteps: 20000}
  - {id: pendulum-sac-bc-perfect, label: SAC-BC (perfect), group: Pendulum, env: Pendulum-v1, algo: sac,
     method: rl+bc, knowledge: ["pendulum_swing_up"], timesteps: 20000, config: {demo_steps: 20000}}
  - {id: pendulum-residual-perfect, label: SAC-residual (perfect), group: Pendulum, env: Pendulum-v1, algo: sac,
     method: residual, knowledge: ["pendulum_swing_up"], timesteps: 20000}
  - {id: pendulum-jsrl-perfect, label: SAC-JSRL (perfect), group: Pendulum, env: Pendulum-v1, algo: sac,
     method: jsrl, knowledge: ["pendulum_swing_up"], timesteps: 20000}
  - {id: pendulum-kgrl-noisy50, label: SAC-KGRL (noisy50), group: Pendulum, env: Pendulum-v1, algo: sac,
     method: kgrl, knowledge: ["noisy(pendulum_swing_up,0.5,low=-2,high=2)"], timesteps: 20000}
  - {id: pendulum-sac-bc-noisy50, label: SAC-BC (noisy50), group: Pendulum, env: Pendulum-v1, algo: sac,
     method: rl+bc, knowledge: ["noisy(pendulum_swing_up,0.5,low=-2,high=2)"], timesteps: 20000, config: {demo_steps: 20000}}
  - {id: pendulum-residual-noisy50, label: SAC-residual (noisy50), group: Pendulum, env: Pendulum-v1, algo: sac,
     method: residual, knowledge: ["noisy(pendulum_swing_up,0.5,low=-2,high=2)"], timesteps: 20000}
  - {id: pendulum-jsrl-noisy50, label: SAC-JSRL (noisy50), group: Pendulum, env: Pendulum-v1, algo: sac,
     method: jsrl, knowledge: ["noisy(pendulum_swing_up,0.5,low=-2,high=2)"], timesteps: 20000}
  - {id: pendulum-kgrl-adversarial, label: SAC-KGRL (adversarial), group: Pendulum, env: Pendulum-v1, algo: sac,
     method: kgrl, knowledge: ["adversarial(pendulum_swing_up)"], timesteps: 20000}
  - {id: pendulum-sac-bc-adversarial, label: SAC-BC (adversarial), group: Pendulum, env: Pendulum-v1, algo: sac,
     method: rl+bc, knowledge: ["adversarial(pendulum_swing_up)"], timesteps: 20000, config: {demo_steps: 20000}}
  - {id: pendulum-residual-adversarial, label: SAC-residual (adversarial), group: Pendulum, env: Pendulum-v1, algo: sac,
     method: residual, knowledge: ["adversarial(pendulum_swing_up)"], timesteps: 20000}
  - {id: pendulum-jsrl-adversarial, label: SAC-JSRL (adversarial), group: Pendulum, env: Pendulum-v1, algo: sac,
     method: jsrl, knowledge: ["adversarial(pendulum_swing_up)"], timesteps: 20000}
