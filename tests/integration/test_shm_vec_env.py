"""``SharedMemoryVecEnv`` steps the same trajectories as ``DummyVecEnv`` (issue 12).

Each test starts worker processes (about a second each, forkserver), so the envs are few and small.
"""

from __future__ import annotations

import pickle
import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv

from kgrl.envs import make_env
from kgrl.envs.factory import make_single_env
from kgrl.envs.shm_vec_env import PipelinedSharedMemoryVecEnv, SharedMemoryVecEnv, WorkerError
from kgrl.experiments.checkpoints import env_state_restorable


def both(env_id: str, n_envs: int, n_workers: int) -> tuple[DummyVecEnv, SharedMemoryVecEnv]:
    def make(cls, **kwargs):
        return make_vec_env(
            make_single_env, n_envs=n_envs, seed=3, env_kwargs={"spec": env_id}, vec_env_cls=cls, vec_env_kwargs=kwargs
        )

    return make(DummyVecEnv), make(SharedMemoryVecEnv, n_workers=n_workers)


def same_obs(a, b) -> bool:
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(same_obs(a[k], b[k]) for k in a)
    return a.dtype == b.dtype and a.shape == b.shape and np.array_equal(a, b)


def same_infos(a: list[dict], b: list[dict]) -> bool:
    for x, y in zip(a, b, strict=True):
        if x.keys() != y.keys():
            return False
        for k in x:
            if k == "terminal_observation":
                if not same_obs(x[k], y[k]):
                    return False
            elif k == "episode":
                if (x[k]["r"], x[k]["l"]) != (y[k]["r"], y[k]["l"]):  # "t" is the wall-clock time
                    return False
            elif x[k] != y[k]:
                return False
    return True


def step_both(dummy, shm, actions) -> int:
    """Step both envs with the same actions; assert every output agrees; return the episodes ended."""
    ended = 0
    for t, a in enumerate(actions):
        (oa, ra, da, ia), (ob, rb, db, ib) = dummy.step(a), shm.step(a)
        assert same_obs(oa, ob), t
        assert ra.dtype == rb.dtype and np.array_equal(ra, rb), t
        assert da.dtype == db.dtype and np.array_equal(da, db), t
        assert same_infos(ia, ib), t
        ended += int(da.sum())
    return ended


@pytest.mark.expensive
def test_minigrid_trajectories_are_dummy_vec_envs_across_resets_and_a_pickle():
    # 5 envs on 3 workers: slices of 2, 2 and 1; DoorKey-5x5 ends episodes often (time limit 250)
    dummy, shm = both("MiniGrid-DoorKey-5x5-v0", 5, 3)
    try:
        assert shm._sizes == [2, 2, 1]
        assert same_obs(dummy.reset(), shm.reset())
        rng = np.random.default_rng(0)
        ended = step_both(dummy, shm, rng.integers(0, 7, (260, 5)))
        assert ended >= 5  # every env has been through an automatic reset
        assert dummy.reset_infos == shm.reset_infos
        # a checkpoint pickles the vec env: the copy steps on from the same env states
        assert env_state_restorable(shm)
        copy = pickle.loads(pickle.dumps(shm))
        shm.close()
        shm = copy
        step_both(dummy, shm, rng.integers(0, 7, (40, 5)))
        dummy.seed(11)
        shm.seed(11)
        assert same_obs(dummy.reset(), shm.reset())
        step_both(dummy, shm, rng.integers(0, 7, (20, 5)))
    finally:
        dummy.close()
        shm.close()


@pytest.mark.expensive
def test_box_actions_shared_or_sent_and_the_attribute_calls():
    dummy, shm = both("Pendulum-v1", 3, 2)
    try:
        assert same_obs(dummy.reset(), shm.reset())
        rng = np.random.default_rng(1)
        f32 = rng.uniform(-2, 2, (30, 3, 1)).astype(np.float32)  # the dtype SB3 passes: shared memory
        f64 = rng.uniform(-2, 2, (30, 3, 1))  # another dtype: sent as it is, as DummyVecEnv passes it
        step_both(dummy, shm, f32)
        step_both(dummy, shm, f64)
        assert shm.get_attr("spec", indices=[2])[0].id == "Pendulum-v1"
        shm.set_attr("marker", 7, indices=[0, 2])
        assert shm.get_attr("marker", indices=[0, 2]) == [7, 7]
        assert not shm.has_attr("marker")  # env 1 has none
        assert shm.env_method("get_wrapper_attr", "marker", indices=2) == [7]
        assert shm.env_is_wrapped(Monitor) == [True, True, True]
    finally:
        dummy.close()
        shm.close()


@pytest.mark.expensive
def test_fetch_dict_observations_and_no_env_state_to_pickle():
    pytest.importorskip("gymnasium_robotics")
    dummy, shm = both("FetchReach-v4", 2, 2)
    try:
        assert same_obs(dummy.reset(), shm.reset())
        actions = np.random.default_rng(2).uniform(-1, 1, (55, 2, 4)).astype(np.float32)
        assert step_both(dummy, shm, actions) == 2  # the 50-step time limit, then the automatic reset
        assert not env_state_restorable(shm)  # MuJoCo envs rebuild themselves on unpickling
    finally:
        dummy.close()
        shm.close()


