"""RunConfig's settings: grouped by what they belong to, each under one name (flag, flat key or group key)."""

from __future__ import annotations

import dataclasses

import pytest
import yaml

from kgrl.cli import TRAIN_FLAGS
from kgrl.errors import ConfigError
from kgrl.experiments.config import GROUPS, SETTINGS, RunConfig, flat_settings, resolve_config

ENV = "MiniGrid-DoorKey-5x5-v0"


def test_each_setting_has_one_name_and_one_home():
    names = [f.name for f in dataclasses.fields(RunConfig) if f.name not in GROUPS]
    for cls in GROUPS.values():
        names += [f.name for f in dataclasses.fields(cls)]
    assert len(names) == len(set(names)) == len(SETTINGS)  # no name in two places
    assert not set(GROUPS) & set(SETTINGS)  # a group's key is never a setting's
    assert set(TRAIN_FLAGS) <= set(SETTINGS)  # each flag is a setting


def test_a_flat_a_grouped_and_a_mixed_config_are_the_same_run(tmp_path):
    cfg = resolve_config(ENV, overrides={"eval_every": 512, "n_envs": 4, "threads": 2})
    grouped = cfg.to_dict()
    assert grouped["evaluation"]["eval_every"] == 512 and "eval_every" not in grouped
    flat = cfg.flat()
    assert flat["eval_every"] == 512 and flat["n_envs"] == 4 and flat["env"] == ENV
    mixed = {k: v for k, v in grouped.items() if k != "envs"} | {"n_envs": 4, "vec_env": "auto"}
    mixed |= {k: v for k, v in grouped["envs"].items() if k not in ("n_envs", "vec_env")}
    for data in (grouped, flat, mixed):
        assert RunConfig.from_dict(data) == cfg
    # A config file may group its settings too; flags still win over it.
    path = tmp_path / "c.yml"
    path.write_text(yaml.safe_dump({"evaluation": {"eval_every": 256}, "compute": {"threads": 3}}))
    from_file = resolve_config(ENV, config_file=path, overrides={"threads": 1})
    assert (from_file.evaluation.eval_every, from_file.compute.threads) == (256, 1)


def test_get_and_replace_take_the_flat_names():
    cfg = resolve_config(ENV)
    changed = cfg.replace(eval_every=100, seed=7, bc_coef=0.5)
    assert (changed.get("eval_every"), changed.seed, changed.extras.bc_coef) == (100, 7, 0.5)
    assert cfg.evaluation.eval_every == 0 and cfg.seed == 0  # the original is left as it was
    assert changed.envs is cfg.envs  # groups not changed are shared, not copied


@pytest.mark.parametrize(
    ("data", "message"),
    [
        ({"evaluation": 5}, r"c.yml: evaluation is a group of settings; it must be a mapping, got 5"),
        (
            {"evaluation": {"n_envs": 4}},
            r"evaluation.n_envs: n_envs is not one of evaluation's settings; it belongs in envs",
        ),
        ({"envs": {"seed": 1}}, r"envs.seed: seed is not one of envs's settings; it stands at the top"),
        ({"n_envs": 4, "envs": {"n_envs": 8}}, r"n_envs is given twice; keep one"),
        ({"learning_rate": 1, "envs": {"stepz": 2}}, r"unknown key\(s\) learning_rate, envs.stepz; known keys: "),
    ],
)
def test_a_config_that_is_not_one_refuses_in_one_line_that_names_the_key(data, message):
    with pytest.raises(ConfigError, match=message):
        flat_settings(data, "c.yml")
