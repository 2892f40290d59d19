# Paper Figure 7 (section 5.2): trained on 0.1x the goal range, tested from 0.1x to 1x. SAC against
# SAC-KGRL on Reach and SAC-KGRL(all) on PickAndPlace; 100 greedy episodes per test range and seed.
# Budgets: the presets' (Reach 20k steps; PickAndPlace 1M, with the scaled nets below budget scale 1).
title: "Figure 7: trained on 0.1x the goal range, tested on 0.1x-1x"
seeds: 5
metric: success
cells:
  - id: reach-sac
    label: SAC
    env: FetchReach-v4
    method: rl
    config: {goal_scale: 0.1}
    evals: &goals
      - {key: g0.1, goal_scale: 0.1}
      - {key: g0.2, goal_scale: 0.2}
      - {key: g0.3, goal_scale: 0.3}
      - {key: g0.4, goal_scale: 0.4}
      - {key: g0.5, goal_scale: 0.5}
      - {key: g0.6, goal_scale: 0.6}
      - {key: g0.7, goal_scale: 0.7}
      - {key: g0.8, goal_scale: 0.8}
      - {key: g0.9, goal_scale: 0.9}
      - {key: g1.0, goal_scale: 1.0}
  - {id: reach-kgrl, label: SAC-KGRL, env: FetchReach-v4, method: kgrl, knowledge: [move_to_goal],
     config: {goal_scale: 0.1}, evals: *goals}
  - {id: pnp-sac, label: SAC, env: FetchPickAndPlace-v4, method: rl, config: {goal_scale: 0.1}, evals: *goals,
     scaled: &scaled {algo_kwargs: {buffer_size: 200000, batch_size: 512}, policy_kwargs: {net_arch: [256, 256, 256]}}}
  - {id: pnp-kgrl-all, label: SAC-KGRL (all), env: FetchPickAndPlace-v4, method: kgrl,
     knowledge: [move_to_goal, move_to_object], config: {goal_scale: 0.1}, evals: *goals, scaled: *scaled}
report:
  sweeps:
    - title: "Reach: success rate against the test goal range (trained at 0.1)"
      x: goal range (x the original)
      cells: [reach-sac, reach-kgrl]
      points: &points {0.1: g0.1, 0.2: g0.2, 0.3: g0.3, 0.4: g0.4, 0.5: g0.5, 0.6: g0.6, 0.7: g0.7, 0.8: g0.8,
                       0.9: g0.9, 1.0: g1.0}
      paper: "The paper plots these (Figure 7) without numbers: both fall as the range grows, SAC-KGRL less."
    - title: "PickAndPlace: success rate against the test goal range (trained at 0.1)"
      x: goal range (x the original)
      cells: [pnp-sac, pnp-kgrl-all]
      points: *points
      paper: "The paper plots these (Figure 7) without numbers: SAC-KGRL(all) is the less affected."
