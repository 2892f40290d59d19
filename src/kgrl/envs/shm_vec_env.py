"""A vectorised env whose envs are stepped by a few worker processes, observations in shared memory.

SB3's ``SubprocVecEnv`` starts one process per env and pickles every observation through a pipe; for
many cheap envs (MiniGrid's) on few cores, that costs more than it saves over stepping them all in one
process (``DummyVecEnv``). :class:`SharedMemoryVecEnv` splits the envs into ``n_workers`` contiguous slices
(default: one per CPU core), each stepped one env after another as ``DummyVecEnv`` does: the first by
this process itself, the others by worker processes. Observations, rewards, dones and actions are
arrays in one memory-mapped file (in ``/dev/shm``); a step costs each worker one short message each
way, its infos (empty dicts on most steps). The workers are sent the step first, then this process
steps its own slice while they step theirs, so a worker's wake-up is hidden behind this process's work.

The workers are fresh interpreters (``python -c``), not forks (torch's threads) nor multiprocessing's
spawn, which imports the caller's ``__main__`` again: a script without ``if __name__ == "__main__"``
works as with ``DummyVecEnv``. The env functions travel by cloudpickle; the workers import with the
caller's ``sys.path`` (as ``PYTHONPATH``).

The semantics are ``DummyVecEnv``'s, env by env: the same seeds, the same automatic reset with
``terminal_observation`` and ``TimeLimit.truncated`` in the infos, the same dtypes (float32 rewards,
bool dones, observations cast to the space's dtype), so the same trajectories for the same seeds
(``tests/integration/test_shm_vec_env.py``). Pickling the vec env (as kgrl's checkpoints do) pickles the envs in
their workers and a copy starts workers of its own from them, so a resumed run steps on from the same
env states.
"""

from __future__ import annotations

import contextlib
import os
import pickle
import socket
import subprocess
import sys
import tempfile
import traceback
from collections.abc import Callable, Sequence
from multiprocessing.connection import Connection
from typing import Any

import cloudpickle
import gymnasium as gym
import numpy as np
from gymnasium import spaces
from stable_baselines3.common.vec_env.base_vec_env import VecEnv, VecEnvIndices, VecEnvObs, VecEnvStepReturn
from stable_baselines3.common.vec_env.patch_gym import _patch_env
from stable_baselines3.common.vec_env.util import dict_to_obs, obs_space_info


class WorkerError(RuntimeError):
    """An env raised inside a :class:`SharedMemoryVecEnv` worker; the message carries its traceback."""


def _action_layout(space: spaces.Space) -> tuple[tuple[int, ...], np.dtype] | None:
    """Shape and dtype of one env's action as SB3's algorithms pass it, or None (sent by message)."""
    if isinstance(space, spaces.Discrete):
        return (), np.dtype(np.int64)
    if isinstance(space, spaces.Box):
        return tuple(space.shape), np.dtype(np.float32)
    if isinstance(space, (spaces.MultiDiscrete, spaces.MultiBinary)):
        return tuple(space.shape), np.dtype(np.int64)
    return None


class _Buffers:
    """The shared arrays: numpy views of one memory-mapped file (in ``/dev/shm`` where there is one), which
    each worker maps again by its path."""

    def __init__(self, path: str, layout: dict[str, tuple[tuple[int, ...], str]]):
        self.path, self.layout = path, layout
        offsets, _ = _offsets(layout)
        self.arrays: dict[str, np.ndarray] = {
            name: np.memmap(path, dtype=np.dtype(dtype), mode="r+", offset=offsets[name], shape=shape)
            for name, (shape, dtype) in layout.items()
        }

    @classmethod
    def allocate(cls, layout: dict[str, tuple[tuple[int, ...], str]]) -> _Buffers:
        _, size = _offsets(layout)
        folder = "/dev/shm" if os.path.isdir("/dev/shm") and os.access("/dev/shm", os.W_OK) else None
        fd, path = tempfile.mkstemp(prefix="kgrl-vec-env-", dir=folder)
        try:
            os.ftruncate(fd, max(size, 1))
        finally:
            os.close(fd)
        return cls(path, layout)

    def remove(self) -> None:
        """Unlink the file (the mappings stay valid)."""
        with contextlib.suppress(FileNotFoundError):
            os.unlink(self.path)


