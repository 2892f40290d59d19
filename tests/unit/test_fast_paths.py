"""The fast paths give the same answers as the straightforward code they replace.

- MiniGrid rules: one matrix product per rule vs a per-direction reference written here.
- Knowledge validation: one combined check per call, still catching a bad output on the first call.
- ``KGRLHead``: one stacked log-softmax for all mask knowledge vs one per knowledge.
- ``MaxPool2x2``: the CNN's pooling on channels-last memory vs ``nn.MaxPool2d(2)``, outputs and gradients.
- ``KGRLPPO``: each knowledge computed once per collected state vs SB3's PPO calling it in every epoch.
  Its rollouts run in inference mode; the compiled rollouts (an option) act as the eager ones up to rounding.
"""

from __future__ import annotations

import shutil

import gymnasium as gym
import pytest
import torch as th
from torch.nn import functional as F

from kgrl.errors import KnowledgeOutputError
from kgrl.knowledge import Knowledge, get_knowledge
from kgrl.knowledge.minigrid import DOOR, DOOR_OPEN, FORWARD, GOAL, KEY, LEFT, PICKUP, RIGHT, TOGGLE
from kgrl.nn import MiniGridCNN
from kgrl.nn.extractors import MaxPool2x2
from kgrl.policies.core import DiscreteKGRLHead
from tests.user_knowledge import CALLS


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
            out = get_knowledge(name)(obs, 7).values
            assert out.dtype == th.float32
            assert th.equal(out, mask), name


