"""`kgrl reproduce` and `kgrl report`: experiments as data, a sweep that skips, resumes and reports
failures, on a process pool and on a local Ray; and the evaluation during training they read."""

from __future__ import annotations

import glob
import json
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch as th

from kgrl.callbacks import read_curve
from kgrl.errors import ConfigError
from kgrl.experiments.checkpoints import list_checkpoints
from kgrl.experiments.config import resolve_config
from kgrl.experiments.run_dir import RunDir
from kgrl.experiments.runner import resume, train
from kgrl.knowledge.resolve import resolve
from kgrl.reproduce.report import bootstrap_band, write_reports
from kgrl.reproduce.spec import EXPERIMENTS, expand, load_experiment
from kgrl.reproduce.sweep import record_sweep, run_sweep, sweep_eval_stem, task_config
from tests.helpers import user_knowledge_env

TINY = Path(__file__).parents[1] / "data" / "tiny_experiment.yml"
SMALL = {"n_envs": 2, "eval_episodes": 3, "algo_kwargs": {"n_steps": 64, "batch_size": 64, "n_epochs": 1}}


def _sweep(tmp_path: Path, **kwargs):
    exp = load_experiment(str(TINY))
    tasks = expand(exp, tmp_path)
    outcomes = run_sweep(tasks, workers=2, progress=False, log=lambda _: None, **kwargs)
    record_sweep(tmp_path, exp, tasks, outcomes, 1.0, 1, "pytest")
    return tasks, {o.task.cell_id: o for o in outcomes}


# ------------------------------------------------------------------------------------ experiments


@pytest.mark.parametrize("name", EXPERIMENTS)
def test_every_paper_experiment_loads_and_expands(name: str, tmp_path: Path) -> None:
    exp = load_experiment(name)
    tasks = expand(exp, tmp_path, seeds=2, budget_scale=0.1)
    assert len(tasks) == 2 * len(exp.cells)
    assert len({t.run_dir for t in tasks}) == len(tasks)
    for t in tasks:
        assert t.overrides["method"] in ("kgrl", "rl", "bc", "rl+bc")
        if t.overrides["method"] == "bc":
            assert t.overrides["timesteps"] == 0
        else:
            assert t.overrides["timesteps"] > 0


@pytest.mark.parametrize("path", sorted((Path(__file__).parents[2] / "benchmarks" / "experiments").glob("*.yml")))
def test_every_benchmark_experiment_file_loads_and_its_cells_resolve(path: Path, tmp_path: Path) -> None:
    exp = load_experiment(str(path))
    for t in expand(exp, tmp_path, seeds=1):
        cfg = task_config(t)  # what the sweep trains it with: a bad key or value stops here
        assert cfg.timesteps == t.overrides["timesteps"] > 0
        assert [k.name for k in resolve(cfg.knowledge)] == list(cfg.knowledge)  # every name is registered


def test_the_papers_cells_and_values() -> None:
    table1 = load_experiment("table1")
    paper = {row["name"]: row["paper"] for row in table1.report["tables"][0]["rows"]}
    assert paper["PPO-KGRL"] == ["0.94 (0.77)", "0.88 (0.55)", "0.90 (0.55)", "0.54 (0)", "0.85 (0)"]
    fig3 = load_experiment("fig3")
    envs = {c.env for c in fig3.cells}
    assert {e.removeprefix("MiniGrid-") for e in envs} == {
        "Empty-5x5-v0", "Empty-Random-5x5-v0", "Empty-16x16-v0", "Unlock-v0", "DoorKey-5x5-v0", "DoorKey-8x8-v0"
    }  # fmt: skip
    for env in envs:
        assert {c.method for c in fig3.cells if c.env == env} == {"bc", "rl", "rl+bc", "kgrl"}
    table3 = load_experiment("table3")
    assert [r["paper"] for r in table3.report["tables"][0]["rows"]][1] == ["0.61", "0.99", "0.99", "0.98"]


