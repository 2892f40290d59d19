# Abstention on Pick-And-Place at the scaled preset's budget (fetch_pickandplace_scaled.yml: 200k steps,
# 256x3 nets, batch 512, buffer 200k): KG1 and KG2 as the paper has them (a zero action, log-std -1, where
# they do not apply) against their abstaining variants (no opinion there: out of the attention's softmax),
# and plain SAC. kgrl's SAC-KGRL defaults otherwise (the Fetch entry of sac.yml).
#   kgrl reproduce benchmarks/experiments/abstain_pickandplace.yml --out runs/reproduce
#   kgrl report runs/reproduce
# Each run writes a checkpoint every 10 minutes (kgrl's default), so an interrupted sweep goes on from there.
# `python -m benchmarks.abstain_regulations run --parts pickandplace` trains the same three methods as one
# cell each, without checkpoints, for the budgets that fit one sitting.
title: "Abstention on Pick-And-Place: the paper's rules against abstaining ones"
seeds: 3
eval_points: 20
eval_curve_episodes: 10
metric: success
threshold: 0.9
cells:
  - id: sac
    label: SAC
    group: PickAndPlace (scaled)
    env: FetchPickAndPlace-v4
    method: rl
    timesteps: 200000
    config: &scaled {algo_kwargs: {buffer_size: 200000, batch_size: 512}, policy_kwargs: {net_arch: [256, 256, 256]}}
  - {id: kgrl-paper, label: "SAC-KGRL (paper's rules)", group: PickAndPlace (scaled), env: FetchPickAndPlace-v4,
     method: kgrl, knowledge: [move_to_goal, move_to_object], timesteps: 200000, config: *scaled}
  - {id: kgrl-abstain, label: SAC-KGRL (abstaining rules), group: PickAndPlace (scaled), env: FetchPickAndPlace-v4,
     method: kgrl, knowledge: [move_to_goal_abstain, move_to_object_abstain], timesteps: 200000, config: *scaled}
