"""The paper's Fetch rules (appendix A.2.2): ``move_to_goal`` (KG1) and ``move_to_object`` (KG2).

What the rules read
-------------------
The dict observation of Gymnasium-Robotics' Fetch tasks, as SB3 hands it to the policy (tensors,
batch first, not normalised). ``observation`` is laid out as documented by Gymnasium-Robotics:

- Reach (10 dims): gripper position ``[0:3]``, finger displacement ``[3:5]``, velocities ``[5:10]``.
- PickAndPlace (25 dims) and kgrl's modified Reach: gripper position ``[0:3]``, object position
  ``[3:6]``, object position relative to the gripper ``[6:9]``, finger displacement ``[9:11]``, then
  object rotation and velocities, gripper velocities. In modified Reach the relative position is zero,
  so the "object" is always in hand and KG1 always acts, as in plain Reach.

With ``time_feature`` (the ``paper`` profile), one more entry, the remaining time, comes last: 11 and
26 dims, the same indices.

``desired_goal`` (3 dims) is the goal position; SAC with HER relabels it, and the rules read whatever
goal the observation carries, so relabelled transitions get relabelled suggestions.

Suggested means are in action units (the displacement in metres, as in the authors' code; the policy
clips them to [-1, 1]); the log-std is -1 (A.2.2). The last action dim drives the fingers: +1 opens,
-1 closes. "Stay" keeps the position and asks for the fingers' current displacement, as the authors do.

Both rules are also registered abstaining, as ``move_to_goal_abstain`` and ``move_to_object_abstain``
(kgrl's addition): where the paper's rule would "stay", the abstaining one has no opinion (weight 0 in the
attention) instead. In Reach, ``move_to_goal_abstain`` always speaks and ``move_to_object_abstain`` never.
"""

from __future__ import annotations

import torch as th

from kgrl.errors import KnowledgeOutputError
from kgrl.knowledge.base import Knowledge, Obs
from kgrl.knowledge.registry import knowledge

EPSILON = 0.03  # A.2.2: the gripper "holds" the object within 3 cm
LOG_STD = -1.0  # A.2.2
ACTION_DIM = 4


def _parts(obs: Obs, who: str) -> tuple[th.Tensor, th.Tensor, th.Tensor | None, th.Tensor]:
    """(gripper position, goal, relative object position or None, finger state)."""
    if not isinstance(obs, dict) or "observation" not in obs or "desired_goal" not in obs:
        raise KnowledgeOutputError(
            f"knowledge '{who}' reads Fetch dict observations with 'observation' and 'desired_goal'; "
            "build the env with kgrl.envs.make_env('FetchReach-v4') or a Fetch PickAndPlace id"
        )
    o, goal = obs["observation"], obs["desired_goal"]
    if o.shape[-1] in (10, 11):  # 11: the time feature last
        return o[:, 0:3], goal, None, o[:, 3:4]
    if o.shape[-1] in (25, 26):
        return o[:, 0:3], goal, o[:, 6:9], o[:, 9:10]
    raise KnowledgeOutputError(
        f"knowledge '{who}' expects a 10-dim (Reach) or 25-dim (PickAndPlace) Fetch observation, or either with "
        f"the time feature, got {o.shape[-1]} dims"
    )


def _near_object(rel: th.Tensor | None, like: th.Tensor) -> th.Tensor:
    if rel is None:  # Reach: no object, KG1 always acts
        return th.ones(like.shape[0], 1, dtype=th.bool, device=like.device)
    return th.linalg.vector_norm(rel, dim=-1, keepdim=True) < EPSILON


def _move_to_goal(obs: Obs) -> tuple[th.Tensor, th.Tensor]:
    grip, goal, rel, fingers = _parts(obs, "move_to_goal")
    near = _near_object(rel, grip)
    mean = th.zeros(grip.shape[0], ACTION_DIM, dtype=grip.dtype, device=grip.device)
    mean[:, :3] = th.where(near, goal - grip, th.zeros_like(grip))
    if rel is not None:  # PickAndPlace: hold the object closed; Reach's fingers are fixed
        mean[:, 3:] = th.where(near, -th.ones_like(fingers), fingers)
    return mean, th.full_like(mean, LOG_STD)


def _move_to_object(obs: Obs) -> tuple[th.Tensor, th.Tensor]:
    grip, _, rel, fingers = _parts(obs, "move_to_object")
    mean = th.zeros(grip.shape[0], ACTION_DIM, dtype=grip.dtype, device=grip.device)
    if rel is not None:
        near = _near_object(rel, grip)
        mean[:, :3] = th.where(near, th.zeros_like(rel), rel)
        mean[:, 3:] = th.where(near, fingers, th.ones_like(fingers))
    return mean, th.full_like(mean, LOG_STD)


move_to_goal: Knowledge = knowledge(
    "move_to_goal",
    kind="gaussian",
    action_dim=ACTION_DIM,
    description="Fetch KG1: with the object in hand (always in Reach) move straight to the goal, fingers closed",
)(_move_to_goal)
move_to_object: Knowledge = knowledge(
    "move_to_object",
    kind="gaussian",
    action_dim=ACTION_DIM,
    description="Fetch KG2: away from the object, move straight to it with the fingers open",
)(_move_to_object)


def _move_to_goal_abstain(obs: Obs) -> tuple[th.Tensor, th.Tensor, th.Tensor]:
    mean, log_std = _move_to_goal(obs)
    grip, _, rel, _ = _parts(obs, "move_to_goal_abstain")
    return mean, log_std, _near_object(rel, grip).squeeze(-1)


def _move_to_object_abstain(obs: Obs) -> tuple[th.Tensor, th.Tensor, th.Tensor]:
    mean, log_std = _move_to_object(obs)
    grip, _, rel, _ = _parts(obs, "move_to_object_abstain")
    if rel is None:  # Reach: no object to move to
        return mean, log_std, th.zeros(grip.shape[0], dtype=th.bool, device=grip.device)
    return mean, log_std, ~_near_object(rel, grip).squeeze(-1)


move_to_goal_abstain: Knowledge = knowledge(
    "move_to_goal_abstain",
    kind="gaussian",
    action_dim=ACTION_DIM,
    abstain=True,
    description="Fetch KG1, abstaining where the object is not in hand",
)(_move_to_goal_abstain)
move_to_object_abstain: Knowledge = knowledge(
    "move_to_object_abstain",
    kind="gaussian",
    action_dim=ACTION_DIM,
    abstain=True,
    description="Fetch KG2, abstaining where the object is in hand",
)(_move_to_object_abstain)
