"""Run the tasks of a sweep on a local process pool or as Ray tasks, skipping what is finished.

A task trains its run (or resumes it from its last checkpoint, where an earlier sweep was stopped or
killed), exports its agent where another cell reads it as knowledge, and runs its evaluations; each
step is skipped where its output is already on disk, so a sweep run again does only what is left.
A task that fails is reported and the others go on; the cells that read its agent are not started.
A task holds its run directory's lock (:meth:`~kgrl.experiments.run_dir.RunDir.writing`) while it runs,
so a hand-started run, or another sweep, cannot write the same directory at the same time.
"""

from __future__ import annotations

import concurrent.futures as cf
import contextlib
import dataclasses
import enum
import json
import multiprocessing
import os
import shlex
import signal
import sys
import time
import traceback
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path
from typing import Any

from stable_baselines3.common.callbacks import BaseCallback

from kgrl.atomic import read_object, write_whole
from kgrl.budget import max_frames
from kgrl.errors import ConfigError, TrainingInterrupted
from kgrl.experiments.run_dir import RunDir
from kgrl.reproduce.spec import REF, Task

SWEEPS = "sweeps"


def sweep_eval_stem(key: str) -> str:
    """The name (stem) in a run directory of the evaluation an experiment file calls ``key``."""
    return f"reproduce_{key}"


class Snapshots(BaseCallback):
    """Save the model (``snapshots/model_<frames>.zip``) once training passes each of ``frames``."""

    def __init__(self, run_dir: str | Path, frames: Iterable[int]):
        super().__init__()
        self.run_dir, self.frames = RunDir(run_dir), sorted(frames)

    def _on_step(self) -> bool:
        while self.frames and self.num_timesteps >= self.frames[0]:
            path = self.run_dir.snapshot(self.frames.pop(0))
            if not path.is_file():  # a resumed run keeps what the stopped one saved
                path.parent.mkdir(parents=True, exist_ok=True)
                write_whole(path, self.model.save)  # SB3's save takes an open binary file as well as a path
        return True


def is_complete(task: Task) -> bool:
    """Everything the task writes is there: a finished run, its export and its evaluations."""
    run = RunDir(task.run_dir)
    return (
        run.is_finished()
        and (task.export is None or run.export_file(task.export).is_file())
        and all(run.eval_file(sweep_eval_stem(e["key"])).is_file() for e in task.evals)
    )


def _knowledge(task: Task) -> list[str] | None:
    """The cell's knowledge, with each ``@CELL`` replaced by that cell's exported agent (same seed)."""
    names = task.overrides.get("knowledge")
    if names is None:
        return None
    out = []
    for name in names:
        if name.startswith(REF):
            dep = name[len(REF) :]
            out.append(str(RunDir(task.deps[dep]).export_file(task.dep_exports[dep])))
        else:
            out.append(name)
    return out


class Status(str, enum.Enum):
    """How a sweep's task ended: what its outcome, its worker's result and the sweep's record say."""

    DONE = "done"
    SKIPPED = "skipped"  # finished before this sweep
    FAILED = "failed"
    BLOCKED = "blocked"  # a cell it reads as knowledge failed, or is not in the sweep
    INTERRUPTED = "interrupted"  # Ctrl-C or SIGTERM: its checkpoint is written; the sweep starts no other cell
    NOT_RUN = "not run"  # in a record only: the sweep was stopped before it (Ctrl-C)

    def __str__(self) -> str:  # the value in messages, as in the record's JSON
        return self.value


UNFINISHED = (Status.FAILED, Status.BLOCKED, Status.INTERRUPTED)  # what a sweep and its report name as not done


@dataclasses.dataclass(frozen=True)
class TaskResult:
    """What a worker returns for its task (plain data: it crosses process boundaries)."""

    status: Status
    seconds: float = 0.0
    frames: int = 0  # trained by this call
    error: str = ""
    traceback: str = ""


