"""Formats kgrl promises to keep: models saved by an earlier kgrl load, the algorithm table is the one
answer to "which class", and each run-directory file name has one owner.

``tests/data/legacy/*.zip`` were saved by kgrl 0.1.0 before the run directory, the algorithm table and
the knowledge package were reorganised (``python -m benchmarks.fingerprint --keep DIR`` trained them);
``expected.json`` holds that kgrl's greedy actions for each on the first observations of two seeded envs.
``tests/data/legacy/run-flat`` is a run directory of run format 1 (a flat ``config.yaml``, before the settings
were grouped) of ``kgrl train --timesteps 256 --n-envs 2 --eval-episodes 1``, as it was when killed after
its first checkpoint.
"""

from __future__ import annotations

import ast
import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import yaml
from stable_baselines3 import PPO, SAC

import kgrl
from kgrl import algos
from kgrl.envs import make_env
from kgrl.experiments.build import algo_class_for
from kgrl.experiments.config import resolve_config

LEGACY = Path(__file__).parents[1] / "data" / "legacy"
EXPECTED = json.loads((LEGACY / "expected.json").read_text())
SRC = Path(kgrl.__file__).parent
# Each legacy model's class today (the BC agent's class was renamed; the others kept their names).
CLASSES = {
    "a2c-rl+bc": algos.A2CBC,
    "ppo-bc": algos.KnowledgeOnlyAgent,
    "ppo-kgrl": algos.KGRLPPO,
    "ppo-kogun": PPO,
    "sac-kgrl-inner-handover": algos.InnerPolicySAC,
    "sac-kgrl-paper": SAC,
    "sac-rl+bc": algos.SACBC,
}


@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_a_model_saved_by_the_earlier_kgrl_loads_and_acts_as_it_did(name):
    model = kgrl.load(LEGACY / f"{name}.zip")
    assert type(model) is CLASSES[name]
    if name.startswith("sac-kgrl"):  # saved before entropy_of existed: the mixture's, as they were trained
        assert model.actor.entropy_of == "mixture"
    env = make_env(EXPECTED[name]["env"], n_envs=2, seed=123)
    try:
        actions, _ = model.predict(env.reset(), deterministic=True)
    finally:
        env.close()
    np.testing.assert_allclose(np.asarray(actions, dtype=float), np.asarray(EXPECTED[name]["actions"]), atol=1e-4)


def test_every_kgrl_algorithm_is_in_the_table_under_its_own_name():
    kgrl_classes = [c for c in algos.ALGORITHMS.values() if issubclass(c, algos.KGRLAlgorithm)]
    assert {c.kgrl_algo for c in kgrl_classes} == set(algos.ALGORITHMS) - set(algos.SB3_ALGORITHMS)
    for key, cls in algos.ALGORITHMS.items():
        assert key == (cls.kgrl_algo if issubclass(cls, algos.KGRLAlgorithm) else cls.__name__.lower())


def test_a_run_directory_of_the_flat_format_reads_resumes_and_starts_another(tmp_path):
    from kgrl.cli import main
    from kgrl.experiments.run_dir import RUN_FORMAT, RunDir
    from kgrl.experiments.runner import resume

    old = LEGACY / "run-flat"
    flat = yaml.safe_load((old / "config.yaml").read_text())
    assert "n_envs" in flat and "envs" not in flat  # the old form, as it was written
    assert RunDir(old).read_config().flat() == flat  # every setting read as it was
    run = tmp_path / "killed"
    shutil.copytree(old, run)
    resume(run, progress_bar=False)
    assert RunDir(run).is_finished() and yaml.safe_load((run / "config.yaml").read_text()) == flat
    # A run started from it writes the grouped form, with the same settings where none was changed.
    new = tmp_path / "new"
    assert main(["train", "--init", str(run), "--timesteps", "256", "--out", str(new), "--no-progress"]) == 0
    grouped = yaml.safe_load((new / "config.yaml").read_text())
    assert grouped["envs"]["n_envs"] == flat["n_envs"] and "n_envs" not in grouped
    assert json.loads((new / "kgrl.json").read_text())["run_format"] == RUN_FORMAT == 2
    same = {k: v for k, v in RunDir(new).read_config().flat().items() if k != "init_from"}
    assert same == {k: v for k, v in flat.items() if k != "init_from"}


@pytest.mark.parametrize(
    ("env", "algo", "overrides", "expected"),
    [
        ("MiniGrid-DoorKey-5x5-v0", "ppo", {}, algos.KGRLPPO),
        ("MiniGrid-DoorKey-5x5-v0", "ppo", {"method": "rl"}, PPO),
        ("MiniGrid-DoorKey-5x5-v0", "a2c", {"method": "rl+bc"}, algos.A2CBC),
        ("MiniGrid-DoorKey-5x5-v0", "ppo", {"method": "bc"}, algos.KnowledgeOnlyAgent),
        ("FetchReach-v4", "sac", {}, algos.InnerPolicySAC),
        ("FetchReach-v4", "sac", {"method": "rl+bc"}, algos.SACBC),
    ],
)
def test_a_model_saved_by_each_class_is_loaded_as_that_class(tmp_path, env, algo, overrides, expected):
    """Building reads the table; the saved model names its entry, and loading reads it back."""
    from kgrl.experiments.build import build_model

    cfg = resolve_config(env, algo, overrides={"n_envs": 1, "demo_steps": 256, **overrides})
    assert algo_class_for(cfg) is expected
    venv = make_env(env, n_envs=1, seed=0)
    try:
        model = build_model(cfg, venv)
    finally:
        venv.close()
    model.save(tmp_path / "m.zip")
    assert type(kgrl.load(tmp_path / "m.zip")) is expected


def _string_literals(path: Path) -> set[str]:
    return {n.value for n in ast.walk(ast.parse(path.read_text())) if isinstance(n, ast.Constant)}


@pytest.mark.parametrize(
    "name", ["config.yaml", "train.json", "kgrl.json", "model.zip", "progress.csv", "evaluations.jsonl", "checkpoints"]
)
def test_each_run_directory_file_name_is_written_in_one_module(name):
    holders = [p.relative_to(SRC).as_posix() for p in SRC.rglob("*.py") if name in _string_literals(p)]
    assert holders == ["experiments/run_dir.py"], f"{name} is a literal in {holders}: only RunDir may name it"
