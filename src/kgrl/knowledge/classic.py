"""A controller for a classic-control task outside the paper, registered as knowledge by name.

``pendulum_swing_up`` solves Gymnasium's Pendulum-v1 alone. It is the kind of knowledge the paper's
method is for on continuous actions: a hand-written controller, given to SAC-KGRL as a Gaussian around
its torque (log-std -1, as the paper's Fetch rules, A.2.2).
"""

from __future__ import annotations

import torch as th

from kgrl.errors import KnowledgeOutputError
from kgrl.knowledge.base import Obs
from kgrl.knowledge.registry import knowledge

# Pendulum-v1's dynamics (gymnasium's classic_control/pendulum.py): theta'' = 3g/(2l) sin(theta) + 3/(m l^2) u,
# with g = 10, m = l = 1 and theta = 0 upright. E = theta'^2 / 2 + 15 (cos(theta) - 1) is then conserved
# without torque, is 0 upright at rest, and a torque u changes it at the rate 3 theta' u.
_GRAVITY_TERM = 15.0
_MAX_TORQUE = 2.0
# Within about 30 degrees of the top (cos > 0.85) the PD takes over. Linearised there,
# theta'' = 15 theta + 3u, and u = -(10 theta + 2 theta') gives theta'' = -15 theta - 6 theta'.
_NEAR_TOP_COS = 0.85
_KP, _KD = 10.0, 2.0


@knowledge("pendulum_swing_up", kind="gaussian", action_dim=1)
def pendulum_swing_up(obs: Obs) -> tuple[th.Tensor, th.Tensor]:
    """Swing Pendulum-v1 up and hold it there: full torque along the velocity while the energy is below the
    upright energy (against it above), then PD near the top. Log-std -1."""
    if not isinstance(obs, th.Tensor) or obs.shape[-1] != 3:
        got = "a dict" if isinstance(obs, dict) else f"{obs.shape[-1]} dims"
        raise KnowledgeOutputError(
            f"knowledge 'pendulum_swing_up' reads Pendulum-v1's observation (cos, sin, angular velocity), got {got}; "
            "give it to an agent on Pendulum-v1"
        )
    cos, sin, velocity = obs[:, 0], obs[:, 1], obs[:, 2]
    angle = th.atan2(sin, cos)
    energy = 0.5 * velocity**2 + _GRAVITY_TERM * (cos - 1.0)
    along = th.where(velocity >= 0, 1.0, -1.0) * th.where(energy < 0, 1.0, -1.0)
    pd = (-(_KP * angle + _KD * velocity)).clamp(-_MAX_TORQUE, _MAX_TORQUE)
    torque = th.where(cos > _NEAR_TOP_COS, pd, along * _MAX_TORQUE).unsqueeze(1).to(obs.dtype)
    return torque, th.full_like(torque, -1.0)
