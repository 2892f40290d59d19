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

Each rule is also registered abstaining, as ``get_key_abstain``, ``open_door_abstain`` and
``go_to_goal_abstain`` (kgrl's addition): the same masks, but with no target in view the rule abstains
(weight 0 in the attention) instead of suggesting every action uniformly, as the paper's rules do.

Difference from the authors' code: ``open_door`` targets doors that are not open yet. Their rule also
"opens" an open door in front of the agent, which closes it again; a door already open needs no opening.
"""

from __future__ import annotations

from types import MappingProxyType

import torch as th

from kgrl.errors import KnowledgeOutputError
from kgrl.knowledge.base import Obs
from kgrl.knowledge.registry import knowledge_group

# minigrid.core.constants / minigrid.core.actions, copied as plain numbers so that the rules need
# torch alone.
KEY, DOOR, GOAL = 5, 4, 8
DOOR_OPEN = 0
LEFT, RIGHT, FORWARD, PICKUP, DROP, TOGGLE, DONE = range(7)
N_ACTIONS = 7


RULES = ("get_key", "open_door", "go_to_goal")
ABSTAIN_SUFFIX = "_abstain"  # the abstaining variant of a built-in rule is registered under its name + this


def _image(obs: Obs) -> th.Tensor:
    img = obs["image"] if isinstance(obs, dict) else obs
    if img.ndim != 4 or img.shape[1] != 3 or img.shape[2] != img.shape[3]:
        raise KnowledgeOutputError(
            f"knowledge {', '.join(repr(n) for n in RULES)} read MiniGrid images of shape (B, 3, V, V) "
            f"(channel-first object/colour/state indices) but got {tuple(img.shape)}; build the env with "
            "kgrl.envs.make_env"
        )
    return img


def _direction_weights(v: int, act_in_front: int | None) -> th.Tensor:
    """The constant ``(V * V, A)`` matrix of one rule for a ``V x V`` view.

    Row ``c`` (a view cell, flattened ``[x, y]``) adds 1 to LEFT if the cell lies to the agent's left, to
    RIGHT if to its right, to FORWARD if ahead of it; the cell right in front of the agent adds 1 to
    ``act_in_front`` and ``-V * V`` to the three directions, more than all the other cells can add. So a
    target-cell count times this matrix exceeds 1/2 exactly at the suggested actions.
    """
    ax, ay = v // 2, v - 1
    x = th.arange(v).view(v, 1).expand(v, v)
    y = th.arange(v).view(1, v).expand(v, v)
    w = th.zeros(v, v, N_ACTIONS)
    w[..., LEFT] = (x < ax).float()
    w[..., RIGHT] = (x > ax).float()
    w[..., FORWARD] = (y < ay).float()
    if act_in_front is not None:
        w[ax, ay - 1, [LEFT, RIGHT, FORWARD]] = -float(v * v)  # a target in front replaces the directions
        w[ax, ay - 1, act_in_front] = 1.0
    return w.reshape(v * v, N_ACTIONS)


_RULE_ACTIONS = (PICKUP, TOGGLE, None)  # in front of a key, a closed door, a goal


def rule_weights(v: int) -> th.Tensor:
    """The three rules' matrices stacked, ``(3, V * V, A)``, on the CPU."""
    return th.stack([_direction_weights(v, act) for act in _RULE_ACTIONS])


# Built once, at import, for every view size MiniGrid allows up to 25 (odd, >= 3); never written to.
# Building a size's matrices costs more than the product they serve, so they are not built per call; a
# larger view is still served, by building its matrices on each call.
_WEIGHTS = MappingProxyType({v: rule_weights(v) for v in range(3, 26, 2)})


def rule_masks(obs: Obs) -> th.Tensor:
    """Masks of ``get_key``, ``open_door`` and ``go_to_goal`` for a batch, ``(3, B, A)`` bool.

    A target cell to the agent's left suggests LEFT, to its right RIGHT, ahead of it FORWARD (several
    may hold); a target right in front replaces those by the rule's own action (pickup, toggle; none for
    the goal), as in the paper's code. One batched product of the target cells with constant matrices.
    This is the function of the ``minigrid_rules`` group: a policy holding several of the three calls
    it once per batch.
    """
    img = _image(obs)
    obj, state = img[:, 0], img[:, 2]
    targets = th.stack([obj == KEY, (obj == DOOR) & (state != DOOR_OPEN), obj == GOAL])  # (3, B, V, V)
    b, v = img.shape[0], img.shape[-1]
    weights = _WEIGHTS.get(v)
    weights = (rule_weights(v) if weights is None else weights).to(img.device)  # (3, V*V, A)
    return th.bmm(targets.reshape(3, b, v * v).to(weights.dtype), weights) > 0.5


get_key, open_door, go_to_goal = knowledge_group(
    "minigrid_rules",
    rule_masks,
    [
        ("get_key", "MiniGrid KG1: go towards a visible key; pick it up when it is right in front"),
        ("open_door", "MiniGrid KG2: go towards a visible closed door; toggle it when it is right in front"),
        ("go_to_goal", "MiniGrid KG3: go towards a visible goal"),
    ],
    kind="mask",
    n_actions=N_ACTIONS,
)

get_key_abstain, open_door_abstain, go_to_goal_abstain = knowledge_group(
    "minigrid_rules_abstain",
    rule_masks,
    [
        (f"{name}{ABSTAIN_SUFFIX}", f"{k.description}; abstains with no target in view")
        for name, k in zip(RULES, (get_key, open_door, go_to_goal))
    ],
    kind="mask",
    n_actions=N_ACTIONS,
    abstain=True,
)
