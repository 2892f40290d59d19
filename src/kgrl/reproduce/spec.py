"""Experiments as data: one YAML file per experiment of the paper's section 5, and the cells they expand to.

An experiment file (``src/kgrl/reproduce/paper/NAME.yml``, or any path given to ``kgrl reproduce``)::

    name: table1
    title: "Table 1: zero-shot evaluation"
    seeds: 5                  # the default of --seeds
    eval_points: 0            # evaluations during training per run (0: none; the curve experiments: 20)
    eval_curve_episodes: 10   # episodes of each of those
    metric: return            # what the report reads: return (MiniGrid) or success (Fetch)
    threshold: 0.9            # of the frames-to-threshold table
    cells:
      - id: dk5-kgrl          # unique in the file; --only matches it, the env or the label
        label: PPO-KGRL       # the report's name for it (default: the method as the paper names it)
        group: DoorKey-5x5    # the report's panel (default: the env without MiniGrid-/-v0)
        env: MiniGrid-DoorKey-5x5-v0
        algo: ppo             # default: sac on Fetch*, else ppo
        method: kgrl
        knowledge: [get_key, open_door, go_to_goal]   # default: the preset's; "@CELL" is CELL's agent
        timesteps: 300000     # default: the preset's; times --budget-scale
        config: {}            # any other RunConfig keys
        scaled: {}            # RunConfig keys applied only when --budget-scale < 1 (smaller nets, ...)
        snapshots: []         # frames (times --budget-scale) at which the model is also saved
        export: unlock        # write the trained agent as knowledge NAME (for "@CELL" elsewhere)
        evals:                # evaluations after training, each saved in the run directory
          - {key: unlock, env: MiniGrid-Unlock-v0}   # also: knowledge, inner, goal_scale, episodes, snapshot
    report:                   # what `kgrl report` draws: curves, tables, sweeps (below)

A cell's run directory is ``OUT/runs/<env>/<label>_<hash>/s<seed>``; the hash is over everything that
changes its training (not its evaluations), so experiments that define the same cell share its runs.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import re
from fnmatch import fnmatch
from importlib import resources
from pathlib import Path
from typing import TYPE_CHECKING, Any

import yaml

from kgrl.budget import cap_episodes, cap_eval_every, cap_frames, cap_seeds, max_frames
from kgrl.errors import ConfigError

if TYPE_CHECKING:
    from kgrl.experiments.methods import Method

EXPERIMENTS = ("fig3", "table1", "fig5", "fig6", "fig7", "table2", "table3")
METRICS = ("return", "success")
REF = "@"  # knowledge "@CELL": the agent trained by CELL (same seed), exported as knowledge


@dataclasses.dataclass
class EvalSpec:
    """One evaluation after training (``kgrl eval``'s settings); its result is ``reproduce_<key>.json``."""

    key: str
    env: str | None = None
    knowledge: list[str] | None = None
    inner: bool = True
    goal_scale: float | None = None
    episodes: int | None = None
    snapshot: int | None = None  # evaluate the model saved at this frame (a cell's `snapshots`)


@dataclasses.dataclass
class Cell:
    id: str
    env: str
    label: str = ""
    group: str = ""
    algo: str = ""
    method: str = "kgrl"
    knowledge: list[str] | None = None
    timesteps: int | None = None
    config: dict[str, Any] = dataclasses.field(default_factory=dict)
    scaled: dict[str, Any] = dataclasses.field(default_factory=dict)
    snapshots: list[int] = dataclasses.field(default_factory=list)
    export: str | None = None
    evals: list[EvalSpec] = dataclasses.field(default_factory=list)

    @property
    def deps(self) -> list[str]:
        return [k[len(REF) :] for k in self.knowledge or [] if k.startswith(REF)]


@dataclasses.dataclass
class Experiment:
    name: str
    title: str
    cells: list[Cell]
    seeds: int = 5
    eval_points: int = 0
    eval_curve_episodes: int = 10
    metric: str = "return"
    threshold: float = 0.9
    notes: str = ""
    report: dict[str, Any] = dataclasses.field(default_factory=dict)
    source: str = ""

    def cell(self, cell_id: str) -> Cell:
        for c in self.cells:
            if c.id == cell_id:
                return c
        raise ConfigError(f"experiment {self.name}: no cell '{cell_id}'")


@dataclasses.dataclass
class Task:
    """One (cell, seed) of a sweep: what a worker needs, as plain data (it crosses process boundaries)."""

    experiment: str
    cell_id: str
    label: str
    group: str
    seed: int
    run_dir: str
    env: str
    algo: str
    overrides: dict[str, Any]
    snapshots: list[int]
    export: str | None
    evals: list[dict[str, Any]]
    deps: dict[str, str]  # cell id -> its run directory for this seed
    dep_exports: dict[str, str]  # cell id -> the knowledge name it exports

    @property
    def name(self) -> str:
        return f"{self.experiment}/{self.cell_id}/s{self.seed}"


def _fields(cls: type, data: dict[str, Any], where: str) -> dict[str, Any]:
    known = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - known)
    if unknown:
        raise ConfigError(f"{where}: unknown key(s) {', '.join(unknown)}; known: {', '.join(sorted(known))}")
    return data


