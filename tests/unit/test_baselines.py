"""The paper's baselines (issue 11): BC, PPO-BC / A2C-BC, SAC-BC, and the authors' A2T and KoGuN."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch as th
import yaml

import kgrl
from kgrl.algos import A2CBC, PPOBC, SACBC, KnowledgeOnlyAgent
from kgrl.algos.on_policy_bc import KL_FLOOR, kl_to_knowledge
from kgrl.algos.sac_bc import q_filter
from kgrl.cli import main
from kgrl.envs import make_env
from kgrl.errors import ConfigError
from kgrl.experiments.build import build_model, env_spec
from kgrl.experiments.config import resolve_config
from kgrl.knowledge.base import Knowledge
from kgrl.knowledge.resolve import as_one, combine
from kgrl.policies.fusion import A2TPolicy, KoGuNPolicy

TINY = ["--timesteps", "256", "--n-envs", "2", "--eval-episodes", "3", "--no-progress"]


def _minigrid(method: str, algo: str = "ppo", env: str = "MiniGrid-DoorKey-5x5-v0", **over):
    over = {"method": method, "n_envs": 2, "threads": 1, **over}
    if algo == "ppo":
        over.setdefault("algo_kwargs", {"n_steps": 16, "batch_size": 16, "n_epochs": 1})
    cfg = resolve_config(env=env, algo=algo, overrides=over)
    env_ = make_env(env_spec(cfg), n_envs=cfg.envs.n_envs, seed=0)
    return cfg, build_model(cfg, env_)


def _obs_batch(model, steps: int = 24):
    """A batch of real observations, as tensors (what the policy and the knowledge receive)."""
    env = model.get_env()
    obs = env.reset()
    rows = []
    for _ in range(steps):
        rows.append(obs)
        obs, *_ = env.step(np.array([env.action_space.sample() for _ in range(env.num_envs)]))
    batch = np.concatenate(rows)
    return model.policy.obs_to_tensor(batch)[0]


# -- the BC term ----------------------------------------------------------------------------------------
def test_kl_to_knowledge_by_hand():
    p = th.tensor([[0.5, 0.25, 0.25], [0.2, 0.3, 0.5], [0.1, 0.1, 0.8]])
    q = th.tensor([[0.5, 0.5, 0.0], [0.2, 0.3, 0.5], [1 / 3, 1 / 3, 1 / 3]])
    suggests = th.tensor([True, True, False])
    got = kl_to_knowledge(p, q, suggests)
    first = 0.5 * math.log(1.0) + 0.25 * math.log(0.25 / 0.5) + 0.25 * math.log(0.25 / KL_FLOOR)
    assert got.tolist() == pytest.approx([first, 0.0, 0.0], abs=1e-5)


def test_ppo_bc_loss_equals_a_hand_computation_on_a_batch():
    _, model = _minigrid("rl+bc")
    assert isinstance(model, PPOBC) and model.bc_knowledge == ["get_key", "open_door", "go_to_goal"]
    obs = _obs_batch(model)
    with th.no_grad():
        probs = model.policy.get_distribution(obs).distribution.probs
        loss = float(model.bc_loss(obs, probs))
        # By hand: the rules' masks, the first that suggests anything, as a uniform choice among its actions.
        masks = [kgrl.get_knowledge(n)(obs, 7).values.numpy() for n in ("get_key", "open_door", "go_to_goal")]
    p = probs.numpy().astype(np.float64)
    total = 0.0
    suggesting = 0
    for i in range(len(p)):
        mask = next((m[i] for m in masks if m[i].any()), None)
        if mask is None:
            continue  # nothing suggested: no loss
        suggesting += 1
        q = mask / mask.sum()
        total += sum(p[i, a] * (math.log(p[i, a]) - math.log(max(q[a], KL_FLOOR))) for a in range(7))
    assert 0 < suggesting < len(p)  # the batch has states of both kinds
    assert loss == pytest.approx(total / len(p), rel=1e-4)


def test_ppo_bc_loss_is_zero_when_the_policy_is_the_knowledge(tmp_path):
    target = th.softmax(th.tensor([0.3, -1.0, 2.0, 0.0, 0.5, -0.2, 1.0]), dim=0)

    def constant(obs):
        return target.expand(obs.shape[0], 7)

    k = kgrl.register(Knowledge("bc_constant", constant, "probs", n_actions=7))
    _, model = _minigrid("rl+bc", knowledge=[k.name])
    policy = model.policy
    with th.no_grad():  # the policy's logits: the knowledge's log-probabilities, whatever the state
        policy.action_net.weight.zero_()
        policy.action_net.bias.copy_(target.log())
    obs = _obs_batch(model, steps=4)
    with th.no_grad():
        probs = policy.get_distribution(obs).distribution.probs
        assert float(model.bc_loss(obs, probs)) == pytest.approx(0.0, abs=1e-6)
        policy.action_net.bias.zero_()  # uniform: no longer the knowledge
        probs = policy.get_distribution(obs).distribution.probs
        assert float(model.bc_loss(obs, probs)) > 1e-2


def test_ppo_bc_and_a2c_bc_train_and_log_the_bc_loss(tmp_path):
    from stable_baselines3.common.logger import configure

    for algo, cls in (("ppo", PPOBC), ("a2c", A2CBC)):
        _, model = _minigrid("rl+bc", algo=algo)
        assert isinstance(model, cls)
        model.set_logger(configure(str(tmp_path / algo), ["csv"]))
        before = [p.detach().clone() for p in model.policy.parameters()]
        model.learn(64)
        assert any(not th.equal(a, b) for a, b in zip(before, model.policy.parameters()))
        assert model.logger.name_to_value["train/bc_loss"] > 0  # recorded by the last update


def test_rl_bc_refuses_what_it_cannot_clone():
    with pytest.raises(ConfigError, match="discrete knowledge"):
        PPOBC("MlpPolicy", "Pendulum-v1", bc_knowledge=["go_to_goal"])
    with pytest.raises(ConfigError, match="knowledge set to combine is empty"):
        as_one([])
    with pytest.raises(ConfigError, match="method bc needs knowledge"):
        resolve_config(env="MiniGrid-DoorKey-5x5-v0", overrides={"method": "bc", "knowledge": []})


# -- BC: the knowledge alone ------------------------------------------------------------------------------
def test_bc_trains_nothing_and_acts_as_the_combined_knowledge():
    cfg, model = _minigrid("bc")
    assert isinstance(model, KnowledgeOnlyAgent) and cfg.timesteps == 0
    assert list(model.policy.parameters()) == []
    model.learn(1000)
    assert model.num_timesteps == 0
    combined = combine("get_key", "open_door", "go_to_goal")
    assert model.policy.combined is combined
    obs = _obs_batch(model)
    probs, suggests = combined(obs, 7).as_policy()
    assert suggests.any()
    greedy, _ = model.policy.predict(obs.numpy(), deterministic=True)
    assert th.equal(th.as_tensor(greedy), probs.argmax(dim=-1))  # the first suggested action
    draws = th.as_tensor(np.stack([model.policy.predict(obs.numpy())[0] for _ in range(200)]))  # (200, B)
    for i in range(len(probs)):
        taken = set(draws[:, i].tolist())
        allowed = set(th.nonzero(probs[i] > 0).flatten().tolist())
        assert taken <= allowed  # only suggested actions, where any is suggested
        if suggests[i] and len(allowed) > 1:
            assert taken == allowed  # a uniform choice among them: each shows up in 200 draws


def test_bc_on_gaussian_knowledge_acts_at_the_mean_when_greedy():
    mean = th.tensor([0.5, -0.25])

    def push(obs):
        return mean.expand(obs.shape[0], 2), th.full((obs.shape[0], 2), -1.0)

    k = Knowledge("bc_push", push, "gaussian", action_dim=2)
    import gymnasium as gym

    from kgrl.policies.knowledge_only import KnowledgePolicy

    space = gym.spaces.Box(-1, 1, (2,))
    policy = KnowledgePolicy(gym.spaces.Box(-1, 1, (3,)), space, knowledge=[k])
    obs = np.zeros((5, 3), dtype=np.float32)
    greedy, _ = policy.predict(obs, deterministic=True)
    np.testing.assert_allclose(greedy, np.tile(mean.numpy(), (5, 1)))
    sampled, _ = policy.predict(np.zeros((4000, 3), dtype=np.float32))
    np.testing.assert_allclose(sampled.mean(axis=0), mean.numpy(), atol=0.03)  # N(mean, e^-1), clipped to [-1, 1]
    assert sampled.std(axis=0).min() > 0.2


# -- SAC-BC ---------------------------------------------------------------------------------------------
def _pendulum_knowledge() -> Knowledge:
    def swing(obs):
        return (-2.0 * obs[:, 2:3]).clamp(-2, 2), th.full((obs.shape[0], 1), -1.0)

    return Knowledge("bc_swing", swing, "gaussian", action_dim=1)


@pytest.mark.expensive
def test_q_filter_keeps_exactly_the_demonstrations_whose_q_is_higher(tmp_path):
    assert q_filter(th.tensor([[1.0], [2.0], [3.0]]), th.tensor([[2.0], [2.0], [1.0]])).tolist() == [False, False, True]
    kgrl.register(_pendulum_knowledge(), overwrite=True)
    model = SACBC(
        "MlpPolicy",
        "Pendulum-v1",
        bc_knowledge=["bc_swing"],
        demo_steps=400,
        demo_batch_size=256,
        demo_cache=tmp_path / "demos.npz",
        learning_starts=50,
        seed=0,
    )
    model.learn(150)  # demonstrations collected, a few updates: the critics are no longer at their init
    assert (tmp_path / "demos.npz").is_file()
    demo = model.demo_buffer.sample(256)
    with th.no_grad():
        loss, keep = model.bc_loss(demo)
        mu = th.tanh(model.actor.get_action_dist_params(demo.observations)[0])
        q_demo = th.min(*model.critic(demo.observations, demo.actions)).flatten()
        q_mu = th.min(*model.critic(demo.observations, mu)).flatten()
    expected = q_demo > q_mu
    assert 0 < int(expected.sum()) < 256  # both kinds in the batch, so the test can tell them apart
    assert th.equal(keep, expected)
    errors = ((mu - demo.actions) ** 2).sum(dim=1)
    assert float(loss) == pytest.approx(float((errors * expected).sum() / 256), rel=1e-5)


def test_sac_bc_demonstrations_are_cached_and_shared(tmp_path):
    kgrl.register(_pendulum_knowledge(), overwrite=True)
    cache = tmp_path / "demos.npz"
    kwargs = dict(bc_knowledge=["bc_swing"], demo_steps=300, demo_batch_size=32, demo_cache=cache)
    first = SACBC("MlpPolicy", "Pendulum-v1", seed=0, **kwargs)
    a = first.demonstrations(progress=False)
    stamp = cache.stat().st_mtime_ns
    second = SACBC("MlpPolicy", "Pendulum-v1", seed=1, **kwargs)  # another seed reads the same file
    b = second.demonstrations(progress=False)
    assert cache.stat().st_mtime_ns == stamp
    np.testing.assert_array_equal(a.observations, b.observations)
    np.testing.assert_array_equal(a.actions, b.actions)
    # The actions are the knowledge's means, in the buffer's [-1, 1] (Pendulum's bounds are +-2).
    expected = np.clip(-2.0 * a.observations[:, 0, 2:3], -2, 2) / 2.0
    np.testing.assert_allclose(a.actions[:, 0], expected, atol=1e-5)
    other = SACBC("MlpPolicy", "Pendulum-v1", seed=0, **{**kwargs, "demo_steps": 200})
    with pytest.raises(kgrl.errors.RunDirError, match="was collected otherwise") as e:
        other.demonstrations(progress=False)
    assert "cannot be read" not in str(e.value)
    valid = cache.read_bytes()
    for junk in (b"not an npz", valid[:200]):  # garbage, and a file cut short
        cache.write_bytes(junk)
        with pytest.raises(kgrl.errors.RunDirError, match=f"'{cache}' cannot be read .*delete it to collect again"):
            first.demonstrations(progress=False)


# -- A2T and KoGuN -------------------------------------------------------------------------------------------
@pytest.mark.parametrize(("method", "cls"), [("a2t", A2TPolicy), ("kogun", KoGuNPolicy)])
def test_a2t_and_kogun_save_load_and_evaluate(tmp_path, method, cls):
    _, model = _minigrid(method)
    assert isinstance(model.policy, cls)
    model.learn(64)
    model.save(tmp_path / "model.zip")
    loaded = kgrl.load(tmp_path / "model.zip", "ppo")
    assert isinstance(loaded.policy, cls) and loaded.policy.knowledge_names == model.policy.knowledge_names
    obs = _obs_batch(model, steps=6)
    actions = th.randint(0, 7, (obs.shape[0],))
    with th.no_grad():
        for a, b in zip(model.policy.evaluate_actions(obs, actions), loaded.policy.evaluate_actions(obs, actions)):
            th.testing.assert_close(a, b)
    with pytest.raises(ConfigError, match="cannot change after training"):
        loaded.policy.set_knowledge(["go_to_goal"])


def test_a2t_mixes_logits_and_kogun_feeds_the_actor_only():
    _, a2t = _minigrid("a2t")
    obs = _obs_batch(a2t, steps=4)
    policy = a2t.policy
    with th.no_grad():
        weights = policy.knowledge_weights(obs)
        assert list(weights) == ["inner", "get_key", "open_door", "go_to_goal"]
        np.testing.assert_allclose(sum(weights.values()), 1.0, rtol=1e-5)
        features, latent = kgrl.policies.core.actor_latent(policy, obs)
        w = th.softmax(policy.attention_net(features), dim=-1)
        masks = th.stack([kgrl.get_knowledge(n)(obs, 7).values for n in ("get_key", "open_door", "go_to_goal")], dim=1)
        logits = w[:, :1] * policy.action_net(latent) + (w[:, 1:, None] * masks).sum(dim=1)
        th.testing.assert_close(policy.get_distribution(obs).distribution.probs, th.softmax(logits, dim=-1))
    _, kogun = _minigrid("kogun")
    extractor, dim = kogun.policy.mlp_extractor, kogun.policy.features_dim
    assert extractor.policy_net[0].in_features == dim + 3 * 7  # the features and three rules' suggestions
    assert extractor.value_net[0].in_features == dim  # the critic reads the features alone


def test_fusion_methods_refuse_continuous_actions():
    with pytest.raises(ConfigError, match="built on PPO or A2C"):
        resolve_config(env="FetchReach-v4", algo="sac", overrides={"method": "a2t"})
    with pytest.raises(ConfigError, match="discrete suggestions"):
        KoGuNPolicy(*_box_spaces(), lambda _: 1e-3, knowledge=["move_to_goal"])


def _box_spaces():
    import gymnasium as gym

    return gym.spaces.Box(-1, 1, (3,)), gym.spaces.Box(-1, 1, (2,))


# -- from the command line --------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("argv", "algo_class"),
    [
        (["--method", "bc"], KnowledgeOnlyAgent),
        (["--method", "rl+bc"], PPOBC),
        (["--method", "rl+bc", "--algo", "a2c"], A2CBC),
        (["--method", "a2t"], None),
        (["--method", "kogun"], None),
    ],
)
@pytest.mark.expensive
def test_each_method_trains_and_evaluates_from_the_cli(tmp_path, capsys, argv, algo_class):
    run = tmp_path / "run"
    assert main(["train", "--env", "MiniGrid-DoorKey-5x5-v0", *argv, "--out", str(run), *TINY]) == 0
    info = json.loads((run / "train.json").read_text())
    if "bc" in argv:
        assert info["timesteps"] == 0  # BC trains nothing
    else:
        assert info["timesteps"] >= 256  # whole rollouts
    assert main(["eval", str(run), "--episodes", "2"]) == 0
    assert "mean return" in capsys.readouterr().out
    cfg = yaml.safe_load((run / "config.yaml").read_text())
    if algo_class is not None:
        assert isinstance(kgrl.load(run / "model.zip", cfg["algo"]), algo_class)


@pytest.mark.expensive
def test_sac_bc_trains_and_evaluates_on_fetch_reach_from_the_cli(tmp_path, capsys):
    pytest.importorskip("gymnasium_robotics")
    small = tmp_path / "small.yml"
    small.write_text(yaml.safe_dump({"algo_kwargs": {"learning_starts": 60, "batch_size": 16, "buffer_size": 500}}))
    run = tmp_path / "run"
    argv = [
        "train",
        "--env",
        "FetchReach-v4",
        "--algo",
        "sac",
        "--method",
        "rl+bc",
        "--timesteps",
        "250",
        "--demo-steps",
        "150",
        "--demo-batch-size",
        "16",
        "--demo-cache",
        str(tmp_path / "demos"),
        "--eval-episodes",
        "1",
        "--no-progress",
        "--config",
        str(small),
        "--out",
        str(run),
    ]
    assert main(argv) == 0
    assert "SAC-BC" in capsys.readouterr().out
    assert list((tmp_path / "demos").glob("FetchReach-v4_move_to_goal_150steps_goal1.npz"))
    assert isinstance(kgrl.load(run / "model.zip", "sac"), SACBC)
    assert "train/bc_loss" in (run / "progress.csv").read_text().splitlines()[0]
    assert main(["eval", str(run), "--episodes", "1"]) == 0
