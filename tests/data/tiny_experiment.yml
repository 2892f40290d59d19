# Two tiny cells for tests/integration/test_reproduce.py: PPO on CartPole, 4 rollouts of 2 envs x 64 steps.
title: "A tiny sweep"
seeds: 1
eval_points: 2
eval_curve_episodes: 2
metric: return
threshold: 20
cells:
  - id: plain
    label: PPO
    env: CartPole-v1
    method: rl
    timesteps: 512
    config: &small {n_envs: 2, eval_episodes: 3, algo_kwargs: {n_steps: 64, batch_size: 64, n_epochs: 1}}
    evals: [{key: short, episodes: 2}]
  - id: lean
    label: PPO-KGRL
    env: CartPole-v1
    method: kgrl
    knowledge: ["tests.user_knowledge:lean_or_die"]
    timesteps: 512
    config: *small
    export: lean_agent
report:
  tables:
    - title: "Returns"
      value: return
      columns: [CartPole, CartPole (2 episodes)]
      rows:
        - {name: PPO, cells: ["plain:final", "plain:short"], paper: ["9.9", "—"]}
        - {name: PPO-KGRL, cells: ["lean:final", "lean:final"], paper: ["8.8", "—"]}
  sweeps:
    - {title: "Return against evaluation episodes", x: episodes, cells: [plain], points: {2: short, 3: final},
       paper: "No paper value."}
