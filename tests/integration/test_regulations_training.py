"""Regulations and abstention through training, evaluation, saving and loading, and the CLI."""

from __future__ import annotations

import numpy as np
import pytest
import torch as th
import yaml
from stable_baselines3.common.callbacks import BaseCallback

import kgrl
from kgrl.algos import KGRLPPO
from kgrl.callbacks import AttentionLogger
from kgrl.cli import main
from kgrl.envs import make_env
from kgrl.errors import RegulationNotFoundError
from kgrl.knowledge import get_knowledge
from kgrl.knowledge.registry import unregister
from kgrl.nn.extractors import MiniGridCNN
from kgrl.policies import KGRLActorCriticPolicy
from tests.user_knowledge import no_lava_ahead

LAVA = "MiniGrid-LavaGapS5-v0"
RULE = "lava_rule_for_tests"


def _in_lava(reward: float, done: bool, info: dict) -> bool:
    """A Lava env ends an episode with reward 0, untruncated, only on lava (the goal pays more than 0)."""
    return bool(done) and float(reward) == 0.0 and not info.get("TimeLimit.truncated", False)


class LavaDeaths(BaseCallback):
    def __init__(self):
        super().__init__()
        self.deaths = self.episodes = 0

    def _on_step(self) -> bool:
        for r, d, i in zip(self.locals["rewards"], self.locals["dones"], self.locals["infos"]):
            self.episodes += int(d)
            self.deaths += _in_lava(r, d, i)
        return True


def _model(regulations: list[str], knowledge: list[str], seed: int = 0) -> KGRLPPO:
    env = make_env(LAVA, n_envs=8, seed=seed)
    kwargs = {"features_extractor_class": MiniGridCNN, "normalize_images": False}
    kwargs.update(knowledge=knowledge, regulations=regulations)
    return KGRLPPO(KGRLActorCriticPolicy, env, n_steps=64, batch_size=256, n_epochs=2, policy_kwargs=kwargs, seed=seed)


def _eval_deaths(model, episodes: int, deterministic: bool) -> tuple[int, int]:
    env = make_env(LAVA, n_envs=4, seed=500)
    obs, deaths, done_episodes = env.reset(), 0, 0
    while done_episodes < episodes:
        action, _ = model.predict(obs, deterministic=deterministic)
        obs, rewards, dones, infos = env.step(action)
        for r, d, i in zip(rewards, dones, infos):
            done_episodes += int(d)
            deaths += _in_lava(r, d, i)
    env.close()
    return deaths, done_episodes


def test_a_user_regulation_keeps_every_episode_out_of_lava_and_is_rebound_by_name_on_load(tmp_path):
    kgrl.regulation(RULE, n_actions=7)(no_lava_ahead)
    free, ruled = _model([], ["go_to_goal"]), _model([RULE], ["go_to_goal"])
    assert _eval_deaths(free, 4, deterministic=False)[0] > 0  # without it the agent does step into lava
    ruled_deaths, logger = LavaDeaths(), AttentionLogger()
    ruled.learn(512, callback=[ruled_deaths, logger])
    assert ruled_deaths.episodes > 0 and ruled_deaths.deaths == 0
    assert 0.0 <= logger.last_removed[RULE] <= 1.0
    for deterministic in (True, False):
        assert _eval_deaths(ruled, 2 if deterministic else 4, deterministic)[0] == 0

    path = tmp_path / "ruled.zip"
    ruled.save(path)
    unregister(RULE)
    with pytest.raises(RegulationNotFoundError, match=f"regulation '{RULE}' that cannot be found"):
        kgrl.load(path)
    kgrl.regulation(RULE, n_actions=7)(no_lava_ahead)
    loaded = kgrl.load(path)
    assert loaded.policy.regulation_names == [RULE] and loaded.policy_kwargs["regulations"] == [RULE]
    assert _eval_deaths(loaded, 4, deterministic=False)[0] == 0
    loaded.save(tmp_path / "again.zip")  # saved again by name
    assert kgrl.load(tmp_path / "again.zip").policy.regulation_names == [RULE]


def test_abstaining_knowledge_trains_with_buffered_outputs_and_save_load_keeps_it(tmp_path):
    env = make_env("MiniGrid-DoorKey-5x5-v0", n_envs=4, seed=0)
    kwargs = {"features_extractor_class": MiniGridCNN, "normalize_images": False}
    kwargs["knowledge"] = ["get_key_abstain", "open_door"]
    model = KGRLPPO(KGRLActorCriticPolicy, env, n_steps=32, batch_size=64, policy_kwargs=kwargs, seed=0)
    model.learn(256)
    obs = env.reset()
    says = get_knowledge("get_key_abstain")(th.as_tensor(obs), 7).speaking()
    before = model.policy.knowledge_weights(obs)
    assert (before["get_key_abstain"][~says.numpy()] == 0).all()
    model.save(tmp_path / "abstain.zip")
    loaded = kgrl.load(tmp_path / "abstain.zip")
    after = loaded.policy.knowledge_weights(obs)
    for name, w in before.items():
        np.testing.assert_allclose(after[name], w, rtol=1e-6)
    assert loaded.policy.kgrl.knowledge[0].abstain
    env.close()


@pytest.mark.expensive  # two CLI runs (train with its evaluation, explain), about 8 s; the parts are tested above
def test_train_with_regulations_from_the_command_line_and_explain_marks_them(tmp_path, capsys):
    run = tmp_path / "run"
    argv = ["train", "--env", LAVA, "--regulations", "tests.user_knowledge:no_lava_ahead", "--out", str(run)]
    assert main([*argv, "--timesteps", "256", "--n-envs", "2", "--eval-episodes", "2", "--no-progress"]) == 0
    assert yaml.safe_load((run / "config.yaml").read_text())["regulations"] == ["tests.user_knowledge:no_lava_ahead"]
    capsys.readouterr()
    assert main(["explain", str(run), "--no-animation", "--episodes", "2"]) == 0
    trace = (run / "attention.json").read_text()
    assert '"regulated"' in trace
