"""The paper's MiniGrid rules on real MiniGrid states, through the real training pipeline.

Each scenario is a real MiniGrid grid with the agent and objects placed by ``PlacedEnv``; the
observation is produced by kgrl's env factory (vec env, wrappers) and converted the way SB3's PPO
converts it for the policy (``obs_to_tensor``: uint8), and as its rollout buffer hands it back (float32).
"""

from __future__ import annotations

import numpy as np
import pytest
import torch as th
from stable_baselines3 import PPO

from kgrl import KGRLActorCriticPolicy
from kgrl.envs import EnvSpec, make_env
from kgrl.errors import KnowledgeOutputError
from kgrl.experiments.build import build_model
from kgrl.experiments.config import resolve_config
from kgrl.knowledge import combine, get_knowledge
from kgrl.knowledge.minigrid import FORWARD, LEFT, PICKUP, RIGHT, TOGGLE
from kgrl.nn import MiniGridCNN

NONE: set[int] = set()

# Agent at (4, 7) facing up (dir 3) unless given; x grows to the agent's right, y shrinks ahead of it.
SCENARIOS = [
    # rule, objects, agent, dir, expected suggestion
    ("get_key", [("key", (4, 6), None)], (4, 7), 3, {PICKUP}),  # right in front
    ("get_key", [("key", (4, 3), None)], (4, 7), 3, {FORWARD}),  # ahead
    ("get_key", [("key", (6, 7), None)], (4, 7), 3, {RIGHT}),  # to the right, same row
    ("get_key", [("key", (2, 7), None)], (4, 7), 3, {LEFT}),  # to the left, same row
    ("get_key", [("key", (6, 4), None)], (4, 7), 3, {RIGHT, FORWARD}),  # right and ahead
    ("get_key", [("key", (2, 5), None)], (4, 7), 3, {LEFT, FORWARD}),
    ("get_key", [], (4, 7), 3, NONE),  # absent
    ("get_key", [("key", (4, 3), None)], (4, 7), 1, NONE),  # behind the agent: not in view
    # Facing right (dir 0): the agent's left is world -y, its right world +y, ahead is +x.
    ("get_key", [("key", (2, 4), None)], (1, 4), 0, {PICKUP}),
    ("get_key", [("key", (1, 2), None)], (1, 4), 0, {LEFT}),
    ("get_key", [("key", (1, 6), None)], (1, 4), 0, {RIGHT}),
    ("get_key", [("key", (5, 4), None)], (1, 4), 0, {FORWARD}),
    ("get_key", [("door", (4, 6), "locked")], (4, 7), 3, NONE),  # a door is not a key
    ("open_door", [("door", (4, 6), "locked")], (4, 7), 3, {TOGGLE}),
    ("open_door", [("door", (4, 6), "closed")], (4, 7), 3, {TOGGLE}),
    ("open_door", [("door", (4, 6), "open")], (4, 7), 3, NONE),  # already open: nothing to open
    ("open_door", [("door", (6, 3), "locked")], (4, 7), 3, {RIGHT, FORWARD}),
    ("open_door", [("door", (1, 7), "closed")], (4, 7), 3, {LEFT}),
    ("open_door", [("key", (4, 6), None)], (4, 7), 3, NONE),
    ("go_to_goal", [("goal", (4, 6), None)], (4, 7), 3, {FORWARD}),  # no "in front" action: walk on it
    ("go_to_goal", [("goal", (7, 7), None)], (4, 7), 3, {RIGHT}),
    ("go_to_goal", [("goal", (1, 2), None)], (4, 7), 3, {LEFT, FORWARD}),
    ("go_to_goal", [("key", (4, 3), None)], (4, 7), 3, NONE),
]


def pipeline_observations(env_id: str, carrying=None) -> tuple[th.Tensor, th.Tensor]:
    """(as the policy receives it while collecting, as the rollout buffer gives it back in training)."""
    venv = make_env(env_id, n_envs=1, seed=0)
    policy_kwargs = {"knowledge": ["get_key"], "normalize_images": False, "features_extractor_class": MiniGridCNN}
    model = PPO(KGRLActorCriticPolicy, venv, n_steps=8, batch_size=8, policy_kwargs=policy_kwargs)
    obs = venv.reset()
    collected, _ = model.policy.obs_to_tensor(obs)
    from_buffer = th.as_tensor(np.asarray(obs, dtype=np.float32))
    venv.close()
    return collected, from_buffer


