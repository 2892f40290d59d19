# PPO / A2C presets, keyed by env id (rl-zoo3 style). `default` applies to every env; an env's own
# entry overrides it; a --config file and command-line flags override both.
#
# Hyperparameters: rl-starter-files / torch-ac defaults, which the paper uses unchanged (A.1.5):
# 16 envs x 128 steps, 4 epochs, batch 256, lr 1e-3, Adam eps 1e-8, gamma 0.99, lambda 0.95,
# entropy 0.01, value 0.5, clip 0.2, grad-norm 0.5. Network (A.1.3): rl-starter-files CNN, one
# 64-unit Tanh layer for the actor and for the critic; key and query heads on the actor's layer, d_k 8.
default:
  algo: ppo
  method: kgrl
  knowledge: []
  timesteps: 200000
  n_envs: 16
  view_size: 7
  eval_episodes: 100
  algo_kwargs:
    n_steps: 128
    n_epochs: 4
    batch_size: 256
    learning_rate: 0.001
    gamma: 0.99
    gae_lambda: 0.95
    ent_coef: 0.01
    vf_coef: 0.5
    clip_range: 0.2
    max_grad_norm: 0.5
  policy_kwargs:
    d_k: 8
    similarity: dot
    temperature: 1.0
    # |u||k_g| (the later KIAN version) rather than the paper's 1: with beta = 1 a followed rule
    # puts only e/(e+6) = 0.31 on its suggestion, so following it stays nearly random (the
    # comparison is in docs/performance.md). Set `beta: one` to reproduce the paper exactly.
    beta: norm
    activation_fn: tanh
    optimizer_kwargs: {eps: 1.0e-8}

# Glob patterns apply after `default` and before an exact id.
"MiniGrid-*":
  knowledge: [get_key, open_door, go_to_goal]
  # Sampled actions at evaluation, as rl-starter-files evaluates: a greedy policy that sees only its
  # 7x7 view can turn in place forever in a state it cannot tell from another. Elsewhere the default
  # is SB3's: greedy. This preset is the one place that says so.
  deterministic_eval: false
  policy_kwargs:
    net_arch: {pi: [64], vf: [64]}

MiniGrid-Empty-5x5-v0:
  knowledge: [go_to_goal]
  timesteps: 50000
MiniGrid-Empty-Random-5x5-v0:
  knowledge: [go_to_goal]
  timesteps: 100000
MiniGrid-Empty-16x16-v0:
  knowledge: [go_to_goal]
  timesteps: 1000000
MiniGrid-Unlock-v0:
  knowledge: [get_key, open_door]
  timesteps: 500000
# `kgrl train`'s default run: long enough for its mean return to level off (results/).
MiniGrid-DoorKey-5x5-v0:
  timesteps: 300000
MiniGrid-DoorKey-8x8-v0:
  timesteps: 1000000
