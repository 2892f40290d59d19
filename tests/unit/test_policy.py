"""KGRLActorCriticPolicy under unmodified SB3: save/load, knowledge sets at load, determinism."""

from __future__ import annotations

import numpy as np
import pytest
import torch as th
from stable_baselines3 import A2C, PPO
from stable_baselines3.common.callbacks import BaseCallback

from kgrl import KGRLActorCriticPolicy
from kgrl.envs import make_env
from kgrl.errors import ConfigError, KnowledgeNotFoundError, RunDirError
from kgrl.experiments.build import build_model
from kgrl.experiments.config import resolve_config
from kgrl.loading import load

ENV = "MiniGrid-DoorKey-5x5-v0"
ABC = ["get_key", "open_door", "go_to_goal"]


def tiny_model(knowledge=ABC, algo="ppo", seed=0, env=ENV):
    cfg = resolve_config(env, algo, overrides={"knowledge": knowledge, "seed": seed, "n_envs": 4})
    cfg.algorithm.algo_kwargs.update({"n_steps": 32, "batch_size": 64} if algo == "ppo" else {"n_steps": 8})
    return build_model(cfg, make_env(cfg.env, n_envs=4, seed=seed))


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    model = tiny_model()
    model.learn(256)
    path = tmp_path_factory.mktemp("model") / "model.zip"
    model.save(path)
    obs = model.env.reset()
    return model, path, obs


def probs(model, obs) -> th.Tensor:
    t, _ = model.policy.obs_to_tensor(obs)
    with th.no_grad():
        return model.policy.get_distribution(t).probs


def test_load_finds_the_algorithm_that_saved_the_model(trained, tmp_path):
    model, path, _ = trained
    assert type(load(path)) is type(model)  # kgrl's KGRLPPO, found by what it saved
    a2c = tiny_model(algo="a2c")
    a2c.save(tmp_path / "a2c.zip")
    assert type(load(tmp_path / "a2c.zip")) is A2C
    with pytest.raises(ConfigError, match=r"saved by A2C, not PPO; load it with algo='a2c'"):
        load(tmp_path / "a2c.zip", "ppo")


def test_save_load_round_trip(trained):
    model, path, obs = trained
    loaded = PPO.load(path)  # plain SB3 load re-binds knowledge by name
    assert isinstance(loaded.policy, KGRLActorCriticPolicy)
    assert loaded.policy.knowledge_names == ABC
    for (name, a), b in zip(model.policy.state_dict().items(), loaded.policy.state_dict().values()):
        assert th.equal(a, b), name
    assert np.array_equal(model.predict(obs, deterministic=True)[0], loaded.predict(obs, deterministic=True)[0])
    assert th.allclose(probs(model, obs), probs(loaded, obs))
    assert loaded.policy_kwargs["knowledge"] == ABC  # names, not code


def test_saved_file_holds_names_not_code(trained):
    import zipfile

    _, path, _ = trained
    data = zipfile.ZipFile(path).read("data").decode()
    assert "get_key" in data and "rule_masks" not in data


@pytest.mark.parametrize(
    "new_set",
    [["go_to_goal", "get_key"], ["get_key", "open_door", "go_to_goal", "test_extra"], []],
    ids=["subset-reordered", "superset", "empty"],
)
def test_load_with_other_knowledge_sets(trained, new_set):
    import kgrl
    from kgrl.knowledge.minigrid import go_to_goal

    if "test_extra" not in [k.name for k in kgrl.list_knowledge()]:
        kgrl.register(kgrl.Knowledge("test_extra", go_to_goal.fn, kind="mask", n_actions=7))
    model, path, obs = trained
    if "test_extra" in new_set:
        with pytest.warns(UserWarning, match="test_extra had no learned key"):
            loaded = load(path, "ppo", knowledge=new_set)
    else:
        loaded = load(path, "ppo", knowledge=new_set)
    assert loaded.policy.knowledge_names == new_set
    for name in set(new_set) & set(ABC):  # kept names keep their learned keys
        assert th.equal(loaded.policy.kgrl.keys.key(name), model.policy.kgrl.keys.key(name))
    weights = loaded.policy.knowledge_weights(obs)
    assert set(weights) == {"inner", *new_set}
    assert np.allclose(sum(weights.values()), 1.0, atol=1e-5)
    p = probs(loaded, obs)
    assert th.allclose(p.sum(-1), th.ones(len(p)), atol=1e-5)
    loaded.set_env(make_env(ENV, n_envs=4, seed=1))
    loaded.learn(64)  # and it trains on


def test_order_of_the_set_never_changes_the_policy(trained):
    model, path, obs = trained
    reordered = load(path, "ppo", knowledge=["go_to_goal", "open_door", "get_key"])
    assert th.allclose(probs(model, obs), probs(reordered, obs), atol=1e-6)


