"""A rule for CartPole-v1, as a user writes one: push the cart the way the pole leans."""

import torch as th

import kgrl


@kgrl.knowledge("push_towards_pole", kind="mask", n_actions=2)
def push_towards_pole(obs: th.Tensor) -> th.Tensor:
    """Push the cart the way the pole leans."""
    leans_right = obs[:, 2] > 0  # obs[:, 2] is the pole's angle, positive to the right
    mask = th.zeros(obs.shape[0], 2, device=obs.device)
    mask[leans_right, 1] = 1  # action 1 pushes right
    mask[~leans_right, 0] = 1  # action 0 pushes left
    return mask