def experiment_path(name: str) -> Path:
    """A built-in experiment's file, or ``name`` itself where it is a YAML file."""
    path = Path(name)
    if path.suffix in (".yml", ".yaml"):
        if not path.is_file():
            raise ConfigError(f"experiment file '{name}' does not exist")
        return path
    if name not in EXPERIMENTS:
        raise ConfigError(
            f"unknown experiment '{name}'; choose one of {', '.join(EXPERIMENTS)}, all, or give a YAML file"
        )
    return Path(str(resources.files("kgrl.reproduce").joinpath("paper").joinpath(f"{name}.yml")))


def load_experiment(name: str) -> Experiment:
    path = experiment_path(name)
    try:
        data = yaml.safe_load(path.read_text()) or {}
    except yaml.YAMLError as e:
        raise ConfigError(f"experiment file '{path}' is not valid YAML: {e}") from e
    if not isinstance(data, dict) or not isinstance(data.get("cells"), list) or not data["cells"]:
        raise ConfigError(f"experiment file '{path}' needs a mapping with a non-empty list 'cells'")
    where = str(path)
    data = _fields(Experiment, dict(data), where)
    cells = []
    for i, raw in enumerate(data.pop("cells")):
        if not isinstance(raw, dict) or "id" not in raw or "env" not in raw:
            raise ConfigError(f"{where}: cell {i + 1} needs at least 'id' and 'env'")
        raw = _fields(Cell, dict(raw), f"{where}, cell {raw['id']}")
        evals = [EvalSpec(**_fields(EvalSpec, dict(e), f"{where}, cell {raw['id']}")) for e in raw.pop("evals", [])]
        cells.append(Cell(**raw, evals=evals))
    builtin = name in EXPERIMENTS
    source = f"kgrl/reproduce/paper/{name}.yml" if builtin else where
    exp = Experiment(**{"name": path.stem, "title": path.stem, **data}, cells=cells, source=source)
    _check(exp)
    _check_report(exp)
    return exp


def _check(exp: Experiment) -> None:
    ids = [c.id for c in exp.cells]
    dup = sorted({i for i in ids if ids.count(i) > 1})
    if dup:
        raise ConfigError(f"{exp.source}: cell ids must be unique; repeated: {', '.join(dup)}")
    if exp.metric not in METRICS:
        raise ConfigError(f"{exp.source}: metric must be one of {', '.join(METRICS)}, got '{exp.metric}'")
    for c in exp.cells:
        cell_method(c, exp.source)
        for dep in c.deps:
            if dep not in ids:
                raise ConfigError(f"{exp.source}: cell {c.id} reads knowledge '{REF}{dep}', but no cell has id '{dep}'")
            if not exp.cell(dep).export:
                raise ConfigError(f"{exp.source}: cell {c.id} reads '{REF}{dep}'; give cell {dep} an 'export: NAME'")
        keys = [e.key for e in c.evals]
        if len(set(keys)) != len(keys):
            raise ConfigError(f"{exp.source}: cell {c.id}: eval keys must be unique")
        for e in c.evals:
            if e.key == "final":
                raise ConfigError(f"{exp.source}: cell {c.id}: eval key 'final' is the evaluation after training")
            if e.snapshot is not None and e.snapshot not in c.snapshots:
                where = f"{exp.source}: cell {c.id}, eval {e.key}"
                raise ConfigError(f"{where}: snapshot {e.snapshot} is not in the cell's snapshots")