def test_empty_set_equals_renormalised_inner_policy(trained):
    _, path, obs = trained
    empty = load(path, "ppo", knowledge=[])
    t, _ = empty.policy.obs_to_tensor(obs)
    with th.no_grad():
        latent = empty.policy.mlp_extractor.forward_actor(empty.policy.extract_features(t))
        inner = th.softmax(empty.policy.action_net(latent), -1)
    assert th.allclose(probs(empty, obs), inner, atol=1e-6)


def test_set_knowledge_keeps_optimizer_state_of_surviving_parameters(trained):
    _, path, _ = trained
    loaded = load(path, "ppo")
    w = loaded.policy.action_net.weight
    before = loaded.policy.optimizer.state[w]["exp_avg"].clone()
    loaded.policy.set_knowledge(["get_key"])
    assert th.equal(loaded.policy.optimizer.state[w]["exp_avg"], before)
    assert len(loaded.policy.optimizer.param_groups[0]["params"]) == len(list(loaded.policy.parameters()))


def test_missing_knowledge_code_only_matters_if_kept(tmp_path):
    import sys
    import textwrap

    (tmp_path / "vanishing_rules.py").write_text(
        textwrap.dedent(
            """
            import torch
            def rule(obs):
                return torch.full((obs.shape[0], 7), 1 / 7)
            """
        )
    )
    sys.path.insert(0, str(tmp_path))
    try:
        model = tiny_model(knowledge=["get_key", "vanishing_rules:rule"])
        model.save(tmp_path / "m.zip")
    finally:
        sys.path.remove(str(tmp_path))
        sys.modules.pop("vanishing_rules", None)
    (tmp_path / "vanishing_rules.py").unlink()
    with pytest.raises(KnowledgeNotFoundError, match="vanishing_rules:rule"):
        load(tmp_path / "m.zip", "ppo")
    loaded = load(tmp_path / "m.zip", "ppo", knowledge=["get_key"])
    assert loaded.policy.knowledge_names == ["get_key"]


def test_missing_and_corrupt_model_files(tmp_path):
    with pytest.raises(RunDirError, match="does not exist"):
        load(tmp_path / "none.zip")
    (tmp_path / "bad.zip").write_bytes(b"not a zip at all")
    with pytest.raises(RunDirError, match="corrupt"):
        load(tmp_path / "bad.zip")


class Trace(BaseCallback):
    """Actions, values and log-probs of every rollout: the whole training trajectory."""

    def __init__(self):
        super().__init__()
        self.rollouts: list[np.ndarray] = []

    def _on_step(self) -> bool:
        return True

    def _on_rollout_end(self) -> None:
        buf = self.model.rollout_buffer
        self.rollouts.append(np.concatenate([buf.actions.ravel(), buf.values.ravel(), buf.log_probs.ravel()]))


def trace(algo: str) -> tuple[list[np.ndarray], list[float]]:
    model = tiny_model(algo=algo, seed=7)
    cb = Trace()
    model.learn(512, callback=cb)
    return cb.rollouts, [float(p.detach().double().sum()) for p in model.policy.parameters()]


@pytest.mark.expensive
@pytest.mark.parametrize("algo", ["ppo", "a2c"])
def test_same_seed_same_training(algo):
    (rollouts_a, params_a), (rollouts_b, params_b) = trace(algo), trace(algo)
    assert len(rollouts_a) >= 2
    for a, b in zip(rollouts_a, rollouts_b, strict=True):
        assert np.array_equal(a, b)
    assert params_a == params_b
    model = tiny_model(algo=algo, seed=8)
    cb = Trace()
    model.learn(512, callback=cb)
    assert not np.array_equal(cb.rollouts[-1], rollouts_a[-1])  # the seed matters


