"""Property-based tests (hypothesis): random observations, knowledge outputs and attention weights.

For both mixture distributions: probabilities stay valid, log-probabilities finite, actions in bounds;
and knowledge outputs of any shape, dtype or value either pass validation in canonical form or raise
the documented :class:`~kgrl.errors.KnowledgeOutputError`, never anything else.
"""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import torch as th
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from kgrl.errors import KnowledgeOutputError, RegulationError
from kgrl.knowledge import AllowedOutput, DiscreteOutput, GaussianOutput, Knowledge, Regulation
from kgrl.knowledge.base import validate_output
from kgrl.knowledge.minigrid import get_key, go_to_goal, open_door
from kgrl.nn.distributions import KGRLCategoricalDistribution, KGRLSquashedMixtureDistribution
from kgrl.policies.core import DiscreteKGRLHead

FUZZ = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
wide = st.floats(-1e4, 1e4, allow_nan=False, width=32)


def tensor(shape, elements=wide) -> st.SearchStrategy[th.Tensor]:
    return arrays(np.float32, shape, elements=elements).map(th.from_numpy)


@st.composite
def discrete_mixtures(draw):
    b, n, a = draw(st.integers(1, 8)), draw(st.integers(0, 4)), draw(st.integers(2, 7))
    inner = draw(tensor((b, a)))
    scores = draw(tensor((b, 1 + n)))
    # Knowledge probabilities: random non-negative rows (exact zeros and one-hots included), normalised.
    # 1e-30 as float32 holds it: hypothesis refuses an element that float32 would round.
    tiny = float(np.float32(1e-30))
    raw = draw(tensor((b, n, a), st.sampled_from([0.0, 0.0, 1.0, tiny, 0.5, 3.0, 1e4])))
    raw[..., 0] += (raw.sum(-1) == 0).float()  # a row of zeros is no distribution: give it one action
    knowledge = raw / raw.sum(-1, keepdim=True)
    return KGRLCategoricalDistribution(a).proba_distribution(inner, scores, knowledge)


@FUZZ
@given(discrete_mixtures())
def test_discrete_mixture_stays_a_distribution(d):
    b, a = d.probs.shape
    assert bool(th.isfinite(d.probs).all()) and bool((d.probs >= 0).all())
    th.testing.assert_close(d.probs.sum(-1), th.ones(b), rtol=0, atol=1e-5)
    for action in range(a):
        assert bool(th.isfinite(d.log_prob(th.full((b,), action))).all())
    entropy = d.entropy()
    assert bool(th.isfinite(entropy).all()) and bool((entropy >= -1e-5).all())
    assert bool((entropy <= math.log(a) + 1e-4).all())
    sample = d.sample()
    assert bool(((sample >= 0) & (sample < a)).all())
    assert bool(((d.mode() >= 0) & (d.mode() < a)).all())


@st.composite
def squashed_mixtures(draw):
    b, j, dim = draw(st.integers(1, 8)), draw(st.integers(1, 4)), draw(st.integers(1, 4))
    scores = draw(tensor((b, j)))
    means = draw(tensor((b, j, dim), st.floats(-100, 100, width=32)))
    # SB3's SAC actor clamps its log-std to [-20, 2]; knowledge gives a fixed one in that range.
    log_stds = draw(tensor((b, j, dim), st.floats(-20, 2, width=32)))
    return KGRLSquashedMixtureDistribution(dim).proba_distribution(scores, means, log_stds)


@FUZZ
@given(squashed_mixtures(), st.integers(0, 2**31 - 1))
def test_squashed_mixture_actions_in_bounds_and_log_probs_finite(d, seed):
    th.manual_seed(seed)
    actions = d.sample()
    assert bool((actions.abs() <= 1).all())
    assert bool(th.isfinite(d.log_prob(actions, d.gaussian_actions)).all())
    assert bool(th.isfinite(d.log_prob(actions)).all())  # re-scored through atanh(clip(a))
    greedy = d.mode()
    assert bool((greedy.abs() <= 1).all()) and bool(th.isfinite(d.log_prob(greedy, d.gaussian_actions)).all())