class FailsAtStep(gym.Wrapper):
    def step(self, action):
        raise ValueError("broken env")


def _broken() -> gym.Env:
    return FailsAtStep(gym.make("CartPole-v1"))


@pytest.mark.expensive
def test_an_env_error_names_the_worker_and_its_envs_and_the_vec_env_still_closes():
    env = SharedMemoryVecEnv([lambda: gym.make("CartPole-v1"), _broken], n_workers=2)
    env.reset()
    with pytest.raises(WorkerError, match=r"worker 1 \(envs 1-1\) failed while stepping(.|\n)*broken env"):
        env.step(np.zeros(2, dtype=np.int64))
    env.close()
    assert all(p.poll() is not None for p in env._processes)  # every worker has exited


def _unbuildable() -> gym.Env:
    raise ValueError("this env cannot be built")


@pytest.mark.expensive
def test_an_env_that_cannot_be_built_in_a_worker_is_named():
    with pytest.raises(WorkerError, match=r"worker 1 \(envs 1-1\) failed while starting(.|\n)*cannot be built"):
        SharedMemoryVecEnv([lambda: gym.make("CartPole-v1"), _unbuildable], n_workers=2)


@pytest.mark.expensive
def test_ppo_trains_the_same_on_both_vec_envs_on_one_thread_and_shm_updates_on_two():
    from kgrl.envs.shm_vec_env import available_cpus
    from kgrl.experiments.build import build_model, env_spec
    from kgrl.experiments.config import resolve_config

    params = {}
    for vec_env, train_threads in (("dummy", 0), ("shm", 1), ("shm", 0)):
        overrides = {"n_envs": 4, "vec_env": vec_env, "algo_kwargs": {"n_steps": 32, "batch_size": 64}}
        cfg = resolve_config("MiniGrid-DoorKey-5x5-v0", "ppo", overrides={**overrides, "train_threads": train_threads})
        env = make_env(env_spec(cfg), n_envs=cfg.envs.n_envs, seed=cfg.seed, vec_env=cfg.envs.vec_env)
        model = build_model(cfg, env)
        # The update takes the second core where the env workers idle during it, unless told otherwise.
        auto = 2 if vec_env == "shm" and available_cpus() >= 2 else None
        assert model.update_threads() == (train_threads or auto)
        model.learn(256)
        params[vec_env, train_threads] = [p.detach().clone() for p in model.policy.parameters()]
        env.close()
    assert all(th.equal(a, b) for a, b in zip(params["dummy", 0], params["shm", 1], strict=True))


def test_auto_is_shm_for_many_envs_on_several_cores_and_dummy_otherwise(monkeypatch):
    from kgrl.envs import factory

    monkeypatch.setattr(factory, "_cpus_per_run", None)
    monkeypatch.setattr(factory.os, "sched_getaffinity", lambda pid: {0, 1}, raising=False)
    assert factory.resolve_vec_env("auto", 16) == "shm"
    assert factory.resolve_vec_env("auto", 4) == "dummy"  # test-sized runs: the messages would cost more
    factory.set_cpus_per_run(1)  # a sweep's cell: one core
    assert factory.resolve_vec_env("auto", 16) == "dummy"
    assert factory.resolve_vec_env("shm", 16) == "shm"  # asked for by name: as asked
    with pytest.raises(ValueError, match="vec_env must be 'auto' or one of 'dummy', 'subproc', 'shm'"):
        factory.resolve_vec_env("threads", 16)


@pytest.mark.expensive
def test_a_script_without_a_main_guard_runs_once(tmp_path):
    # multiprocessing's spawn would import this script again in each worker and run it twice
    script = tmp_path / "train_here.py"
    script.write_text(
        "import numpy as np\n"
        "from kgrl.envs import make_env\n"
        "print('started', flush=True)\n"
        "env = make_env('MiniGrid-Empty-5x5-v0', n_envs=4, vec_env='shm')\n"
        "env.reset()\n"
        "for a in np.zeros((20, 4), dtype=np.int64):\n"
        "    env.step(a)\n"
        "env.close()\n"
        "print('done')\n"
    )
    out = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=120, check=True)
    assert out.stdout.split() == ["started", "done"]