@pytest.mark.expensive
def test_combined_knowledge_round_trips_through_save_and_load(tmp_path):
    import subprocess
    import sys

    import kgrl

    custom = kgrl.combine("get_key", "open_door", mode="union", name="test_key_or_door")
    model = tiny_model(knowledge=[custom.name, "get_key+open_door+go_to_goal", "get_key|go_to_goal"])
    model.learn(128)
    model.save(tmp_path / "model.zip")
    obs = model.env.reset()
    for loaded in (PPO.load(tmp_path / "model.zip"), load(tmp_path / "model.zip", "ppo")):
        assert loaded.policy.knowledge_names == model.policy.knowledge_names
        th.testing.assert_close(probs(loaded, obs), probs(model, obs), rtol=0, atol=0)
    # In a fresh interpreter the default names re-bind from their parts; the custom one needs its
    # `combine` call first, and says so.
    tiny_model(knowledge=["get_key+open_door+go_to_goal", "get_key|go_to_goal"]).save(tmp_path / "defaults.zip")
    script = (
        "import kgrl; m = kgrl.load({path!r}, 'ppo'); print(m.policy.knowledge_names); "
        "print([k.description for k in m.policy.kgrl.knowledge])"
    )
    done = subprocess.run(
        [sys.executable, "-c", script.format(path=str(tmp_path / "defaults.zip"))], capture_output=True, text=True
    )
    assert done.returncode == 0, done.stderr
    assert "['get_key+open_door+go_to_goal', 'get_key|go_to_goal']" in done.stdout
    assert "first suggestion of get_key+open_door+go_to_goal" in done.stdout
    done = subprocess.run(
        [sys.executable, "-c", script.format(path=str(tmp_path / "model.zip"))], capture_output=True, text=True
    )
    assert done.returncode != 0 and "test_key_or_door" in done.stderr


def test_a_set_changed_before_save_loads_with_the_keys_it_saved(tmp_path):
    """SB3 saves the algorithm's policy_kwargs as built; kgrl.load follows the keys the policy saved."""
    import kgrl
    from kgrl.knowledge.minigrid import go_to_goal

    kgrl.register(kgrl.Knowledge("test_new_rule", go_to_goal.fn, kind="mask", n_actions=7))
    model = tiny_model()
    with pytest.warns(UserWarning, match="test_new_rule"):
        model.policy.set_knowledge(["go_to_goal", "test_new_rule"])
    assert model.policy_kwargs["knowledge"] == ABC  # SB3's record of the set it was built with
    model.save(tmp_path / "changed.zip")
    loaded = load(tmp_path / "changed.zip", "ppo")
    assert loaded.policy.knowledge_names == ["go_to_goal", "test_new_rule"]
    obs = model.env.reset()
    th.testing.assert_close(probs(loaded, obs), probs(model, obs), rtol=0, atol=0)


def test_optimizer_state_follows_its_keys_through_save_and_load(tmp_path):
    """A set removed from and added to before saving has its keys in another order than it lists them;
    the optimizer's saved state (matched by position) must still land on the right parameters."""
    model = tiny_model()
    model.policy.set_knowledge(ABC[1:])
    with pytest.warns(UserWarning, match="get_key"):
        model.policy.set_knowledge(ABC)
    model.learn(128)
    model.save(tmp_path / "model.zip")
    loaded = load(tmp_path / "model.zip", "ppo")
    assert loaded.policy.knowledge_names == ABC
    for (name, p), (other, q) in zip(model.policy.named_parameters(), loaded.policy.named_parameters()):
        assert name == other
        state, state2 = model.policy.optimizer.state.get(p), loaded.policy.optimizer.state.get(q)
        if state is not None:
            assert th.equal(state["exp_avg"], state2["exp_avg"]), name


def test_every_kgrl_policy_takes_its_head_options_as_one_head_options():
    from stable_baselines3 import SAC

    from kgrl.policies import HeadOptions
    from kgrl.policies.sac import SAC_HEAD_OPTIONS, KGRLSACPolicy

    ppo = PPO(KGRLActorCriticPolicy, make_env(ENV, n_envs=1, seed=0), policy_kwargs={"knowledge": ABC, "d_k": 4})
    assert ppo.policy.kgrl.options == HeadOptions(d_k=4)  # the rest at the dataclass's defaults
    params = ppo.policy._get_constructor_parameters()
    assert {n: params[n] for n in HeadOptions.names()} == HeadOptions(d_k=4).saved()
    given = {"d_k": 2, "similarity": "cosine", "temperature": 0.5, "key_query_arch": [8], "inner_key": "constant"}
    sac = SAC(KGRLSACPolicy, "Pendulum-v1", policy_kwargs={"knowledge": ["pendulum_swing_up"], **given})
    assert sac.policy.kgrl.options == HeadOptions(**given) and sac.policy.kgrl.options.key_query_arch == (8,)
    assert SAC(KGRLSACPolicy, "Pendulum-v1").policy.kgrl.options == SAC_HEAD_OPTIONS
    saved = sac.policy._get_constructor_parameters()
    assert "beta" not in saved and saved["key_query_arch"] == [8]  # SAC's heads read no masks
    with pytest.raises(TypeError, match="beta"):
        SAC(KGRLSACPolicy, "Pendulum-v1", policy_kwargs={"beta": "norm"})
    with pytest.raises(ValueError, match="beta must be one of"):
        PPO(KGRLActorCriticPolicy, make_env(ENV, n_envs=1, seed=0), policy_kwargs={"beta": "two"})