def test_budget_scale_scales_budgets_snapshots_and_schedules(tmp_path: Path) -> None:
    exp = load_experiment("table3")
    full = {t.cell_id: t for t in expand(exp, tmp_path, seeds=1)}
    tenth = {t.cell_id: t for t in expand(exp, tmp_path, seeds=1, budget_scale=0.1)}
    assert full["pnp-sac"].overrides["timesteps"] == 1_000_000
    assert tenth["pnp-sac"].overrides["timesteps"] == 100_000
    assert tenth["pnp-sac"].snapshots == [10_000, 20_000]
    assert [e["snapshot"] for e in tenth["pnp-sac"].evals] == [10_000, 20_000, None]
    assert tenth["pnp-sac"].overrides["eval_every"] == 5_000  # 20 evaluations either way
    # Below scale 1 the PickAndPlace cells take the smaller nets; at scale 1, the paper's.
    assert tenth["pnp-sac"].overrides["policy_kwargs"]["net_arch"] == [256, 256, 256]
    assert "policy_kwargs" not in full["pnp-sac"].overrides
    assert full["pnp-sac"].run_dir != tenth["pnp-sac"].run_dir


def test_experiments_share_the_cells_they_both_define(tmp_path: Path) -> None:
    dirs = {
        name: {t.cell_id: t.run_dir for t in expand(load_experiment(name), tmp_path, seeds=1)}
        for name in ("fig6", "table2", "table3")
    }
    assert dirs["fig6"]["pnp-kgrl-all"] == dirs["table2"]["pnp-kgrl-all"] == dirs["table3"]["pnp-kgrl-all"]
    assert dirs["fig6"]["reach-kgrl"] == dirs["table2"]["reach-kgrl"]
    assert dirs["fig6"]["pnp-sac"] == dirs["table3"]["pnp-sac"]


def test_only_selects_cells_and_the_cells_they_read(tmp_path: Path) -> None:
    tasks = expand(load_experiment("fig5"), tmp_path, seeds=2, only="reuse-unlock-kg3")
    assert sorted({t.cell_id for t in tasks}) == ["reuse-unlock-kg3", "unlock"]
    reuse = next(t for t in tasks if t.cell_id == "reuse-unlock-kg3" and t.seed == 1)
    assert reuse.deps == {"unlock": next(t.run_dir for t in tasks if t.cell_id == "unlock" and t.seed == 1)}
    by_env = expand(load_experiment("fig3"), tmp_path, seeds=1, only="DoorKey-5x5")
    assert {t.env for t in by_env} == {"MiniGrid-DoorKey-5x5-v0"} and len(by_env) == 4


def test_bad_experiments_are_refused_by_name(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match=r"unknown experiment 'fig9'.*fig3"):
        load_experiment("fig9")
    with pytest.raises(ConfigError, match="matches no cell"):
        expand(load_experiment("table1"), tmp_path, only="Nothing-Like-This")
    bad = tmp_path / "bad.yml"
    bad.write_text(TINY.read_text().replace('"tests.user_knowledge:lean_or_die"', '"@nowhere"'))
    with pytest.raises(ConfigError, match=r"'@nowhere'.*no cell has id 'nowhere'"):
        load_experiment(str(bad))
    bad.write_text(TINY.read_text().replace('"plain:short"', '"plain:long"'))
    with pytest.raises(ConfigError, match="eval 'long' of cell plain"):
        load_experiment(str(bad))
    bad.write_text(TINY.read_text().replace("timesteps: 512\n    config: *small\n    export", "stepz: 5\n    export"))
    with pytest.raises(ConfigError, match=r"unknown key.*stepz"):
        load_experiment(str(bad))


# ------------------------------------------------------------------------------------------ sweeps