def run_task(task: Task) -> TaskResult:
    """Train, export and evaluate one task (in a worker). Never raises: a failure is returned."""
    from kgrl.envs.factory import set_cpus_per_run
    from kgrl.experiments.runner import stop_held

    if stop_held():  # the sweep was stopped while this worker waited for its task
        return TaskResult(Status.INTERRUPTED, error=f"{stop_held()} before it started")
    set_cpus_per_run(1)  # a cell has one core (the pool runs one cell per core; Ray gives each one CPU)
    start = time.perf_counter()
    try:
        frames = _run(task)
    except BaseException as e:  # a worker reports every failure, Ctrl-C included
        stopped = isinstance(e, (KeyboardInterrupt, TrainingInterrupted))
        return TaskResult(
            Status.INTERRUPTED if stopped else Status.FAILED,
            seconds=time.perf_counter() - start,
            error=f"{type(e).__name__}: {e}",
            traceback=traceback.format_exc(),
        )
    return TaskResult(Status.DONE, seconds=time.perf_counter() - start, frames=frames)


# RunConfig keys that do not change what a run trains: where and how often it is saved, how it is run
# and how its final evaluation is made.
NOT_TRAINING = frozenset(
    {
        "checkpoint_freq",
        "checkpoint_minutes",
        "keep_checkpoints",
        "device",
        "threads",
        "train_threads",
        "eval_episodes",
        "deterministic_eval",
        "demo_cache",
    }
)


def task_config(task: Task) -> Any:
    """The :class:`~kgrl.experiments.config.RunConfig` this kgrl trains the task with."""
    from kgrl.experiments.config import resolve_config

    overrides = {**task.overrides, "seed": task.seed, "threads": 1}
    knowledge = _knowledge(task)
    if knowledge is not None:
        overrides["knowledge"] = knowledge
    return resolve_config(env=task.env, algo=task.algo, overrides=overrides)


def config_change(task: Task) -> str | None:
    """Where the run already in the task's directory was (or is being) trained with another configuration
    than this kgrl gives the task (a preset changed since it started): what differs; else None."""
    import yaml

    saved_cfg = RunDir(task.run_dir).saved_config()
    if saved_cfg is None:
        return None

    def normal(cfg: Any) -> dict[str, Any]:
        return yaml.safe_load(yaml.safe_dump(cfg.flat()))

    saved = normal(saved_cfg)
    now = normal(task_config(task))
    changed = [k for k in now if k not in NOT_TRAINING and saved.get(k) != now[k]]
    if not changed:
        return None
    what = "; ".join(f"{k}: {saved.get(k)!r} there, {now[k]!r} now" for k in changed)
    return (
        f"the run in {task.run_dir} was trained with another configuration ({what}): finish or report it with "
        "the kgrl that started it, or give this sweep another --out (the run is left as it is)"
    )


def _run(task: Task) -> int:
    """The frames this call trained."""
    run = RunDir(task.run_dir)
    with run.writing():  # the whole task: its training, export and evaluations write into the run
        return _run_locked(task, run)


def _run_locked(task: Task, run: RunDir) -> int:
    from kgrl.experiments.checkpoints import latest_checkpoint
    from kgrl.experiments.inspect import evaluate_run, export_run
    from kgrl.experiments.runner import resume, train

    trained = 0
    if not run.is_finished():
        callbacks = [Snapshots(run.path, task.snapshots)] if task.snapshots else []
        last = latest_checkpoint(run.path)
        if last is not None:
            resume(run, progress_bar=False, callbacks=callbacks)
            trained = task.overrides["timesteps"] - last.frames
        else:
            cfg = task_config(task)
            train(cfg, run, progress_bar=False, overwrite=True, callbacks=callbacks)
            trained = cfg.timesteps
    if task.export and not run.export_file(task.export).is_file():
        export_run(run, task.export, out=run.export_file(task.export))
    for e in task.evals:
        if run.eval_file(sweep_eval_stem(e["key"])).is_file():
            continue
        evaluate_run(
            run,
            env_id=e["env"],
            episodes=e["episodes"],
            knowledge=e["knowledge"],
            goal_scale=e["goal_scale"],
            inner=e["inner"],
            model_file=run.snapshot(e["snapshot"]) if e["snapshot"] else None,
            out=sweep_eval_stem(e["key"]),
        )
    return trained


def frames_so_far(run_dir: str | Path) -> int:
    """The newest frame count in a run's ``progress.csv`` (0 before its first row)."""
    from kgrl.experiments.run_log import frames_logged

    return frames_logged(RunDir(run_dir).progress)