def report_refs(exp: Experiment) -> list[tuple[str, str]]:
    """The (cell, eval key) pairs the report section reads; ``final`` is the evaluation after training."""
    refs = []
    for table in exp.report.get("tables", []):
        for row in table.get("rows", []):
            n = len(table.get("columns", []))
            if len(row.get("cells", [])) != n or len(row.get("paper", row["cells"])) != n:
                raise ConfigError(f"{exp.source}: table row '{row.get('name')}' needs {n} cells and {n} paper values")
            for ref in row["cells"]:
                cell_id, _, key = ref.partition(":")
                if key.startswith("best(") and key.endswith(")"):
                    refs += [(cell_id, k.strip()) for k in key[5:-1].split(",")]
                else:
                    refs.append((cell_id, key or "final"))
    for sweep in exp.report.get("sweeps", []):
        refs += [(c, k) for c in sweep.get("cells", []) for k in sweep.get("points", {}).values()]
    return refs


def _check_report(exp: Experiment) -> None:
    for cell_id, key in report_refs(exp):
        cell = next((c for c in exp.cells if c.id == cell_id), None)
        if cell is None:
            raise ConfigError(f"{exp.source}: the report reads cell '{cell_id}', which is not defined")
        if key != "final" and key not in [e.key for e in cell.evals]:
            raise ConfigError(f"{exp.source}: the report reads eval '{key}' of cell {cell_id}, which has no such eval")


def default_algo(env: str) -> str:
    return "sac" if env.startswith("Fetch") else "ppo"


def short_env(env: str) -> str:
    return re.sub(r"-v\d+$", "", env.removeprefix("MiniGrid-"))


def cell_method(cell: Cell, where: str = "") -> Method:
    """The spec of ``cell``'s method, from the method table."""
    from kgrl.experiments.methods import METHODS, find_method

    method = find_method(cell.method)
    if method is None:
        raise ConfigError(
            f"{where or 'experiment'}: cell {cell.id}: method must be one of {', '.join(METHODS)}, got '{cell.method}'"
        )
    return method


def default_label(cell: Cell) -> str:
    return cell_method(cell).label(cell.algo or default_algo(cell.env))


def scale_frames(frames: int, budget_scale: float) -> int:
    return max(1, math.ceil(frames * budget_scale))


def _slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9.+-]+", "_", text).strip("_").lower()


def matches(cell: Cell, pattern: str) -> bool:
    names = (cell.id, cell.env, cell.label or default_label(cell), cell.group or short_env(cell.env))
    return any(fnmatch(n, pattern) or pattern in n for n in names)


