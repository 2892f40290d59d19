"""The paper's MiniGrid rules (appendix A.1.2): ``get_key``, ``open_door``, ``go_to_goal``.

What the rules read
-------------------
kgrl's MiniGrid pipeline (:func:`kgrl.envs.make_minigrid_env`) feeds the policy MiniGrid's egocentric
partial view as a ``uint8`` tensor of shape ``(B, 3, V, V)``: channel-first, *not* divided by 255
(rollout buffers hand the same values back as float32). Channel 0 holds the object index (wall 2,
door 4, key 5, goal 8), channel 1 the colour, channel 2 the state (door: 0 open, 1 closed, 2 locked).
The spatial axes are ``[x, y]``: the agent stands at ``(V // 2, V - 1)`` looking towards ``y = 0``, so
the cell right in front of it is ``(V // 2, V - 2)``. A dict observation with an ``"image"`` entry
of that layout is read the same way.

Each rule returns a suggestion mask over MiniGrid's seven actions ("go in the direction" of the target:
turn right if it lies to the right, left if to the left, forward if it lies ahead; pick up or toggle
when it is right in front). With no target in view a rule suggests nothing (a zero row).

Difference from the authors' code: ``open_door`` targets doors that are not open yet. Their rule also
"opens" an open door in front of the agent, which closes it again; a door already open needs no opening.
"""

from __future__ import annotations

import torch as th

from kgrl.errors import KnowledgeOutputError
from kgrl.knowledge.base import Knowledge, Obs, knowledge

# minigrid.core.constants / minigrid.core.actions, copied as plain numbers so that the rules need
# torch alone.
KEY, DOOR, GOAL = 5, 4, 8
DOOR_OPEN = 0
LEFT, RIGHT, FORWARD, PICKUP, DROP, TOGGLE, DONE = range(7)
N_ACTIONS = 7


def _image(obs: Obs, who: str) -> th.Tensor:
    img = obs["image"] if isinstance(obs, dict) else obs
    if img.ndim != 4 or img.shape[1] != 3 or img.shape[2] != img.shape[3]:
        raise KnowledgeOutputError(
            f"knowledge '{who}' reads MiniGrid images of shape (B, 3, V, V) (channel-first object/colour/state "
            f"indices) but got {tuple(img.shape)}; build the env with kgrl.envs.make_env"
        )
    return img


def direction_mask(target: th.Tensor, act_in_front: int | None) -> th.Tensor:
    """Suggestion mask for going towards any cell of ``target`` ``(B, V, V)`` in ``[x, y]`` order.

    :param act_in_front: action to take when a target is right in front of the agent (which then
        replaces the direction suggestions, as in the paper's code), or None.
    """
    b, v, _ = target.shape
    ax, ay = v // 2, v - 1
    idx = th.arange(v, device=target.device)
    cols = target.any(dim=2)  # (B, V): a target in column x
    rows = target.any(dim=1)  # (B, V): a target in row y
    mask = th.zeros(b, N_ACTIONS, device=target.device)
    mask[:, RIGHT] = (cols & (idx > ax)).any(dim=1).float()
    mask[:, LEFT] = (cols & (idx < ax)).any(dim=1).float()
    mask[:, FORWARD] = (rows & (idx < ay)).any(dim=1).float()
    if act_in_front is not None:
        front = target[:, ax, ay - 1]
        mask[front] = 0.0
        mask[:, act_in_front] = front.float()
    return mask


def _get_key(obs: Obs) -> th.Tensor:
    img = _image(obs, "get_key")
    return direction_mask(img[:, 0] == KEY, PICKUP)


def _open_door(obs: Obs) -> th.Tensor:
    img = _image(obs, "open_door")
    return direction_mask((img[:, 0] == DOOR) & (img[:, 2] != DOOR_OPEN), TOGGLE)


def _go_to_goal(obs: Obs) -> th.Tensor:
    img = _image(obs, "go_to_goal")
    return direction_mask(img[:, 0] == GOAL, None)


get_key: Knowledge = knowledge(
    "get_key",
    kind="mask",
    n_actions=N_ACTIONS,
    description="MiniGrid KG1: go towards a visible key; pick it up when it is right in front",
)(_get_key)
open_door: Knowledge = knowledge(
    "open_door",
    kind="mask",
    n_actions=N_ACTIONS,
    description="MiniGrid KG2: go towards a visible closed door; toggle it when it is right in front",
)(_open_door)
go_to_goal: Knowledge = knowledge(
    "go_to_goal",
    kind="mask",
    n_actions=N_ACTIONS,
    description="MiniGrid KG3: go towards a visible goal",
)(_go_to_goal)
