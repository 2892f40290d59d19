# Paper Table 2 (section 5.2): knowledge removed at evaluation. The SAC-KGRL agents of Figure 6 (the
# same cells: fig6.yml's runs are shared), evaluated with the full set, the inner actor alone (IA), the
# knowledge alone (the inner actor left out, the weights renormalised over the knowledge), and on
# PickAndPlace with one rule beside the inner actor. 100 greedy episodes per entry and seed.
title: "Table 2: success rate with part of the knowledge set removed"
seeds: 5
eval_points: 20
eval_curve_episodes: 10
metric: success
cells:
  - id: reach-kgrl
    label: SAC-KGRL
    env: FetchReach-v4
    method: kgrl
    knowledge: [move_to_goal]
    evals:
      - {key: ia, knowledge: []}
      - {key: kg1, knowledge: [move_to_goal], inner: false}
  - id: pnp-kgrl-all
    label: SAC-KGRL (KG1+KG2)
    env: FetchPickAndPlace-v4
    method: kgrl
    knowledge: [move_to_goal, move_to_object]
    snapshots: [100000, 200000]
    scaled: {algo_kwargs: {buffer_size: 200000, batch_size: 512}, policy_kwargs: {net_arch: [256, 256, 256]}}
    evals:
      - {key: ia-kg1, knowledge: [move_to_goal]}
      - {key: ia-kg2, knowledge: [move_to_object]}
      - {key: ia, knowledge: []}
      - {key: kg1-kg2, knowledge: [move_to_goal, move_to_object], inner: false}
report:
  tables:
    - title: "Table 2: success rate, knowledge removed at evaluation (IA: inner actor; All: IA + all KGs)"
      value: success
      columns: ["Reach: All", "Reach: IA", "Reach: KG1", "PickAndPlace: All", "PickAndPlace: IA + KG1",
                "PickAndPlace: IA + KG2", "PickAndPlace: IA", "PickAndPlace: KG1 + KG2"]
      rows:
        - name: SAC-KGRL
          cells: [reach-kgrl:final, reach-kgrl:ia, reach-kgrl:kg1, pnp-kgrl-all:final, pnp-kgrl-all:ia-kg1,
                  pnp-kgrl-all:ia-kg2, pnp-kgrl-all:ia, pnp-kgrl-all:kg1-kg2]
          paper: ["1", "1", "1", "0.99", "0.99", "0.99", "0.99", "0.05"]
