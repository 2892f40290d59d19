"""Files that are safe to share: ``.kgrl`` artifacts hold data, not code, and reading one runs nothing.

Every policy kgrl exports round-trips bit for bit; a file carrying a pickle is refused before anything
in it runs.
"""

from __future__ import annotations

import json
import pickle
from collections import OrderedDict
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from safetensors import safe_open
from safetensors.torch import save_file
from stable_baselines3 import PPO, SAC

from kgrl.cli import main
from kgrl.errors import KnowledgeNotFoundError
from kgrl.knowledge.base import Knowledge
from kgrl.knowledge.learned import ARTIFACT_FORMAT, artifact_knowledge, load_artifact, save_artifact
from kgrl.nn.as_data import module_to_data, space_from_data, space_to_data
from kgrl.policies.actor_critic import KGRLActorCriticPolicy
from kgrl.policies.export import export_agent
from kgrl.policies.sac import KGRLSACPolicy
from tests.unit.test_policy import tiny_model


def _hold(obs: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
    return th.zeros(obs.shape[0], 1), th.full((obs.shape[0], 1), -1.0)


HOLD = Knowledge("hold_still_safe", _hold, "gaussian", action_dim=1)


def _minigrid_cnn() -> Any:
    return tiny_model()  # PPO-KGRL, MiniGrid's CNN, 7 discrete actions


def _cartpole_mlp() -> Any:
    return tiny_model(["tests.user_knowledge:lean"], env="CartPole-v1")  # the MLP extractor, 2 actions


def _ppo_continuous() -> Any:
    return PPO(KGRLActorCriticPolicy, "Pendulum-v1", n_steps=64, policy_kwargs={"knowledge": [HOLD], "d_k": 4})


def _sac_continuous() -> Any:
    return SAC(KGRLSACPolicy, "Pendulum-v1", policy_kwargs={"knowledge": [HOLD], "net_arch": [16, 16], "d_k": 4})


def _sac_goal_dict() -> Any:
    pytest.importorskip("gymnasium_robotics")
    from tests.unit.test_fetch import tiny_sac

    return tiny_sac(["move_to_goal"])  # Fetch's goal dict: SB3's CombinedExtractor


KINDS = {
    "minigrid-cnn": _minigrid_cnn,
    "mlp-discrete": _cartpole_mlp,
    "ppo-continuous": _ppo_continuous,
    "sac-continuous": _sac_continuous,
    "sac-goal-dict": _sac_goal_dict,
}


def _batch(space: gym.Space, n: int = 5) -> Any:
    space.seed(3)
    samples = [space.sample() for _ in range(n)]
    if isinstance(space, gym.spaces.Dict):
        return {k: th.as_tensor(np.stack([s[k] for s in samples])) for k in space.spaces}
    return th.as_tensor(np.stack(samples))


@pytest.mark.parametrize("kind", list(KINDS))
def test_every_exported_kind_round_trips_bit_for_bit(kind: str, tmp_path: Path):
    model = KINDS[kind]()
    art = export_agent(model, kind, {"env": "test"})
    path = save_artifact(art, tmp_path / f"{kind}.kgrl")
    back = load_artifact(path)
    before, after = art["actor"], back["actor"]
    assert module_to_data(after.features_extractor) == module_to_data(before.features_extractor)
    assert module_to_data(after.latent) == module_to_data(before.latent)
    old, new = before.state_dict(), after.state_dict()
    assert list(new) == list(old)
    for name, t in old.items():
        assert new[name].dtype == t.dtype and th.equal(new[name], t), name
    assert back["observation_space"] == art["observation_space"] and back["action_space"] == art["action_space"]
    assert list(back["keys"]) == list(art["keys"])
    assert all(th.equal(back["keys"][n], k) for n, k in art["keys"].items())
    assert back["name"] == kind and back["source"]["env"] == "test" and back["kgrl_version"]
    obs = _batch(art["observation_space"])
    with th.no_grad():
        out_before, out_after = before(obs), after(obs)
    pairs = zip(out_before, out_after) if isinstance(out_before, tuple) else [(out_before, out_after)]
    for a, b in pairs:
        # The weights are equal bit for bit (above). The same weights in other buffers may round differently
        # in a BLAS kernel (its path depends on alignment and on the threads an earlier test left), so the
        # forward passes are compared to float32 rounding: what this checks is the rebuilt layers.
        th.testing.assert_close(a, b, rtol=1e-6, atol=1e-7)


def test_reading_an_artifact_leaves_the_torch_random_state_as_it_was(tmp_path: Path):
    path = save_artifact(export_agent(_minigrid_cnn(), "rng"), tmp_path / "rng.kgrl")
    th.manual_seed(7)
    expected = th.rand(3)
    th.manual_seed(7)
    artifact_knowledge(str(path))
    assert th.equal(th.rand(3), expected)  # a run seeded before it resolves its knowledge draws the same


def test_spaces_come_back_exactly():
    box = gym.spaces.Box(np.array([-np.inf, 0.1, -3.3], np.float32), np.array([np.inf, 0.7, 1e30], np.float32))
    for space in (
        box,
        gym.spaces.Box(0, 255, (3, 7, 7), np.uint8),
        gym.spaces.Discrete(7, start=1),
        gym.spaces.MultiDiscrete([3, 4]),
        gym.spaces.Dict({"b": box, "a": gym.spaces.Discrete(2)}),
    ):
        back = space_from_data(json.loads(json.dumps(space_to_data(space))))
        assert back == space and type(back) is type(space)
        if isinstance(space, gym.spaces.Box):
            assert back.low.tobytes() == space.low.tobytes() and back.high.tobytes() == space.high.tobytes()
    ordered = gym.spaces.Dict(OrderedDict([("b", box), ("a", box)]))  # an order of its own, kept
    assert list(space_from_data(space_to_data(ordered)).spaces) == ["b", "a"]


class _CreatesFile:
    """What an attacker would pickle: unpickling it creates ``path`` (any code could run the same way)."""

    def __init__(self, path: Path):
        self.path = path

    def __reduce__(self) -> tuple[Any, ...]:
        return (Path.touch, (self.path,))


@pytest.mark.parametrize("writer", ["torch.save", "pickle"])
def test_a_kgrl_file_holding_a_pickle_is_refused_and_its_code_never_runs(writer: str, tmp_path: Path, capsys):
    planted = tmp_path / "planted"
    evil = tmp_path / "evil.kgrl"
    payload = {"kgrl_artifact": 1, "actor": _CreatesFile(planted)}
    if writer == "torch.save":
        th.save(payload, evil)
    else:
        evil.write_bytes(pickle.dumps(payload, protocol=4))
    with pytest.raises(KnowledgeNotFoundError, match=r"older pickle format.*kgrl knowledge convert"):
        artifact_knowledge(str(evil))
    assert main(["train", "--env", "CartPole-v1", "--knowledge", str(evil), "--out", str(tmp_path / "r")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and f"kgrl knowledge convert {evil} --out" in err
    assert not planted.exists() and not (tmp_path / "r").exists()
    th.load(evil, weights_only=False) if writer == "torch.save" else pickle.loads(evil.read_bytes())
    assert planted.exists()  # the payload is live: unpickled, it runs


def test_a_safetensors_file_naming_code_in_its_header_is_refused(tmp_path: Path):
    art = export_agent(_cartpole_mlp(), "x")
    path = save_artifact(art, tmp_path / "x.kgrl")
    with safe_open(str(path), framework="pt") as f:
        tensors = {k: f.get_tensor(k) for k in f.keys()}  # noqa: SIM118
        header = json.loads(f.metadata()["kgrl_artifact"])
    header["actor"]["head"] = {"type": "os.system", "command": "touch planted"}
    save_file(tensors, str(path), metadata={"kgrl_artifact": json.dumps(header)})
    with pytest.raises(KnowledgeNotFoundError, match="does not match the hash"):
        load_artifact(path)
    header.pop("sha256")
    from kgrl.knowledge.learned import _content_hash

    header["sha256"] = _content_hash(header, tensors)  # a forger can recompute the hash: the type is still refused
    save_file(tensors, str(path), metadata={"kgrl_artifact": json.dumps(header)})
    with pytest.raises(KnowledgeNotFoundError, match=r"unknown layer type 'os\.system'"):
        load_artifact(path)


def test_convert_rewrites_a_trusted_pickle_artifact(tmp_path: Path, capsys):
    art = export_agent(_minigrid_cnn(), "old")
    old = tmp_path / "old.kgrl"
    th.save({**art, "kgrl_artifact": 1}, old)  # what kgrl wrote before its artifacts held data only
    new = tmp_path / "new.kgrl"
    assert main(["knowledge", "convert", str(old), "--out", str(new)]) == 0
    out = capsys.readouterr()
    assert "unpickles" in out.err and "trust" in out.err and str(new) in out.out
    back = load_artifact(new)
    assert back["kgrl_artifact"] == ARTIFACT_FORMAT
    for name, t in art["actor"].state_dict().items():
        assert th.equal(back["actor"].state_dict()[name], t), name
    assert main(["knowledge", "convert", str(new), "--out", str(tmp_path / "again.kgrl")]) == 2
    assert "nothing to convert" in capsys.readouterr().err


# --------------------------------------------------------------------------------------------------
# Checkpoints: the replay buffer as arrays and JSON, the env state behind its recorded hash
# --------------------------------------------------------------------------------------------------
def _sac_pendulum(**kw: Any) -> SAC:
    from kgrl.envs import make_env

    model = SAC("MlpPolicy", make_env("Pendulum-v1", n_envs=2, seed=0), learning_starts=40, seed=0, **kw)
    model.learn(90)
    return model


def _her_fetch() -> SAC:
    pytest.importorskip("gymnasium_robotics")
    from tests.unit.test_fetch import HER_KWARGS, tiny_sac

    model = tiny_sac(["move_to_goal"], replay_buffer_kwargs={**HER_KWARGS, "copy_info_dict": True})
    model.learn(110)  # two episodes of 50 steps and part of a third
    return model


def _checkpoint(model: Any, root: Path) -> Any:
    from kgrl.experiments.checkpoints import write_checkpoint

    return write_checkpoint(model, model.get_env(), root, log_rows=0, keep=3, version="test")


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, np.ndarray):
        return isinstance(b, np.ndarray) and a.dtype == b.dtype and a.shape == b.shape and bool((a == b).all())
    if isinstance(a, dict):
        return isinstance(b, dict) and list(a) == list(b) and all(_same(a[k], b[k]) for k in a)
    return type(a) is type(b) and a == b


@pytest.mark.parametrize("kind", ["replay", "her"])
def test_a_replay_buffer_comes_back_whole_from_arrays_and_json(kind: str, tmp_path: Path):
    from kgrl.experiments.checkpoints import restore_buffer
    from kgrl.loading import load

    model = _sac_pendulum() if kind == "replay" else _her_fetch()
    ckpt = _checkpoint(model, tmp_path)
    assert not list(ckpt.path.glob("*.pkl")) or [p.name for p in ckpt.path.glob("*.pkl")] == ["env.pkl"]
    again = load(ckpt.model, "sac", env=model.get_env(), force_reset=False)
    restore_buffer(again, ckpt, truncate_last_trajectory=False)
    before, after = vars(model.replay_buffer), vars(again.replay_buffer)
    state = [k for k, v in before.items() if isinstance(v, (np.ndarray, dict, bool, int, float))]
    assert {"observations", "actions", "rewards", "pos", "full"} <= set(state)
    if kind == "her":
        assert {"ep_start", "ep_length", "_current_ep_start"} <= set(state)
        assert before["infos"][5][0] and _same(after["infos"][5][0], before["infos"][5][0])  # copy_info_dict
    for name in state:
        if name != "infos":
            assert _same(after[name], before[name]), name


def test_a_crafted_replay_buffer_is_refused_and_its_code_never_runs(tmp_path: Path):
    from kgrl.errors import CheckpointError
    from kgrl.experiments.checkpoints import restore_buffer
    from kgrl.loading import load

    model = _sac_pendulum()
    ckpt = _checkpoint(model, tmp_path)
    planted = tmp_path / "planted"
    np.savez(ckpt.replay_buffer, a0=np.array([_CreatesFile(planted)], dtype=object))  # numpy pickles object arrays
    again = load(ckpt.model, "sac", env=model.get_env())
    with pytest.raises(CheckpointError, match=r"replay buffer .* is missing or corrupt"):
        restore_buffer(again, ckpt, truncate_last_trajectory=False)
    assert not planted.exists()
    np.load(ckpt.replay_buffer, allow_pickle=True)["a0"]
    assert planted.exists()  # the payload is live: unpickled, it runs


def test_an_env_state_that_is_not_the_one_written_is_not_unpickled(tmp_path: Path):
    from kgrl.errors import CheckpointError
    from kgrl.experiments.checkpoints import load_env_state

    ckpt = _checkpoint(_sac_pendulum(), tmp_path)
    assert ckpt.env_state is not None
    load_env_state(ckpt).close()  # the file it wrote unpickles
    planted = tmp_path / "planted"
    ckpt.env_state.write_bytes(pickle.dumps(_CreatesFile(planted)))
    with pytest.raises(CheckpointError, match="SHA-256 differs"):
        load_env_state(ckpt)
    assert not planted.exists()


def test_a_checkpoint_of_the_pickle_format_is_refused_and_left_in_place(tmp_path: Path, capsys):
    from kgrl.experiments.config import resolve_config
    from kgrl.experiments.run_dir import RunDir

    cfg = resolve_config("Pendulum-v1", "sac", overrides={"method": "rl", "timesteps": 100})
    RunDir(tmp_path / "run").start(cfg)
    old = tmp_path / "run" / "checkpoints" / "ckpt-000000000064"
    old.mkdir(parents=True)
    planted = tmp_path / "planted"
    (old / "replay_buffer.pkl").write_bytes(pickle.dumps(_CreatesFile(planted)))
    (old / "manifest.json").write_text(json.dumps({"frames": 64, "env_state": False, "kgrl_version": "0.1.0"}))
    assert main(["train", "--resume", str(tmp_path / "run"), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "older checkpoint format" in err and "--overwrite" in err
    assert not planted.exists() and (old / "replay_buffer.pkl").is_file()
