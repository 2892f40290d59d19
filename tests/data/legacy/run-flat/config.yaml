env: MiniGrid-DoorKey-5x5-v0
algo: ppo
profile: kgrl
method: kgrl
knowledge:
- get_key
- open_door
- go_to_goal
with_source_knowledge: false
regulations: []
timesteps: 256
seed: 0
n_envs: 2
vec_env: auto
view_size: 7
goal_scale: 1.0
time_feature: false
eval_episodes: 1
eval_every: 0
eval_curve_episodes: 10
deterministic_eval: false
inner_sac: false
handover: 0.0
shared_temperature: false
attention_entropy: true
entropy_of: mixture
ppo_semantics: sb3
bc_coef: 0.001
demo_steps: 200000
demo_batch_size: 128
demo_cache: null
checkpoint_freq: 0
checkpoint_minutes: 10.0
keep_checkpoints: 3
device: auto
threads: 1
compile: false
train_threads: 0
init_from: null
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
  beta: norm
  activation_fn: tanh
  optimizer_kwargs:
    eps: 1.0e-08
  net_arch:
    pi:
    - 64
    vf:
    - 64
