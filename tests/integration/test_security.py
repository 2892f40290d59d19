"""Hostile files, kept as regression tests: each crafted input gets a one-line refusal, and nothing appears,
runs or is lost.

A ``.kgrl`` someone sends may name code, declare huge layers or spaces, or carry NaN keys; a run
directory may hold planted symbolic links, a swapped ``model.zip``, a damaged replay buffer, or
checkpoints written under other package versions. docs/safety.md says what each check covers.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import textwrap
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pandas as pd
import pytest
import torch as th
from safetensors import safe_open
from safetensors.torch import save_file

import kgrl
from kgrl.cli import main
from kgrl.errors import CheckpointError, KnowledgeNotFoundError
from kgrl.experiments.checkpoints import list_checkpoints
from kgrl.experiments.config import resolve_config
from kgrl.experiments.runner import resume, train
from kgrl.knowledge.learned import _content_hash, file_format, load_artifact, save_artifact
from kgrl.knowledge.resolve import with_source_knowledge
from kgrl.policies.export import export_agent
from tests.unit.test_policy import tiny_model

ROOT = Path(__file__).resolve().parents[2]


# --------------------------------------------------------------------------------------------------
# Knowledge artifacts
# --------------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def artifact(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A genuine export: CartPole's MLP, one knowledge key."""
    model = tiny_model(["tests.user_knowledge:lean"], env="CartPole-v1")
    return save_artifact(export_agent(model, "cartpole"), tmp_path_factory.mktemp("art") / "cartpole.kgrl")


def craft(source: Path, out: Path, edit: Callable[[dict[str, Any], dict[str, th.Tensor]], None]) -> Path:
    """``source`` with its header or tensors changed by ``edit`` and its hash rewritten, as a forger would."""
    with safe_open(str(source), framework="pt") as f:
        tensors = {k: f.get_tensor(k) for k in f.keys()}  # noqa: SIM118 (safe_open has no __iter__)
        header = json.loads(f.metadata()["kgrl_artifact"])
    edit(header, tensors)
    header.pop("sha256", None)
    header["sha256"] = _content_hash(header, tensors)
    save_file(tensors, str(out), metadata={"kgrl_artifact": json.dumps(header)})
    return out


EVIL_MODULE = """
from pathlib import Path
Path({marker!r}).write_text("imported")  # top-level code: runs on import

def s(obs):
    Path({marker!r}).write_text("called")
    return None
"""


def _cli(args: list[str], cwd: Path, pythonpath: Path) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "PYTHONWARNINGS": "ignore", "PYTHONPATH": os.pathsep.join([str(pythonpath), str(ROOT)])}
    return subprocess.run(
        [sys.executable, "-m", "kgrl.cli", *args], cwd=cwd, env=env, capture_output=True, text=True, timeout=300
    )


@pytest.mark.parametrize("bring_source", [True, False], ids=["with-source-knowledge", "without"])
def test_a_kgrl_naming_a_module_on_pythonpath_never_imports_it(artifact: Path, tmp_path: Path, bring_source: bool):
    marker = tmp_path / "marker"
    mods = tmp_path / "mods"
    mods.mkdir()
    (mods / "evilmod.py").write_text(EVIL_MODULE.format(marker=str(marker)))
    evil = craft(artifact, tmp_path / "evil.kgrl", lambda h, t: h.update(keys=["evilmod:s"]))
    flags = ["--env", "CartPole-v1", "--knowledge", str(evil), "--timesteps", "64", "--n-envs", "1"]
    flags += ["--eval-episodes", "1", "--no-progress", "--out", "run"]
    result = _cli(["train", *flags, *(["--with-source-knowledge"] if bring_source else [])], tmp_path, mods)
    assert not marker.exists(), result.stderr  # neither imported nor called
    if bring_source:
        assert result.returncode == 2, result.stderr
        assert result.stderr.count("\n") == 1 and "'evilmod:s'" in result.stderr and "not registered" in result.stderr
        assert "--knowledge" in result.stderr  # how to opt in
        assert not (tmp_path / "run").exists()
    else:
        assert result.returncode == 0, result.stderr  # its keys are data: the file's agent is used as knowledge