def _offsets(layout: dict[str, tuple[tuple[int, ...], str]]) -> tuple[dict[str, int], int]:
    """Each array's byte offset in the file (64-byte aligned) and the file's size."""
    offsets, end = {}, 0
    for name, (shape, dtype) in layout.items():
        offsets[name] = end
        end += (int(np.prod(shape)) * np.dtype(dtype).itemsize + 63) // 64 * 64
    return offsets, end


def available_cpus() -> int:
    """The CPU cores this process may run on."""
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)


class _Slice:
    """One worker's envs, stepping them into the shared arrays; its answers are ``(status, value)``."""

    def __init__(self, envs: list[gym.Env], arrays: dict[str, np.ndarray], start: int):
        self.envs, self.arrays, self.start = envs, arrays, start
        self.obs_keys = [k for k in arrays if k.startswith("obs")]

    def _save_obs(self, i: int, obs: Any) -> None:
        for key in self.obs_keys:
            self.arrays[key][self.start + i] = obs if key == "obs" else obs[key[4:]]

    def handle(self, cmd: str, data: Any) -> tuple[str, Any]:
        from stable_baselines3.common.env_util import is_wrapped

        try:
            if cmd == "step":
                return "ok", self._step(data)
            if cmd == "reset":
                seeds, options = data
                reset_infos = {}
                for i, env in enumerate(self.envs):
                    extra = {"options": options[i]} if options[i] else {}
                    obs, reset_infos[i] = env.reset(seed=seeds[i], **extra)
                    self._save_obs(i, obs)
                return "ok", reset_infos
            if cmd == "call":  # (local indices, function of one env)
                local, fn = data
                return "ok", [fn(self.envs[i], is_wrapped) for i in local]
            if cmd == "pickle":
                return "ok", pickle.dumps(self.envs, protocol=pickle.HIGHEST_PROTOCOL)
            if cmd == "close":
                for env in self.envs:
                    env.close()
                return "ok", None
            return "error", f"unknown command {cmd!r}"
        except Exception:  # reported to the vec env, which raises it
            return "error", traceback.format_exc()

    def _step(self, actions: np.ndarray | None) -> tuple[list[dict[str, Any]], dict[int, dict[str, Any]]]:
        """DummyVecEnv.step_wait's loop over this slice's envs."""
        if actions is None:
            actions = self.arrays["actions"][self.start : self.start + len(self.envs)]
        rewards, dones = self.arrays["rewards"], self.arrays["dones"]
        infos, reset_infos = [], {}
        for i, env in enumerate(self.envs):
            obs, reward, terminated, truncated, info = env.step(actions[i])
            done = terminated or truncated
            info["TimeLimit.truncated"] = truncated and not terminated
            if done:
                info["terminal_observation"] = obs
                obs, reset_infos[i] = env.reset()
            rewards[self.start + i] = reward
            dones[self.start + i] = done
            self._save_obs(i, obs)
            infos.append(info)
        return infos, reset_infos


def _build(payload: bytes, from_states: bool) -> list[gym.Env]:
    return pickle.loads(payload) if from_states else [_patch_env(fn()) for fn in cloudpickle.loads(payload)]


def _worker_main(fd: int) -> None:
    """A worker process (``python -c``, a fresh interpreter: nothing of the parent's ``__main__`` runs
    again): read its envs and buffers, then answer commands until ``close``."""
    conn = Connection(fd)
    try:
        path, layout, payload, from_states, start = pickle.loads(conn.recv_bytes())
        part = _Slice(_build(payload, from_states), _Buffers(path, layout).arrays, start)
    except Exception:  # reported to the vec env, which raises it
        conn.send(("error", traceback.format_exc()))
        return
    conn.send(("ok", None))
    while True:
        try:
            cmd, data = conn.recv()
        except (EOFError, KeyboardInterrupt):
            break
        conn.send(part.handle(cmd, data))
        if cmd == "close":
            break
    conn.close()


