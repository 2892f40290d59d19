"""Checkpoints and resume: a killed run continues to the same curve, no result is lost or overwritten.

The kill tests run ``kgrl train`` in a real subprocess and stop it with a real SIGKILL (or SIGINT) at
a random moment, chosen as a random row of its log so that it lands inside training on a fast machine
as on a slow one (``benchmarks/kill_resume.py`` runs as many trials as asked). The moments come from a
seed fixed per test (``$KGRL_TEST_KILL_SEED`` replaces it), named with the kill moment in a failure's
message. The curves they compare are both computed on this machine, so they hold on any CPU.
"""

from __future__ import annotations

import json
import shutil
import signal
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch as th
import yaml
from gymnasium.envs.classic_control.cartpole import CartPoleEnv

import kgrl
from kgrl.cli import main
from kgrl.errors import CheckpointError, RunDirError, TrainingInterrupted, TrainingStopped
from kgrl.experiments import checkpoints as ckpts
from kgrl.experiments import runner
from kgrl.experiments.checkpoints import list_checkpoints
from kgrl.experiments.config import resolve_config
from kgrl.experiments.runner import resume, train
from tests.helpers import (
    KILL_SEED_VAR,
    SMALL,
    curve,
    kgrl_cli,
    kill_seed,
    stop_at_random_row,
    train_flags,
    trial,
    uninterrupted,
)

ENV = "MiniGrid-Empty-5x5-v0"
FRAMES = 4096  # 16 rollouts (log rows) of 256 frames, a checkpoint every 2: the kills land among them