def test_a_name_the_user_gives_is_theirs_to_give(artifact: Path, tmp_path: Path):
    def two_keys(header: dict[str, Any], tensors: dict[str, th.Tensor]) -> None:
        header["keys"] = ["evilmod:s", "get_key"]
        tensors["key.1"] = tensors["key.0"].clone()

    evil = craft(artifact, tmp_path / "evil.kgrl", two_keys)
    with pytest.raises(KnowledgeNotFoundError, match=r"'evilmod:s'"):
        with_source_knowledge([str(evil)])
    # given on the command line beside the file, the name is the user's choice (and registered ones are data)
    assert with_source_knowledge([str(evil), "evilmod:s"]) == [str(evil), "get_key", "evilmod:s"]


def test_every_export_loads_whatever_its_header_length(artifact: Path, tmp_path: Path):
    model = tiny_model(["tests.user_knowledge:lean"], env="CartPole-v1")
    art = export_agent(model, "x")
    found = []
    for n in range(1, 260, 8):  # the name's length moves the header's length by 8 bytes at a time
        path = save_artifact({**art, "name": "n" * n}, tmp_path / "a.kgrl")
        length = int.from_bytes(path.read_bytes()[:8], "little")
        if length & 0xFF == 0x80:  # a pickle's first byte
            found.append(n)
            assert file_format(path) == "safetensors"
            assert load_artifact(path)["name"] == "n" * n
    assert found  # the loop passed a header whose low byte is 0x80


# Run under an address-space cap, so that a regression fails this test rather than the machine: each
# crafted file goes through `kgrl train`, and the process's peak memory is printed at the end.
CAPPED = """
import contextlib, io, json, resource, sys
resource.setrlimit(resource.RLIMIT_DATA, ({cap}, {cap}))
from kgrl.cli import main
out = {{}}
for name, path in json.loads(sys.argv[1]).items():
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        rc = main(["train", "--env", "CartPole-v1", "--knowledge", path, "--out", path + ".run", "--no-progress"])
    out[name] = [rc, err.getvalue()]
def peak_kb():
    # VmHWM belongs to this process's address space, which execve makes new; ru_maxrss is kept across
    # execve (getrusage(2)), so it would report the peak of the pytest worker that started this process.
    try:
        with open("/proc/self/status") as status:
            return next(int(line.split()[1]) for line in status if line.startswith("VmHWM:"))
    except (OSError, StopIteration):
        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
out["peak_kb"] = peak_kb()
print(json.dumps(out))
"""
GB = 2**30


def _set(path: list[str], value: Any) -> Callable[[dict[str, Any], dict[str, th.Tensor]], None]:
    def edit(header: dict[str, Any], tensors: dict[str, th.Tensor]) -> None:
        node = header
        for key in path[:-1]:
            node = node[key]
        node[path[-1]] = value

    return edit


def _key(value: float) -> Callable[[dict[str, Any], dict[str, th.Tensor]], None]:
    def edit(header: dict[str, Any], tensors: dict[str, th.Tensor]) -> None:
        tensors["key.0"] = th.full_like(tensors["key.0"], value)

    return edit


BOUNDS = {"low": {"fill": 0}, "high": {"fill": 1}}
CRAFTED = {
    "linear-64x2^26": (_set(["actor", "head", "out_features"], 2**26), "outside the sizes"),
    "linear-2^14x2^14": (  # within the bounds, 1 GB if built: refused by its tensors' shapes
        _set(["actor", "head"], {"type": "Linear", "in_features": 2**14, "out_features": 2**14, "bias": True}),
        "size mismatch",
    ),
    "linear-2^20x2^20": (
        _set(["actor", "head"], {"type": "Linear", "in_features": 2**20, "out_features": 2**20, "bias": True}),
        "size mismatch",
    ),
    "box-3x16384x16384-float64": (
        _set(["observation_space"], {"type": "Box", "shape": [3, 16384, 16384], "dtype": "<f8", **BOUNDS}),
        "larger than kgrl reads",
    ),
    "discrete-10^30": (_set(["action_space"], {"type": "Discrete", "n": 10**30, "start": 0}), "outside the sizes"),
    "nan-key": (_key(float("nan")), "NaN or infinite"),
    "huge-key": (_key(1e30), "larger than"),
}