@pytest.mark.parametrize(("rule", "objects", "agent", "agent_dir", "expected"), SCENARIOS)
def test_rule_on_real_state(placed, rule, objects, agent, agent_dir, expected):
    env_id = placed(objects=objects, agent=agent, agent_dir=agent_dir)
    collected, from_buffer = pipeline_observations(env_id)
    assert collected.dtype == th.uint8 and collected.shape == (1, 3, 7, 7)
    k = get_knowledge(rule)
    for obs in (collected, from_buffer):
        mask = k(obs, 7).values
        assert set(th.nonzero(mask[0]).flatten().tolist()) == expected


def test_carried_key_is_not_a_target(placed):
    # MiniGrid draws a carried object in the agent's own cell; the rule must not chase it.
    env_id = placed(objects=[("door", (4, 4), "locked")], carrying="key")
    obs, _ = pipeline_observations(env_id)
    assert obs[0, 0, 3, 6] == 5  # the key is drawn where the agent stands
    assert get_knowledge("get_key")(obs, 7).values.sum() == 0
    assert set(th.nonzero(get_knowledge("open_door")(obs, 7).values[0]).flatten().tolist()) == {FORWARD}


def test_rules_are_batched_over_many_envs():
    venv = make_env("MiniGrid-DoorKey-8x8-v0", n_envs=16, seed=3)
    obs = th.as_tensor(venv.reset())
    masks = get_knowledge("get_key")(obs, 7).values
    for i in range(16):  # a batch of one gives the same row as the batch of 16
        assert th.equal(get_knowledge("get_key")(obs[i : i + 1], 7).values[0], masks[i])
    venv.close()


def test_view_size_option_changes_the_layout_the_rules_read(placed):
    env_id = placed(objects=[("key", (4, 6), None)])
    five = make_env(EnvSpec(env_id, view_size=5), n_envs=1, seed=0)
    obs = th.as_tensor(five.reset())
    assert obs.shape == (1, 3, 5, 5)
    assert set(th.nonzero(get_knowledge("get_key")(obs, 7).values[0]).flatten().tolist()) == {PICKUP}
    five.close()


def test_rules_reject_other_layouts():
    with pytest.raises(
        KnowledgeOutputError, match=r"knowledge 'get_key', .* read MiniGrid images of shape \(B, 3, V, V\)"
    ):
        get_knowledge("get_key")(th.zeros(2, 7, 7, 3), 7)


def test_combined_rules_on_doorkey():
    cfg = resolve_config("MiniGrid-DoorKey-5x5-v0")
    assert cfg.knowledge == ["get_key", "open_door", "go_to_goal"]
    venv = make_env(cfg.env, n_envs=8, seed=1)
    model = build_model(cfg, venv)
    obs, _ = model.policy.obs_to_tensor(venv.reset())
    both = combine(*cfg.knowledge)(obs, 7).values
    first = get_knowledge("get_key")(obs, 7).values
    has_key_hint = first.sum(-1) > 0
    assert th.equal(both[has_key_hint], first[has_key_hint])
    venv.close()


def test_masks_follow_in_place_changes(placed):
    env_id = placed(objects=[("key", (4, 6), None)])
    obs, _ = pipeline_observations(env_id)
    k = get_knowledge("get_key")
    assert k(obs, 7).values[0, PICKUP] == 1
    obs[0, 0, 3, 5] = 1  # erase the key in place: nothing answers for the old image
    assert k(obs, 7).values.sum() == 0
    assert get_knowledge("go_to_goal")(obs.clone(), 7).values.sum() == 0
    with th.inference_mode():  # inference tensors (no version counter) work the same
        fresh = th.as_tensor(pipeline_observations(env_id)[0])
        assert k(fresh, 7).values[0, PICKUP] == 1
