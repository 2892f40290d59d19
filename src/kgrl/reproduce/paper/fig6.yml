# Paper Figure 6 (section 5.2): learning curves on Reach and PickAndPlace: BC, SAC, SAC-BC and SAC-KGRL
# (all with HER), and PickAndPlace's knowledge combinations. KG1 move_to_goal, KG2 move_to_object.
# Budgets: the presets' (Reach 20k steps, PickAndPlace 1M steps with 512x3 nets and batch 2048: about
# 300 hours on a 2-core CPU). With --budget-scale below 1 the PickAndPlace cells also take the scaled
# preset's nets (256x3, batch 512, buffer 200k, SAC-BC demonstrations 2e5): see `scaled` below.
# Each run is evaluated 20 times during training, 10 greedy episodes each (success rate).
# SAC-KGRL is kgrl's default on Fetch (inner_sac on); the PickAndPlace cells also save their models at
# 100k and 200k steps, which Table 3 evaluates (table3.yml defines the same cells, so they are shared).
title: "Figure 6: learning curves on Fetch Reach and PickAndPlace"
seeds: 5
eval_points: 20
eval_curve_episodes: 10
metric: success
threshold: 0.9
cells:
  - {id: reach-bc, label: BC, env: FetchReach-v4, method: bc, knowledge: [move_to_goal]}
  - {id: reach-sac, label: SAC, env: FetchReach-v4, method: rl}
  - {id: reach-sac-bc, label: SAC-BC, env: FetchReach-v4, method: rl+bc, knowledge: [move_to_goal]}
  - {id: reach-kgrl, label: SAC-KGRL, env: FetchReach-v4, method: kgrl, knowledge: [move_to_goal]}
  - {id: pnp-bc, label: BC, env: FetchPickAndPlace-v4, method: bc, knowledge: [move_to_goal, move_to_object]}
  - id: pnp-sac
    label: SAC
    env: FetchPickAndPlace-v4
    method: rl
    snapshots: [100000, 200000]
    scaled: &scaled {algo_kwargs: {buffer_size: 200000, batch_size: 512}, policy_kwargs: {net_arch: [256, 256, 256]}}
  - {id: pnp-sac-bc, label: SAC-BC, env: FetchPickAndPlace-v4, method: rl+bc, knowledge: [move_to_goal, move_to_object],
     scaled: {demo_steps: 200000, algo_kwargs: {buffer_size: 200000, batch_size: 512},
              policy_kwargs: {net_arch: [256, 256, 256]}}}
  - {id: pnp-kgrl-all, label: SAC-KGRL (KG1+KG2), env: FetchPickAndPlace-v4, method: kgrl,
     knowledge: [move_to_goal, move_to_object], snapshots: [100000, 200000], scaled: *scaled}
  - {id: pnp-kgrl-kg1, label: SAC-KGRL (KG1), env: FetchPickAndPlace-v4, method: kgrl, knowledge: [move_to_goal],
     snapshots: [100000, 200000], scaled: *scaled}
  - {id: pnp-kgrl-kg2, label: SAC-KGRL (KG2), env: FetchPickAndPlace-v4, method: kgrl, knowledge: [move_to_object],
     snapshots: [100000, 200000], scaled: *scaled}