@pytest.mark.expensive
def test_sweep_runs_resumes_a_killed_cell_skips_and_reports(tmp_path: Path, monkeypatch) -> None:
    marker = tmp_path / "killed"
    monkeypatch.setenv("KGRL_TEST_KILL_MARKER", str(marker))
    monkeypatch.setenv(
        "KGRL_TEST_KILL_AFTER",
        str(tmp_path / "runs" / "*" / "ppo-kgrl_*" / "s0" / "checkpoints" / "*" / "manifest.json"),
    )
    tasks, outcomes = _sweep(tmp_path)
    assert marker.is_file()  # the lean cell's worker was killed (SIGKILL) once in the middle of training...
    assert {c: o.status for c, o in outcomes.items()} == {"plain": "done", "lean": "done"}
    by_id = {t.cell_id: t for t in tasks}
    lean = Path(by_id["lean"].run_dir)
    info = json.loads((lean / "train.json").read_text())
    assert info["resumed_from"] is not None  # ...and went on from its checkpoint, to the frame count
    assert info["timesteps"] == 512
    assert RunDir(lean).export_file("lean_agent").is_file()
    plain = Path(by_id["plain"].run_dir)
    assert json.loads(RunDir(plain).eval_file(sweep_eval_stem("short")).read_text())["episodes"] == 2
    frames = [p["frames"] for p in read_curve(RunDir(plain).evaluations)]
    assert frames[0] == 0 and frames[-1] == 512 and frames == sorted(frames)

    mtimes = {t.cell_id: (Path(t.run_dir) / "model.zip").stat().st_mtime_ns for t in tasks}
    _, again = _sweep(tmp_path)
    assert {c: o.status for c, o in again.items()} == {"plain": "skipped", "lean": "skipped"}
    assert {t.cell_id: (Path(t.run_dir) / "model.zip").stat().st_mtime_ns for t in tasks} == mtimes

    written = write_reports(tmp_path)
    md = next(p for p in written if p.suffix == ".md").read_text()
    assert "| PPO | " in md and "| 9.9 |" in md and "| 8.8 |" in md  # the paper's column beside ours
    row = next(line for line in md.splitlines() if line.startswith("| PPO | "))
    plain_final = json.loads((plain / "eval.json").read_text())
    mean, low = plain_final["mean_return"], plain_final["min_return"]
    assert f"{mean:.2f} ({low:.2f} / {mean:.2f}) [1]" in row  # one seed: the lowest agent's mean is the mean
    assert "Frames to mean return 20" in md and "`pytest`" in md
    for suffix in ("_curves.png", "_sweep1.png"):
        png = next(p for p in written if p.name.endswith(suffix))
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 5_000
    short = json.loads(RunDir(plain).eval_file(sweep_eval_stem("short")).read_text())["mean_return"]
    assert f"| PPO [1] | {short:.2f} | {plain_final['mean_return']:.2f} |" in md  # the sweep's table


@pytest.mark.expensive
def test_a_failed_cell_is_reported_and_the_others_go_on(tmp_path: Path) -> None:
    text = TINY.read_text().replace("lean_or_die", "broken")
    text = text.replace("report:", "  - {id: reuse, env: CartPole-v1, timesteps: 128, knowledge: ['@lean']}\nreport:")
    exp_file = tmp_path / "broken.yml"
    exp_file.write_text(text)
    exp = load_experiment(str(exp_file))
    outcomes = {o.task.cell_id: o for o in run_sweep(expand(exp, tmp_path), workers=2, progress=False)}
    assert outcomes["plain"].status == "done"
    assert outcomes["lean"].status == "failed" and "broken on purpose" in outcomes["lean"].error
    assert outcomes["reuse"].status == "blocked"


