# Paper Table 3 (section 5.2): PickAndPlace policies zero-shot on the modified Reach (A.2.1: Reach's
# observation padded to PickAndPlace's, the object's entries zero), at 100k and 200k training steps and
# the best of those and the final model. The PickAndPlace cells are Figure 6's (shared runs); their
# models are saved at 100k and 200k steps (times --budget-scale). 100 greedy episodes per entry and seed.
title: "Table 3: PickAndPlace policies zero-shot on the modified Reach"
seeds: 5
eval_points: 20
eval_curve_episodes: 10
metric: success
notes: >-
  "Best" is the best of the evaluated models (100k, 200k and final) per seed, averaged over seeds; the
  paper does not say which models its "Best" row chose among.
cells:
  - id: pnp-sac
    label: SAC
    env: FetchPickAndPlace-v4
    method: rl
    snapshots: [100000, 200000]
    scaled: &scaled {algo_kwargs: {buffer_size: 200000, batch_size: 512}, policy_kwargs: {net_arch: [256, 256, 256]}}
    evals: &reach
      - {key: reach-100k, env: FetchReachModified-v4, snapshot: 100000}
      - {key: reach-200k, env: FetchReachModified-v4, snapshot: 200000}
      - {key: reach-final, env: FetchReachModified-v4}
  - {id: pnp-kgrl-all, label: SAC-KGRL (KG1+KG2), env: FetchPickAndPlace-v4, method: kgrl,
     knowledge: [move_to_goal, move_to_object], snapshots: [100000, 200000], scaled: *scaled, evals: *reach}
  - {id: pnp-kgrl-kg1, label: SAC-KGRL (KG1), env: FetchPickAndPlace-v4, method: kgrl, knowledge: [move_to_goal],
     snapshots: [100000, 200000], scaled: *scaled, evals: *reach}
  - {id: pnp-kgrl-kg2, label: SAC-KGRL (KG2), env: FetchPickAndPlace-v4, method: kgrl, knowledge: [move_to_object],
     snapshots: [100000, 200000], scaled: *scaled, evals: *reach}
report:
  tables:
    - title: "Table 3: success rate on the modified Reach"
      value: success
      columns: [SAC, SAC-KGRL-all, SAC-KGRL-KG1, SAC-KGRL-KG2]
      rows:
        - name: 100k training steps
          cells: [pnp-sac:reach-100k, pnp-kgrl-all:reach-100k, pnp-kgrl-kg1:reach-100k, pnp-kgrl-kg2:reach-100k]
          paper: ["0.24", "0.56", "0.25", "0.48"]
        - name: 200k training steps
          cells: [pnp-sac:reach-200k, pnp-kgrl-all:reach-200k, pnp-kgrl-kg1:reach-200k, pnp-kgrl-kg2:reach-200k]
          paper: ["0.61", "0.99", "0.99", "0.98"]
        - name: Best
          cells: ["pnp-sac:best(reach-100k,reach-200k,reach-final)", "pnp-kgrl-all:best(reach-100k,reach-200k,reach-final)",
                  "pnp-kgrl-kg1:best(reach-100k,reach-200k,reach-final)", "pnp-kgrl-kg2:best(reach-100k,reach-200k,reach-final)"]
          paper: ["0.8", "1", "1", "1"]