def cell_training(exp: Experiment, cell: Cell, budget_scale: float, profile: str = "kgrl") -> dict[str, Any]:
    """Everything that defines a cell's training (its run directory's hash is over this)."""
    from kgrl.experiments.config import default_setting, preset

    algo = cell.algo or default_algo(cell.env)
    overrides: dict[str, Any] = {**cell.config, **(cell.scaled if budget_scale < 1 else {})}
    if profile != "kgrl":  # kgrl's own cells keep the run directories (and hashes) they had without profiles
        overrides["profile"] = profile
    settings = {**preset(algo, cell.env, profile), **overrides}
    given = cell.timesteps or settings.get("timesteps")
    timesteps = int(given or 0) if cell_method(cell, exp.source).trains else 0
    timesteps = cell_frames(timesteps, budget_scale) if timesteps else 0
    overrides.update(method=cell.method, timesteps=timesteps)
    if cell.knowledge is not None:
        overrides["knowledge"] = list(cell.knowledge)
    if exp.eval_points and timesteps:
        overrides["eval_every"] = cap_eval_every(max(1, math.ceil(timesteps / exp.eval_points)), timesteps)
        overrides["eval_curve_episodes"] = cap_episodes(exp.eval_curve_episodes)
    if max_frames() is not None:  # the rest of the cap here too, so that a worker has nothing left to cap
        for key, cap in (("eval_episodes", cap_episodes), ("demo_steps", cap_frames)):
            overrides[key] = cap(int(settings.get(key, default_setting(key))))
    return {
        "env": cell.env,
        "algo": algo,
        "overrides": overrides,
        "snapshots": [cell_frames(f, budget_scale) for f in cell.snapshots],
    }


def cell_frames(frames: int, budget_scale: float) -> int:
    """A cell's frame count (its budget or a snapshot's) at ``budget_scale``, under ``KGRL_MAX_FRAMES``."""
    return cap_frames(scale_frames(frames, budget_scale))


def _scaled_eval(e: EvalSpec, budget_scale: float) -> dict[str, Any]:
    return {
        **dataclasses.asdict(e),
        "snapshot": cell_frames(e.snapshot, budget_scale) if e.snapshot else None,
        "episodes": cap_episodes(e.episodes) if e.episodes else None,
    }


def _hash(data: Any) -> str:
    return hashlib.sha1(json.dumps(data, sort_keys=True, default=str).encode()).hexdigest()[:8]


def expand(
    exp: Experiment,
    out: Path,
    seeds: int | None = None,
    budget_scale: float = 1.0,
    only: str | None = None,
    profile: str = "kgrl",
) -> list[Task]:
    """The tasks of ``exp``: its cells (those ``only`` matches, and the cells they read knowledge from)
    times its seeds."""
    if budget_scale <= 0:
        raise ConfigError(f"--budget-scale must be > 0, got {budget_scale}")
    n_seeds = exp.seeds if seeds is None else seeds
    if n_seeds <= 0:
        raise ConfigError(f"--seeds must be > 0, got {n_seeds}")
    n_seeds = cap_seeds(n_seeds)
    chosen = [c for c in exp.cells if only is None or matches(c, only)]
    if not chosen:
        raise ConfigError(
            f"--only '{only}' matches no cell of {exp.name}; its cells: {', '.join(c.id for c in exp.cells)}"
        )
    wanted: dict[str, Cell] = {}

    def add(cell: Cell) -> None:
        for dep in cell.deps:
            add(exp.cell(dep))
        wanted.setdefault(cell.id, cell)

    for c in chosen:
        add(c)
    hashes: dict[str, str] = {}
    tasks = []
    for cell in wanted.values():  # dependencies come first
        training = cell_training(exp, cell, budget_scale, profile)
        keyed = {**training, "deps": {d: hashes[d] for d in cell.deps}}
        hashes[cell.id] = _hash(keyed)
        label = cell.label or default_label(cell)
        cell_dir = out / "runs" / _slug(short_env(cell.env)) / f"{_slug(label)}_{hashes[cell.id]}"
        for seed in range(n_seeds):
            deps = {t.cell_id: t.run_dir for t in tasks if t.cell_id in cell.deps and t.seed == seed}
            tasks.append(
                Task(
                    experiment=exp.name,
                    cell_id=cell.id,
                    label=label,
                    group=cell.group or short_env(cell.env),
                    seed=seed,
                    run_dir=str(cell_dir / f"s{seed}"),
                    env=training["env"],
                    algo=training["algo"],
                    overrides=training["overrides"],
                    snapshots=training["snapshots"],
                    export=cell.export,
                    evals=[_scaled_eval(e, budget_scale) for e in cell.evals],
                    deps=deps,
                    dep_exports={d: exp.cell(d).export or "" for d in cell.deps},
                )
            )
    return tasks
