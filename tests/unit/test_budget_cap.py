"""``KGRL_MAX_FRAMES`` (kgrl.budget) and the default run directory's name (kgrl.experiments.run_name)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from kgrl import budget
from kgrl.errors import ConfigError
from kgrl.experiments.config import resolve_config
from kgrl.experiments.run_dir import RunDir
from kgrl.experiments.run_name import NAME_PART_MAX, names_part
from kgrl.experiments.runner import capped
from kgrl.reproduce.spec import expand, load_experiment
from kgrl.reproduce.sweep import sweep_stem

TINY = Path(__file__).parents[1] / "data" / "tiny_experiment.yml"


@pytest.fixture
def cap(monkeypatch):
    """Set KGRL_MAX_FRAMES to a value, with the once-per-process announcement forgotten."""
    monkeypatch.setattr(budget, "_announced", [])

    def set_cap(value: str | None) -> None:
        if value is None:
            monkeypatch.delenv(budget.ENV_VAR, raising=False)
        else:
            monkeypatch.setenv(budget.ENV_VAR, value)

    return set_cap


def test_no_cap_changes_nothing_and_says_nothing(cap, capsys):
    cap(None)
    assert budget.max_frames() is None
    assert (budget.cap_frames(10**9), budget.cap_episodes(100), budget.cap_seeds(5)) == (10**9, 100, 5)
    cfg = resolve_config("MiniGrid-DoorKey-5x5-v0", "ppo")
    assert capped(cfg) is cfg
    cap("")  # set but empty: no cap either
    assert budget.max_frames() is None
    assert capsys.readouterr().err == ""


def test_the_cap_caps_frames_episodes_and_seeds_and_says_so_once(cap, capsys):
    cap("4096")
    assert budget.cap_frames(300_000) == 4096
    assert budget.cap_frames(1000) == 1000  # under the cap: as given
    assert budget.cap_episodes(100) == budget.MAX_EVAL_EPISODES
    assert budget.cap_episodes(1) == 1
    assert budget.cap_seeds(5) == budget.MAX_SEEDS
    err = capsys.readouterr().err
    assert err.count("\n") == 1
    assert err.startswith("KGRL_MAX_FRAMES=4096 caps this run at 4096 frames")


def test_a_config_under_the_cap(cap, capsys):
    cap("3000")
    cfg = capped(resolve_config("MiniGrid-DoorKey-5x5-v0", "ppo"))
    assert cfg.timesteps == 3000
    assert cfg.evaluation.eval_episodes == cfg.evaluation.eval_curve_episodes == budget.MAX_EVAL_EPISODES
    assert cfg.extras.demo_steps == 3000
    assert capped(cfg) == cfg  # capping again changes nothing
    assert "KGRL_MAX_FRAMES=3000" in capsys.readouterr().err


@pytest.mark.parametrize("bad", ["abc", "0", "-5", "1e4"])
def test_a_bad_cap_is_refused_by_name(cap, bad):
    cap(bad)
    with pytest.raises(ConfigError, match=f"KGRL_MAX_FRAMES must be a positive whole number of frames, got '{bad}'"):
        budget.cap_frames(10)


def test_reproduce_under_the_cap_runs_one_seed_of_capped_cells_in_directories_of_their_own(cap, tmp_path, capsys):
    exp = load_experiment("table1")
    cap(None)
    full = expand(exp, tmp_path, seeds=3)
    cap("2048")
    small = expand(exp, tmp_path, seeds=3)
    assert {t.seed for t in small} == {0}
    assert len(small) == len(exp.cells)
    for t in small:
        assert 0 <= t.overrides["timesteps"] <= 2048
        assert t.overrides["eval_episodes"] <= budget.MAX_EVAL_EPISODES
        assert all(f <= 2048 for f in t.snapshots)
        assert all(e["episodes"] is None or e["episodes"] <= budget.MAX_EVAL_EPISODES for e in t.evals)
        for e in t.evals:  # a snapshot an evaluation reads is one the training saves
            assert e["snapshot"] is None or e["snapshot"] in t.snapshots
    # A capped cell never takes the place of the full one: its directory (hash) is another.
    assert not {t.run_dir for t in small} & {t.run_dir for t in full}
    assert "KGRL_MAX_FRAMES=2048" in capsys.readouterr().err
    assert sweep_stem("table1", 1.0, "kgrl", 2048) == "table1_x1_max2048"
    assert sweep_stem("table1", 1.0, "kgrl", None) == "table1_x1"


def test_a_capped_curve_experiment_still_evaluates_during_training(cap, tmp_path):
    cap("512")
    (task,) = [t for t in expand(load_experiment(str(TINY)), tmp_path) if t.cell_id == "plain"]
    assert task.overrides["timesteps"] == 512
    assert 0 < task.overrides["eval_every"] <= 512
    assert task.overrides["eval_curve_episodes"] <= budget.MAX_EVAL_EPISODES
    assert 512 / task.overrides["eval_every"] <= budget.MAX_EVAL_POINTS  # a curve, not one per rollout


def test_the_cap_spaces_the_evaluations_and_steps_the_envs_in_process(cap):
    from kgrl.envs.factory import resolve_vec_env, usable_cpus

    cap(None)
    assert budget.cap_eval_every(50, 10_000) == 50
    shm = resolve_vec_env("auto", 16)
    assert shm == ("shm" if usable_cpus() >= 2 and os.name == "posix" else "dummy")
    cap("1000")
    assert budget.cap_eval_every(50, 1000) == 500
    assert budget.cap_eval_every(800, 1000) == 800  # already sparser: as given
    assert budget.cap_eval_every(0, 1000) == 0  # no evaluations: none
    assert resolve_vec_env("auto", 16) == "dummy"
    assert resolve_vec_env("shm", 16) == "shm"  # asked for by name: as asked
    cfg = capped(resolve_config("MiniGrid-DoorKey-5x5-v0", "ppo", overrides={"eval_every": 64}))
    assert cfg.evaluation.eval_every == 500


# ------------------------------------------------------------------------------------ default run directories


def _default(*flags: tuple[str, object], env: str = "MiniGrid-DoorKey-5x5-v0", algo: str = "ppo") -> str:
    return RunDir.default(resolve_config(env, algo, overrides=dict(flags))).path.name


def test_the_default_run_keeps_its_directory():
    assert str(RunDir.default(resolve_config("MiniGrid-DoorKey-5x5-v0", "ppo")).path) == (
        "runs/MiniGrid-DoorKey-5x5-v0_ppo-kgrl_s0"
    )
    # The preset's knowledge given explicitly is the preset's: same directory.
    assert _default(("knowledge", ["get_key", "open_door", "go_to_goal"])) == "MiniGrid-DoorKey-5x5-v0_ppo-kgrl_s0"


def test_different_settings_get_different_default_directories():
    names = {
        "default": _default(),
        "paper": _default(("profile", "paper")),
        "rl": _default(("method", "rl")),
        "one rule": _default(("knowledge", ["go_to_goal"])),
        "no knowledge": _default(("knowledge", [])),
        "regulated": _default(("regulations", ["never_toggle"])),
        "seed 1": _default(("seed", 1)),
    }
    assert len(set(names.values())) == len(names)
    assert names["paper"] == "MiniGrid-DoorKey-5x5-v0_ppo-kgrl_s0_paper"  # the README's second training
    assert names["one rule"] == "MiniGrid-DoorKey-5x5-v0_ppo-kgrl_s0_k-go_to_goal"
    assert names["no knowledge"] == "MiniGrid-DoorKey-5x5-v0_ppo-kgrl_s0_k-none"
    assert names["regulated"] == "MiniGrid-DoorKey-5x5-v0_ppo-kgrl_s0_r-never_toggle"
    assert names["rl"] == "MiniGrid-DoorKey-5x5-v0_ppo-rl_s0"  # method rl has no knowledge to name


def test_knowledge_names_become_safe_distinct_file_names():
    assert names_part(["cartpole_rule:push_towards_pole"]) == "cartpole_rule-push_towards_pole"
    assert names_part(["unlock.kgrl", "go_to_goal"]) == "unlock+go_to_goal"
    # A combination, a set of the same names and a file in a folder never read as one another.
    parts = [names_part(["a+b"]), names_part(["a", "b"]), names_part(["a|b"]), names_part(["x/unlock.kgrl"])]
    assert len(set(parts)) == len(parts)
    assert names_part(["x/unlock.kgrl"]) != names_part(["y/unlock.kgrl"])
    long = names_part([f"module_number_{i}:rule" for i in range(10)])
    assert len(long) <= NAME_PART_MAX
    assert long != names_part([f"module_number_{i}:rule" for i in range(11)])
    for part in (*parts, long):
        assert all(c.isalnum() or c in "._+-" for c in part), part


def test_reproduce_estimates_the_frames_left_and_their_time(cap, tmp_path):
    from kgrl.reproduce.sweep import ROUGH_FPS, estimate

    cap(None)
    tasks = expand(load_experiment(str(TINY)), tmp_path)
    frames = sum(t.overrides["timesteps"] for t in tasks)
    rough = estimate(tasks, workers=2)
    assert (rough.tasks, rough.frames) == (len(tasks), frames)
    assert rough.rates == {"ppo": (ROUGH_FPS["ppo"], "rough")}
    assert rough.seconds == pytest.approx(frames / ROUGH_FPS["ppo"] / 2)
    assert f"to train: {frames:,} frames in {len(tasks)} tasks" in rough.summary(2)
    # A run that finished here gives this machine's rate instead.
    RunDir(tasks[0].run_dir).path.mkdir(parents=True)
    RunDir(tasks[0].run_dir).train_info.write_text('{"fps": 128.0}')
    measured = estimate(tasks, workers=4)
    assert measured.rates == {"ppo": (128.0, "measured")}
    assert measured.seconds == pytest.approx(frames / 128.0 / min(4, len(tasks)))
    assert "PPO at 128 frames/s per worker, as the finished runs here trained" in measured.summary(4)


@pytest.mark.parametrize("limit", [None, "1024"])
def test_a_capped_sac_model_holds_a_replay_buffer_of_the_caps_size(cap, limit):
    from kgrl.envs import make_env
    from kgrl.experiments.build import build_model, env_spec

    cap(limit)
    cfg = resolve_config("Pendulum-v1", "sac")
    env = make_env(env_spec(cfg), n_envs=1, seed=0)
    try:
        model = build_model(cfg, env)
    finally:
        env.close()
    assert model.replay_buffer.buffer_size == (cfg.algorithm.algo_kwargs["buffer_size"] if limit is None else 1024)
    assert cfg.algorithm.algo_kwargs["buffer_size"] > 1024  # the preset's, and the config keeps it
