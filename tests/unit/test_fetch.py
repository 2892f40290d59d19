"""Fetch: the paper's rules on real simulator states, modified Reach, goal range, and SAC-KGRL.

States come from Gymnasium-Robotics' MuJoCo Fetch envs built by :func:`kgrl.envs.make_single_env`
(the same factory training uses); PickAndPlace's "object in hand" state is reached by a scripted
grasp in the simulator, not written by hand.
"""

from __future__ import annotations

import warnings
from typing import Any

import numpy as np
import pytest
import torch as th
from stable_baselines3 import SAC, HerReplayBuffer

from kgrl.algos import InnerPolicySAC
from kgrl.envs import EnvSpec, make_env, make_single_env
from kgrl.evaluation import evaluate
from kgrl.knowledge.base import Knowledge
from kgrl.knowledge.fetch import EPSILON, move_to_goal, move_to_object
from kgrl.loading import load
from kgrl.nn.distributions import knowledge_pre_tanh_mean
from kgrl.policies.sac import KGRLSACPolicy
from tests.helpers import learn_until

pytest.importorskip("gymnasium_robotics")

REACH, PICK, MODIFIED = "FetchReach-v4", "FetchPickAndPlace-v4", "FetchReachModified-v4"
HER_KWARGS = {"n_sampled_goal": 4, "goal_selection_strategy": "future"}
FINGER = 3  # last action dim: +1 opens, -1 closes


def batch(obs: dict[str, np.ndarray]) -> dict[str, th.Tensor]:
    """One env observation as the policy receives it: a batch of one, float tensors."""
    return {k: th.as_tensor(v, dtype=th.float32).unsqueeze(0) for k, v in obs.items()}


def cosine(a: np.ndarray, b: np.ndarray) -> float:
    return float(a @ b / (np.linalg.norm(a) * np.linalg.norm(b)))


