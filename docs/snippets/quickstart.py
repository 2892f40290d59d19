import kgrl
from kgrl.envs import make_env
from kgrl.experiments.build import build_model
from kgrl.experiments.config import resolve_config

cfg = resolve_config("MiniGrid-DoorKey-5x5-v0")  # the preset: network, PPO, three rules
env = make_env(cfg.env, n_envs=cfg.envs.n_envs, seed=0)
model = build_model(cfg, env)  # kgrl.algos.KGRLPPO with kgrl.KGRLActorCriticPolicy
model.learn(2_048)  # one rollout, to try it; cfg.timesteps (300k) trains the agent
model.save("doorkey.zip")
print(model.policy.knowledge_weights(env.reset()))  # {"inner": (16,), "get_key": ...}
fewer = kgrl.load("doorkey.zip", knowledge=["go_to_goal"])  # two rules removed
