# What makes SAC and SAC-KGRL both succeed 1.00 at every test range in Figure 7 (docs/results/fig7_x1.md),
# where the paper's curves fall as the range grows. Reach only, trained at 0.1x the goal range, tested at
# 0.1x, 0.4x, 0.7x and 1x (100 greedy episodes each), 20k steps, one candidate cause per group of cells:
# - base: as fig7 (HER relabelling, 1,000 random warm-up steps, kgrl's SAC-KGRL);
# - no-her: SB3's plain replay buffer, so the agent learns from the goals it was given alone;
# - paper: the paper profile's SAC-KGRL (no inner_sac, no handover, the remaining time appended).
# kgrl's 1,000 random warm-up steps are already the authors' Reach value (hyperparams/sac.yml of the
# rl-baselines3-zoo in their release), so no cell changes them.
# `kgrl reproduce benchmarks/experiments/fig7_protocol.yml --seeds 2`; `python -m benchmarks.fig7_protocol`
# measures the share of training goals already reached at reset.
title: "Figure 7's protocol: what keeps Reach at 1.00 on every test range"
seeds: 2
metric: success
cells:
  - id: base-sac
    label: SAC
    group: base
    env: FetchReach-v4
    method: rl
    config: {goal_scale: 0.1}
    evals: &goals
      - {key: g0.1, goal_scale: 0.1}
      - {key: g0.4, goal_scale: 0.4}
      - {key: g0.7, goal_scale: 0.7}
      - {key: g1.0, goal_scale: 1.0}
  - {id: base-kgrl, label: SAC-KGRL, group: base, env: FetchReach-v4, method: kgrl, knowledge: [move_to_goal],
     config: {goal_scale: 0.1}, evals: *goals}
  - {id: no-her-sac, label: SAC (no HER), group: no-her, env: FetchReach-v4, method: rl,
     config: {goal_scale: 0.1, algo_kwargs: {replay_buffer_class: default}}, evals: *goals}
  - {id: no-her-kgrl, label: SAC-KGRL (no HER), group: no-her, env: FetchReach-v4, method: kgrl,
     knowledge: [move_to_goal], config: {goal_scale: 0.1, algo_kwargs: {replay_buffer_class: default}},
     evals: *goals}
  - {id: paper-kgrl, label: SAC-KGRL (paper profile), group: paper, env: FetchReach-v4, method: kgrl,
     knowledge: [move_to_goal], config: {goal_scale: 0.1, profile: paper}, evals: *goals}
report:
  sweeps:
    - title: "Reach, trained at 0.1x: success rate against the test goal range"
      x: goal range (x the original)
      cells: [base-sac, base-kgrl, no-her-sac, no-her-kgrl, paper-kgrl]
      points: {0.1: g0.1, 0.4: g0.4, 0.7: g0.7, 1.0: g1.0}
      paper: "The paper plots Figure 7 without numbers: both fall as the range grows, SAC-KGRL less."