def grasp(env: Any, obs: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Scripted pick: approach the object from above with open fingers, descend, close, lift a bit."""
    for _ in range(40):
        rel = obs["observation"][6:9]
        if np.linalg.norm(rel) < 0.01:
            break
        target = rel + np.array([0.0, 0.0, 0.05 if np.linalg.norm(rel[:2]) > 0.01 else 0.0])
        obs, *_ = env.step(np.r_[np.clip(10 * target, -1, 1), 1.0])
    for _ in range(10):
        obs, *_ = env.step(np.array([0.0, 0.0, 0.0, -1.0]))
    for _ in range(3):
        obs, *_ = env.step(np.array([0.0, 0.0, 1.0, -1.0]))
    return obs


# --------------------------------------------------------------------------------------------------
# The rules on real states
# --------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_move_to_goal_in_reach_points_at_the_goal_and_reaches_it(seed: int):
    env = make_single_env(REACH)
    obs, _ = env.reset(seed=seed)
    out = move_to_goal(batch(obs))
    mean, log_std = out.mean, out.log_std
    o = obs["observation"]
    np.testing.assert_allclose(mean[0, :3].numpy(), obs["desired_goal"] - o[:3], atol=1e-6)
    assert cosine(mean[0, :3].numpy(), obs["desired_goal"] - o[:3]) > 0.999
    assert float(mean[0, FINGER]) == 0.0  # Reach's fingers are blocked; the rule leaves them alone
    assert bool((log_std == -1.0).all())
    # Following the rule's mean in the simulator gets the gripper to the goal within the episode.
    success = False
    for _ in range(50):
        action = move_to_goal(batch(obs)).mean[0].clamp(-1, 1).numpy()
        obs, _, terminated, truncated, info = env.step(action)
        success = bool(info["is_success"])
        if terminated or truncated:
            break
    assert success
    env.close()


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_pick_and_place_rules_away_from_the_object(seed: int):
    env = make_single_env(PICK)
    obs, _ = env.reset(seed=seed)
    o = obs["observation"]
    to_object = o[3:6] - o[0:3]
    assert np.linalg.norm(to_object) >= EPSILON  # the object starts on the table, out of hand
    obj_mean, goal_mean = move_to_object(batch(obs)).mean, move_to_goal(batch(obs)).mean
    assert cosine(obj_mean[0, :3].numpy(), to_object) > 0.999
    np.testing.assert_allclose(obj_mean[0, :3].numpy(), to_object, atol=1e-5)
    assert float(obj_mean[0, FINGER]) == 1.0  # open to take the object
    # KG1 waits: no motion, fingers held where they are.
    np.testing.assert_allclose(goal_mean[0, :3].numpy(), 0.0)
    assert float(goal_mean[0, FINGER]) == pytest.approx(float(o[9]), abs=1e-6)
    env.close()


@pytest.mark.parametrize("seed", [0, 1])
def test_pick_and_place_rules_with_the_object_grasped(seed: int):
    env = make_single_env(EnvSpec(PICK, max_episode_steps=200))
    obs, _ = env.reset(seed=seed)
    z0 = obs["observation"][5]
    obs = grasp(env, obs)
    o = obs["observation"]
    assert o[5] > z0 + 0.01, "the scripted grasp should have lifted the object"
    assert np.linalg.norm(o[6:9]) < EPSILON
    goal_mean, obj_mean = move_to_goal(batch(obs)).mean, move_to_object(batch(obs)).mean
    assert cosine(goal_mean[0, :3].numpy(), obs["desired_goal"] - o[0:3]) > 0.999
    assert float(goal_mean[0, FINGER]) == -1.0  # keep the object held
    np.testing.assert_allclose(obj_mean[0, :3].numpy(), 0.0)  # KG2 waits with the object in hand
    assert float(obj_mean[0, FINGER]) == pytest.approx(float(o[9]), abs=1e-6)
    env.close()


# --------------------------------------------------------------------------------------------------
# Modified Reach and goal range
# --------------------------------------------------------------------------------------------------
def test_modified_reach_has_pick_and_place_layout_with_reachs_gripper():
    plain, modified = make_single_env(REACH), make_single_env(MODIFIED)
    assert modified.observation_space["observation"].shape == (25,)
    assert (
        modified.observation_space["observation"].shape == make_single_env(PICK).observation_space["observation"].shape
    )
    p, _ = plain.reset(seed=3)
    m, _ = modified.reset(seed=3)
    rng = np.random.default_rng(0)
    for step in range(6):
        po, mo = p["observation"], m["observation"]
        assert mo.shape == (25,)
        np.testing.assert_array_equal(mo[0:3], po[0:3])  # gripper position
        np.testing.assert_array_equal(mo[9:11], po[3:5])  # finger displacement
        np.testing.assert_array_equal(mo[20:23], po[5:8])  # gripper velocity
        np.testing.assert_array_equal(mo[23:25], po[8:10])  # finger velocity
        np.testing.assert_array_equal(mo[3:9], 0.0)  # object position and relative position
        np.testing.assert_array_equal(mo[11:20], 0.0)  # object rotation and velocities
        np.testing.assert_array_equal(m["desired_goal"], p["desired_goal"])
        if step:  # the gripper moved, so the comparison above was not between zeros
            assert np.linalg.norm(po[5:8]) > 0
        action = rng.uniform(-1, 1, 4)
        p, *_ = plain.step(action)
        m, *_ = modified.step(action)
    # KG1 moves the same way in both (the object counts as in hand in modified Reach).
    th.testing.assert_close(move_to_goal(batch(m)).mean[0, :3], move_to_goal(batch(p)).mean[0, :3])


def _goal_offsets(scale: float, n: int = 60) -> np.ndarray:
    env = make_single_env(EnvSpec(REACH, goal_scale=scale))
    offsets = []
    for seed in range(n):
        obs, _ = env.reset(seed=seed)
        offsets.append(obs["desired_goal"] - env.unwrapped.initial_gripper_xpos[:3])
    env.close()
    return np.array(offsets)


def test_goal_scale_shrinks_the_goal_distribution():
    full, small = _goal_offsets(1.0), _goal_offsets(0.1)
    target_range = make_single_env(REACH).unwrapped.target_range
    assert np.abs(small).max() <= 0.1 * target_range + 1e-9
    assert np.abs(full).max() > 0.5 * target_range  # the unscaled range is really used
    # Uniform ranges: the spread shrinks with the range (0.1x, within sampling noise).
    assert small.std(axis=0) == pytest.approx(0.1 * full.std(axis=0), rel=0.25)


# --------------------------------------------------------------------------------------------------
# SAC-KGRL with HER
# --------------------------------------------------------------------------------------------------
def tiny_sac(knowledge: list[Any], env_id: str = REACH, seed: int = 0, algo: type[SAC] = SAC, **kw: Any) -> SAC:
    env = make_env(env_id, seed=seed)
    params: dict[str, Any] = dict(
        learning_starts=60,
        batch_size=64,
        gamma=0.95,
        buffer_size=5_000,
        replay_buffer_class=HerReplayBuffer,
        replay_buffer_kwargs=HER_KWARGS,
        seed=seed,
        policy_kwargs=dict(net_arch=[32, 32], knowledge=knowledge, key_query_arch=[16], d_k=4),
    )
    params.update(kw)
    return algo(KGRLSACPolicy, env, **params)


@pytest.fixture(scope="module")
def saved_sac(tmp_path_factory: pytest.TempPathFactory) -> tuple[SAC, Any, dict[str, np.ndarray]]:
    model = tiny_sac(["move_to_goal"])
    model.learn(160)
    path = tmp_path_factory.mktemp("sac") / "model.zip"
    model.save(path)
    env = make_env(REACH, n_envs=4, seed=77)
    return model, path, env.reset()


def test_sac_kgrl_save_load_round_trip_predicts_the_same(saved_sac):
    model, path, obs = saved_sac
    loaded = load(path, "sac")
    assert isinstance(loaded.policy, KGRLSACPolicy)
    assert loaded.policy.knowledge_names == ["move_to_goal"]
    np.testing.assert_array_equal(model.predict(obs, deterministic=True)[0], loaded.predict(obs, deterministic=True)[0])
    for name, w in model.policy.knowledge_weights(obs).items():
        np.testing.assert_array_equal(w, loaded.policy.knowledge_weights(obs)[name])
    assert loaded.num_timesteps == 160
    # The actor's query / key MLPs and the knowledge key came back, not fresh initialisations.
    for name, p in model.policy.actor.kgrl.state_dict().items():
        th.testing.assert_close(loaded.policy.actor.kgrl.state_dict()[name], p, rtol=0, atol=0)


def test_a_sac_model_loads_without_naming_its_algorithm(saved_sac):
    from kgrl.errors import ConfigError

    _, path, _ = saved_sac
    assert type(load(path)) is SAC
    with pytest.raises(ConfigError, match=r"saved by SAC, not PPO; load it with algo='sac'"):
        load(path, "ppo")


@pytest.mark.expensive
def test_sac_kgrl_loads_with_other_knowledge_sets(saved_sac):
    model, path, obs = saved_sac
    key = model.policy.kgrl.keys.key("move_to_goal").detach().clone()
    with pytest.warns(UserWarning, match="move_to_object"):
        both = load(path, "sac", knowledge=["move_to_goal", "move_to_object"])
    assert both.policy.knowledge_names == ["move_to_goal", "move_to_object"]
    th.testing.assert_close(both.policy.kgrl.keys.key("move_to_goal").detach(), key)
    assert set(both.policy.knowledge_weights(obs)) == {"inner", "move_to_goal", "move_to_object"}
    # The actor's optimizer covers the new key, so training goes on with it.
    opt_params = {id(p) for g in both.actor.optimizer.param_groups for p in g["params"]}
    assert id(both.policy.kgrl.keys.key("move_to_object")) in opt_params
    assert opt_params == {id(p) for p in both.actor.parameters()}

    inner_only = load(path, "sac", knowledge=[])
    assert inner_only.policy.knowledge_names == []
    w = inner_only.policy.knowledge_weights(obs)
    np.testing.assert_allclose(w["inner"], 1.0)
    actions, _ = inner_only.predict(obs, deterministic=True)
    # With the inner policy alone, the greedy action is tanh of the inner actor's mean.
    with th.no_grad():
        o, _ = inner_only.policy.obs_to_tensor(obs)
        mean = inner_only.actor._inputs(o)[0]
    np.testing.assert_allclose(actions, th.tanh(mean).numpy(), atol=1e-6)
    # With an env, the loaded model has its HER buffer again and trains on without the knowledge.
    again = load(path, "sac", knowledge=[], env=make_env(REACH, seed=1))
    assert isinstance(again.replay_buffer, HerReplayBuffer)
    again.learn(120)  # the replay buffer is not saved, so collect from scratch
    assert again.policy.knowledge_names == []


def test_sac_kgrl_log_prob_is_the_exact_mixture_density(saved_sac):
    model, _, obs = saved_sac
    o, _ = model.policy.obs_to_tensor(obs)
    th.manual_seed(0)
    actions, log_prob = model.actor.action_log_prob(o)
    assert actions.shape == (4, 4) and log_prob.shape == (4,)
    assert bool(((actions >= -1) & (actions <= 1)).all())
    d = model.actor.get_distribution(o)
    # Re-scoring the same actions through atanh gives the same mixture density.
    th.testing.assert_close(d.log_prob(actions.detach().clone()), log_prob.detach(), rtol=1e-3, atol=1e-3)


@pytest.mark.expensive
def test_her_relabelled_goals_reach_the_knowledge_inside_the_actor():
    seen: list[th.Tensor] = []

    def recording(obs: dict[str, th.Tensor]) -> tuple[th.Tensor, th.Tensor]:
        if obs["desired_goal"].shape[0] > 1:  # training batches, not the single-env rollout
            seen.append(obs["desired_goal"].detach().clone())
        return move_to_goal.fn(obs)

    kg = Knowledge("recording_move_to_goal", recording, "gaussian", action_dim=4)
    model = tiny_sac([kg])
    model.learn(200)
    assert seen, "the knowledge was never called on a training batch"
    buf = model.replay_buffer
    assert isinstance(buf, HerReplayBuffer)
    n = buf.pos
    stored_goals = buf.observations["desired_goal"][:n, 0]
    achieved = buf.next_observations["achieved_goal"][:n, 0]
    goals = th.cat(seen).numpy()

    def matches(rows: np.ndarray, table: np.ndarray) -> np.ndarray:
        return (np.abs(rows[:, None, :] - table[None, :, :]).max(-1) < 1e-6).any(1)

    relabelled = ~matches(goals, stored_goals)
    # HER "future" with 4 sampled goals relabels 80% of a batch: the knowledge saw those new goals,
    # and each one is a goal the gripper actually achieved later in its episode.
    assert 0.6 < relabelled.mean() < 0.95
    assert matches(goals[relabelled], achieved).all()

    # And the knowledge component inside the actor is the rule applied to the sampled batch.
    data = buf.sample(32, env=model.get_vec_normalize_env())
    d = model.actor.get_distribution(data.observations)
    expected = knowledge_pre_tanh_mean(move_to_goal.fn(data.observations)[0].clamp(-1, 1))
    th.testing.assert_close(d.means[:, 1], expected.to(d.means.dtype))


@pytest.mark.expensive
def test_kgrl_sac_runs_with_dict_obs_through_the_runner(tmp_path):
    from kgrl.experiments.config import resolve_config
    from kgrl.experiments.runner import train

    cfg = resolve_config(
        env=MODIFIED,
        algo="sac",
        overrides={"timesteps": 120, "eval_episodes": 2, "checkpoint_freq": 100},
    )
    cfg.algorithm.algo_kwargs.update(learning_starts=60, batch_size=32, buffer_size=2_000)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        run_dir, result = train(cfg, tmp_path / "run", progress_bar=False)
    assert (run_dir / "model.zip").is_file() and (run_dir / "eval.json").is_file()
    assert list((run_dir / "checkpoints").glob("ckpt-*/replay_buffer.npz"))
    assert result.knowledge == ["move_to_goal"]
    # Without an env (as `kgrl eval` loads) a HER model still loads, for prediction.
    model = load(run_dir / "model.zip", "sac")
    assert model.policy.knowledge_names == ["move_to_goal"]
    obs = make_env(MODIFIED, seed=5).reset()
    assert model.predict(obs, deterministic=True)[0].shape == (1, 4)


@pytest.mark.learning  # a learning test in a unit file: the budget and seeds of tests/learning/
@pytest.mark.parametrize("seed", [0, 2])
def test_sac_kgrl_learns_fetch_reach(seed: int):
    # The paper's method (plain SAC with KGRLSACPolicy). Measured on one Intel machine (2026-12-14,
    # seeds 0-3, 20 greedy episodes every 500 steps, learning_starts 300): success 0.05-1.0 untrained
    # (the random keys decide whom it follows), 1.0 by 500 steps on every seed with a mean weight of
    # 1.0 on the rule. The budget is 6x that; plain SAC needs 12k-16k steps (docs/results/fetch_reach.md).
    model = tiny_sac(
        ["move_to_goal"],
        seed=seed,
        learning_starts=300,
        batch_size=256,
        learning_rate=1e-3,
        buffer_size=100_000,
        policy_kwargs=dict(net_arch=[64, 64], knowledge=["move_to_goal"], key_query_arch=[32], d_k=4),
    )
    eval_env = make_env(REACH, n_envs=10, seed=10_000)
    first_obs = eval_env.reset()
    steps, history = learn_until(
        model, lambda: evaluate(model, eval_env, 20, deterministic=True).success_rate, 0.9, budget=3_000, every=500
    )
    assert steps is not None, f"success never reached 0.9 in 3k steps (seed {seed}): {history}"
    # It got there by attending to the rule: an inner policy this young cannot reach on its own.
    weight = float(model.policy.knowledge_weights(first_obs)["move_to_goal"].mean())
    assert weight > 0.5, f"success {history[-1]:.2f} at {steps} steps with a mean weight of {weight:.2f} on the rule"


def test_ppo_kgrl_on_fetch_reach_with_move_to_goal():
    from stable_baselines3 import PPO
    from stable_baselines3.common.torch_layers import CombinedExtractor

    from kgrl.policies.actor_critic import KGRLActorCriticPolicy

    env = make_env(REACH, n_envs=2, seed=0)
    model = PPO(
        KGRLActorCriticPolicy,
        env,
        n_steps=64,
        batch_size=64,
        n_epochs=2,
        seed=0,
        policy_kwargs=dict(
            knowledge=["move_to_goal"], d_k=4, key_query_arch=[32], features_extractor_class=CombinedExtractor
        ),
    )
    model.learn(256)
    obs = env.reset()
    actions, _ = model.predict(obs, deterministic=True)
    assert actions.shape == (2, 4) and bool(np.all(np.abs(actions) <= 1.0))
    o, _ = model.policy.obs_to_tensor(obs)
    with th.no_grad():
        log_prob = model.policy.evaluate_actions(o, th.as_tensor(actions))[1]
    assert log_prob.shape == (2,) and bool(th.isfinite(log_prob).all())
    assert set(model.policy.knowledge_weights(obs)) == {"inner", "move_to_goal"}


# --------------------------------------------------------------------------------------------------
# inner_sac: InnerPolicySAC trains the inner policy as a SAC actor of its own
# --------------------------------------------------------------------------------------------------
def _inner_and_attention(model: SAC) -> tuple[dict[str, th.Tensor], dict[str, th.Tensor]]:
    inner, attention = {}, {}
    for name, p in model.policy.actor.named_parameters():
        (attention if name.startswith("kgrl.") else inner)[name] = p.detach().clone()
    return inner, attention


def counting_inner_steps(model: InnerPolicySAC) -> list[int]:
    """Count the model's inner steps, noting SAC's own update count at each."""
    seen: list[int] = []
    step = model.inner_step

    def counted(batch_size: int, batch=None) -> tuple[float, float]:
        seen.append(model._n_updates)
        return step(batch_size, batch)

    model.inner_step = counted  # type: ignore[method-assign]
    return seen


def test_inner_sac_step_moves_only_the_inner_policy():
    model = tiny_sac(["move_to_goal"], algo=InnerPolicySAC, learning_starts=60)
    model.learn(80)  # fill the buffer; SAC and the inner policy have trained 20 steps each
    inner_before, attention_before = _inner_and_attention(model)
    critic_before = {n: p.detach().clone() for n, p in model.policy.critic.named_parameters()}
    # SAC's own actor loss leaves gradients on the critics until its next critic step; ours adds none.
    grads_before = {n: None if p.grad is None else p.grad.clone() for n, p in model.policy.critic.named_parameters()}
    alpha_before = model.inner_log_ent_coef.item()
    loss, alpha = model.inner_step(64)
    assert np.isfinite(loss) and alpha == pytest.approx(np.exp(alpha_before), rel=1e-3)
    inner_after, attention_after = _inner_and_attention(model)
    for name in ("latent_pi.0.weight", "mu.weight", "log_std.weight"):
        assert not th.equal(inner_before[name], inner_after[name]), name
    for name, value in attention_before.items():
        th.testing.assert_close(attention_after[name], value, rtol=0, atol=0, msg=f"{name} moved")
    for name, p in model.policy.critic.named_parameters():
        th.testing.assert_close(p.detach(), critic_before[name], rtol=0, atol=0)
        if grads_before[name] is None:
            assert p.grad is None, f"gradient left on critic parameter {name}"
        else:
            th.testing.assert_close(p.grad, grads_before[name], rtol=0, atol=0, msg=f"{name}'s gradient changed")
    assert model.inner_log_ent_coef.item() != alpha_before  # its own temperature is tuned


def test_inner_step_scores_actions_as_sb3s_squashed_gaussian():
    from stable_baselines3.common.distributions import SquashedDiagGaussianDistribution

    model = tiny_sac(["move_to_goal"], algo=InnerPolicySAC, learning_starts=60)
    model.learn(64)
    batch = model.replay_buffer.sample(32)
    mean, log_std = model.actor.inner_params(batch.observations)
    th.manual_seed(3)
    actions, log_prob = model._inner_dist.log_prob_from_params(mean, log_std)
    # With the knowledge removed, the mixture is the inner policy alone: both score an action alike.
    model.policy.set_knowledge([])
    mixture = model.actor.get_distribution(batch.observations)
    th.testing.assert_close(mixture.log_prob(actions, model._inner_dist.gaussian_actions), log_prob)
    assert isinstance(model._inner_dist, SquashedDiagGaussianDistribution)


@pytest.mark.expensive
def test_inner_sac_runs_in_sacs_train_after_sacs_own_update():
    from stable_baselines3.common.logger import configure

    model = tiny_sac(["move_to_goal"], algo=InnerPolicySAC, learning_starts=60)
    model.set_logger(configure(None, []))
    seen = counting_inner_steps(model)
    model.learn(100)
    # One inner step per SAC gradient step, each after SAC's own update of that round (not during
    # collection): SAC's update count is already up to date when the inner steps run.
    assert len(seen) == model._n_updates == 100 - 60
    assert seen == list(range(1, 41))
    assert "train/inner_ent_coef" in model.logger.name_to_value


@pytest.mark.expensive
def test_inner_sac_follows_sacs_schedule_in_episodes_and_gradient_steps():
    # Fetch episodes are 50 steps, so episodes end at steps 50, 100, 150 and 200; the first comes before
    # learning_starts, so 3 rounds of 3 updates.
    model = tiny_sac(
        ["move_to_goal"], algo=InnerPolicySAC, learning_starts=60, train_freq=(1, "episode"), gradient_steps=3
    )
    seen = counting_inner_steps(model)
    model.learn(200)
    assert seen == [3, 3, 3, 6, 6, 6, 9, 9, 9]
    # gradient_steps=-1: as many updates as environment steps since the last round.
    model = tiny_sac(["move_to_goal"], algo=InnerPolicySAC, learning_starts=60, train_freq=5, gradient_steps=-1)
    seen = counting_inner_steps(model)
    model.learn(100)
    assert len(seen) == model._n_updates == 100 - 60


def test_shared_inner_batch_is_sacs_own_batch_of_the_same_update():
    model = tiny_sac(["move_to_goal"], algo=InnerPolicySAC, learning_starts=60, gradient_steps=2, inner_batch="shared")
    drawn, given = [], []
    sample, step = model.replay_buffer.sample, model.inner_step

    def counted_sample(*args, **kwargs):
        drawn.append(sample(*args, **kwargs))
        return drawn[-1]

    def recorded_step(batch_size, batch=None):
        given.append(batch)
        return step(batch_size, batch)

    model.replay_buffer.sample = counted_sample
    model.inner_step = recorded_step
    model.learn(70)  # 10 rounds of 2 updates
    assert len(drawn) == len(given) == 20  # one sample per update, where "fresh" draws two
    assert all(g is d for g, d in zip(given, drawn))
    assert model.replay_buffer.sample is counted_sample  # put back as it was after each round
    from kgrl.errors import ConfigError

    with pytest.raises(ConfigError, match="inner_batch must be 'fresh' or 'shared'"):
        tiny_sac(["move_to_goal"], algo=InnerPolicySAC, learning_starts=60, inner_batch="both")


@pytest.mark.expensive
def test_inner_sac_save_load_keeps_its_temperature_and_optimizer(tmp_path):
    model = tiny_sac(["move_to_goal"], algo=InnerPolicySAC, learning_starts=60, inner_target_entropy=-2.5)
    model.learn(120)
    alpha = model.inner_log_ent_coef.detach().clone()
    assert alpha.item() != 0.0  # it moved from its initial log 1
    model.save(tmp_path / "model.zip")
    # kgrl.load knows a saved InnerPolicySAC by its data; SB3's load of the class itself needs the env for HER.
    direct = InnerPolicySAC.load(tmp_path / "model.zip", env=make_env(REACH, seed=1))
    for loaded in (load(tmp_path / "model.zip", "sac"), direct):
        assert isinstance(loaded, InnerPolicySAC)
        th.testing.assert_close(loaded.inner_log_ent_coef.detach(), alpha, rtol=0, atol=0)
        assert loaded._inner_target == -2.5
        saved = model.inner_ent_coef_optimizer.state_dict()["state"][0]
        state = loaded.inner_ent_coef_optimizer.state_dict()["state"][0]
        assert int(state["step"]) == int(saved["step"]) == 120 - 60
        th.testing.assert_close(state["exp_avg"], saved["exp_avg"])
        # The optimizer still steps the loaded temperature itself (not a copy of it).
        assert loaded.inner_ent_coef_optimizer.param_groups[0]["params"][0] is loaded.inner_log_ent_coef
    # It trains on from there (the replay buffer is not in model.zip: collect again from scratch).
    again = load(tmp_path / "model.zip", "sac", env=make_env(REACH, seed=1))
    again.learn(80)
    assert again.inner_ent_coef_optimizer.state_dict()["state"][0]["step"] > 120 - 60


def test_inner_sac_is_chosen_by_the_config_and_refuses_other_policies():
    from kgrl.errors import ConfigError
    from kgrl.experiments.build import algo_class_for
    from kgrl.experiments.config import resolve_config

    assert resolve_config(env=REACH, algo="sac").extras.inner_sac  # the SAC presets turn it on
    assert algo_class_for(resolve_config(env=REACH, algo="sac")) is InnerPolicySAC
    assert algo_class_for(resolve_config(env=REACH, algo="sac", overrides={"inner_sac": False})) is SAC
    plain = resolve_config(env=REACH, algo="sac", overrides={"method": "rl"})
    assert algo_class_for(plain) is SAC  # plain SAC has no inner policy to train apart
    with pytest.raises(ConfigError, match="KGRLSACPolicy"):
        InnerPolicySAC("MultiInputPolicy", make_env(REACH, seed=0), learning_starts=10, buffer_size=100)
    with pytest.raises(ConfigError, match=r"inner_sac.*algo sac"):
        resolve_config(env="MiniGrid-Empty-5x5-v0", algo="ppo", overrides={"inner_sac": True})
    # The handover comes with inner_sac, and goes with it.
    assert resolve_config(env=REACH, algo="sac").extras.handover == 0.2
    assert resolve_config(env=REACH, algo="sac", overrides={"inner_sac": False}).extras.handover == 0.0
    assert resolve_config(env=REACH, algo="sac", overrides={"method": "rl"}).extras.handover == 0.0
    with pytest.raises(ConfigError, match=r"handover 0.3 .*needs inner_sac"):
        resolve_config(env=REACH, algo="sac", overrides={"inner_sac": False, "handover": 0.3})
    with pytest.raises(ConfigError, match=r"handover is a fraction.*0.6"):
        resolve_config(env=REACH, algo="sac", overrides={"handover": 0.6})
    # Every SAC preset attends with both, where it has knowledge: without any, the mixture is the inner policy.
    pendulum = resolve_config(env="Pendulum-v1", algo="sac", overrides={"knowledge": ["pendulum_swing_up"]})
    assert (pendulum.extras.inner_sac, pendulum.extras.handover, pendulum.extras.shared_temperature) == (
        True,
        0.2,
        True,
    )
    assert not resolve_config(env=REACH, algo="sac").extras.shared_temperature  # Fetch tunes the mixture's own
    bare = resolve_config(env="Pendulum-v1", algo="sac")
    assert (bare.method, bare.knowledge, bare.extras.inner_sac, bare.extras.handover) == ("kgrl", [], False, 0.0)
    assert not bare.extras.shared_temperature
    with pytest.raises(ConfigError, match=r"shared_temperature .*needs inner_sac"):
        resolve_config(env=REACH, algo="sac", overrides={"inner_sac": False, "shared_temperature": True})
    with pytest.raises(ConfigError, match=r"handover 0.2 .*at least one knowledge"):
        resolve_config(env="Pendulum-v1", algo="sac", overrides={"handover": 0.2})
    with pytest.raises(ConfigError, match=r"handover compares the inner policy with the knowledge.*none"):
        tiny_sac([], algo=InnerPolicySAC, handover_episodes=0.2)


# ------------------------------------------------------------------------------------------ handover


def test_closed_handover_acts_with_the_knowledge_and_measurement_rows_act_greedily():
    from kgrl.policies.sac import MEASURE_INNER, MEASURE_KNOWLEDGE, TRAIN

    model = tiny_sac(["move_to_goal"], algo=InnerPolicySAC, handover_episodes=0.2)
    actor = model.actor
    assert not model.handover_open and actor.acting_left_out == {"inner"}  # closed until the inner policy earns it
    obs = model.policy.obs_to_tensor(make_env(REACH, n_envs=3, seed=5).reset())[0]
    with th.no_grad():
        dist = actor.get_distribution(obs)
        means = th.tanh(dist.means)  # (3, 2, 4): the inner policy's mean, then the rule's
        log_w = dist.log_weights.clone()  # the attention's own (the distribution object is reused)
        for _ in range(20):
            actor(obs, deterministic=False)
            assert (actor.action_dist._choice[:, 0] == 0).all()  # the inner component is never drawn
        th.testing.assert_close(actor(obs, deterministic=True), means[:, 1])
        weights = model.policy.knowledge_weights(obs)  # what the agent acts by: the inner policy's is 0
        assert (weights["inner"] == 0).all() and np.allclose(weights["move_to_goal"], 1.0)
        model._episode_kinds = np.array([TRAIN, MEASURE_INNER, MEASURE_KNOWLEDGE])
        with actor.acting_rows(*model._episode_acting()):
            actions = actor(obs, deterministic=False)
    th.testing.assert_close(actions[1], means[1, 0])  # the inner policy alone, at its mean
    th.testing.assert_close(actions[2], means[2, 1])  # the knowledge alone, at its mean
    assert not th.allclose(actions[0], means[0, 1])  # a training row samples
    actor.leave_out_when_acting(())  # open: the attention chooses among all components again
    weights = model.policy.knowledge_weights(obs)
    np.testing.assert_allclose(weights["inner"], log_w[:, 0].exp().numpy(), rtol=1e-6)
    with th.no_grad():
        greedy = actor(obs, deterministic=True)
    th.testing.assert_close(greedy, means[th.arange(3), log_w.argmax(dim=1)])


def test_handover_opens_when_the_inner_policy_scores_as_well_as_the_knowledge():
    from stable_baselines3.common.logger import configure

    model = tiny_sac(["move_to_goal"], algo=InnerPolicySAC, handover_episodes=0.3, handover_window=3)
    model.num_timesteps = model.learning_starts  # past the warm-up
    model.set_logger(configure(None, []))
    model._episode_counted[:] = True

    def episode(kind: int, ret: float) -> None:
        model._episode_kinds[0] = kind
        model._episode_counted[0] = True
        model._track_handover(np.array([ret]), np.array([True]))

    for _ in range(3):
        episode(2, -20.0)  # the knowledge alone
        episode(1, -50.0)  # the inner policy alone, worse
    assert not model.handover_open and model.actor.acting_left_out == {"inner"}
    for ret in (-25.0, -15.0, -10.0):  # its last 3 average -16.7 >= the knowledge's -20
        episode(1, ret)
    assert model.handover_open and not model.actor.acting_left_out
    assert model._handover_returns["knowledge"] == [-20.0] * 3
    for _ in range(3):
        episode(1, -45.0)  # it got worse again: the knowledge takes back over
    assert not model.handover_open
    episode(0, -5.0)  # a training episode measures nothing
    assert model._handover_returns["inner"] == [-45.0] * 3 and model._handover_returns["knowledge"] == [-20.0] * 3


@pytest.mark.expensive
def test_handover_starts_its_episodes_again_when_sb3_resets_the_env():
    model = tiny_sac(["move_to_goal"], algo=InnerPolicySAC, learning_starts=60, handover_episodes=0.3)
    model.learn(130)  # 30 steps into the third episode
    assert model._episode_return[0] < 0 and model._episode_counted[0]
    # Loaded without its env state (force_reset), SB3 resets the env at the next learn: the partial
    # return of the episode that is gone must not be added to the next one.
    model._last_obs = None
    model._setup_learn(10, reset_num_timesteps=False)
    assert model._episode_return[0] == 0.0 and model._episode_counted[0]  # past the warm-up: it counts
    model._setup_learn(10, reset_num_timesteps=True)  # a fresh count: inside the warm-up again
    assert model._episode_return[0] == 0.0 and not model._episode_counted[0]


@pytest.mark.expensive
def test_handover_state_survives_save_and_load(tmp_path):
    model = tiny_sac(["move_to_goal"], algo=InnerPolicySAC, learning_starts=60, handover_episodes=0.3)
    model.learn(400)
    kinds = [k for k in model._handover_returns if model._handover_returns[k]]
    assert kinds  # some measurement episodes ran after the warm-up
    model.handover_open = True
    model.save(tmp_path / "model.zip")
    loaded = load(tmp_path / "model.zip", "sac")
    assert loaded.handover_open and not loaded.actor.acting_left_out and loaded.handover_episodes == 0.3
    assert loaded._handover_returns == model._handover_returns
    # Loaded with another number of envs, it measures per env as before, from fresh episodes.
    more = load(tmp_path / "model.zip", "sac", env=make_env(REACH, n_envs=2, seed=3))
    assert more._episode_kinds.shape == (2,) and more._handover_returns == model._handover_returns
    more.learning_starts = 120  # HER samples only finished episodes: 2 envs x 60 steps, one episode each
    more.learn(240)
    assert more.num_timesteps == 240


def test_shared_temperature_gives_sac_the_inner_steps_temperature():
    from kgrl.errors import ConfigError

    model = tiny_sac(["move_to_goal"], algo=InnerPolicySAC, shared_temperature=True)
    model.learn(100)  # 40 updates after the 60 random steps
    assert model.inner_log_ent_coef.item() != 0.0  # the inner temperature was tuned...
    th.testing.assert_close(model.log_ent_coef.detach(), model.inner_log_ent_coef.detach(), rtol=0, atol=0)
    alone = tiny_sac(["move_to_goal"], algo=InnerPolicySAC)
    alone.learn(100)  # ...and without sharing, SAC tunes its own
    assert alone.log_ent_coef.item() != alone.inner_log_ent_coef.item()
    with pytest.raises(ConfigError, match=r"shared_temperature.*ent_coef='auto'"):
        tiny_sac(["move_to_goal"], algo=InnerPolicySAC, shared_temperature=True, ent_coef=0.1)
