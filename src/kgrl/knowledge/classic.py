"""Controllers for continuous-control tasks outside the paper, registered as knowledge by name.

``pendulum_swing_up`` solves Gymnasium's Pendulum-v1 alone, and ``lunar_lander_land`` its
LunarLanderContinuous-v3. They are the kind of knowledge the paper's method is for on continuous actions:
hand-written controllers, given to SAC-KGRL as a Gaussian around their action (log-std -1, as the paper's
Fetch rules, A.2.2).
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


# LunarLanderContinuous-v3 (gymnasium's box2d/lunar_lander.py): the observation is the lander's x and y
# (0 at the pad), its velocities, its angle and angular velocity, and a contact flag for each leg. Action 0
# is the main engine (off below 0, half to full throttle from 0 to 1), action 1 the side engines (off
# within +-0.5; the sign turns the lander). Two PD loops: the angle tracks a lean towards the pad, bounded
# so the main engine still holds the lander up, and the height tracks a glide path that stays higher the
# farther the lander is from the pad. Once a leg touches, only the descent is damped.
_LEAN_PER_OFFSET, _LEAN_PER_SPEED, _MAX_LEAN = 0.6, 1.2, 0.35
_GLIDE_SLOPE = 0.5
_KP_ANGLE, _KD_ANGLE = 0.6, 1.2
_KP_HEIGHT, _KD_HEIGHT = 0.6, 0.6
_ENGINE_GAIN = 15.0


@knowledge("lunar_lander_land", kind="gaussian", action_dim=2)
def lunar_lander_land(obs: Obs) -> tuple[th.Tensor, th.Tensor]:
    """Land LunarLanderContinuous-v3 on the pad: PD on a lean towards the pad and on a glide path, then damp
    the descent once a leg touches. Log-std -1."""
    if not isinstance(obs, th.Tensor) or obs.shape[-1] != 8:
        got = "a dict" if isinstance(obs, dict) else f"{obs.shape[-1]} dims"
        raise KnowledgeOutputError(
            f"knowledge 'lunar_lander_land' reads LunarLanderContinuous-v3's 8-dim observation, got {got}; "
            "give it to an agent on LunarLanderContinuous-v3"
        )
    x, y, vx, vy, angle, spin = (obs[:, i] for i in range(6))
    landed = (obs[:, 6] > 0.5) | (obs[:, 7] > 0.5)
    lean = (_LEAN_PER_OFFSET * x + _LEAN_PER_SPEED * vx).clamp(-_MAX_LEAN, _MAX_LEAN)
    turn = _KP_ANGLE * (lean - angle) - _KD_ANGLE * spin
    lift = _KP_HEIGHT * (_GLIDE_SLOPE * x.abs() - y) - _KD_HEIGHT * vy
    turn = th.where(landed, th.zeros_like(turn), turn)
    lift = th.where(landed, -_KD_HEIGHT * vy, lift)
    action = th.stack([_ENGINE_GAIN * lift - 1.0, -_ENGINE_GAIN * turn], dim=1).clamp(-1.0, 1.0).to(obs.dtype)
    return action, th.full_like(action, -1.0)
