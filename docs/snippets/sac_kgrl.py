from stable_baselines3 import HerReplayBuffer

import kgrl
from kgrl.algos import InnerPolicySAC
from kgrl.envs import make_env
from kgrl.policies.sac import KGRLSACPolicy

env = make_env("FetchReach-v4")
policy_kwargs = dict(
    knowledge=["move_to_goal"], net_arch=[64, 64], key_query_arch=[32], d_k=4
)
# SAC(KGRLSACPolicy, env, ...) is the paper's method; InnerPolicySAC adds the inner step
model = InnerPolicySAC(
    KGRLSACPolicy,
    env,
    replay_buffer_class=HerReplayBuffer,
    gamma=0.95,
    learning_starts=200,
    handover_episodes=0.2,
    policy_kwargs=policy_kwargs,
)
model.learn(400)  # a short try; the Fetch preset trains 20k steps, 1000 of them at random
model.save("reach.zip")
# An InnerPolicySAC again, its inner temperature and handover included:
again = kgrl.load("reach.zip", env=env)