@FUZZ
@given(
    arrays(np.uint8, st.tuples(st.integers(1, 6), st.just(3), st.just(7), st.just(7)), elements=st.integers(0, 10)),
    st.sampled_from(["one", "norm"]),
    st.floats(0.05, 20.0),
)
def test_kgrl_head_on_random_minigrid_views(images, beta, temperature):
    """The rules on arbitrary 7x7 views (any objects anywhere), through the head: a valid policy."""
    obs = th.from_numpy(images)
    obs[:, 2] %= 3  # door states 0-2
    head = DiscreteKGRLHead(
        [get_key, open_door, go_to_goal],
        gym.spaces.Discrete(7),
        latent_dim=16,
        features_dim=16,
        d_k=8,
        beta=beta,
        temperature=temperature,
    )
    latent = th.randn(obs.shape[0], 16) * 10
    with th.no_grad():
        d = head.distribution(obs, latent, th.randn(obs.shape[0], 7))
    th.testing.assert_close(d.probs.sum(-1), th.ones(obs.shape[0]), rtol=0, atol=1e-5)
    assert bool((d.probs >= 0).all()) and bool(th.isfinite(d.log_probs).all())
    for masks in (get_key(obs, 7).values, open_door(obs, 7).values, go_to_goal(obs, 7).values):
        assert masks.dtype == th.float32 and set(masks.unique().tolist()) <= {0.0, 1.0}


raw_values = arrays(
    np.float32,
    st.tuples(st.integers(0, 5), st.integers(0, 5)),
    elements=st.one_of(st.integers(-2, 2), st.sampled_from([0.25, 0.5, float(np.float32(1 / 3))]), st.floats(width=32)),
).map(th.from_numpy)
outputs = st.one_of(
    st.tuples(raw_values, st.sampled_from([th.float32, th.float64, th.int64, th.bool, th.uint8])).map(
        lambda pair: pair[0].to(pair[1])
    ),
    st.just(None),
    st.integers(),
    st.tuples(tensor((4, 3)), tensor((4, 3))),
    st.tuples(tensor((4, 3)), st.just(None)),
)


@FUZZ
@given(outputs, st.sampled_from(["mask", "probs", "gaussian", "regulation"]))
def test_any_knowledge_output_is_valid_or_a_knowledge_output_error(out, kind):
    if kind == "regulation":
        k: Knowledge = Regulation("fuzzed", lambda obs: out)
    else:
        k = Knowledge("fuzzed", lambda obs: out, kind=kind)
    try:
        checked = validate_output(k, out, 4, 3)
    except (KnowledgeOutputError, RegulationError) as e:
        assert isinstance(e, RegulationError if kind == "regulation" else KnowledgeOutputError)
        assert f"{'regulation' if kind == 'regulation' else 'knowledge'} 'fuzzed'" in str(e)
        return
    if kind == "gaussian":
        assert isinstance(checked, GaussianOutput)
        mean, log_std = checked.mean, checked.log_std
        assert mean.shape == (4, 3) and bool(th.isfinite(mean).all()) and bool(th.isfinite(log_std).all())
    elif kind == "regulation":
        assert isinstance(checked, AllowedOutput)
        assert checked.allowed.shape == (4, 3) and checked.allowed.dtype == th.bool
    else:
        assert isinstance(checked, DiscreteOutput)
        checked = checked.values
        assert checked.shape == (4, 3) and th.is_floating_point(checked)
        assert bool(th.isfinite(checked).all()) and bool((checked >= 0).all())
        if kind == "mask":
            assert set(checked.unique().tolist()) <= {0.0, 1.0}
        else:
            th.testing.assert_close(checked.sum(-1), th.ones(4, dtype=checked.dtype), rtol=0, atol=2e-4)