# Frames/s of one cell on one core, to plan with where no run of the sweep has finished yet: round figures
# of the order docs/results/performance/throughput.md records, not a measurement of this machine.
ROUGH_FPS = {"ppo": 2000.0, "a2c": 2000.0, "sac": 50.0}


@dataclasses.dataclass
class Estimate:
    """What a sweep has left to train and about how long it takes."""

    tasks: int  # tasks not complete
    frames: int  # frames they have left
    seconds: float
    rates: dict[str, tuple[float, str]]  # algo -> (frames/s per worker, "measured" or "rough")

    def summary(self, workers: int) -> str:
        from kgrl.progress import duration

        said = {"measured": "as the finished runs here trained", "rough": "a rough planning rate"}
        rates = "; ".join(
            f"{algo.upper()} at {rate:,.0f} frames/s per worker, {said[how]}"
            for algo, (rate, how) in sorted(self.rates.items())
        )
        return (
            f"to train: {self.frames:,} frames in {self.tasks} tasks, about {duration(self.seconds)} on {workers} "
            f"workers ({rates or 'nothing left'})"
        )


def estimate(tasks: list[Task], workers: int) -> Estimate:
    """The frames the tasks not complete have left, and the time they take on ``workers`` workers at the
    frames/s of the sweep's finished runs of the same algorithm (``train.json``: this machine's, measured),
    else at :data:`ROUGH_FPS`. A rough figure: cells differ in speed, and a pool is not always full."""
    measured: dict[str, list[float]] = {}
    pending: list[tuple[str, int]] = []
    for t in dedupe(tasks):
        fps = RunDir(t.run_dir).read_train_info().get("fps")
        if isinstance(fps, (int, float)) and fps > 0 and t.overrides.get("timesteps"):
            measured.setdefault(t.algo, []).append(float(fps))
        if not is_complete(t):
            pending.append((t.algo, max(int(t.overrides.get("timesteps", 0)) - frames_so_far(t.run_dir), 0)))
    rates = {}
    for algo in {a for a, _ in pending}:
        found = sorted(measured.get(algo, []))
        rates[algo] = (found[len(found) // 2], "measured") if found else (ROUGH_FPS.get(algo, 1000.0), "rough")
    seconds = sum(frames / rates[algo][0] for algo, frames in pending) / max(1, min(workers, len(pending)))
    return Estimate(len(pending), sum(f for _, f in pending), seconds, rates)


# ------------------------------------------------------------------------------------------- backends


# What a worker imports before it is forked (see worker_context): the training stack, and torch._dynamo,
# which torch.optim imports when the first optimizer is built.
PRELOAD = ("kgrl.experiments.runner", "torch._dynamo")


def worker_context() -> multiprocessing.context.BaseContext:
    """The way workers start: from a fork server on Linux, else spawned.

    A spawned worker imports torch, SB3 and kgrl anew, seconds before its first frame. A fork server imports
    them once (``PRELOAD``) and forks each worker from itself: each is a fresh process all the same, with
    the parent's working directory, ``sys.path`` and main module, as a spawned one has (multiprocessing
    passes them along). Not on macOS, where forking a process that has loaded system frameworks is unsafe
    (CPython's reason for spawning there).
    """
    if sys.platform != "linux" or "forkserver" not in multiprocessing.get_all_start_methods():
        return multiprocessing.get_context("spawn")
    context = multiprocessing.get_context("forkserver")
    # The preload list is the process's one fork server's: it takes effect if this starts that server.
    context.set_forkserver_preload(list(PRELOAD))
    return context


def _start_worker(environment: dict[str, str]) -> None:
    """A worker's first step: the sweep's environment (a fork server's children inherit the server's,
    made when it started, not the sweep's now), then the stop signals held between trainings."""
    from kgrl.experiments.runner import defer_stop_signals

    os.environ.clear()
    os.environ.update(environment)
    defer_stop_signals()  # an idle worker that gets SIGTERM must not die: the pool would break


class PoolBackend:
    """A local process pool: one fresh process per task (a worker holds nothing from an earlier cell).

    Under ``KGRL_MAX_FRAMES`` a worker runs task after task instead: a capped cell is a check that the
    sweep runs, not a result, and even a forked process costs more than training the capped cell.
    """

    def __init__(self, workers: int):
        self.workers = workers
        self._pool = self._new()

    def _new(self) -> cf.ProcessPoolExecutor:
        return cf.ProcessPoolExecutor(
            max_workers=self.workers,
            mp_context=worker_context(),
            max_tasks_per_child=None if max_frames() is not None else 1,
            initializer=_start_worker,
            initargs=(dict(os.environ),),
        )

    def submit(self, task: Task) -> Any:
        return self._pool.submit(run_task, task)

    def wait(self, handles: list[Any], timeout: float) -> list[tuple[Any, TaskResult | None]]:
        """The finished handles with their results; None where the worker process died."""
        done, _ = cf.wait(handles, timeout=timeout, return_when=cf.FIRST_COMPLETED)
        out = []
        broken = False
        for h in done:
            try:
                out.append((h, h.result()))
            except cf.process.BrokenProcessPool:
                out.append((h, None))
                broken = True
        if broken:  # every task in flight is lost with the pool; the caller submits them again
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = self._new()
        return out

    def shutdown(self) -> None:
        self._pool.shutdown(wait=True, cancel_futures=True)

    def forward(self, sig: int) -> bool:
        """Send ``sig`` to every worker process: each running cell writes a checkpoint and stops."""
        for p in multiprocessing.active_children():  # the pool's workers are this process's only children
            with contextlib.suppress(ProcessLookupError):  # it has just exited
                os.kill(p.pid, sig)
        return True


class RayBackend:
    """The same tasks as Ray tasks, one CPU each, on the cluster at ``address`` (None: a local Ray)."""

    def __init__(self, address: str | None, workers: int):
        try:
            import ray
        except ImportError as e:
            raise ConfigError("--ray needs Ray: pip install 'kgrl[ray]'") from e
        self.ray = ray
        if not ray.is_initialized():
            if address:
                ray.init(address=address, log_to_driver=False)
            else:
                # Ray runs its workers at nice 15, where any other load on the machine starves them (a cell
                # ran 25 times slower beside a busy process here); a local Ray's workers run at normal priority.
                os.environ.setdefault("RAY_worker_niceness", "0")
                ray.init(num_cpus=workers, log_to_driver=False, include_dashboard=False)
        # A task whose worker process dies is retried once by Ray itself.
        self._remote = ray.remote(num_cpus=1, max_retries=1)(run_task)
        self.workers = max(1, int(ray.cluster_resources().get("CPU", workers)))

    def submit(self, task: Task) -> Any:
        return self._remote.remote(task)

    def wait(self, handles: list[Any], timeout: float) -> list[tuple[Any, TaskResult | None]]:
        done, _ = self.ray.wait(handles, num_returns=1, timeout=timeout)
        out = []
        for h in done:
            try:
                out.append((h, self.ray.get(h)))
            except self.ray.exceptions.RayError:
                out.append((h, None))
        return out

    def shutdown(self) -> None:
        pass  # a local Ray is shut down when the process exits; a cluster stays up

    def forward(self, sig: int) -> bool:
        return False  # Ray's workers are not this process's children


# ---------------------------------------------------------------------------------------------- sweep


def _missing_task_fields() -> dict[str, Any]:
    """What a record's line takes for a :class:`Task` field it lacks (see :meth:`TaskRecord.from_dict`)."""
    return {
        **{name: "" for name in ("experiment", "cell_id", "label", "group", "run_dir", "env", "algo")},
        "seed": 0,
        "export": None,
        **{name: {} for name in ("overrides", "deps", "dep_exports")},
        **{name: [] for name in ("snapshots", "evals")},
    }


@dataclasses.dataclass
class TaskRecord(Task):
    """One task's line in a sweep's record (``OUT/sweeps/*.json``): the task, its run directory relative to
    ``OUT``, and how it ended. :meth:`from_dict` reads a line leniently: one written by an earlier kgrl, or
    by hand, may lack fields, which then take empty values."""

    status: Status = Status.NOT_RUN
    error: str = ""

    @classmethod
    def of(cls, task: Task, out: Path, status: Status, error: str = "") -> TaskRecord:
        return cls(
            **{**dataclasses.asdict(task), "run_dir": os.path.relpath(task.run_dir, out)}, status=status, error=error
        )

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> TaskRecord:
        """A line as :meth:`to_dict` writes it; unknown keys are left out, an unknown status is 'not run', and
        a mapping or list field of another type is empty."""
        values = _missing_task_fields()
        for name, value in data.items():
            if name in values and (not isinstance(values[name], (dict, list)) or isinstance(value, type(values[name]))):
                values[name] = value
        statuses = {s.value: s for s in Status}
        values["status"] = statuses.get(str(data.get("status", "")), Status.NOT_RUN)
        values["error"] = data.get("error", "")
        return cls(**values)

    def to_dict(self) -> dict[str, Any]:
        return {**dataclasses.asdict(self), "status": self.status.value}


@dataclasses.dataclass
class Outcome:
    """How a task ended in this sweep."""

    task: Task
    status: Status
    seconds: float = 0.0
    frames: int = 0
    error: str = ""


def dedupe(tasks: Iterable[Task]) -> list[Task]:
    """One task per run directory (experiments share cells); the evaluations of all of them."""
    by_dir: dict[str, Task] = {}
    for t in tasks:
        if t.run_dir in by_dir:
            kept = by_dir[t.run_dir]
            keys = {e["key"] for e in kept.evals}
            kept.evals += [e for e in t.evals if e["key"] not in keys]
        else:
            by_dir[t.run_dir] = dataclasses.replace(t, evals=list(t.evals))
    return list(by_dir.values())


def run_sweep(
    tasks: list[Task],
    workers: int = 2,
    ray_address: str | None = None,
    use_ray: bool = False,
    progress: bool = True,
    log: Callable[[str], None] | None = None,
    on_outcome: Callable[[list[Outcome]], None] | None = None,
) -> list[Outcome]:
    """Run every task not complete yet, ``workers`` at a time, in dependency order. ``on_outcome`` gets the
    outcomes so far once the finished tasks are known and again as each task ends, so that what has run is
    on disk even if the sweep is killed without a chance to clean up."""
    tasks = dedupe(tasks)
    settled, pending = settle(tasks)
    sweep = _Sweep(len(tasks), settled, pending, progress, log, on_outcome)
    try:
        sweep.announce_settled()
        if pending:
            backend: PoolBackend | RayBackend = RayBackend(ray_address, workers) if use_ray else PoolBackend(workers)
            try:
                with _sigterm_stops(sweep, backend):
                    sweep.run(backend)
            finally:
                backend.shutdown()
    finally:
        sweep.bar.close()
    return [sweep.outcomes[t.run_dir] for t in tasks if t.run_dir in sweep.outcomes]


def settle(tasks: list[Task]) -> tuple[dict[str, Outcome], list[Task]]:
    """The outcomes known before anything runs (finished before, or trained with another configuration
    than this kgrl gives: failed), by run directory; and the tasks left to run."""
    settled: dict[str, Outcome] = {}
    pending = []
    for t in tasks:
        try:
            change = config_change(t)
        except Exception as e:  # an unreadable config.yaml is this cell's failure, not the sweep's
            change = f"its run's config.yaml cannot be read ({type(e).__name__}: {e})"
        if change:
            settled[t.run_dir] = Outcome(t, Status.FAILED, error=change)
        elif is_complete(t):
            settled[t.run_dir] = Outcome(t, Status.SKIPPED)
        else:
            pending.append(t)
    return settled, pending


class _Sweep:
    """One :func:`run_sweep` under way: the outcomes so far, the tasks waiting and running, and the progress bar."""

    def __init__(
        self,
        total: int,
        settled: dict[str, Outcome],
        pending: list[Task],
        progress: bool,
        log: Callable[[str], None] | None,
        on_outcome: Callable[[list[Outcome]], None] | None,
    ):
        from tqdm.auto import tqdm

        self.outcomes = dict(settled)
        self.pending = list(pending)
        self.running: dict[Any, Task] = {}  # backend handle -> its task
        self.attempts: dict[str, int] = {}  # run directory -> workers that died running it
        self.frames_before: dict[str, int] = {}  # run directory -> its frames when this sweep started it
        self.trained = 0  # frames of the tasks done in this sweep
        self.stopping = False  # a cell was interrupted, or SIGTERM came: let the running ones end, start no other
        self.bar = tqdm(total=total, initial=len(settled), desc="cells", unit="cell", disable=not progress, smoothing=0)
        self.say = log or self.bar.write
        self.tell = on_outcome or (lambda _: None)

    def announce_settled(self) -> None:
        self.tell(list(self.outcomes.values()))
        for o in self.outcomes.values():
            if o.status == Status.SKIPPED:
                self.say(f"finished already: {o.task.name} ({o.task.run_dir})")
            else:
                self.say(f"FAILED: {o.task.name}: {o.error}")

    def run(self, backend: PoolBackend | RayBackend) -> None:
        """Start what is ready, collect what ended, until nothing runs and nothing (more) is to start."""
        start = time.perf_counter()
        while self.running or (self.pending and not self.stopping):
            if not self.stopping:
                self.start_ready(backend)
            if not self.running:  # what is left waits for a cell that is not in this sweep
                for t in self.pending:
                    self.finish(Outcome(t, Status.BLOCKED, error="a cell whose agent it reads is not in this sweep"))
                return
            for handle, result in backend.wait(list(self.running), timeout=2.0):
                self.collect(self.running.pop(handle), result)
            self.show_rate(time.perf_counter() - start)

    def start_ready(self, backend: PoolBackend | RayBackend) -> None:
        """Submit each waiting task whose cells it reads are done, while a worker is free; block those
        whose cells it reads failed."""
        for t in list(self.pending):
            deps = [self.outcomes.get(d) for d in t.deps.values()]
            if any(o is not None and o.status in (Status.FAILED, Status.BLOCKED) for o in deps):
                self.pending.remove(t)
                self.finish(Outcome(t, Status.BLOCKED, error="a cell whose agent it reads as knowledge failed"))
            elif all(o is not None for o in deps) and len(self.running) < backend.workers:
                self.pending.remove(t)
                self.running[backend.submit(t)] = t
                self.frames_before.setdefault(t.run_dir, frames_so_far(t.run_dir))

    def collect(self, task: Task, result: TaskResult | None) -> None:
        """A task that ended: its outcome; a task whose worker died (None) runs again, once."""
        if result is None:  # the worker process died (killed, out of memory)
            self.attempts[task.run_dir] = self.attempts.get(task.run_dir, 0) + 1
            if self.attempts[task.run_dir] < 2:
                self.say(f"worker died while running {task.name}; starting it again from its last checkpoint")
                self.pending.insert(0, task)
            else:
                self.finish(
                    Outcome(task, Status.FAILED, error="its worker process died twice (killed, or out of memory?)")
                )
            return
        if result.status == Status.DONE:
            self.trained += result.frames
        elif result.status == Status.INTERRUPTED and not self.stopping:
            self.stopping = True
            self.say("a cell was interrupted: waiting for the running cells to stop; no other cell starts")
        self.finish(Outcome(task, result.status, seconds=result.seconds, frames=result.frames, error=result.error))

    def finish(self, o: Outcome) -> None:
        self.outcomes[o.task.run_dir] = o
        self.tell(list(self.outcomes.values()))
        self.bar.update(1)
        if o.status == Status.DONE:
            self.say(f"done: {o.task.name} in {o.seconds:.0f} s ({o.task.run_dir})")
        else:
            self.say(f"{o.status.value.upper()}: {o.task.name}: {o.error}")

    def show_rate(self, seconds: float) -> None:
        """The frames/s of this sweep so far (those of the running cells read from their logs) on the bar."""
        running = self.running.values()
        now = sum(max(0, frames_so_far(t.run_dir) - self.frames_before.get(t.run_dir, 0)) for t in running)
        fps = (self.trained + now) / max(seconds, 1e-9)
        self.bar.set_postfix_str(
            f"running {len(self.running)}, left {len(self.pending)}, {fps:,.0f} frames/s", refresh=True
        )


@contextlib.contextmanager
def _sigterm_stops(sweep: _Sweep, backend: PoolBackend | RayBackend) -> Iterator[None]:
    """The first SIGTERM (``kill``, a job scheduler's time limit) is passed on to the workers, each of which
    writes its cell's checkpoint and stops (:func:`kgrl.experiments.runner.defer_stop_signals` and the
    runner's own handler), and the sweep starts no other cell; a second SIGTERM stops the sweep now, as a
    second one stops a run (:func:`~kgrl.experiments.runner.stop_signals_ask`). Ray's workers are not this
    process's: there the first SIGTERM stops as Ctrl-C does. Ctrl-C needs no handler here: the terminal sends
    it to the workers too."""
    from kgrl.experiments.runner import stop_signals_ask

    def ask(name: str) -> None:
        if not backend.forward(signal.SIGTERM):
            raise KeyboardInterrupt  # as Ctrl-C: the cells in flight keep their last checkpoints
        sweep.stopping = True
        sweep.say(f"{name}: each running cell writes a checkpoint at its next rollout start and stops; no other starts")

    with stop_signals_ask(ask, (signal.SIGTERM,)):
        yield


def command_line() -> str:
    """The command as a user types it (``kgrl ...``, also when run as ``python -m kgrl.cli``)."""
    return shlex.join(["kgrl", *sys.argv[1:]])


def sweep_stem(experiment: str, budget_scale: float, profile: str = "kgrl", max_frames: int | None = None) -> str:
    """A sweep record's and its report's name: ``<experiment>_x<scale>``, and ``_paper`` for that profile, and
    ``_max<N>`` under ``KGRL_MAX_FRAMES=N`` (a capped sweep's record stays apart from the full one's)."""
    stem = f"{experiment}_x{budget_scale:g}" + ("" if profile == "kgrl" else f"_{profile}")
    return stem + ("" if max_frames is None else f"_max{max_frames}")


def _earlier_record(path: Path) -> dict[str, Any]:
    """The record a sweep adds to: the one at ``path``, empty if there is none. A damaged one (cut by a full
    disk, edited by hand) is moved aside, named in one line, and a new record starts; nothing is lost."""
    if not path.exists():
        return {}
    old = read_object(path)
    if old is not None:
        return old
    # Not *.json: `kgrl report` reads every record in the folder.
    aside = path.with_name(f"{path.name}.damaged-{time.strftime('%Y%m%dT%H%M%S')}")
    os.replace(path, aside)
    print(
        f"warning: the sweep record '{path}' could not be read; it is kept as '{aside}', and a new one starts "
        "(the runs themselves are untouched)",
        file=sys.stderr,
    )
    return {}


def record_sweep(
    out: Path,
    experiment: Any,
    tasks: list[Task],
    outcomes: list[Outcome],
    budget_scale: float,
    seeds: int,
    command: str | None,
    profile: str = "kgrl",
) -> Path:
    """``OUT/sweeps/<experiment>_x<scale>.json`` (``..._paper.json`` for the paper profile): what was run, how,
    where and when, and how each task ended; a later sweep of the same experiment, scale and profile adds to
    it (``kgrl report`` reads these). ``command`` (with this machine) is added to the record's commands; None
    updates the tasks of a sweep whose command is recorded already."""
    from kgrl.machine import machine_info

    cap = max_frames()
    path = out / SWEEPS / f"{sweep_stem(experiment.name, budget_scale, profile, cap)}.json"
    old = _earlier_record(path)
    status = {o.task.run_dir: o for o in outcomes}
    rows = {(r.cell_id, r.seed): r for r in map(TaskRecord.from_dict, old.get("tasks", [])) if r.cell_id}
    for t in tasks:
        o = status.get(t.run_dir)
        if o is not None:
            rows[(t.cell_id, t.seed)] = TaskRecord.of(t, out, o.status, o.error)
        else:  # not run by this call, or stopped by Ctrl-C before it reported
            rows[(t.cell_id, t.seed)] = TaskRecord.of(t, out, Status.DONE if is_complete(t) else Status.NOT_RUN)
    order = {c.id: i for i, c in enumerate(experiment.cells)}  # the report follows the file's order
    data = {
        "experiment": experiment.name,
        "title": experiment.title,
        "source": experiment.source,
        "metric": experiment.metric,
        "threshold": experiment.threshold,
        "notes": experiment.notes,
        "report": experiment.report,
        "budget_scale": budget_scale,
        "profile": profile,
        "max_frames": cap,
        "seeds": max(seeds, old.get("seeds", 0)),
        "commands": [*old.get("commands", []), *([{"command": command, "machine": machine_info()}] if command else [])],
        "tasks": [r.to_dict() for r in sorted(rows.values(), key=lambda r: (order.get(r.cell_id, len(order)), r.seed))],
    }
    path.parent.mkdir(parents=True, exist_ok=True)
    write_whole(path, json.dumps(data, indent=2, default=str))
    return path