class _InProcess:
    """The first slice, stepped by this process itself: a connection whose ``send`` does the work, so
    that it runs while the worker processes (sent their commands first) step theirs."""

    def __init__(self, part: _Slice):
        self.part, self.answer = part, None

    def send(self, message: tuple[str, Any]) -> None:
        self.answer = self.part.handle(*message)

    def recv(self) -> tuple[str, Any]:
        answer, self.answer = self.answer, None
        return answer

    def close(self) -> None:
        pass

    def poll(self) -> int | None:
        return 0

    def kill(self) -> None:
        pass

    def wait(self, timeout: float | None = None) -> int:
        return 0


class _Call:
    """A function of one env for the "call" command (a picklable class, so that spawned workers can load it)."""

    def __init__(self, kind: str, name: Any, args: tuple = (), kwargs: dict | None = None, value: Any = None):
        self.kind, self.name, self.args, self.kwargs, self.value = kind, name, args, kwargs or {}, value

    def __call__(self, env: gym.Env, is_wrapped: Callable[..., bool]) -> Any:
        if self.kind == "get":
            return env.get_wrapper_attr(self.name)
        if self.kind == "has":
            try:
                env.get_wrapper_attr(self.name)
                return True
            except AttributeError:
                return False
        if self.kind == "set":
            return setattr(env, self.name, self.value)
        if self.kind == "method":
            return env.get_wrapper_attr(self.name)(*self.args, **self.kwargs)
        if self.kind == "wrapped":
            return is_wrapped(env, self.name)
        if self.kind == "render":
            return env.render()
        if self.kind == "ezpickle":
            return isinstance(env.unwrapped, gym.utils.EzPickle)
        raise ValueError(self.kind)


def _slice_sizes(n_fns: int, n_workers: int | None, env_states: list[bytes] | None) -> list[int]:
    """How many envs each worker's slice holds: ``n_fns`` envs over ``n_workers`` (default: the CPUs this
    process may use), or the slices of a pickled :class:`SharedMemoryVecEnv` as they were."""
    if env_states is not None:
        sizes = [len(pickle.loads(s)) for s in env_states]
        n_envs, n_workers = sum(sizes), len(env_states)
    else:
        n_envs = n_fns
        n_workers = available_cpus() if n_workers is None else n_workers
    if n_envs < 1:
        raise ValueError("SharedMemoryVecEnv needs at least one env")
    if n_workers < 1:
        raise ValueError(f"n_workers must be >= 1, got {n_workers}")
    n_workers = min(n_workers, n_envs)
    if n_workers > 1 and os.name != "posix":
        raise ValueError("SharedMemoryVecEnv's worker processes need a POSIX system; use vec_env 'dummy'")
    if env_states is not None:
        return sizes
    return [len(part) for part in np.array_split(np.arange(n_envs), n_workers)]


