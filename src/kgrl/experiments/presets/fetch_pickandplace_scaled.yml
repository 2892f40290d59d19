# SCALED-DOWN SAC-KGRL on FetchPickAndPlace-v4 -- NOT the paper's protocol.
#
#   kgrl train --config src/kgrl/experiments/presets/fetch_pickandplace_scaled.yml
#
# The paper (A.2.4-A.2.5) trains 1M steps with 512x3 actor/critic MLPs, key/query MLPs 64x2 and
# batch 2048 (that is the `FetchPickAndPlace-v4` entry of sac.yml). On a 2-core CPU machine that
# protocol runs at under one step per second, i.e. weeks (measure it with
# benchmarks/pickandplace_throughput.py). This file keeps everything that defines the method --
# both rules (KG1 move_to_goal, KG2 move_to_object), HER "future" x4, gamma 0.95, learned entropy
# coefficient, d_k 4, key/query MLPs separate from the actor -- and scales down what costs time:
# 200k steps instead of 1M, 256x3 nets instead of 512x3, batch 512 instead of 2048, buffer 200k
# (it holds the whole run). Results from it are not comparable to the paper's Figure 6 numbers.
env: FetchPickAndPlace-v4
algo: sac
method: kgrl
knowledge: [move_to_goal, move_to_object]
timesteps: 200000
n_envs: 1
eval_episodes: 100
checkpoint_freq: 50000
demo_steps: 200000  # SAC-BC (--method rl+bc): 2e5 demonstrations instead of the paper's 1e6
algo_kwargs:
  learning_rate: 0.0005
  buffer_size: 200000
  batch_size: 512
  gamma: 0.95
  ent_coef: auto
  learning_starts: 1000
  replay_buffer_class: her
  replay_buffer_kwargs:
    n_sampled_goal: 4
    goal_selection_strategy: future
policy_kwargs:
  d_k: 4
  activation_fn: relu
  net_arch: [256, 256, 256]
  key_query_arch: [64, 64]
