from kgrl.envs import make_env
from kgrl.experiments.build import build_model
from kgrl.experiments.config import resolve_config

rule = "cartpole_rule:push_towards_pole"
cfg = resolve_config("CartPole-v1", overrides={"knowledge": [rule]})
env = make_env(cfg.env, n_envs=cfg.envs.n_envs, seed=0)
model = build_model(cfg, env)
model.learn(2_048)  # one rollout, to try it; the plot below is of cfg.timesteps (200k)
weights = model.policy.knowledge_weights(env.reset())
print({name: round(float(w.mean()), 3) for name, w in weights.items()})  # they sum to 1
