# The `authors` profile (`--profile authors`, `profile: authors` in a config): the paper's method with the
# settings of the authors' released code (github.com/Pascalson/KGRL), on top of ppo.yml, a2c.yml and sac.yml,
# where the code and the paper's text differ. Keyed as paper.yml. A --config file and flags still override it.
# Only the code's settings are here, not its defects (the open_door rule that shuts an open door, SAC-KGRL's
# per-component log-probability): docs/differences.md lists both, and every difference between the profiles.
ppo:
  default:
    # torch-ac's PPO, which the authors' code trains with (minigrid-kgrl/torch_ac/algos/ppo.py, base.py):
    # no advantage normalisation, the value loss clipped at clip_eps, rl-starter-files' initialisation
    # (minigrid-kgrl/models/kian_model.py, init_params), and a time-limit end not bootstrapped.
    ppo_semantics: torch_ac
    policy_kwargs:
      # minigrid-kgrl/models/kian_model.py, ACKIANModel.forward (every MiniGrid env has more than 3 actions):
      # cosine similarities between the query and the keys, and a rule's mask scaled by |u||k_g| before
      # its softmax.
      similarity: cosine
      beta: norm
  "MiniGrid-*":
    # The authors' envs are MiniGrid's own (minigrid-kgrl/utils/env.py, gym.make), whose agent sees 7x7.
    view_size: 7

a2c:
  default:
    # The same ACKIANModel (minigrid-kgrl/models/kian_model.py) is the authors' A2C's model too
    # (minigrid-kgrl/torch_ac/algos/a2c.py).
    policy_kwargs:
      similarity: cosine
      beta: norm
  "MiniGrid-*":
    view_size: 7

sac:
  default:
    # SAC-KGRL as the authors' code trains it (openai-robotics-kgrl/stable-baselines3/stable_baselines3/sac/):
    # SB3's SAC on the mixture, the mixture's log-probability in the entropy term and in the temperature's
    # loss, so that the gradient reaches the attention, and nothing of kgrl's added.
    entropy_of: mixture
    attention_entropy: true
    inner_sac: false
    handover: 0.0
    policy_kwargs:
      # sac/actors.py: the inner policy's key is one learned vector (actor_K = nn.Embedding(1, kg_emb_dim)),
      # not a function of the state, and the scores are dot products (th.matmul).
      inner_key: constant
      similarity: dot
  "Fetch*":
    # openai-robotics-kgrl/rl-baselines3-zoo/hyperparams/sac.yml wraps every Fetch env in sb3-contrib's
    # TimeFeatureWrapper.
    time_feature: true
  FetchReach-v4:
    # That file's FetchReach entry: learning_starts 1000, as sac.yml's default.
    algo_kwargs:
      learning_starts: 1000
  FetchPickAndPlace-v4:
    # That file's FetchPickAndPlace entry: tau 0.05, and SB3's default learning_starts (100) as it sets none.
    algo_kwargs:
      tau: 0.05
      learning_starts: 100