@pytest.mark.expensive
def test_an_interrupted_cell_stops_the_sweep_where_it_can_go_on(tmp_path: Path, monkeypatch) -> None:
    marker = tmp_path / "interrupted"
    monkeypatch.setenv("KGRL_TEST_KILL_MARKER", str(marker))
    monkeypatch.setenv("KGRL_TEST_KILL_SIGNAL", "SIGINT")
    monkeypatch.setenv(
        "KGRL_TEST_KILL_AFTER",
        str(tmp_path / "runs" / "*" / "ppo-kgrl_*" / "s0" / "checkpoints" / "*" / "manifest.json"),
    )
    text = TINY.read_text().replace("report:", "  - {id: later, env: CartPole-v1, timesteps: 128}\nreport:")
    exp_file = tmp_path / "three.yml"
    exp_file.write_text(text)
    tasks = expand(load_experiment(str(exp_file)), tmp_path)
    order = [t.cell_id for t in tasks]
    assert order.index("lean") < order.index("later")
    outcomes = {o.task.cell_id: o for o in run_sweep(tasks, workers=1, progress=False)}
    assert marker.is_file()  # the lean cell's worker got a Ctrl-C in the middle of training
    assert outcomes["lean"].status == "interrupted" and "checkpoint written" in outcomes["lean"].error
    assert "later" not in outcomes  # no cell starts after it
    lean = Path(next(t.run_dir for t in tasks if t.cell_id == "lean"))
    assert list((lean / "checkpoints").glob("ckpt-*")) and not (lean / "train.json").exists()
    again = {o.task.cell_id: o.status for o in run_sweep(tasks, workers=1, progress=False)}
    assert again == {"plain": "skipped", "lean": "done", "later": "done"}
    assert json.loads((lean / "train.json").read_text())["resumed_from"] is not None

    # A run trained with another configuration than this kgrl gives its cell (a preset changed since) is
    # neither skipped as done nor trained on: it fails by name, and its files are left as they are.
    plain = Path(next(t.run_dir for t in tasks if t.cell_id == "plain"))
    saved = (plain / "config.yaml").read_text()
    assert "learning_rate: 0.001\n" in saved
    (plain / "config.yaml").write_text(saved.replace("learning_rate: 0.001\n", "learning_rate: 0.0003\n"))
    files = {p: p.stat().st_mtime_ns for p in plain.rglob("*")}
    third = {o.task.cell_id: o for o in run_sweep(tasks, workers=1, progress=False)}
    assert third["plain"].status == "failed" and "algo_kwargs" in third["plain"].error
    assert "0.0003" in third["plain"].error and str(plain) in third["plain"].error
    assert {c: o.status for c, o in third.items() if c != "plain"} == {"lean": "skipped", "later": "skipped"}
    assert {p: p.stat().st_mtime_ns for p in plain.rglob("*")} == files


