# The `paper` profile (`--profile paper`, `profile: paper` in a config): the paper's method with the
# authors' published settings, on top of ppo.yml, a2c.yml and sac.yml. Keyed by algo, then as those files
# (`default`, glob patterns, an env's own entry). A --config file and flags still override it.
# docs/differences.md lists every difference between the two profiles, and why kgrl's default differs.
ppo:
  default:
    # torch-ac's PPO, which the paper uses unchanged (A.1.5; the authors' minigrid-kgrl/torch_ac):
    # no advantage normalisation, the value loss max((V - R)^2, (V_clip - R)^2) clipped at clip_eps,
    # rl-starter-files' initialisation, and an episode's time-limit end not bootstrapped.
    ppo_semantics: torch_ac
    policy_kwargs:
      # Eq. 1-3 as written: dot products, and a rule's mask softmax-normalised unscaled (beta = 1).
      similarity: dot
      beta: one

sac:
  default:
    # SAC-KGRL as the paper states it (section 4.2, A.2): SB3's SAC on the mixture, its entropy term
    # differentiated through the attention, and nothing of kgrl's added.
    entropy_of: mixture
    attention_entropy: true
    inner_sac: false
    handover: 0.0
  "Fetch*":
    # The authors' rl-baselines3-zoo configs (openai-robotics-kgrl/rl-baselines3-zoo/hyperparams/sac.yml)
    # wrap every Fetch env in sb3-contrib's TimeFeatureWrapper.
    time_feature: true
  FetchPickAndPlace-v4:
    # That file's FetchPickAndPlace entry: tau 0.05, and SB3's default learning_starts (100) as it sets none.
    algo_kwargs:
      tau: 0.05
      learning_starts: 100