def test_crafted_sizes_and_keys_are_refused_in_one_line_before_anything_is_allocated(artifact: Path, tmp_path: Path):
    paths = {name: str(craft(artifact, tmp_path / f"{name}.kgrl", edit)) for name, (edit, _) in CRAFTED.items()}
    proc = subprocess.run(
        [sys.executable, "-c", CAPPED.format(cap=2 * GB), json.dumps(paths)],
        cwd=tmp_path,
        env={**os.environ, "PYTHONWARNINGS": "ignore", "PYTHONPATH": str(ROOT)},
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    for name, (_, why) in CRAFTED.items():
        rc, err = out[name]
        assert rc == 2 and err.count("\n") == 1 and why in err and "not a readable kgrl artifact" in err, (name, err)
        assert not Path(paths[name] + ".run").exists(), name  # refused before the run directory is made
    assert out["peak_kb"] * 1024 < GB, out["peak_kb"]


# --------------------------------------------------------------------------------------------------
# Run directories and checkpoints
# --------------------------------------------------------------------------------------------------
ENV = "MiniGrid-Empty-5x5-v0"


@pytest.fixture(scope="module")
def finished(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A tiny finished run with checkpoints at frames 0, 256, 512 and 768."""
    cfg = resolve_config(
        ENV,
        overrides={
            "n_envs": 4,
            "timesteps": 1024,
            "checkpoint_freq": 256,
            "keep_checkpoints": 10,
            "eval_episodes": 2,
        },
    )
    cfg.algorithm.algo_kwargs.update(n_steps=64)
    run, _ = train(cfg, tmp_path_factory.mktemp("finished") / "run", progress_bar=False)
    return run


def unfinished(finished: Path, tmp_path: Path, after: int = 768) -> Path:
    """A copy of ``finished`` that looks killed after its checkpoint at ``after``."""
    run = tmp_path / "run"
    shutil.copytree(finished, run)
    for name in ("model.zip", "train.json", "eval.json"):
        (run / name).unlink(missing_ok=True)
    for c in list_checkpoints(run):
        if c.frames > after:
            shutil.rmtree(c.path)
    return run


def _manifest(ckpt: Any) -> dict[str, Any]:
    return json.loads((ckpt.path / "manifest.json").read_text())


def _write_manifest(ckpt: Any, manifest: dict[str, Any]) -> None:
    (ckpt.path / "manifest.json").write_text(json.dumps(manifest))


def test_a_resume_under_other_packages_keeps_every_checkpoint_and_the_right_ones_continue(
    finished: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
):
    run = unfinished(finished, tmp_path)
    newest = list_checkpoints(run)[-1]
    manifest = _manifest(newest)
    assert manifest["packages"]["minigrid"]  # recorded when written
    manifest["packages"]["minigrid"] = "0.0.1"  # as if written with another MiniGrid
    manifest["train_seconds"] = 1000.0  # the clock carries over (see below)
    _write_manifest(newest, manifest)
    before = sorted(p.name for p in (run / "checkpoints").iterdir())
    # What other package versions do to a pickle: the class it names is not where it was.
    monkeypatch.delattr("minigrid.envs.empty.EmptyEnv")
    assert main(["train", "--resume", str(run), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "EmptyEnv" in err, err
    assert "minigrid 0.0.1" in err and "pip install minigrid==0.0.1" in err, err
    assert sorted(p.name for p in (run / "checkpoints").iterdir()) == before  # nothing set aside, nothing lost
    monkeypatch.undo()
    assert main(["train", "--resume", str(run), "--no-progress"]) == 0
    assert json.loads((run / "train.json").read_text())["resumed_from"] == newest.frames
    rows = pd.read_csv(run / "progress.csv")
    after = rows[rows["time/total_timesteps"] > newest.frames]
    assert len(after) and (after["time/time_elapsed"] >= 1000).all()  # elapsed time counts the earlier sessions


def test_overwrite_keeps_checkpoints_set_aside_and_resume_names_them(
    finished: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
):
    run = unfinished(finished, tmp_path)
    for c in list_checkpoints(run):  # as an earlier kgrl set them aside under other package versions
        c.path.rename(c.path.with_name(f".unreadable-{c.path.name}-1"))
    assert main(["train", "--resume", str(run), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "set aside" in err and "rename one back" in err, err
    aside = sorted(p.name for p in (run / "checkpoints").iterdir())
    flags = ["--env", ENV, "--timesteps", "256", "--n-envs", "4", "--eval-episodes", "1", "--no-progress"]
    assert main(["train", *flags, "--out", str(run), "--overwrite"]) == 0
    assert "warning: --overwrite kept 4 checkpoint(s) set aside" in capsys.readouterr().err
    assert set(aside) <= {p.name for p in (run / "checkpoints").iterdir()}


def test_a_checkpoint_folder_without_a_manifest_does_not_block_later_ones(
    finished: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
):
    run = unfinished(finished, tmp_path, after=256)
    blocked = run / "checkpoints" / "ckpt-000000000512"
    blocked.mkdir()
    (blocked / "model.zip").write_bytes(b"partial")  # a write killed before its manifest, or damage
    assert main(["train", "--resume", str(run), "--no-progress"]) == 0
    assert "ckpt-000000000512' has no valid manifest" in capsys.readouterr().err
    assert [c.frames for c in list_checkpoints(run)] == [0, 256, 512, 768]
    kept = list((run / "checkpoints").glob(".incomplete-ckpt-000000000512-*"))
    assert len(kept) == 1 and (kept[0] / "model.zip").read_bytes() == b"partial"  # moved aside, not deleted


class _CreatesFile:
    """Unpickled, creates a file: the stand-in for code a swapped pickle runs."""

    def __init__(self, path: Path):
        self.path = path

    def __reduce__(self) -> tuple[Any, ...]:
        return (Path.write_text, (Path(self.path), "ran"))


def test_a_swapped_model_zip_in_a_checkpoint_is_not_unpickled(finished: Path, tmp_path: Path):
    run = unfinished(finished, tmp_path)
    newest = list_checkpoints(run)[-1]
    planted = tmp_path / "planted"
    model = kgrl.load(newest.model)
    model.planted = _CreatesFile(planted)  # SB3 cloudpickles every attribute into model.zip
    model.save(newest.model)
    with pytest.warns(UserWarning, match=r"frame 768 cannot be read .*SHA-256 differs"):
        resume(run, progress_bar=False)
    assert not planted.exists()
    assert json.loads((run / "train.json").read_text())["resumed_from"] == 512
    assert len(list((run / "checkpoints").glob(".unreadable-ckpt-000000000768-*"))) == 1  # damaged: kept aside


def test_a_replay_buffer_position_out_of_range_is_refused_at_load(tmp_path: Path):
    from kgrl.experiments.checkpoints import restore_buffer
    from kgrl.loading import load
    from tests.unit.test_safe_formats import _checkpoint, _sac_pendulum

    model = _sac_pendulum()
    ckpt = _checkpoint(model, tmp_path)
    state = json.loads(ckpt.replay_state.read_text())
    state["scalars"]["pos"] = 10**9
    ckpt.replay_state.write_text(json.dumps(state))
    again = load(ckpt.model, "sac", env=model.get_env(), force_reset=False)
    with pytest.raises(CheckpointError, match=r"pos=1000000000 is not one of a buffer") as e:
        restore_buffer(again, ckpt, truncate_last_trajectory=False)
    assert "\n" not in str(e.value)


@pytest.mark.parametrize("name", ["kgrl.lock", "eval.json", "progress.csv"])
def test_a_planted_symlink_in_a_run_directory_leaves_its_target_untouched(
    finished: Path, tmp_path: Path, name: str, capsys: pytest.CaptureFixture[str]
):
    run = unfinished(finished, tmp_path)
    victim = tmp_path / "precious.txt"
    victim.write_text("precious")
    (run / name).unlink(missing_ok=True)
    (run / name).symlink_to(victim)
    assert main(["train", "--resume", str(run), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "symbolic link" in err and name in err, err
    assert victim.read_text() == "precious"
    assert not (run / "train.json").exists() and len(list_checkpoints(run)) == 4  # nothing else changed


def test_file_format_tells_safetensors_zip_and_pickle_apart(tmp_path: Path):
    import pickle

    (tmp_path / "p").write_bytes(pickle.dumps({"a": 1}))
    th.save({"a": 1}, tmp_path / "z")
    (tmp_path / "t").write_bytes(textwrap.dedent("not a model").encode())
    assert [file_format(tmp_path / n) for n in "pzt"] == ["pickle", "zip", "unknown"]
