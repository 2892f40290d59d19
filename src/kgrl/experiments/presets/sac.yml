# SAC presets, keyed by env id (rl-zoo3 style), in the format of ppo.yml: `default` applies to every
# env, then matching glob patterns, then an env's own entry; a --config file and flags override all.
#
# Paper A.2.4-A.2.5 (SAC as implemented by SB3, with HER): Reach 20k steps, lr 1e-3, batch 256,
# actor and critic MLPs 64x2, key/query MLPs 32x1; PickAndPlace 1M steps, lr 5e-4, batch 2048,
# MLPs 512x3, key/query 64x2. Both: replay buffer 1M, gamma 0.95, entropy coefficient learned
# ("auto"), HER "future" with 4 sampled goals, d_k 4, ReLU everywhere, one env, 100 eval episodes.
# learning_starts (not given in the paper) is 1000 random-action steps, 20 Fetch episodes.
# SAC-BC (--method rl+bc, A.2.3): 2e5 demonstration steps (1e6 for PickAndPlace), batches of 128, BC
# coefficient 1e-3: the RunConfig defaults, with PickAndPlace's demo_steps below.
default:
  algo: sac
  method: kgrl
  knowledge: []
  timesteps: 100000
  # With `entropy_of: mixture`, SAC's entropy term trains the inner policy's Gaussian but not the
  # attention, which Q alone trains: with the paper's gradient (`attention_entropy: true`) the entropy bonus rewards spreading the
  # weights, which moves the attention off a rule that solves the task (MountainCarContinuous with
  # push_with_velocity; the runs are in docs/continuous-control.md).
  attention_entropy: false
  # SAC keeps the inner policy's entropy at its target, not the whole mixture's (kgrl's addition;
  # `entropy_of: mixture` is the paper's method). A knowledge's spread is fixed: while the agent follows a
  # narrow one, the mixture's entropy stays below the target whatever the actor does, and SAC's temperature
  # grows without bound (docs/results/sac_entropy.md).
  entropy_of: inner
  # inner_sac (kgrl's addition, not in the paper): the inner policy is also trained as a SAC actor of its
  # own on every replay batch, so it learns while the agent follows the knowledge (docs/continuous-control.md).
  # Without knowledge the mixture is the inner policy alone, and inner_sac is off.
  inner_sac: true
  # The handover (kgrl's addition): 20% of episodes measure the inner policy alone and 20% the
  # knowledge alone, greedily; the inner policy acts only once its last 10 measured episodes score on
  # average at least as well as the knowledge's. The critic scores one step at a time, so without it the
  # attention can move to an inner policy that cannot act alone yet, and the agent falls below its knowledge
  # until that policy catches up (docs/continuous-control.md). `handover: 0` turns it off; `inner_sac: false`
  # or `kgrl train --no-inner-sac` turns off both.
  handover: 0.2
  # SAC's temperature is the inner step's (kgrl's addition), tuned as SAC tunes its own on the inner policy's
  # entropy. SAC's own tuning reads that entropy weighted by the inner policy's attention weight, and Adam
  # ignores a gradient's scale: while the knowledge acts and that weight is small, the temperature still
  # moves at Adam's full rate, and on Pendulum it fell towards 0 (docs/results/sac_entropy.md).
  shared_temperature: true
  n_envs: 1
  eval_episodes: 100
  algo_kwargs:
    learning_rate: 0.001
    buffer_size: 1000000
    batch_size: 256
    gamma: 0.95
    tau: 0.005
    ent_coef: auto
    learning_starts: 1000
    train_freq: 1
    gradient_steps: 1
  policy_kwargs:
    d_k: 4
    similarity: dot
    temperature: 1.0
    activation_fn: relu
    net_arch: [256, 256]
    key_query_arch: [32]

# Fetch tasks: goal dicts, so HER relabels the desired goal (the knowledge reads the relabelled one).
# They keep the default's inner_sac and handover.
"Fetch*":
  # With `entropy_of: mixture`, on Fetch the other way round: without the entropy term's gradient the attention leaves the rule
  # at once, while the inner policy cannot yet reach the goal; the paper's gradient keeps the rule
  # (FetchReach runs in docs/continuous-control.md). So Fetch keeps the paper's gradient.
  attention_entropy: true
  # With the handover the mixture's entropy stays the temperature's target on Fetch: on Reach its alpha stays
  # bounded while the rule acts, and the drop in success when the handover opens is shorter and rarer than
  # with the inner policy's entropy (docs/results/sac_entropy.md).
  entropy_of: mixture
  # The mixture's entropy has its own temperature, SAC's.
  shared_temperature: false
  algo_kwargs:
    replay_buffer_class: her
    replay_buffer_kwargs:
      n_sampled_goal: 4
      goal_selection_strategy: future

FetchReach-v4:
  knowledge: [move_to_goal]
  timesteps: 20000
  algo_kwargs:
    learning_rate: 0.001
    batch_size: 256
  policy_kwargs:
    net_arch: [64, 64]
    key_query_arch: [32]

FetchReachModified-v4:
  knowledge: [move_to_goal]
  timesteps: 20000
  algo_kwargs:
    learning_rate: 0.001
    batch_size: 256
  policy_kwargs:
    net_arch: [64, 64]
    key_query_arch: [32]

FetchPickAndPlace-v4:
  knowledge: [move_to_goal, move_to_object]
  timesteps: 1000000
  demo_steps: 1000000  # SAC-BC's demonstrations (A.2.3); Reach's are the default 2e5
  algo_kwargs:
    learning_rate: 0.0005
    batch_size: 2048
  policy_kwargs:
    net_arch: [512, 512, 512]
    key_query_arch: [64, 64]
