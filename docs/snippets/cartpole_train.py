from kgrl.envs import make_env
from kgrl.experiments.build import build_model
from kgrl.experiments.config import resolve_config

cfg = resolve_config("CartPole-v1", overrides={"knowledge": ["cartpole_rule:push_towards_pole"]})
env = make_env(cfg.env, n_envs=cfg.n_envs, seed=0)
model = build_model(cfg, env)
model.learn(2_048)  # one rollout, to try it; cfg.timesteps (200k) is the run in the plot below
weights = model.policy.knowledge_weights(env.reset())
print({name: round(float(w.mean()), 3) for name, w in weights.items()})  # inner and the rule, summing to 1
