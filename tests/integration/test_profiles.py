"""The `paper` and `authors` profiles: the paper's method as its text states it and as the authors' code sets it,
beside kgrl's defaults."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from kgrl.cli import main
from kgrl.errors import ConfigError
from kgrl.experiments.build import build_model, env_spec
from kgrl.experiments.config import resolve_config
from kgrl.reproduce.spec import expand, load_experiment
from kgrl.reproduce.sweep import sweep_stem

TINY = ["--timesteps", "256", "--n-envs", "2", "--eval-episodes", "2", "--no-progress"]


@pytest.mark.parametrize(
    ("profile", "attention"),
    [("paper", ("dot", "one")), ("authors", ("cosine", "norm"))],  # the text's eq. 1-3; the code's kian_model.py
)
def test_kgrl_train_with_a_profile_writes_its_minigrid_method(
    profile: str, attention: tuple[str, str], tmp_path: Path
) -> None:
    run = tmp_path / profile
    assert main(["train", "--env", "MiniGrid-DoorKey-5x5-v0", "--profile", profile, "--out", str(run), *TINY]) == 0
    cfg = yaml.safe_load((run / "config.yaml").read_text())
    assert cfg["profile"] == profile
    assert (cfg["head"]["policy_kwargs"]["similarity"], cfg["head"]["policy_kwargs"]["beta"]) == attention
    assert (cfg["algorithm"]["ppo_semantics"], cfg["envs"]["view_size"]) == ("torch_ac", 7)
    # The default profile is kgrl's own.
    default = resolve_config(env="MiniGrid-DoorKey-5x5-v0")
    assert (default.profile, default.algorithm.ppo_semantics, default.head.policy_kwargs["beta"]) == (
        "kgrl",
        "sb3",
        "norm",
    )


@pytest.mark.parametrize("profile", ["paper", "authors"])
@pytest.mark.parametrize("method", ["kgrl", "rl", "rl+bc"])
def test_every_ppo_method_of_the_paper_and_authors_profiles_updates_as_torch_ac(method: str, profile: str) -> None:
    from kgrl.envs import make_env

    cfg = resolve_config(
        env="MiniGrid-Empty-5x5-v0",
        overrides={"profile": profile, "method": method, "knowledge": ["go_to_goal"], "n_envs": 2},
    )
    env = make_env(env_spec(cfg), n_envs=cfg.envs.n_envs)
    model = build_model(cfg, env)
    env.close()
    assert (model.value_loss, model.init, model.bootstrap_truncated) == ("torch_ac", "rl_starter", False)
    assert model.normalize_advantage is False
    assert model.policy.ortho_init is False
    if method == "kgrl":  # the attention the profile names is the one the policy computes
        attention = {"paper": ("dot", "one"), "authors": ("cosine", "norm")}[profile]
        assert (model.policy.kgrl.keys.similarity, model.policy.kgrl.beta) == attention


def test_the_authors_profile_gives_a2c_the_codes_attention_and_sb3s_update() -> None:
    a2c = resolve_config(env="MiniGrid-Unlock-v0", algo="a2c", overrides={"profile": "authors"})
    assert (a2c.algorithm.ppo_semantics, a2c.head.policy_kwargs["similarity"], a2c.head.policy_kwargs["beta"]) == (
        "sb3",
        "cosine",
        "norm",
    )


def test_the_authors_profile_trains_sac_kgrl_on_fetch_as_the_authors_configs() -> None:
    reach = resolve_config(env="FetchReach-v4", algo="sac", overrides={"profile": "authors"})
    assert (reach.extras.inner_sac, reach.extras.handover, reach.head.attention_entropy, reach.head.entropy_of) == (
        False,
        0.0,
        True,
        "mixture",
    )
    assert (
        reach.envs.time_feature,
        reach.algorithm.algo_kwargs["learning_starts"],
        reach.head.policy_kwargs["similarity"],
    ) == (
        True,
        1000,
        "dot",
    )
    pick = resolve_config(env="FetchPickAndPlace-v4", algo="sac", overrides={"profile": "authors"})
    assert (
        pick.algorithm.algo_kwargs["tau"],
        pick.algorithm.algo_kwargs["learning_starts"],
        pick.envs.time_feature,
    ) == (0.05, 100, True)
    # The authors' inner key is one learned vector; the paper profile keeps the text's, a function of the state.
    from kgrl.envs import make_env

    env = make_env(env_spec(reach), n_envs=1)
    model = build_model(reach, env)
    env.close()
    assert model.policy.actor.kgrl.inner_key == "constant"
    assert (
        "inner_key"
        not in resolve_config(env="FetchReach-v4", algo="sac", overrides={"profile": "paper"}).head.policy_kwargs
    )


def test_kgrl_train_profile_paper_writes_the_papers_sac_kgrl_on_fetch(tmp_path: Path) -> None:
    run = tmp_path / "reach"
    argv = ["train", "--env", "FetchReach-v4", "--algo", "sac", "--profile", "paper", "--out", str(run)]
    assert main([*argv, "--timesteps", "100", "--eval-episodes", "1", "--no-progress"]) == 0
    cfg = yaml.safe_load((run / "config.yaml").read_text())
    assert (
        cfg["extras"]["inner_sac"],
        cfg["extras"]["handover"],
        cfg["head"]["attention_entropy"],
        cfg["head"]["entropy_of"],
    ) == (
        False,
        0.0,
        True,
        "mixture",
    )
    assert cfg["envs"]["time_feature"] is True
    kgrl = resolve_config(env="FetchReach-v4", algo="sac")
    assert (kgrl.extras.inner_sac, kgrl.head.entropy_of, kgrl.envs.time_feature) == (True, "mixture", False)
    assert resolve_config(env="Pendulum-v1", algo="sac").head.entropy_of == "inner"
    pick = resolve_config(env="FetchPickAndPlace-v4", algo="sac", overrides={"profile": "paper"})
    assert (pick.algorithm.algo_kwargs["tau"], pick.algorithm.algo_kwargs["learning_starts"]) == (0.05, 100)


def test_the_time_feature_counts_down_and_the_rules_read_past_it() -> None:
    import numpy as np
    import torch as th

    from kgrl.envs import make_env
    from kgrl.knowledge import get_knowledge

    cfg = resolve_config(env="FetchReach-v4", algo="sac", overrides={"profile": "paper"})
    env = make_env(env_spec(cfg), n_envs=1, seed=0)
    obs = env.reset()
    assert obs["observation"].shape == (1, 11) and obs["observation"][0, -1] == 1.0
    for _ in range(5):
        obs, *_ = env.step(np.zeros((1, 4)))
    assert obs["observation"][0, -1] == pytest.approx(1 - 5 / 50)
    rule = get_knowledge("move_to_goal")
    with_time = rule({k: th.as_tensor(v) for k, v in obs.items()}).mean
    without = rule(
        {**{k: th.as_tensor(v) for k, v in obs.items()}, "observation": th.as_tensor(obs["observation"][:, :10])}
    ).mean
    assert th.equal(with_time, without)
    env.close()


def test_a_config_file_chooses_the_profile_and_a_bad_one_is_named(tmp_path: Path) -> None:
    path = tmp_path / "c.yaml"
    path.write_text("profile: paper\n")
    assert resolve_config(env="MiniGrid-Unlock-v0", config_file=path).algorithm.ppo_semantics == "torch_ac"
    with pytest.raises(ConfigError, match="profile must be one of kgrl, paper, authors, got 'code'"):
        resolve_config(env="MiniGrid-Unlock-v0", overrides={"profile": "code"})
    with pytest.raises(ConfigError, match="ppo_semantics torch_ac is PPO's update; it needs algo ppo"):
        resolve_config(env="MiniGrid-Unlock-v0", algo="a2c", overrides={"ppo_semantics": "torch_ac"})


def test_a_run_is_not_continued_under_another_profile() -> None:
    base = resolve_config(env="MiniGrid-Unlock-v0").to_dict()
    with pytest.raises(ConfigError, match="trained under profile kgrl, not paper"):
        resolve_config(env="MiniGrid-Unlock-v0", base=base, overrides={"profile": "paper"})
    assert resolve_config(env="MiniGrid-Unlock-v0", base=base).profile == "kgrl"


def test_reproduce_keeps_each_profiles_runs_and_records_apart(tmp_path: Path) -> None:
    exp = load_experiment("table1")
    kgrl = expand(exp, tmp_path, seeds=1, only="dk5-ppo")
    paper = expand(exp, tmp_path, seeds=1, only="dk5-ppo", profile="paper")
    assert "profile" not in kgrl[0].overrides  # kgrl's cells keep the run directories they had
    assert paper[0].overrides["profile"] == "paper"
    assert kgrl[0].run_dir != paper[0].run_dir
    assert sweep_stem("table1", 1.0) == "table1_x1" and sweep_stem("table1", 1.0, "paper") == "table1_x1_paper"
    authors = expand(exp, tmp_path, seeds=1, only="dk5-ppo", profile="authors")
    assert authors[0].overrides["profile"] == "authors"
    assert len({kgrl[0].run_dir, paper[0].run_dir, authors[0].run_dir}) == 3
    assert sweep_stem("table1", 1.0, "authors") == "table1_x1_authors"


def test_the_time_feature_on_a_flat_observation_and_an_env_without_a_time_limit() -> None:
    import gymnasium as gym
    import numpy as np

    from kgrl.envs import EnvSpec, make_single_env
    from kgrl.envs.factory import TimeFeature

    env = make_single_env(EnvSpec("Pendulum-v1", time_feature=True))
    obs, _ = env.reset(seed=0)
    assert obs.shape == (4,) and obs[-1] == 1.0 and env.observation_space.contains(obs)
    for _ in range(200):
        obs, _, _, truncated, _ = env.step(np.zeros(1, np.float32))
    assert truncated and obs[-1] == 0.0 and env.observation_space.contains(obs)
    with pytest.raises(ValueError, match="needs an env with a time limit"):
        TimeFeature(gym.make("Pendulum-v1", max_episode_steps=None).unwrapped)


@pytest.mark.parametrize("profile", ["paper", "authors"])
def test_a_profiles_report_says_which_method_it_ran(profile: str, tmp_path: Path) -> None:
    import json

    from kgrl.experiments.config import PROFILES
    from kgrl.reproduce.report import Sweep, header_md

    record = tmp_path / "sweeps" / f"table1_x1_{profile}.json"
    record.parent.mkdir()
    data = {"experiment": "table1", "budget_scale": 1, "tasks": [], "title": "T", "profile": profile}
    record.write_text(json.dumps(data))
    header = "\n".join(header_md(Sweep(tmp_path, record)))
    assert f"**Profile `{profile}`: {PROFILES[profile]} (`--profile {profile}`)" in header
