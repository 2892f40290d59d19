"""The first run as a reader follows the README: ``KGRL_MAX_FRAMES``, default run directories that do not
collide, what ``kgrl train`` says it wrote and what to run next."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import pytest
import yaml

from kgrl import budget
from kgrl.cli import build_parser, main
from kgrl.errors import KnowledgeNotFoundError

DEFAULT_RUN = Path("runs") / "MiniGrid-DoorKey-5x5-v0_ppo-kgrl_s0"


@pytest.fixture
def capped(monkeypatch, tmp_path):
    """KGRL_MAX_FRAMES=256 (one rollout of 2 envs x 128 steps), in a fresh working directory."""
    monkeypatch.setattr(budget, "_announced", [])
    monkeypatch.setenv(budget.ENV_VAR, "256")
    monkeypatch.chdir(tmp_path)
    return tmp_path


@pytest.mark.expensive  # two trainings and an evaluation
def test_the_readmes_two_trainings_run_one_after_the_other_under_the_cap(capped, capsys):
    assert main(["train", "--n-envs", "2", "--no-progress"]) == 0
    out, err = capsys.readouterr()
    assert "KGRL_MAX_FRAMES=256 caps this run at 256 frames" in err
    assert "for 256 frames" in out and not any(line.startswith("frames ") for line in out.splitlines())
    assert f"next: kgrl eval {DEFAULT_RUN}" in out and f"kgrl explain {DEFAULT_RUN}" in out
    assert yaml.safe_load((DEFAULT_RUN / "config.yaml").read_text())["timesteps"] == 256
    assert json.loads((DEFAULT_RUN / "train.json").read_text())["timesteps"] == 256
    assert json.loads((DEFAULT_RUN / "eval.json").read_text())["episodes"] == budget.MAX_EVAL_EPISODES
    # The README's second training: the paper's profile, in a directory of its own.
    assert main(["train", "--profile", "paper", "--n-envs", "2", "--no-progress"]) == 0
    assert (Path("runs") / "MiniGrid-DoorKey-5x5-v0_ppo-kgrl_s0_paper" / "model.zip").is_file()
    # kgrl eval plays at most the capped episodes, and says so.
    assert main(["eval", str(DEFAULT_RUN), "--episodes", "50"]) == 0
    out, err = capsys.readouterr()
    assert "over 2 episodes" in out


def test_the_cap_line_comes_before_the_training_line(capped, capfd):
    assert main(["train", "--env", "CartPole-v1", "--method", "rl", "--n-envs", "2", "--no-progress"]) == 0
    out, err = capfd.readouterr()
    assert err.splitlines()[0].startswith("KGRL_MAX_FRAMES=256 caps this run at 256 frames")
    assert out.splitlines()[0].startswith("training PPO on CartPole-v1 for 256 frames")


# ------------------------------------------------------------------------------------ success where defined


def test_no_success_rate_where_the_env_defines_none(capped, capsys):
    run = Path("cartpole")
    assert main(["train", "--env", "CartPole-v1", "--method", "rl", "--n-envs", "2", "--out", str(run)]) == 0
    out = capsys.readouterr().out
    assert "mean return" in out and "success" not in out
    # Without a terminal the progress comes as plain lines, in frames, and ends at the budget.
    progress = [line for line in out.splitlines() if line.startswith("frames ")]
    assert progress and progress[-1].startswith("frames 256/256 (100%)") and "frames/s" in progress[-1]
    # The end names the files written and the commands to run next (no explain: method rl has no attention).
    assert (
        f"wrote {run / 'model.zip'}    # the trained agent" in out
        and f"{run / 'eval.json'}    # this evaluation" in out
    )
    assert f"next: kgrl eval {run}" in out and "kgrl explain" not in out
    saved = json.loads((run / "eval.json").read_text())
    assert saved["success_rate"] is None and saved["successes"] is None
    assert main(["eval", str(run)]) == 0
    assert "success" not in capsys.readouterr().out


def test_minigrid_success_is_its_reward_at_the_goal():
    from kgrl.envs import make_env
    from kgrl.evaluation import evaluate, rewards_only_success
    from kgrl.experiments.build import build_model, env_spec
    from kgrl.experiments.config import resolve_config

    cfg = resolve_config("MiniGrid-Empty-5x5-v0", "ppo", overrides={"n_envs": 2, "method": "rl"})
    env = make_env(env_spec(cfg), n_envs=2, seed=0)
    try:
        assert rewards_only_success(env)
        result = evaluate(build_model(cfg, env), env, 2, deterministic=False)
    finally:
        env.close()
    assert result.successes == [r > 0 for r in result.returns]
    assert "success rate" in result.summary()
    cartpole = make_env("CartPole-v1", n_envs=1, seed=0)
    assert not rewards_only_success(cartpole)
    cartpole.close()


@pytest.mark.expensive  # a sweep of two cells in a fresh worker process
def test_reproduce_under_the_cap_says_what_it_trains_and_records_apart(capped, capsys):
    tiny = Path(__file__).parents[1] / "data" / "tiny_experiment.yml"
    assert main(["reproduce", str(tiny), "--out", "sweep", "--workers", "1", "--no-progress"]) == 0
    out, err = capsys.readouterr()
    assert "KGRL_MAX_FRAMES=256 caps this run at 256 frames" in err
    assert "to train: 512 frames in 2 tasks" in out  # two cells, one seed each, 256 frames each
    record = json.loads((Path("sweep") / "sweeps" / "tiny_experiment_x1_max256.json").read_text())
    assert record["max_frames"] == 256 and {t["seed"] for t in record["tasks"]} == {0}
    assert main(["report", "sweep"]) == 0
    report = (Path("sweep") / "report" / "tiny_experiment_x1_max256.md").read_text()
    assert "KGRL_MAX_FRAMES=256" in report


# ------------------------------------------------------------------------------------ the parser


def _parsers(parser: argparse.ArgumentParser):
    yield parser
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for child in action.choices.values():
                yield from _parsers(child)


def test_every_parser_refuses_abbreviations_and_takes_traceback():
    parsers = list(_parsers(build_parser()))
    assert len(parsers) > 6
    for p in parsers:
        assert p.allow_abbrev is False, p.prog
        assert "--traceback" in p._option_string_actions, p.prog


@pytest.mark.parametrize(
    "argv", [["--traceback", "train", "--knowledge", "nope"], ["train", "--knowledge", "nope", "--traceback"]]
)
def test_traceback_before_or_after_the_command(argv):
    with pytest.raises(KnowledgeNotFoundError):
        main(argv)


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (
            ["train", "--knowlege", "get_key"],
            "unrecognized arguments: --knowlege get_key (--knowlege: did you mean --knowledge?)",
        ),
        (["train", "--timestep", "5"], "did you mean --timesteps?"),  # no abbreviations
        (["eval", "run", "--episode", "3"], "did you mean --episodes?"),
        (["knowledge", "export", "run", "--name", "x", "--outt", "y"], "did you mean --out?"),
        (["train", "--timesteps", "-5"], "argument --timesteps: must be > 0, got -5"),
        (["train", "--n-envs", "two"], "argument --n-envs: takes a whole number, got 'two'"),
    ],
)
def test_flag_errors_name_the_flag_and_the_nearest_one(argv, message, capsys):
    with pytest.raises(SystemExit) as e:
        main(argv)
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert message in err
    assert f"usage: kgrl {argv[0]}" in err  # the command's usage, not the top-level one


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["train", "--knowledge", "get_keys"], "unknown knowledge 'get_keys' (did you mean get_key?)"),
        (["train", "--algo", "sac", "--env", "CartPole-v1"], "SAC needs continuous (Box) actions"),
    ],
)
def test_bad_settings_are_refused_before_the_training_line(argv, message, capsys):
    assert main(argv) == 2
    out, err = capsys.readouterr()
    assert out == "" and message in err


def test_a_cut_model_names_the_checkpoint_to_read(capped, capsys):
    run = Path("run")
    assert (
        main(["train", "--env", "CartPole-v1", "--method", "rl", "--n-envs", "2", "--out", str(run), "--no-progress"])
        == 0
    )
    capsys.readouterr()
    assert main(["train", "--env", "CartPole-v1", "--method", "rl", "--out", str(run)]) == 2
    out, err = capsys.readouterr()
    assert out == "" and "already holds a trained model" in err  # before the "training" line
    model = run / "model.zip"
    model.write_bytes(model.read_bytes()[:100])  # cut short, as by a full disk
    assert main(["eval", str(run)]) == 2
    err = capsys.readouterr().err
    assert "is corrupt" in err and "with --checkpoint latest" in err
    assert main(["eval", str(run), "--checkpoint", "latest"]) == 0


def test_help_documents_the_cap(capsys):
    with pytest.raises(SystemExit):
        main(["--help"])
    out = capsys.readouterr().out
    assert f'"{budget.ENV_VAR}=N caps this run at N frames, ..."' in out  # the line a capped command prints
    episodes, seeds = budget.MAX_EVAL_EPISODES, budget.MAX_SEEDS
    assert f"at most {episodes} episodes, a training evaluates itself at most {budget.MAX_EVAL_POINTS} times" in out
    assert f"kgrl reproduce runs {seeds} seed per cell" in out


def test_a_report_of_success_where_the_env_defines_none_is_refused_by_name():
    from kgrl.errors import ConfigError
    from kgrl.reproduce.report import metric_of

    cartpole = {"env": "CartPole-v1", "mean_return": 184.0, "success_rate": None}
    assert metric_of(cartpole, "return") == 184.0
    with pytest.raises(ConfigError, match="CartPole-v1 defines no success; give the experiment file metric: return"):
        metric_of(cartpole, "success")
    assert metric_of({"mean_return": -3.0, "success_rate": 0.5}, "success") == 0.5