@pytest.mark.expensive
def test_a_pipelined_vec_envs_slices_step_as_dummy_vec_env_and_it_pickles_pipelined():
    dummy, _ = both("MiniGrid-DoorKey-5x5-v0", 5, 2)
    shm = make_vec_env(
        make_single_env,
        n_envs=5,
        seed=3,
        env_kwargs={"spec": "MiniGrid-DoorKey-5x5-v0"},
        vec_env_cls=PipelinedSharedMemoryVecEnv,
        vec_env_kwargs={"n_workers": 2},
    )
    try:
        assert shm.pipelined and shm.slices == [(0, 3), (3, 2)] and len(shm._processes) == 2  # no slice here
        assert same_obs(dummy.reset(), shm.reset())
        rng = np.random.default_rng(1)
        for t, a in enumerate(rng.integers(0, 7, (260, 5))):
            oa, ra, da, ia = dummy.step(a)
            shm.step_slice_async(1, a[3:])  # the second slice first: the order of the sends is free
            shm.step_slice_async(0, a[:3])
            with pytest.raises(RuntimeError, match="slice 0 is stepping already"):
                shm.step_slice_async(0, a[:3])
            parts = [shm.step_slice_wait(0), shm.step_slice_wait(1)]
            assert same_obs(oa, np.concatenate([p[0] for p in parts])), t
            assert np.array_equal(ra, np.concatenate([p[1] for p in parts])), t
            assert np.array_equal(da, np.concatenate([p[2] for p in parts])), t
            assert same_infos(ia, [i for p in parts for i in p[3]]), t
        assert dummy.reset_infos == shm.reset_infos
        copy = pickle.loads(pickle.dumps(shm))
        assert copy.pipelined and type(copy) is PipelinedSharedMemoryVecEnv
        copy.close()
    finally:
        dummy.close()
        shm.close()


def _ppo(vec_env: str, n_envs: int = 4, n_steps: int = 32, **overrides):
    from kgrl.experiments.build import build_model, env_spec
    from kgrl.experiments.config import resolve_config

    algo_kwargs = {"n_steps": n_steps, "batch_size": 64}
    overrides = {"n_envs": n_envs, "vec_env": vec_env, "algo_kwargs": algo_kwargs, **overrides}
    cfg = resolve_config("MiniGrid-DoorKey-5x5-v0", "ppo", overrides=overrides)
    env = make_env(env_spec(cfg), n_envs=n_envs, seed=cfg.seed, vec_env=vec_env)
    return build_model(cfg, env), env


@pytest.mark.expensive
@pytest.mark.parametrize("semantics", ["sb3", "torch_ac"])
def test_double_buffered_rollouts_collect_the_sequential_transitions_for_the_same_actions(semantics):
    """Fed the same actions (a function of each observation), the pipelined rollout fills the buffer as SB3's
    sequential loop does: observations, actions, rewards (time-limit bootstraps included), episode starts,
    values and log-probabilities, returns and advantages, and where the envs are after it."""
    from stable_baselines3.common.callbacks import CallbackList

    def same_actions(policy):
        def forward(obs, deterministic=False):
            flat = obs.reshape(len(obs), -1).float()
            actions = (flat.sum(1) * 7 + flat[:, 0]).long() % 7  # any fixed function of the observation
            return actions, flat.mean(1, keepdim=True) / 10, -flat[:, 1] / 100

        policy.forward = forward
        policy.predict_values = lambda obs: obs.reshape(len(obs), -1).float().mean(1, keepdim=True) / 10

    buffers = {}
    for vec_env in ("shm", "shm_pipelined"):
        # DoorKey-5x5's time limit is 250 steps: 300 steps of 5 envs pass through time-limit ends
        model, env = _ppo(vec_env, n_envs=5, n_steps=300, ppo_semantics=semantics)
        try:
            assert (vec_env == "shm_pipelined") == env.pipelined
            same_actions(model.policy)
            model._setup_learn(300 * 5, CallbackList([]))
            callback = CallbackList([])
            callback.init_callback(model)
            assert model.collect_rollouts(env, callback, model.rollout_buffer, n_rollout_steps=300)
            b = model.rollout_buffer
            buffers[vec_env] = (
                [
                    b.observations,
                    b.actions,
                    b.rewards,
                    b.episode_starts,
                    b.values,
                    b.log_probs,
                    b.returns,
                    b.advantages,
                ],
                model._last_obs.copy(),
                model._last_episode_starts.copy(),
                model.num_timesteps,
                [dict(i) for i in model.ep_info_buffer],
            )
        finally:
            env.close()
    seq, pipe = buffers["shm"], buffers["shm_pipelined"]
    for a, b in zip(seq[0], pipe[0], strict=True):
        assert a.dtype == b.dtype and np.array_equal(a, b)
    assert np.array_equal(seq[1], pipe[1]) and np.array_equal(seq[2], pipe[2]) and seq[3] == pipe[3] == 1500
    assert [(e["r"], e["l"]) for e in seq[4]] == [(e["r"], e["l"]) for e in pipe[4]] and len(seq[4]) >= 5


@pytest.mark.expensive
def test_a_double_buffered_run_is_the_same_run_for_its_seed_and_not_the_sequential_one():
    params = {}
    for name, vec_env in (("a", "shm_pipelined"), ("b", "shm_pipelined"), ("sequential", "shm")):
        model, env = _ppo(vec_env)
        model.learn(256)
        params[name] = [p.detach().clone() for p in model.policy.parameters()]
        env.close()
    assert all(th.equal(a, b) for a, b in zip(params["a"], params["b"], strict=True))
    assert not all(th.equal(a, b) for a, b in zip(params["a"], params["sequential"], strict=True))
