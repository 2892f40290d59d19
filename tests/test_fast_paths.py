"""The fast paths give the same answers as the straightforward code they replace.

- MiniGrid rules: one matrix product per rule vs a per-direction reference written here.
- Knowledge validation: one combined check per call, still catching a bad output on the first call.
- ``KGRLHead``: one stacked log-softmax for all mask knowledge vs one per knowledge.
"""

from __future__ import annotations

import gymnasium as gym
import pytest
import torch as th
from torch.nn import functional as F

from kgrl.errors import KnowledgeOutputError
from kgrl.knowledge import Knowledge, get_knowledge
from kgrl.knowledge.minigrid import DOOR, DOOR_OPEN, FORWARD, GOAL, KEY, LEFT, PICKUP, RIGHT, TOGGLE
from kgrl.policies.core import KGRLHead


def reference_mask(target: th.Tensor, act_in_front: int | None) -> th.Tensor:
    """The rule's definition, one direction at a time (the code before the matrix form)."""
    b, v, _ = target.shape
    ax, ay = v // 2, v - 1
    idx = th.arange(v)
    cols, rows = target.any(dim=2), target.any(dim=1)
    mask = th.zeros(b, 7)
    mask[:, RIGHT] = (cols & (idx > ax)).any(dim=1).float()
    mask[:, LEFT] = (cols & (idx < ax)).any(dim=1).float()
    mask[:, FORWARD] = (rows & (idx < ay)).any(dim=1).float()
    if act_in_front is not None:
        front = target[:, ax, ay - 1]
        mask[front] = 0.0
        mask[:, act_in_front] = front.float()
    return mask


@pytest.mark.parametrize("view", [3, 5, 7, 9])
@pytest.mark.parametrize("dtype", [th.uint8, th.float32])
def test_rules_match_the_reference(view, dtype):
    g = th.Generator().manual_seed(view)
    img = th.randint(0, 11, (400, 3, view, view), generator=g).to(dtype)
    img[:, 2] = th.randint(0, 3, (400, view, view), generator=g).to(dtype)
    # sparse targets too: most states show one or no object of a kind
    sparse = th.zeros(400, 3, view, view, dtype=dtype)
    cells = th.randint(0, view, (400, 2), generator=g)
    sparse[th.arange(400), 0, cells[:, 0], cells[:, 1]] = th.tensor([KEY, DOOR, GOAL, 1], dtype=dtype).repeat(100)
    for obs in (img, sparse):
        expected = {
            "get_key": reference_mask(obs[:, 0] == KEY, PICKUP),
            "open_door": reference_mask((obs[:, 0] == DOOR) & (obs[:, 2] != DOOR_OPEN), TOGGLE),
            "go_to_goal": reference_mask(obs[:, 0] == GOAL, None),
        }
        for name, mask in expected.items():
            out = get_knowledge(name)(obs, 7)
            assert out.dtype == th.float32
            assert th.equal(out, mask), name


@pytest.mark.parametrize(
    ("value", "message"),
    [
        (th.tensor([[0.5, 0.5, float("nan")]] * 4), "non-finite"),
        (th.tensor([[float("inf"), 0.0, 0.0]] * 4), "non-finite"),
        (th.tensor([[float("-inf"), 1.0, 0.0]] * 4), "non-finite"),
        (th.tensor([[0.6, 0.6, -0.2]] * 4), "negative probability -0.2"),
        (th.tensor([[0.5, 0.5, 0.0]] * 3 + [[0.5, 0.4, 0.0]]), "summing to 0.9"),
    ],
)
def test_a_bad_probability_output_is_caught_on_the_first_call(value, message):
    k = Knowledge("bad_probs", lambda obs: value, kind="probs")
    with pytest.raises(KnowledgeOutputError, match=rf"knowledge 'bad_probs' returned .*{message}"):
        k(th.zeros(4, 3), 3)


def test_bad_outputs_are_caught_on_every_call_not_only_the_first():
    calls = {"n": 0}

    def sometimes_bad(obs: th.Tensor) -> th.Tensor:
        calls["n"] += 1
        out = th.full((obs.shape[0], 3), 1 / 3)
        if calls["n"] == 5:
            out[0, 0] = float("nan")
        return out

    k = Knowledge("sometimes_bad", sometimes_bad, kind="probs")
    for _ in range(4):
        k(th.zeros(2, 1), 3)
    with pytest.raises(KnowledgeOutputError, match="'sometimes_bad' returned non-finite"):
        k(th.zeros(2, 1), 3)


def test_gaussian_check_names_the_bad_part():
    k = Knowledge("bad_mean", lambda obs: (th.full((2, 3), float("inf")), th.zeros(2, 3)), kind="gaussian")
    with pytest.raises(KnowledgeOutputError, match="'bad_mean' returned a non-finite mean"):
        k(th.zeros(2, 1), 3)


def _head(knowledge, beta: str = "one") -> KGRLHead:
    return KGRLHead(knowledge, gym.spaces.Discrete(3), latent_dim=4, features_dim=4, d_k=2, beta=beta)


@pytest.mark.parametrize("beta", ["one", "norm"])
def test_stacked_softmax_matches_one_per_knowledge(beta):
    masks = [th.tensor([[1.0, 0, 0], [0, 0, 0]]), th.tensor([[0, 1.0, 1.0], [1.0, 1.0, 1.0]])]
    ks = [Knowledge(f"m{i}", lambda obs, m=m: m, kind="mask") for i, m in enumerate(masks)]
    head = _head(ks, beta)
    query = th.randn(2, 2)
    got = head._discrete_probs(th.zeros(2, 4), query)
    scale = [1.0, 1.0]
    if beta == "norm":
        norms = query.norm(dim=-1, keepdim=True) * head.keys.matrix(head.names).norm(dim=-1)
        scale = [norms[:, j : j + 1] for j in range(2)]
    expected = th.stack([F.softmax(s * m, dim=-1) for s, m in zip(scale, masks)], dim=1)
    assert th.allclose(got, expected)


def test_mixed_kinds_still_work():
    probs = Knowledge("p", lambda obs: th.tensor([[0.2, 0.3, 0.5]] * obs.shape[0]), kind="probs")
    mask = Knowledge("m", lambda obs: th.tensor([[True, False, False]] * obs.shape[0]), kind="mask")
    out = _head([probs, mask])._discrete_probs(th.zeros(2, 4), th.randn(2, 2))
    assert out.shape == (2, 2, 3)
    assert th.allclose(out[:, 0], th.tensor([0.2, 0.3, 0.5]))
    assert th.allclose(out[:, 1], F.softmax(th.tensor([1.0, 0.0, 0.0]), dim=-1))