@pytest.mark.parametrize("size", [6, 7, 8, 9])  # even and odd maps (odd: the last row and column are dropped)
def test_max_pool_matches_torch_bit_for_bit(size):
    gen = th.Generator().manual_seed(size)
    # Few distinct values, so most windows hold ties: the first maximum must get the gradient, as in torch.
    x = th.randint(0, 3, (32, 16, size, size), generator=gen).float()
    grad = th.randn(32, 16, size // 2, size // 2, generator=gen)
    a, b = x.clone().requires_grad_(), x.clone().requires_grad_()
    ours, theirs = MaxPool2x2()(a), th.nn.MaxPool2d(2)(b)
    ours.backward(grad)
    theirs.backward(grad)
    assert th.equal(ours, theirs) and ours.is_contiguous()
    assert th.equal(a.grad, b.grad)
    with th.inference_mode():
        assert th.equal(MaxPool2x2()(x), F.max_pool2d(x, 2))
    with pytest.raises(ValueError, match=r"\(B, C, H, W\)"):
        MaxPool2x2()(x[0])


def test_minigrid_cnn_keeps_torch_pooling_outputs_and_gradients():
    cnn = MiniGridCNN(gym.spaces.Box(0, 10, (3, 7, 7)))
    reference = th.nn.Sequential(*[th.nn.MaxPool2d(2) if isinstance(m, MaxPool2x2) else m for m in cnn.cnn])
    obs = th.randint(0, 6, (64, 3, 7, 7), generator=th.Generator().manual_seed(0)).float()
    weights = th.arange(cnn.features_dim, dtype=th.float32) - 20  # gradients of both signs
    grads = []
    for net in (cnn, reference):
        net.zero_grad()
        out = net(obs)
        (out * weights).sum().backward()
        grads.append((out.detach(), [p.grad.clone() for p in cnn.parameters()]))
    (out_a, grads_a), (out_b, grads_b) = grads
    assert th.equal(out_a, out_b) and all(th.equal(g, h) for g, h in zip(grads_a, grads_b))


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


def _head(knowledge, beta: str = "one") -> DiscreteKGRLHead:
    return DiscreteKGRLHead(knowledge, gym.spaces.Discrete(3), latent_dim=4, features_dim=4, d_k=2, beta=beta)


@pytest.mark.parametrize("beta", ["one", "norm"])
def test_stacked_softmax_matches_one_per_knowledge(beta):
    masks = [th.tensor([[1.0, 0, 0], [0, 0, 0]]), th.tensor([[0, 1.0, 1.0], [1.0, 1.0, 1.0]])]
    ks = [Knowledge(f"m{i}", lambda obs, m=m: m, kind="mask") for i, m in enumerate(masks)]
    head = _head(ks, beta)
    query = th.randn(2, 2)
    got = head.discrete_probs(th.zeros(2, 4), query)
    scale = [1.0, 1.0]
    if beta == "norm":
        norms = query.norm(dim=-1, keepdim=True) * head.keys.matrix(head.names).norm(dim=-1)
        scale = [norms[:, j : j + 1] for j in range(2)]
    expected = th.stack([F.softmax(s * m, dim=-1) for s, m in zip(scale, masks)], dim=1)
    assert th.allclose(got, expected)


def test_mixed_kinds_still_work():
    probs = Knowledge("p", lambda obs: th.tensor([[0.2, 0.3, 0.5]] * obs.shape[0]), kind="probs")
    mask = Knowledge("m", lambda obs: th.tensor([[True, False, False]] * obs.shape[0]), kind="mask")
    out = _head([probs, mask]).discrete_probs(th.zeros(2, 4), th.randn(2, 2))
    assert out.shape == (2, 2, 3)
    assert th.allclose(out[:, 0], th.tensor([0.2, 0.3, 0.5]))
    assert th.allclose(out[:, 1], F.softmax(th.tensor([1.0, 0.0, 0.0]), dim=-1))


# ----------------------------------------------------------------------- knowledge once per state


def _ppo_pair(env_id: str, knowledge: list[str] | None = None, n_envs: int = 4):
    """The same PPO-KGRL run twice: SB3's PPO and KGRLPPO, same seed, policy and settings."""
    from stable_baselines3 import PPO

    from kgrl.algos import KGRLPPO
    from kgrl.envs import make_env
    from kgrl.experiments.build import build_model, env_spec
    from kgrl.experiments.config import resolve_config

    over = {"n_envs": n_envs, "seed": 3, "algo_kwargs": {"n_steps": 32, "batch_size": 32, "n_epochs": 3}}
    if knowledge is not None:
        over["knowledge"] = knowledge
    cfg = resolve_config(env=env_id, algo="ppo", overrides=over)
    fast = build_model(cfg, make_env(env_spec(cfg), n_envs=n_envs, seed=cfg.seed))
    assert isinstance(fast, KGRLPPO)
    env = make_env(env_spec(cfg), n_envs=n_envs, seed=cfg.seed)
    plain = PPO(type(fast.policy), env, seed=cfg.seed, policy_kwargs=fast.policy_kwargs, **cfg.algorithm.algo_kwargs)
    plain.policy.load_state_dict(fast.policy.state_dict())
    return plain, fast


def _learn(model, frames: int) -> None:
    model.set_random_seed(3)  # each from the same random state, whichever learns first
    model.learn(frames)


@pytest.mark.parametrize("env_id", ["MiniGrid-DoorKey-5x5-v0", "FetchReach-v4"])
def test_knowledge_once_per_state_trains_exactly_as_sb3_ppo(env_id: str) -> None:
    if env_id.startswith("Fetch"):
        pytest.importorskip("gymnasium_robotics")
    plain, fast = _ppo_pair(env_id)  # MiniGrid: the three rules, one group; Fetch: dict obs, a Gaussian
    _learn(plain, 256)
    _learn(fast, 256)
    a, b = plain.policy.state_dict(), fast.policy.state_dict()
    assert a.keys() == b.keys()
    for k in a:
        assert th.equal(a[k], b[k]), k  # bit for bit, after 2 rollouts of 3 epochs
    logged = [{k: repr(v) for k, v in m.logger.name_to_value.items() if k.startswith("train/")} for m in (plain, fast)]
    assert logged[0] == logged[1] and "train/approx_kl" in logged[0]  # the last update logged the same values


def test_knowledge_is_called_once_per_rollout_in_training() -> None:
    spec = "tests.user_knowledge:counted_lean"
    plain, fast = _ppo_pair("CartPole-v1", knowledge=[spec], n_envs=2)
    for model, trained in ((plain, []), (fast, [])):
        CALLS.clear()
        _learn(model, 64)  # one rollout of 2 envs x 32 steps, then 3 epochs of 2 minibatches of 32
        trained.extend(n for n in CALLS if n != 2)  # acting calls it on the 2 envs' states
        if model is plain:
            assert trained == [32] * 6  # SB3's PPO: every minibatch of every epoch
        else:
            assert trained == [64]  # KGRLPPO: once, for all 64 collected states
    assert plain.policy.state_dict().keys() == fast.policy.state_dict().keys()
    for k, v in plain.policy.state_dict().items():
        assert th.equal(v, fast.policy.state_dict()[k]), k


def test_each_minibatch_carries_the_knowledge_outputs_of_its_own_states() -> None:
    from kgrl.algos.kgrl_ppo import KnowledgeRolloutBufferSamples

    _, fast = _ppo_pair("MiniGrid-DoorKey-5x5-v0", n_envs=2)
    fast.train = lambda: None  # collect one rollout of 2 envs x 32 steps, update nothing
    _learn(fast, 64)
    head = fast.policy.kgrl
    batches = list(fast.rollout_buffer.get(16))
    assert len(batches) == 4 and len(head.knowledge) == 3
    for batch in batches:  # each its own rows, in the minibatch's (shuffled) order
        assert isinstance(batch, KnowledgeRolloutBufferSamples)
        assert th.equal(batch.knowledge, head.knowledge_outputs(batch.observations))
    assert not th.equal(batches[0].knowledge, batches[1].knowledge)
    head.set_knowledge([get_knowledge("go_to_goal")])  # another set: its outputs, as PPO would compute them now
    (batch,) = fast.rollout_buffer.get(64)
    assert batch.knowledge.shape == (64, 1, 7)
    assert th.equal(batch.knowledge, head.knowledge_outputs(batch.observations))


def test_a_policy_without_knowledge_gets_no_outputs_and_sb3s_call() -> None:
    from stable_baselines3.common.env_util import make_vec_env

    from kgrl.algos import KGRLPPO

    model = KGRLPPO("MlpPolicy", make_vec_env("CartPole-v1", n_envs=2, seed=0), n_steps=8, batch_size=16)
    model.train = lambda: None
    model.learn(16)
    (batch,) = model.rollout_buffer.get(16)
    assert batch.knowledge is None  # SB3's own policy (method rl): evaluate_actions(obs, actions), as SB3 calls it
    values, log_prob, _, _ = model.evaluate_minibatch(batch, batch.actions.long().flatten())
    assert values.shape == (16, 1) and log_prob.shape == (16,)


# ----------------------------------------------------------------------- compiled rollouts (an option)


@pytest.mark.expensive
@pytest.mark.skipif(shutil.which("g++") is None and shutil.which("c++") is None, reason="no C++ compiler")
def test_compiled_rollouts_act_as_the_eager_forward_up_to_rounding() -> None:
    from kgrl.algos.kgrl_ppo import compiled_forward

    _, fast = _ppo_pair("MiniGrid-DoorKey-5x5-v0", n_envs=2)
    obs = th.as_tensor(fast.env.reset())
    policy = fast.policy
    policy.set_training_mode(False)
    compiled = compiled_forward(policy)  # a real torch.compile: 10-30 s
    with th.inference_mode():
        th.manual_seed(0)
        a1, v1, l1 = policy(obs)
        th.manual_seed(0)
        a2, v2, l2 = compiled(obs)
    assert th.equal(a1, a2)  # the same draws: sampled with torch's generator, as eagerly
    assert th.allclose(v1, v2, atol=1e-5) and th.allclose(l1, l2, atol=1e-5)
    fast.compile_rollouts = True
    fast._compiled_forward = compiled
    fast.learn(64)
    assert "forward" not in vars(fast.policy)  # the eager forward is back after each rollout
    assert fast.policy.evaluate_actions(obs, a1.clone())[1].requires_grad  # and training has its gradients


def test_compiled_rollouts_fall_back_to_eager_with_a_warning(monkeypatch) -> None:
    def failing(fn, **kwargs):
        def call(*args, **kw):
            raise RuntimeError("no C++ compiler here")

        return call

    monkeypatch.setattr(th, "compile", failing)
    plain, fast = _ppo_pair("MiniGrid-DoorKey-5x5-v0")
    fast.compile_rollouts = True
    _learn(plain, 256)
    with pytest.warns(RuntimeWarning, match="torch.compile failed .*no C\\+\\+ compiler here.*acting eagerly"):
        _learn(fast, 256)
    for k, v in plain.policy.state_dict().items():
        assert th.equal(v, fast.policy.state_dict()[k]), k  # eagerly: exactly SB3's PPO


@pytest.mark.expensive
def test_train_threads_hold_for_the_updates_only(monkeypatch) -> None:
    from kgrl.algos.ppo_update import PPOUpdate
    from kgrl.errors import ConfigError
    from kgrl.experiments.config import resolve_config

    seen: list[int] = []
    plain_train = PPOUpdate.train

    def counted(self) -> None:
        seen.append(th.get_num_threads())
        plain_train(self)

    monkeypatch.setattr(PPOUpdate, "train", counted)
    _, fast = _ppo_pair("MiniGrid-DoorKey-5x5-v0")
    fast.train_threads = 2
    before = th.get_num_threads()
    fast.learn(256)  # 2 rollouts of 4 envs x 32 steps
    assert seen == [2, 2] and th.get_num_threads() == before
    with pytest.raises(ConfigError, match="train_threads is an option of PPO-KGRL's algorithm"):
        resolve_config("MiniGrid-DoorKey-5x5-v0", "ppo", overrides={"method": "rl", "train_threads": 2})


def test_gaussian_components_split_by_rows_and_join_again_as_they_were():
    from kgrl.policies.core import GaussianComponents

    means, log_stds, speaks = th.randn(5, 2, 3), th.randn(5, 2, 3), th.rand(5, 2) > 0.5
    whole = GaussianComponents(means, log_stds, speaks)
    index = th.tensor([4, 0, 2])
    part = whole.rows(index)
    assert th.equal(part.means, means[index]) and th.equal(part.log_stds, log_stds[index])
    assert th.equal(part.speaks, speaks[index])
    joined = GaussianComponents.cat([whole.rows(th.arange(0, 2)), whole.rows(th.arange(2, 5))])
    assert th.equal(joined.means, means) and th.equal(joined.log_stds, log_stds) and th.equal(joined.speaks, speaks)
    assert GaussianComponents.cat([GaussianComponents(means, log_stds)]).speaks is None