@pytest.fixture(scope="module")
def reference(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """An uninterrupted run of the settings the kill tests use."""
    return uninterrupted(tmp_path_factory.mktemp("reference"), FRAMES)


@pytest.mark.expensive
@pytest.mark.parametrize("attempt", [0, 1])
def test_a_run_killed_at_a_random_moment_resumes_to_the_same_curve(tmp_path, reference, attempt, request):
    seed = kill_seed(request.node.nodeid)
    r = trial(tmp_path, reference, FRAMES, np.random.default_rng(seed))
    replay = f"{KILL_SEED_VAR}={seed}, killed {r['kill_delay_s']} s after log row {r['killed_at_row']}: {r}"
    assert r["killed_rc"] == -signal.SIGKILL, replay
    assert r["resume_rc"] == 0, f"{r['resume_error']} ({replay})"
    assert r["frames"] == FRAMES, replay
    assert r["rows_continuous"], replay  # one row per rollout: none doubled, none missing
    assert r["same_curve"] and r["same_eval"], replay


@pytest.mark.expensive
def test_ctrl_c_writes_a_checkpoint_stops_and_says_how_to_resume(tmp_path, reference, request):
    (tmp_path / "small.yml").write_text(yaml.safe_dump(SMALL))
    run = tmp_path / "run"
    proc = kgrl_cli("train", *train_flags(FRAMES), "--out", "run", cwd=tmp_path)
    seed = kill_seed(request.node.nodeid)
    row, delay = stop_at_random_row(proc, run, signal.SIGINT, np.random.default_rng(seed), FRAMES // 256)
    replay = f"{KILL_SEED_VAR}={seed}, Ctrl-C {delay:.4f} s after log row {row}"
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, f"{replay}: {err}"
    assert "checkpoint written at frame" in err and "kgrl train --resume run" in err, f"{replay}: {err}"
    assert "Traceback" not in err, f"{replay}: {err}"
    frames = list_checkpoints(run)[-1].frames
    assert f"at frame {frames} of {FRAMES}" in err, f"{replay}: {err}"  # the checkpoint it wrote on the way out
    resumed = kgrl_cli("train", "--resume", "run", "--no-progress", cwd=tmp_path)
    _, err = resumed.communicate(timeout=300)
    assert resumed.returncode == 0, f"{replay}: {err}"
    pd.testing.assert_frame_equal(curve(run), curve(reference), check_exact=True, obj=f"curve ({replay})")


# --------------------------------------------------------------------------------------------------
# In-process: the same guarantees, cheaper to set up for each case
# --------------------------------------------------------------------------------------------------
def small_cfg(**overrides):
    cfg = resolve_config(
        ENV,
        overrides={"n_envs": 4, "timesteps": 2048, "checkpoint_freq": 512, "eval_episodes": 4, **overrides},
    )
    cfg.algorithm.algo_kwargs.update(n_steps=64)
    return cfg


def cut_after(run: Path, frames: int) -> None:
    """Make ``run`` look killed after its checkpoint at ``frames`` (the log keeps its later rows)."""
    for name in ("model.zip", "train.json", "eval.json"):
        (run / name).unlink(missing_ok=True)
    for c in list_checkpoints(run):
        if c.frames > frames:
            shutil.rmtree(c.path)


@pytest.mark.expensive
def test_resume_from_each_checkpoint_gives_the_uninterrupted_curve(tmp_path):
    a, _ = train(small_cfg(keep_checkpoints=10), tmp_path / "a", progress_bar=False)
    frames = [c.frames for c in list_checkpoints(a)]
    # the shared-memory vec env trains the same run (on one thread: by default its update takes two), and its
    # checkpoints keep the envs' states too
    shm_cfg = small_cfg(keep_checkpoints=10, vec_env="shm", train_threads=1)
    shm, _ = train(shm_cfg, tmp_path / "shm", progress_bar=False)
    pd.testing.assert_frame_equal(curve(shm), curve(a), check_exact=True, obj="vec_env shm")
    shutil.copytree(shm, tmp_path / "shm-resumed")
    cut_after(tmp_path / "shm-resumed", 1024)
    assert list_checkpoints(tmp_path / "shm-resumed")[-1].manifest["env_state"]
    resume(tmp_path / "shm-resumed", progress_bar=False)
    pd.testing.assert_frame_equal(curve(tmp_path / "shm-resumed"), curve(a), check_exact=True, obj="shm resumed")
    assert frames == [0, 512, 1024, 1536]  # the start, then every 512 frames (at rollout starts)
    for f in (0, 1024):
        b = tmp_path / f"b{f}"
        shutil.copytree(a, b)
        cut_after(b, f)
        resume(b, progress_bar=False)
        pd.testing.assert_frame_equal(curve(b), curve(a), check_exact=True, obj=f"resumed from frame {f}")
        for (name, p), q in zip(
            kgrl.load(a / "model.zip").policy.state_dict().items(),
            kgrl.load(b / "model.zip").policy.state_dict().values(),
        ):
            assert th.equal(p, q), name


@pytest.mark.expensive
def test_a_double_buffered_run_resumes_to_its_own_curve(tmp_path):
    """vec_env shm_pipelined: the checkpoint is written between rollouts, when no slice is stepping, and the
    copy of the vec env it holds is pipelined too."""
    a, _ = train(small_cfg(keep_checkpoints=10, vec_env="shm_pipelined"), tmp_path / "a", progress_bar=False)
    b = tmp_path / "b"
    shutil.copytree(a, b)
    cut_after(b, 1024)
    resume(b, progress_bar=False)
    pd.testing.assert_frame_equal(curve(b), curve(a), check_exact=True)


@pytest.mark.expensive
def test_a_jsrl_run_resumes_to_the_same_curve_stage_and_guide_steps(tmp_path):
    """The curriculum's stage, its episodes' returns and each env's guide (its step count and draws) come back."""
    cfg = small_cfg(method="jsrl", knowledge=["go_to_goal"], keep_checkpoints=10)
    cfg.algorithm.algo_kwargs.update(window=4)  # a stage moves on within this short run
    a, result_a = train(cfg, tmp_path / "a", progress_bar=False)
    assert pd.read_csv(a / "progress.csv")["jsrl/stage"].iloc[-1] > 0
    for f in (512, 1024):
        b = tmp_path / f"b{f}"
        shutil.copytree(a, b)
        cut_after(b, f)
        _, result_b = resume(b, progress_bar=False)
        pd.testing.assert_frame_equal(curve(b), curve(a), check_exact=True, obj=f"resumed from frame {f}")
        one, two = kgrl.load(a / "model.zip"), kgrl.load(b / "model.zip")
        assert (one.jsrl_stage, one.jsrl_best) == (two.jsrl_stage, two.jsrl_best)
        assert one.jsrl_stage_returns == two.jsrl_stage_returns
        assert result_a.returns == result_b.returns


def test_a_stop_signal_held_outside_training_stops_the_next_one_at_its_first_checkpoint(tmp_path, monkeypatch):
    """A sweep's worker defers SIGTERM (and Ctrl-C) outside training: one that comes while it sets up a run
    does not kill it; the run writes its first checkpoint and stops there, resumable."""
    monkeypatch.setattr(runner, "_held_stop", [])
    previous = {s: signal.getsignal(s) for s in runner.STOP_SIGNALS}
    try:
        runner.defer_stop_signals()
        signal.raise_signal(signal.SIGTERM)  # would end this process without the deferral
        assert runner.stop_held() == "SIGTERM"
        with pytest.raises(TrainingInterrupted, match="checkpoint written at frame 0 of 2048"):
            train(small_cfg(), tmp_path / "run", progress_bar=False)
        assert signal.getsignal(signal.SIGTERM) is not signal.SIG_DFL  # training put the deferral back
    finally:
        for s, h in previous.items():
            signal.signal(s, h)
    assert [c.frames for c in list_checkpoints(tmp_path / "run")] == [0]
    monkeypatch.setattr(runner, "_held_stop", [])
    resume(tmp_path / "run", progress_bar=False)
    assert json.loads((tmp_path / "run" / "train.json").read_text())["resumed_from"] is not None


def test_a_first_stop_signal_asks_and_a_second_does_its_default_whatever_handler_was_there():
    """The one handler that a run and a sweep stop through: inside a worker that holds signals, the second
    Ctrl-C must still stop now, and the holder comes back on leaving."""
    asked: list[str] = []

    def holder(signum, frame):  # as a sweep's worker between trainings
        raise AssertionError("the held signal's handler must not run inside")

    previous = signal.signal(signal.SIGINT, holder)
    try:
        with runner.stop_signals_ask(asked.append):
            signal.raise_signal(signal.SIGINT)
            assert asked == ["Ctrl-C"]
            with pytest.raises(KeyboardInterrupt):
                signal.raise_signal(signal.SIGINT)
        assert asked == ["Ctrl-C"] and signal.getsignal(signal.SIGINT) is holder
    finally:
        signal.signal(signal.SIGINT, previous)


def test_a_paper_profile_run_resumes_to_the_same_curve_with_torch_acs_update(tmp_path):
    a, _ = train(small_cfg(profile="paper"), tmp_path / "a", progress_bar=False)
    b = tmp_path / "b"
    shutil.copytree(a, b)
    cut_after(b, 1024)
    resume(b, progress_bar=False)
    pd.testing.assert_frame_equal(curve(b), curve(a), check_exact=True, obj="paper profile resumed")
    model = kgrl.load(b / "model.zip")
    assert (model.value_loss, model.init, model.bootstrap_truncated, model.normalize_advantage) == (
        "torch_ac",
        "rl_starter",
        False,
        False,
    )


@pytest.mark.expensive
def test_same_seed_same_curve_for_ppo_kgrl_and_sac_kgrl(tmp_path):
    # Rows: PPO one per rollout of 4 x 64 frames; SAC (one env) every 4 episodes of FetchReach's 50 steps.
    rows = {"ppo": [256, 512, 768, 1024], "sac": [200, 400]}
    for algo, cfg in (("ppo", small_cfg(timesteps=1024)), ("sac", None)):
        if cfg is None:
            cfg = resolve_config(
                "FetchReach-v4", "sac", overrides={"timesteps": 500, "eval_episodes": 2, "checkpoint_freq": 0}
            )
            cfg.algorithm.algo_kwargs.update(learning_starts=100, batch_size=32, buffer_size=2_000)
        one, _ = train(cfg, tmp_path / f"{algo}1", progress_bar=False)
        two, _ = train(cfg, tmp_path / f"{algo}2", progress_bar=False)
        assert pd.read_csv(one / "progress.csv")["time/total_timesteps"].tolist() == rows[algo]  # not two empty logs
        pd.testing.assert_frame_equal(curve(one), curve(two), check_exact=True, obj=algo)


@pytest.mark.expensive
def test_a_checkpoint_killed_while_being_written_is_skipped(tmp_path):
    a, _ = train(small_cfg(), tmp_path / "a", progress_bar=False)
    cut_after(a, 1024)
    root = a / "checkpoints"
    # A write killed before its rename leaves a temporary directory; one killed before the manifest,
    # a directory without it. Neither is a checkpoint.
    (root / ".tmp-ckpt-000000001536-999999").mkdir()
    (root / ".tmp-ckpt-000000001536-999999" / "model.zip").write_bytes(b"partial")
    (root / "ckpt-000000001536").mkdir()
    assert [c.frames for c in list_checkpoints(a)] == [512, 1024]
    _, result = resume(a, progress_bar=False)
    assert json.loads((a / "train.json").read_text())["resumed_from"] == 1024
    assert not (root / ".tmp-ckpt-000000001536-999999").exists()  # cleaned up by the next checkpoint
    assert len(result.returns) == 4


@pytest.mark.expensive
def test_a_corrupt_latest_checkpoint_falls_back_to_the_one_before(tmp_path):
    a, _ = train(small_cfg(), tmp_path / "a", progress_bar=False)
    cut_after(a, 1536)
    (list_checkpoints(a)[-1].path / "model.zip").write_bytes(b"not a zip")
    with pytest.warns(UserWarning, match=r"checkpoint at frame 1536 cannot be read .*corrupt.*moved to"):
        resume(a, progress_bar=False)
    assert json.loads((a / "train.json").read_text())["resumed_from"] == 1024
    # The unreadable one is kept aside, and the resumed run wrote a good checkpoint at its frame.
    assert len(list((a / "checkpoints").glob(".unreadable-ckpt-000000001536-*"))) == 1
    assert [c.frames for c in list_checkpoints(a)] == [512, 1024, 1536]
    kgrl.load(list_checkpoints(a)[-1].path / "model.zip")


def _flaky(kind: str):
    """Knowledge that turns bad after 300 calls (about frame 1100): NaN, a wrong shape, or an exception."""
    from kgrl.knowledge.minigrid import go_to_goal

    calls = {"n": 0, "fixed": False}

    def fn(obs):
        calls["n"] += 1
        out = go_to_goal.fn(obs).float()
        if calls["n"] <= 300 or calls["fixed"]:
            return out
        if kind == "nan":
            return out * float("nan")
        if kind == "shape":
            return out[:, :3]
        raise ZeroDivisionError("division by zero")

    return kgrl.register(kgrl.Knowledge("test_flaky", fn, kind="mask", n_actions=7)), calls


@pytest.mark.expensive
@pytest.mark.parametrize(
    ("kind", "message"),
    [("nan", "a mask value nan"), ("shape", "of shape"), ("raises", "raised ZeroDivisionError: division by zero")],
)
def test_a_knowledge_that_fails_mid_training_stops_with_a_checkpoint_to_resume_from(tmp_path, kind, message):
    _, calls = _flaky(kind)
    cfg = small_cfg(knowledge=["test_flaky"])
    with pytest.raises(TrainingStopped) as e:
        train(cfg, tmp_path / "run", progress_bar=False)
    text = str(e.value)
    assert "knowledge 'test_flaky'" in text and message in text and "\n" not in text
    assert "training stopped at frame" in text and "kgrl train --resume" in text
    frames = list_checkpoints(tmp_path / "run")[-1].frames
    assert f"from the checkpoint at frame {frames}" in text
    calls["fixed"] = True  # the user fixes the function
    _, result = resume(tmp_path / "run", progress_bar=False)
    assert json.loads((tmp_path / "run" / "train.json").read_text())["timesteps"] == 2048
    assert len(result.returns) == 4


@pytest.mark.expensive
def test_a_full_disk_while_checkpointing_says_so_and_keeps_the_earlier_checkpoints(tmp_path, monkeypatch):
    import errno

    real = ckpts.rng_state
    count = {"n": 0}

    def failing(model=None):
        count["n"] += 1
        if count["n"] == 3:
            raise OSError(errno.ENOSPC, "No space left on device")
        return real(model)

    monkeypatch.setattr(ckpts, "rng_state", failing)
    with pytest.raises(CheckpointError) as e:
        train(small_cfg(), tmp_path / "run", progress_bar=False)
    text = str(e.value)
    assert "no space left on the device" in text and "the last good checkpoint is at frame 512" in text
    assert "kgrl train --resume" in text
    assert [c.frames for c in list_checkpoints(tmp_path / "run")] == [0, 512]
    assert not list((tmp_path / "run" / "checkpoints").glob(".tmp-*"))  # the partial one is gone
    monkeypatch.setattr(ckpts, "rng_state", real)
    resume(tmp_path / "run", progress_bar=False)
    assert (tmp_path / "run" / "model.zip").is_file()


def test_run_directory_errors_are_one_line_and_leave_the_run_as_it_was(tmp_path, capsys):
    run = tmp_path / "run"
    train(small_cfg(timesteps=512), run, progress_bar=False)
    before = sorted(p.name for p in run.iterdir())
    checks = [
        (["train", "--resume", str(run)], "has finished"),
        (["train", "--resume", str(run), "--seed", "3"], "leave out --seed"),
        (["train", "--resume", str(tmp_path / "nope")], "does not exist"),
    ]
    for argv, message in checks:
        assert main(argv) == 2
        err = capsys.readouterr().err
        assert message in err and err.count("\n") == 1, err
    # A run directory from an incompatible kgrl: eval, explain and resume say which version wrote it.
    info = json.loads((run / "kgrl.json").read_text())
    assert info["kgrl_version"] == kgrl.__version__
    (run / "kgrl.json").write_text(json.dumps({"kgrl_version": "9.0.0", "run_format": 99}))
    for argv in (["eval", str(run)], ["explain", str(run)], ["train", "--resume", str(run)]):
        assert main(argv) == 2
        err = capsys.readouterr().err
        assert "written by kgrl 9.0.0 (run format 99)" in err and "pip install kgrl==9.0.0" in err
    (run / "kgrl.json").write_text(json.dumps(info))
    assert sorted(p.name for p in run.iterdir()) == before
    assert main(["eval", str(run)]) == 0  # and it still works


@pytest.mark.expensive
def test_an_unfinished_run_is_not_started_over_by_accident(tmp_path):
    a, _ = train(small_cfg(), tmp_path / "a", progress_bar=False)
    cut_after(a, 1024)
    with pytest.raises(RunDirError, match=r"unfinished run \(checkpoint at frame 1024\).*--resume"):
        train(small_cfg(), a, progress_bar=False)
    train(small_cfg(), a, progress_bar=False, overwrite=True)  # --overwrite starts again
    assert [c.frames for c in list_checkpoints(a)] == [512, 1024, 1536]  # the newest 3 of this run
    assert json.loads((a / "train.json").read_text())["resumed_from"] is None


@pytest.mark.expensive
@pytest.mark.filterwarnings("ignore:Using a non-tuple sequence")
def test_knowledge_that_cannot_read_the_env_fails_before_anything_is_written(tmp_path):
    from kgrl.errors import ObservationSpaceError

    def needs_image(obs):  # written for dict observations with an image
        return (obs["image"][:, 0, 0, 0] > 0).float().unsqueeze(1).repeat(1, 2)

    kgrl.register(kgrl.Knowledge("test_needs_image", needs_image, kind="mask", n_actions=2))
    cfg = resolve_config("CartPole-v1", overrides={"knowledge": ["test_needs_image"], "timesteps": 256})
    with pytest.raises(ObservationSpaceError, match=r"cannot act on CartPole-v1, whose observations are \(4,\)"):
        train(cfg, tmp_path / "run", progress_bar=False)
    assert not (tmp_path / "run").exists()


def test_truncated_and_foreign_model_files_get_one_line(tmp_path, capsys):
    import zipfile

    run = tmp_path / "run"
    train(small_cfg(timesteps=512), run, progress_bar=False)
    good = (run / "model.zip").read_bytes()
    (run / "model.zip").write_bytes(good[: len(good) // 2])  # truncated
    assert main(["eval", str(run)]) == 2
    err = capsys.readouterr().err
    assert "model.zip" in err and "retrain or restore it" in err and err.count("\n") == 1
    with zipfile.ZipFile(run / "model.zip", "w") as z:  # a zip, but not an SB3 model
        z.writestr("readme.txt", "hello")
    assert main(["eval", str(run)]) == 2
    err = capsys.readouterr().err
    assert "holds no SB3 model data (truncated, or not an SB3 model)" in err and err.count("\n") == 1
    (run / "model.zip").write_bytes(good)
    assert main(["eval", str(run)]) == 0


def sac_resumed_from(cfg, tmp_path: Path, cuts: tuple[int, ...]):
    """Train ``cfg``; for each frame count of ``cuts``, a copy cut back to its checkpoint there and resumed.
    Yields ``(uninterrupted model, resumed model)`` after checking that the two have the same weights
    and the same final evaluation."""
    a, result_a = train(cfg, tmp_path / "a", progress_bar=False)
    for frames in cuts:
        b = tmp_path / f"b{frames}"
        shutil.copytree(a, b)
        cut_after(b, frames)
        _, result_b = resume(b, progress_bar=False)
        one, two = kgrl.load(a / "model.zip", "sac"), kgrl.load(b / "model.zip", "sac")
        for (name, p), q in zip(one.policy.state_dict().items(), two.policy.state_dict().values()):
            assert th.equal(p, q), f"{name}, resumed from frame {frames}"
        assert result_a.returns == result_b.returns, f"resumed from frame {frames}"
        yield one, two


@pytest.mark.expensive
@pytest.mark.parametrize("handover", [0.0, 0.4])
def test_sac_kgrl_with_inner_sac_resumes_exactly(tmp_path, handover):
    """Replay buffer, inner temperature and its optimizer, env and random states all come back; with the
    handover on, also each env's kind of episode, its return so far and the handover's own random state
    (seed 0: frames 200-400 measure the knowledge greedily, so the checkpoint at 300 is inside one; the
    inner policy's measurement starts at 400)."""

    def damp(obs):  # Pendulum: torque against the angular velocity
        mean = (-0.8 * obs[:, 2:3]).clamp(-1.9, 1.9)
        return mean, th.full_like(mean, -1.0)

    kgrl.register(kgrl.Knowledge("test_damp", damp, kind="gaussian", action_dim=1))
    cfg = resolve_config(
        "Pendulum-v1",
        "sac",
        overrides={
            "knowledge": ["test_damp"],
            "inner_sac": True,
            "handover": handover,
            "timesteps": 500,
            "checkpoint_freq": 100,  # 200: inside the warm-up, whose random actions come from the action space
            "keep_checkpoints": 10,
            "eval_episodes": 2,
        },
    )
    cfg.algorithm.algo_kwargs.update(learning_starts=250, batch_size=32, buffer_size=1_000)
    cfg.head.policy_kwargs.update(net_arch=[32, 32], key_query_arch=[16])
    for one, two in sac_resumed_from(cfg, tmp_path, (200, 300)):
        assert type(two).__name__ == "InnerPolicySAC"
        assert th.equal(one.inner_log_ent_coef, two.inner_log_ent_coef)
        assert th.equal(one.log_ent_coef, two.log_ent_coef)
        assert one.handover_episodes == two.handover_episodes == handover
        assert one.shared_temperature and two.shared_temperature  # the SAC preset's: SAC's is the inner one
        assert one._handover_returns == two._handover_returns


@pytest.mark.expensive
def test_residual_sac_resumes_exactly(tmp_path):
    """A residual SAC run killed after a checkpoint (inside the warm-up, and after it) ends as the one not killed."""
    cfg = resolve_config(
        "Pendulum-v1",
        "sac",
        overrides={
            "method": "residual",
            "knowledge": ["pendulum_swing_up"],
            "timesteps": 400,
            "checkpoint_freq": 100,
            "keep_checkpoints": 10,
            "eval_episodes": 2,
        },
    )
    cfg.algorithm.algo_kwargs.update(learning_starts=150, batch_size=32, buffer_size=1_000)
    cfg.head.policy_kwargs.update(net_arch=[32, 32])
    for _ in sac_resumed_from(cfg, tmp_path, (100, 200)):
        pass  # the weights and the evaluation: sac_resumed_from checks them


@pytest.mark.expensive
@pytest.mark.parametrize("switching", ["curriculum", "random"])
def test_a_jsrl_sac_run_resumes_exactly_with_each_envs_guide_steps_left(tmp_path, switching):
    """JSRL on SAC: the guide's steps left in each env's episode, its draws and the curriculum come back
    (Pendulum's episodes last 200 steps, the guide's horizon too, then 100 from the curriculum's second stage:
    the cuts at frames 100 and 300 fall inside a prefix)."""
    cfg = resolve_config(
        "Pendulum-v1",
        "sac",
        overrides={
            "method": "jsrl",
            "knowledge": ["pendulum_swing_up"],
            "n_envs": 2,
            "timesteps": 600,
            "checkpoint_freq": 100,
            "keep_checkpoints": 10,
            "eval_episodes": 2,
        },
    )
    cfg.algorithm.algo_kwargs.update(
        learning_starts=100, batch_size=32, buffer_size=1_000, switching=switching, window=1, stages=2
    )
    cfg.head.policy_kwargs.update(net_arch=[32, 32])
    for one, two in sac_resumed_from(cfg, tmp_path, (100, 300)):
        assert type(two).__name__ == "JSRLSAC" and two.guide_horizon == 200  # Pendulum's whole episode
        assert (one.jsrl_stage, one.guide_steps) == (two.jsrl_stage, two.guide_steps)
        assert (one._prefix_left == two._prefix_left).all()
        assert one.guide_steps > 0 and (switching == "random" or one.jsrl_stage > 0)


@pytest.mark.expensive
def test_residual_ppo_resumes_exactly(tmp_path):
    """Residual PPO on Pendulum, killed after its checkpoint at frame 256, ends as the run not killed."""
    cfg = resolve_config(
        "Pendulum-v1",
        "ppo",
        overrides={
            "method": "residual",
            "knowledge": ["pendulum_swing_up"],
            "n_envs": 2,
            "timesteps": 512,
            "checkpoint_freq": 128,
            "keep_checkpoints": 10,
            "eval_episodes": 2,
        },
    )
    cfg.algorithm.algo_kwargs.update(n_steps=64, batch_size=64, n_epochs=2)
    a, result_a = train(cfg, tmp_path / "a", progress_bar=False)
    b = tmp_path / "b"
    shutil.copytree(a, b)
    cut_after(b, 256)
    _, result_b = resume(b, progress_bar=False)
    pd.testing.assert_frame_equal(curve(b), curve(a), check_exact=True)
    one, two = kgrl.load(a / "model.zip"), kgrl.load(b / "model.zip")
    assert type(two.policy).__name__ == "ResidualActorCriticPolicy"
    for (name, p), q in zip(one.policy.state_dict().items(), two.policy.state_dict().values()):
        assert th.equal(p, q), name
    assert result_a.returns == result_b.returns


class _LockedCartPole(CartPoleEnv):
    """An env that cannot be pickled (it holds a lock)."""

    def __init__(self, **kwargs):
        import threading

        super().__init__(**kwargs)
        self.lock = threading.Lock()


@pytest.mark.expensive
def test_an_env_that_cannot_be_pickled_still_checkpoints_and_resumes(tmp_path):
    import gymnasium as gym

    gym.register("KgrlLockedCartPole-v0", entry_point=_LockedCartPole, max_episode_steps=200)
    cfg = resolve_config(
        "KgrlLockedCartPole-v0", overrides={"method": "rl", "n_envs": 2, "timesteps": 1024, "checkpoint_freq": 256}
    )
    cfg.algorithm.algo_kwargs.update(n_steps=64, batch_size=128)
    run, _ = train(cfg, tmp_path / "run", progress_bar=False)
    found = list_checkpoints(run)
    assert found and not any(c.manifest["env_state"] for c in found)  # no env.pkl: fresh episodes on resume
    cut_after(run, found[-1].frames)
    resume(run, progress_bar=False)
    assert json.loads((run / "train.json").read_text())["timesteps"] == 1024