class SharedMemoryVecEnv(VecEnv):
    """``DummyVecEnv``'s semantics, stepped by ``n_workers`` processes through shared memory (see the module).

    :param env_fns: functions that each build one env (as for ``DummyVecEnv``; pickled with cloudpickle).
    :param n_workers: slices of envs, each stepped by a process (default: the CPU cores this process may use;
        at most one per env). 1 steps every env here, as ``DummyVecEnv`` does.
    :param pipelined: every slice in a worker process, this process stepping none, so that it can compute one
        slice's actions while the others step (:meth:`step_slice_async`, :class:`kgrl.algos.KGRLPPO`'s
        double-buffered rollouts). False: the first slice is stepped here, while the workers step theirs.
    """

    def __init__(
        self,
        env_fns: Sequence[Callable[[], gym.Env]],
        n_workers: int | None = None,
        *,
        pipelined: bool = False,
        _env_states: list[bytes] | None = None,
    ):
        sizes = _slice_sizes(len(env_fns), n_workers, _env_states)
        n_envs = sum(sizes)
        self._starts = np.cumsum([0, *sizes[:-1]]).tolist()
        self._sizes = sizes
        self.pipelined = bool(pipelined) and len(sizes) > 1  # one slice: nothing to overlap
        self.waiting = False
        self._stepping: set[int] = set()  # the slices sent a step and not yet waited for
        self.closed = False

        self._conns: list[Any] = []  # one per slice; unless pipelined, the first is this process's own
        self._processes: list[Any] = []
        from_states = _env_states is not None
        payloads = (
            _env_states
            if from_states
            else [cloudpickle.dumps(list(env_fns[s : s + n])) for s, n in zip(self._starts, sizes)]
        )
        local = _build(payloads[0], from_states)  # the first slice's envs give the spaces
        first = local[0]
        observation_space, action_space = first.observation_space, first.action_space
        self.keys, shapes, dtypes = obs_space_info(observation_space)
        layout: dict[str, tuple[tuple[int, ...], str]] = {
            ("obs" if k is None else f"obs:{k}"): ((n_envs, *shapes[k]), np.dtype(dtypes[k]).str) for k in self.keys
        }
        layout["rewards"] = ((n_envs,), np.dtype(np.float32).str)
        layout["dones"] = ((n_envs,), np.dtype(bool).str)
        self._action_layout = _action_layout(action_space)
        if self._action_layout is not None:
            shape, dtype = self._action_layout
            layout["actions"] = ((n_envs, *shape), dtype.str)
        self._bufs = _Buffers.allocate(layout)
        here = 0 if self.pipelined else 1  # the slices this process steps itself
        if self.pipelined:
            for e in local:  # they gave the spaces; a worker steps the first slice's envs
                e.close()
            local = []
        else:
            self._conns.append(_InProcess(_Slice(local, self._bufs.arrays, 0)))
            self._processes.append(self._conns[0])
        self.num_envs = n_envs  # VecEnv.__init__ asks the envs for their render modes
        try:
            for payload, start in zip(payloads[here:], self._starts[here:]):
                self._start_worker(payload, from_states, start)
            self._gather("starting its envs", range(here, len(payloads)))
            self._bufs.remove()  # every worker has mapped it: nothing is left behind, even after a kill
        except BaseException:
            self._terminate()
            for e in local:
                e.close()
            raise
        super().__init__(n_envs, observation_space, action_space)
        self.metadata = first.metadata

    # -- workers ---------------------------------------------------------------------------------
    def _start_worker(self, payload: bytes, from_states: bool, start: int) -> None:
        """A fresh interpreter, not a fork (torch's threads) nor multiprocessing's spawn (which imports the
        parent's ``__main__`` again: a script without ``if __name__ == "__main__"`` would run twice)."""
        ours, theirs = socket.socketpair()
        code = f"from kgrl.envs.shm_vec_env import _worker_main; _worker_main({theirs.fileno()})"
        # A session of its own: Ctrl-C in a terminal reaches only the trainer, which closes the workers
        # (and a worker whose trainer died reads the end of its socket and exits).
        # The parent's import path, so that the worker imports this same kgrl (and the envs' modules) first.
        env = {**os.environ, "PYTHONPATH": os.pathsep.join(p for p in sys.path if p)}
        process = subprocess.Popen(
            [sys.executable, "-c", code], pass_fds=(theirs.fileno(),), start_new_session=True, env=env
        )
        theirs.close()
        conn = Connection(ours.detach())
        self._conns.append(conn)
        self._processes.append(process)
        conn.send_bytes(pickle.dumps((self._bufs.path, self._bufs.layout, payload, from_states, start)))

    def _receive(self, w: int, doing: str) -> Any:
        try:
            status, value = self._conns[w].recv()
        except (EOFError, ConnectionError) as e:
            code = self._processes[w].poll()
            raise WorkerError(
                f"SharedMemoryVecEnv worker {w} (envs {self._starts[w]}-{self._starts[w] + self._sizes[w] - 1}) "
                f"died while {doing} (exit code {code}); rerun with vec_env='dummy' to see the env's own error"
            ) from e
        if status == "error":
            raise WorkerError(
                f"SharedMemoryVecEnv worker {w} (envs {self._starts[w]}-{self._starts[w] + self._sizes[w] - 1}) "
                f"failed while {doing}:\n{value}"
            )
        return value

    def _gather(self, doing: str, workers: Sequence[int] | None = None) -> list[Any]:
        """Every worker's answer (each has to be read, so that the pipes stay in step); then the first
        failure, if any, is raised."""
        answers, error = [], None
        for w in range(len(self._conns)) if workers is None else workers:
            try:
                answers.append(self._receive(w, doing))
            except WorkerError as e:
                answers.append(None)
                error = error or e
        if error is not None:
            raise error
        return answers

    def _terminate(self) -> None:
        for c in self._conns:
            c.close()  # a worker still waiting for a command reads the end and exits
        for p in self._processes:
            try:
                p.wait(timeout=5)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
        self._bufs.remove()
        self.closed = True

    def _by_worker(self, indices: VecEnvIndices) -> list[tuple[int, list[int]]]:
        """``(worker, local indices)`` for the envs ``indices``, in the order of ``indices``' workers."""
        groups: dict[int, list[int]] = {}
        for i in self._get_indices(indices):
            w = int(np.searchsorted(self._starts, i, side="right")) - 1
            groups.setdefault(w, []).append(i - self._starts[w])
        return list(groups.items())

    def _call(self, fn: _Call, indices: VecEnvIndices = None) -> list[Any]:
        groups = self._by_worker(indices)
        for w, local in reversed(groups):
            self._conns[w].send(("call", (local, fn)))
        answers = self._gather(f"calling {fn.kind} {fn.name!r}", [w for w, _ in groups])
        return [x for answer in answers for x in answer]

    # -- one slice at a time (double-buffered rollouts) ---------------------------------------------
    @property
    def slices(self) -> list[tuple[int, int]]:
        """``(first env, number of envs)`` of each slice, in env order."""
        return list(zip(self._starts, self._sizes))

    def step_slice_async(self, w: int, actions: np.ndarray) -> None:
        """Send slice ``w`` its envs' actions (``(size, ...)``) and return at once; :meth:`step_slice_wait`
        takes the result. In a pipelined vec env a worker steps it while this process goes on."""
        if self.waiting or w in self._stepping:
            raise RuntimeError(f"slice {w} is stepping already: wait for it first")
        s, n = self._starts[w], self._sizes[w]
        actions = np.asarray(actions)
        shared = self._action_layout is not None and actions.dtype == self._action_layout[1]
        if shared:
            self._bufs.arrays["actions"][s : s + n] = actions
        self._conns[w].send(("step", None if shared else actions))
        self._stepping.add(w)

    def step_slice_wait(self, w: int) -> tuple[VecEnvObs, np.ndarray, np.ndarray, list[dict[str, Any]]]:
        """Slice ``w``'s step, as ``step_wait`` gives all envs': its observations, rewards, dones and infos."""
        if w not in self._stepping:
            raise RuntimeError(f"slice {w} was not sent a step")
        self._stepping.discard(w)
        infos, reset_infos = self._receive(w, "stepping")
        s, n = self._starts[w], self._sizes[w]
        for i, info in reset_infos.items():
            self.reset_infos[s + i] = info
        arrays = self._bufs.arrays
        obs = {k: arrays["obs" if k is None else f"obs:{k}"][s : s + n].copy() for k in self.keys}
        return (
            dict_to_obs(self.observation_space, obs),
            arrays["rewards"][s : s + n].copy(),
            arrays["dones"][s : s + n].copy(),
            infos,
        )

    # -- VecEnv ----------------------------------------------------------------------------------
    def step_async(self, actions: np.ndarray) -> None:
        actions = np.asarray(actions)
        shared = self._action_layout is not None and actions.dtype == self._action_layout[1]
        shared = shared and actions.shape == self._bufs.arrays["actions"].shape
        if shared:
            self._bufs.arrays["actions"][...] = actions
        for w in reversed(range(len(self._conns))):  # the worker processes first, then this process's slice
            s, n = self._starts[w], self._sizes[w]
            self._conns[w].send(("step", None if shared else actions[s : s + n]))
        self.waiting = True

    def step_wait(self) -> VecEnvStepReturn:
        self.waiting = False
        infos: list[dict[str, Any]] = []
        for w, (worker_infos, reset_infos) in enumerate(self._gather("stepping")):
            infos.extend(worker_infos)
            for i, info in reset_infos.items():
                self.reset_infos[self._starts[w] + i] = info
        arrays = self._bufs.arrays
        return self._obs(), arrays["rewards"].copy(), arrays["dones"].copy(), infos

    def reset(self) -> VecEnvObs:
        for w in reversed(range(len(self._conns))):
            s, n = self._starts[w], self._sizes[w]
            self._conns[w].send(("reset", (self._seeds[s : s + n], self._options[s : s + n])))
        for w, reset_infos in enumerate(self._gather("resetting")):
            for i, info in reset_infos.items():
                self.reset_infos[self._starts[w] + i] = info
        self._reset_seeds()
        self._reset_options()
        return self._obs()

    def _obs(self) -> VecEnvObs:
        arrays = self._bufs.arrays
        bufs = {k: arrays["obs" if k is None else f"obs:{k}"].copy() for k in self.keys}
        return dict_to_obs(self.observation_space, bufs)

    def close(self) -> None:
        if self.closed:
            return
        try:
            if self.waiting:
                self._gather("stepping")
            for w in sorted(self._stepping):
                self._receive(w, "stepping")
        except WorkerError:
            pass
        try:
            for conn in self._conns:
                conn.send(("close", None))
            self._gather("closing")
        except (WorkerError, OSError):
            pass
        self._terminate()

    def get_images(self) -> Sequence[np.ndarray | None]:
        if self.render_mode != "rgb_array":
            return [None] * self.num_envs
        return self._call(_Call("render", None))

    def has_attr(self, attr_name: str) -> bool:
        return all(self._call(_Call("has", attr_name)))

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        return self._call(_Call("get", attr_name), indices)

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        self._call(_Call("set", attr_name, value=value), indices)

    def env_method(
        self, method_name: str, *method_args: Any, indices: VecEnvIndices = None, **method_kwargs: Any
    ) -> list[Any]:
        return self._call(_Call("method", method_name, method_args, method_kwargs), indices)

    def env_is_wrapped(self, wrapper_class: type[gym.Wrapper], indices: VecEnvIndices = None) -> list[bool]:
        return self._call(_Call("wrapped", wrapper_class), indices)

    def states_restorable(self) -> bool:
        """Whether pickling keeps the envs' states (none of them rebuilds itself on unpickling, as
        ``EzPickle`` envs such as MuJoCo's do)."""
        return not any(self._call(_Call("ezpickle", None)))

    # -- pickling (checkpoints) ------------------------------------------------------------------
    def __getstate__(self) -> dict[str, Any]:
        if self.waiting or self._stepping:
            raise RuntimeError("cannot pickle a SharedMemoryVecEnv between a step's send and its wait")
        for conn in self._conns:
            conn.send(("pickle", None))
        try:
            states = self._gather("pickling its envs")
        except WorkerError as e:  # an env holding a lock, a socket, ...
            raise pickle.PicklingError(str(e)) from e
        return {
            "env_states": states,
            "seeds": self._seeds,
            "options": self._options,
            "reset_infos": self.reset_infos,
            "buffers": {k: v.copy() for k, v in self._bufs.arrays.items()},
            "pipelined": self.pipelined,
        }

    def __setstate__(self, state: dict[str, Any]) -> None:
        pipelined = state.get("pipelined", False)  # checkpoints written before the pipeline: sequential
        self.__init__([], pipelined=pipelined, _env_states=state["env_states"])  # type: ignore[misc]
        self._seeds, self._options = state["seeds"], state["options"]
        self.reset_infos = state["reset_infos"]
        for k, v in state["buffers"].items():
            self._bufs.arrays[k][...] = v


class PipelinedSharedMemoryVecEnv(SharedMemoryVecEnv):
    """:class:`SharedMemoryVecEnv` with every slice in a worker process (``vec_env: shm_pipelined``), for
    double-buffered rollouts (:mod:`kgrl.algos.pipelined`)."""

    def __init__(self, env_fns: Sequence[Callable[[], gym.Env]], n_workers: int | None = None, **kwargs: Any):
        kwargs.setdefault("pipelined", True)
        super().__init__(env_fns, n_workers, **kwargs)
