# A2C presets, keyed by env id. rl-starter-files' A2C defaults: 16 envs x 5 steps, lr 1e-3, RMSprop
# (alpha 0.99, eps 1e-8), gamma 0.99, lambda 0.95, entropy 0.01, value 0.5, grad-norm 0.5.
default:
  algo: a2c
  method: kgrl
  knowledge: []
  timesteps: 300000
  n_envs: 16
  view_size: 7
  eval_episodes: 100
  algo_kwargs:
    n_steps: 5
    learning_rate: 0.001
    gamma: 0.99
    gae_lambda: 0.95
    ent_coef: 0.01
    vf_coef: 0.5
    max_grad_norm: 0.5
    rms_prop_eps: 1.0e-8
  policy_kwargs:
    d_k: 8
    similarity: dot
    temperature: 1.0
    # |u||k_g| (the later KIAN version) rather than the paper's 1: with beta = 1 a followed rule
    # puts only e/(e+6) = 0.31 on its suggestion, so following it stays nearly random (the
    # comparison is in docs/performance.md). Set `beta: one` to reproduce the paper exactly.
    beta: norm
    activation_fn: tanh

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
  timesteps: 100000