@pytest.mark.expensive
def test_sigterm_stops_a_sweep_with_a_checkpoint_in_its_running_cell(tmp_path: Path) -> None:
    """`kill PID` of a `kgrl reproduce` (a scheduler's time limit, a stopped background job): the cell in
    training writes a checkpoint and stops, no other cell starts, and the same command goes on from there."""
    text = TINY.read_text().replace("tests.user_knowledge:lean_or_die", "tests.user_knowledge:lean_until_released")
    (tmp_path / "held.yml").write_text(
        text.replace("report:", "  - {id: later, env: CartPole-v1, timesteps: 128}\nreport:")
    )
    lean = tmp_path / "out" / "runs" / "cartpole" / "ppo-kgrl_*" / "s0"
    env = user_knowledge_env(
        PYTHONUNBUFFERED="1",  # its lines as it prints them
        KGRL_TEST_HOLD_AFTER=str(lean / "checkpoints" / "*" / "manifest.json"),  # held after its first one
        KGRL_TEST_RELEASE=str(tmp_path / "release"),
    )
    command = [
        sys.executable,
        "-m",
        "kgrl.cli",
        "reproduce",
        "held.yml",
        "--out",
        "out",
        "--workers",
        "1",
        "--no-progress",
    ]
    proc = subprocess.Popen(command, cwd=tmp_path, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 120
    # glob.glob, as the held knowledge reads the pattern: its `*` skips the `.tmp-` folder that a checkpoint is
    # written in before it is renamed into place (pathlib's glob would match it, and the SIGTERM would then
    # reach the run while it writes its first checkpoint, whose frame the stop's checkpoint then shares).
    while not glob.glob(str(lean / "checkpoints" / "*" / "manifest.json")):
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < deadline, "the held cell wrote no checkpoint in 2 minutes"
        time.sleep(0.05)
    # The record is on disk while the sweep runs, as a SIGKILL would leave it: its command, and the cell
    # that has finished.
    record = json.loads(next((tmp_path / "out" / "sweeps").glob("*.json")).read_text())
    assert [c["command"] for c in record["commands"]] == ["kgrl reproduce held.yml --out out --workers 1 --no-progress"]
    assert {r["cell_id"]: r["status"] for r in record["tasks"]} == {
        "plain": "done",
        "lean": "not run",
        "later": "not run",
    }
    proc.send_signal(signal.SIGTERM)
    assert proc.stdout is not None
    said = []  # the sweep's lines up to the one it prints on SIGTERM, or to its end if it never does
    while not said or (said[-1] and not said[-1].startswith("SIGTERM:")):
        said.append(proc.stdout.readline())
    assert said[-1].startswith("SIGTERM: each running cell writes a checkpoint"), said
    (tmp_path / "release").touch()
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    assert "SIGTERM: writing a checkpoint at the next rollout start" in err  # the worker got it, in training
    assert "interrupted: run the same command again" in err and "Traceback" not in err, err
    run = next(tmp_path.glob(str(lean.relative_to(tmp_path))))
    assert len(list_checkpoints(run)) == 2 and not (run / "train.json").exists()  # the first, and the stop's
    record = json.loads(next((tmp_path / "out" / "sweeps").glob("*.json")).read_text())
    assert {r["cell_id"]: r["status"] for r in record["tasks"]} == {
        "plain": "done",
        "lean": "interrupted",
        "later": "not run",
    }
    assert len(record["commands"]) == 1  # one sweep, one command, however often it rewrote its record

    again = subprocess.run(command, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300)
    assert again.returncode == 0, again.stderr
    assert json.loads((run / "train.json").read_text())["resumed_from"] is not None
    assert "done: held/later/s0" in again.stdout, again.stdout


@pytest.mark.expensive
def test_the_same_sweep_on_a_local_ray(tmp_path: Path) -> None:
    pytest.importorskip("ray")  # the test extra installs it
    import ray

    text = TINY.read_text().replace("tests.user_knowledge:lean_or_die", "tests.user_knowledge:lean")
    exp_file = tmp_path / "ray.yml"
    exp_file.write_text(text)
    exp = load_experiment(str(exp_file))
    try:
        outcomes = run_sweep(expand(exp, tmp_path), workers=2, use_ray=True, progress=False)
    finally:
        ray.shutdown()
    assert [o.status for o in outcomes] == ["done", "done"]
    assert all((Path(o.task.run_dir) / "train.json").is_file() for o in outcomes)
    assert RunDir(outcomes[1].task.run_dir).export_file("lean_agent").is_file()


# ------------------------------------------------------------------------------ evaluation curves


def _cfg(**over):
    return resolve_config(env="CartPole-v1", algo="ppo", overrides={"method": "rl", "timesteps": 384, **SMALL, **over})


@pytest.mark.expensive
def test_evaluation_during_training_changes_nothing_in_the_training(tmp_path: Path) -> None:
    train(_cfg(), tmp_path / "plain", progress_bar=False)
    train(_cfg(eval_every=128, eval_curve_episodes=2), tmp_path / "curve", progress_bar=False)
    from stable_baselines3 import PPO

    a = PPO.load(tmp_path / "plain" / "model.zip").policy.state_dict()
    b = PPO.load(tmp_path / "curve" / "model.zip").policy.state_dict()
    for k in a:
        assert th.equal(a[k], b[k]), k  # the evaluation's random draws are put back
    points = read_curve(RunDir(tmp_path / "curve").evaluations)
    assert [p["frames"] for p in points] == [0, 128, 256, 384]
    assert all(p["episodes"] == 2 and p["deterministic"] is True for p in points)
    assert not (RunDir(tmp_path / "plain").evaluations).exists()


@pytest.mark.expensive
def test_a_resumed_run_keeps_the_curve_up_to_its_checkpoint(tmp_path: Path) -> None:
    run = tmp_path / "run"
    cfg = _cfg(eval_every=128, eval_curve_episodes=2, checkpoint_freq=128, keep_checkpoints=10)
    train(cfg, run, progress_bar=False)
    whole = read_curve(RunDir(run).evaluations)
    # As if killed after frame 384 with the last checkpoint at 256: the points after it are redone.
    for name in ("model.zip", "train.json"):
        (run / name).unlink()
    for ckpt in (run / "checkpoints").iterdir():
        if int(ckpt.name.split("-")[-1]) > 256:
            shutil.rmtree(ckpt)
    with (RunDir(run).evaluations).open("a") as f:
        f.write('{"frames": 999, "mean_return": 0.0')  # a line cut short by the kill
    resume(run, progress_bar=False)
    again = read_curve(RunDir(run).evaluations)
    assert [p["frames"] for p in again] == [p["frames"] for p in whole]
    assert np.allclose([p["mean_return"] for p in again], [p["mean_return"] for p in whole])


def test_snapshots_are_saved_at_their_frames(tmp_path: Path) -> None:
    from kgrl.reproduce.sweep import Snapshots

    train(_cfg(), tmp_path / "run", progress_bar=False, callbacks=[Snapshots(tmp_path / "run", [100, 256])])
    assert RunDir(tmp_path / "run").snapshot(100).is_file() and RunDir(tmp_path / "run").snapshot(256).is_file()


def test_a_return_entry_gives_both_minima_over_episodes_and_over_agents() -> None:
    from kgrl.reproduce.report import table_entry

    class Two:  # a sweep of two seeds: one always 1, one with a 0 episode
        metric = "return"

        def evals(self, cell_id: str, key: str) -> list[dict]:
            return [{"returns": [1.0, 1.0, 1.0, 1.0]}, {"returns": [1.0, 0.0, 0.6, 0.6]}]

    text, n = table_entry(Two(), "cell:final", "return")
    # Mean 0.775 over the 8 episodes; lowest episode 0; the lower agent's mean 0.55.
    assert (text, n) == ("0.78 (0.00 / 0.55)", 2)


def test_a_report_of_a_running_sweep_tells_runs_still_training_from_finished_ones(tmp_path: Path) -> None:
    from kgrl.reproduce.report import Sweep, frames_to_threshold_md

    def run(seed: int, curve: list[float], final: float | None) -> dict:
        path = tmp_path / "runs" / f"s{seed}"
        path.mkdir(parents=True)
        points = [json.dumps({"frames": 100 * (i + 1), "mean_return": v}) for i, v in enumerate(curve)]
        (path / "evaluations.jsonl").write_text("\n".join(points) + "\n")
        if final is not None:
            (path / "eval.json").write_text(json.dumps({"mean_return": final, "returns": [final]}))
        return {"cell_id": "c", "seed": seed, "group": "Env", "label": "M", "run_dir": f"runs/s{seed}", "overrides": {}}

    def row(*tasks: dict) -> str:
        record = tmp_path / "sweeps" / "e_x1.json"
        record.parent.mkdir(exist_ok=True)
        record.write_text(json.dumps({"experiment": "e", "budget_scale": 1, "threshold": 0.9, "tasks": list(tasks)}))
        return next(line for line in frames_to_threshold_md(Sweep(tmp_path, record)) if line.startswith("| Env |"))

    finished_short = run(0, [0.1, 0.5], final=0.6)  # finished below the threshold: never
    training_short = run(1, [0.2], final=None)  # still training, below it so far: undecided
    training_past = run(2, [0.3, 0.95], final=None)  # still training, past it at 200 frames: that counts
    assert row(finished_short, training_short, training_past) == "| Env | M | 200 | 1/3 | never, —, 200 | 0.60 |"
    assert row(finished_short, training_short) == "| Env | M | — | 0/2 | never, — | 0.60 |"  # not decided yet
    assert row(finished_short) == "| Env | M | never | 0/1 | never | 0.60 |"
    assert "The paper publishes" not in "\n".join(
        frames_to_threshold_md(Sweep(tmp_path, tmp_path / "sweeps" / "e_x1.json"))
    )
    paper = tmp_path / "sweeps" / "fig3_x1.json"  # the paper's own experiment: its curves have no paper numbers
    paper.write_text(json.dumps({"experiment": "fig3", "budget_scale": 1, "tasks": [finished_short]}))
    assert "The paper publishes these curves as figures only" in "\n".join(
        frames_to_threshold_md(Sweep(tmp_path, paper))
    )

    # The header counts a run finished since its sweep recorded it as interrupted, and names no stop for it.
    from kgrl.reproduce.report import header_md

    stopped = {**training_short, "status": "interrupted", "error": "TrainingInterrupted: checkpoint written"}
    record = tmp_path / "sweeps" / "e_x1.json"
    record.write_text(json.dumps({"experiment": "e", "title": "E", "budget_scale": 1, "tasks": [stopped]}))
    assert "1 tasks, 0 finished" in "\n".join(header_md(Sweep(tmp_path, record)))
    assert "interrupted: c seed 1" in "\n".join(header_md(Sweep(tmp_path, record)))
    (tmp_path / "runs" / "s1" / "model.zip").touch()
    (tmp_path / "runs" / "s1" / "train.json").write_text("{}")
    header = "\n".join(header_md(Sweep(tmp_path, record)))
    assert "1 tasks, 1 finished" in header and "interrupted" not in header


def test_a_report_of_a_running_sweep_draws_each_panel_to_its_budget(tmp_path: Path, monkeypatch) -> None:
    import matplotlib.pyplot as plt

    from kgrl.reproduce.report import Sweep, plot_curves

    path = tmp_path / "runs" / "s0"
    path.mkdir(parents=True)
    (path / "evaluations.jsonl").write_text(json.dumps({"frames": 0, "mean_return": 0.1}) + "\n")  # just started
    task = {"cell_id": "c", "seed": 0, "group": "Env", "label": "M", "run_dir": "runs/s0"}
    task["overrides"] = {"timesteps": 5000}
    record = tmp_path / "sweeps" / "e_x1.json"
    record.parent.mkdir()
    record.write_text(json.dumps({"experiment": "e", "title": "E", "budget_scale": 1, "tasks": [task]}))
    figures = []
    monkeypatch.setattr(plt, "close", figures.append)
    assert plot_curves(Sweep(tmp_path, record), tmp_path / "curves.png") == tmp_path / "curves.png"
    assert figures[0].axes[0].get_xlim() == (0, 5000)
    monkeypatch.undo()
    plt.close(figures[0])


def test_bootstrap_band_holds_the_mean() -> None:
    rng = np.random.default_rng(0)
    values = rng.random((5, 7))
    low, high = bootstrap_band(values)
    mean = values.mean(axis=0)
    assert np.all(low <= mean) and np.all(mean <= high) and np.all(high - low > 0)
    assert bootstrap_band(values[:1]) is None
    same = bootstrap_band(np.ones((3, 4)))
    assert np.all(same[0] == 1) and np.all(same[1] == 1)


def test_a_method_has_one_colour_in_every_panel_of_a_figure() -> None:
    from kgrl.reproduce.report import label_colors

    # Unlock has no BC cell here, DoorKey-5x5 has: PPO must not take BC's colour in one panel and not the other.
    cells = {"Unlock": {"PPO": [], "PPO-KGRL (KG1)": []}, "DoorKey-5x5": {"BC": [], "PPO": [], "PPO-KGRL (KG1)": []}}
    colors = label_colors(cells)
    assert set(colors) == {"BC", "PPO", "PPO-KGRL (KG1)"}
    assert len(set(colors.values())) == 3  # a colour each


def test_cli_lists_cells_and_names_bad_input(tmp_path: Path, capsys) -> None:
    from kgrl.cli import main

    assert main(["reproduce", str(TINY), "--list", "--out", str(tmp_path)]) == 0
    listed = capsys.readouterr().out
    assert "tiny_experiment/plain/s0" in listed and "512 frames" in listed and str(tmp_path) in listed
    assert main(["reproduce", "fig9"]) == 2
    assert "unknown experiment 'fig9'" in capsys.readouterr().err
    assert main(["reproduce", "table1", "--only", "Nothing-Like-This", "--list"]) == 2
    assert main(["reproduce", "table1", "--budget-scale", "0", "--list"]) == 2
    assert "--budget-scale must be > 0" in capsys.readouterr().err
    assert main(["report", str(tmp_path)]) == 2
    assert "holds no sweep records" in capsys.readouterr().err
