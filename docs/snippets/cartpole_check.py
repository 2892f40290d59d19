import torch as th
from cartpole_rule import push_towards_pole  # the file above, saved as cartpole_rule.py

obs = th.tensor([[0.0, 0.0, 0.1, 0.0], [0.0, 0.0, -0.1, 0.0]])  # leaning right, then left
print(push_towards_pole(obs).values)  # checked: tensor([[0., 1.], [1., 0.]])
