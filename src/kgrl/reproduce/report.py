"""``kgrl report DIR``: the tables and figures of the sweeps recorded under ``DIR/sweeps``.

Per experiment and budget scale, ``<experiment>_x<scale>.md`` with its PNGs beside it:
- learning curves (experiments whose runs evaluate during training): the mean over seeds of the
  periodic evaluation, with a 95% percentile-bootstrap band over seeds (``scipy.stats.bootstrap``),
  frames on the x axis, one panel per env. BC trains nothing: its evaluation is a dashed line;
- frames to the threshold: the first evaluated frame count at which the mean return (MiniGrid) or the
  success rate (Fetch) reached it, per seed;
- the tables of the experiment file's ``report.tables``, in the paper's layout, the paper's value beside
  each entry;
- sweeps (``report.sweeps``): an evaluation setting on the x axis (Figure 7's goal range).
Each report states the commands that made the runs, the budget scale, the seeds, the machine and the date.
"""

from __future__ import annotations

import statistics
import textwrap
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np

from kgrl.atomic import read_object
from kgrl.errors import ConfigError
from kgrl.experiments.methods import find_method
from kgrl.experiments.run_dir import FINAL_EVAL, RunDir
from kgrl.reproduce.sweep import SWEEPS, UNFINISHED, Status, TaskRecord, sweep_eval_stem

BOOTSTRAP_RESAMPLES = 2000


def read_eval(run_dir: Path, key: str) -> dict[str, Any] | None:
    """An evaluation of a run: ``final`` is the one ``kgrl train`` ran, else ``reproduce_<key>.json``."""
    return RunDir(run_dir).read_eval(FINAL_EVAL if key == "final" else sweep_eval_stem(key))


def metric_of(result: dict[str, Any], metric: str) -> float:
    if metric != "success":
        return float(result["mean_return"])
    if result.get("success_rate") is None:  # the env defines no success (kgrl.evaluation): nothing to report
        raise ConfigError(
            f"the experiment reports the success rate, but {result.get('env') or 'its env'} defines no success; "
            "give the experiment file metric: return"
        )
    return float(result["success_rate"])


def bootstrap_band(values: np.ndarray, level: float = 0.95) -> tuple[np.ndarray, np.ndarray] | None:
    """The percentile-bootstrap interval of the mean over seeds (axis 0), per column; None under 2 seeds."""
    from scipy.stats import bootstrap

    if values.shape[0] < 2:
        return None
    if np.all(values == values[0]):  # every seed the same: the band is that value
        return values[0], values[0]
    res = bootstrap(
        (values,),
        np.mean,
        axis=0,
        vectorized=True,
        confidence_level=level,
        method="percentile",
        n_resamples=BOOTSTRAP_RESAMPLES,
        rng=0,
    )
    return res.confidence_interval.low, res.confidence_interval.high


class Sweep:
    """A sweep record (``DIR/sweeps/<experiment>_x<scale>.json``) and its runs."""

    def __init__(self, root: Path, path: Path):
        self.root, self.path = root, path
        data = read_object(path)
        if data is None or "tasks" not in data:
            raise ConfigError(f"sweep record '{path}' is not readable; run `kgrl reproduce` again to rewrite it")
        self.data = data
        self.name: str = data["experiment"]
        self.scale: float = float(data["budget_scale"])
        self.profile: str = data.get("profile", "kgrl")  # records written before profiles are kgrl's
        self.max_frames: int | None = data.get("max_frames")  # KGRL_MAX_FRAMES's cap, None for none
        self.metric: str = data.get("metric", "return")
        self.threshold: float = float(data.get("threshold", 0.9))
        self.tasks = [TaskRecord.from_dict(t) for t in data["tasks"] if isinstance(t, dict)]
        self._curves: dict[Path, list[tuple[int, float]]] = {}

    @property
    def stem(self) -> str:
        from kgrl.reproduce.sweep import sweep_stem

        return sweep_stem(self.name, self.scale, self.profile, self.max_frames)

    def run_dir(self, task: TaskRecord) -> Path:
        return self.root / task.run_dir

    def finished(self, task: TaskRecord) -> bool:
        """Whether a task's run is finished: as its record says, or, where the record says it stopped or had
        not run, as its run directory says (a task still training when its record was last written, or when
        its sweep was killed, is 'not run' there)."""
        if task.status in (Status.DONE, Status.SKIPPED):
            return True
        return task.status in (Status.INTERRUPTED, Status.NOT_RUN) and RunDir(self.run_dir(task)).is_finished()

    def seeds_of(self, cell_id: str) -> list[TaskRecord]:
        return [t for t in self.tasks if t.cell_id == cell_id]

    def evals(self, cell_id: str, key: str) -> list[dict[str, Any]]:
        """The evaluation ``key`` of each seed of a cell that has it."""
        found = (read_eval(self.run_dir(t), key) for t in self.seeds_of(cell_id))
        return [r for r in found if r is not None]

    def curve_cells(self) -> dict[str, dict[str, list[TaskRecord]]]:
        """group -> label -> tasks, in the file's order."""
        out: dict[str, dict[str, list[TaskRecord]]] = defaultdict(lambda: defaultdict(list))
        for t in self.tasks:
            out[t.group][t.label].append(t)
        return out

    def curve(self, task: TaskRecord) -> list[tuple[int, float]]:
        """A run's evaluation curve as ``(frames, metric)``, read once (every section asks for it)."""
        from kgrl.callbacks import read_curve

        run_dir = self.run_dir(task)
        if run_dir not in self._curves:
            points = read_curve(RunDir(run_dir).evaluations)
            self._curves[run_dir] = sorted({int(p["frames"]): metric_of(p, self.metric) for p in points}.items())
        return self._curves[run_dir]

    def first_reached(self, task: TaskRecord) -> int | None:
        """The first evaluated frame count at which a run's curve reached the threshold; None if it has not."""
        return next((f for f, v in self.curve(task) if v >= self.threshold), None)

    def finals(self, tasks: list[TaskRecord]) -> list[float]:
        """The metric of the evaluation after training, for each of ``tasks`` that has one."""
        return [metric_of(r, self.metric) for t in tasks if (r := read_eval(self.run_dir(t), "final"))]


# ------------------------------------------------------------------------------------------ sections


def _fmt(x: float) -> str:
    return f"{x:.2f}"


def table_entry(sweep: Sweep, ref: str, value: str) -> tuple[str, int]:
    """``CELL:KEY`` (``KEY`` an eval key, ``final``, or ``best(K1,K2,...)``: the best of those per seed) as the
    paper writes it: for returns ``mean (min)``, with both minima, the lowest episode's return and the lowest
    seed's mean return (``mean (episode / agent)``); the success rate otherwise; and the number of seeds."""
    cell_id, _, key = ref.partition(":")
    if key.startswith("best(") and key.endswith(")"):
        keys = [k.strip() for k in key[5:-1].split(",")]
        per_seed = []
        for t in sweep.seeds_of(cell_id):
            results = [read_eval(sweep.run_dir(t), k) for k in keys]
            scores = [metric_of(r, sweep.metric) for r in results if r is not None]
            if scores:
                per_seed.append(max(scores))
        if not per_seed:
            return "—", 0
        return _fmt(statistics.fmean(per_seed)), len(per_seed)
    results = sweep.evals(cell_id, key or "final")
    if not results:
        return "—", 0
    if value == "return":
        # Both minima: the paper's "minimal return" of its 5 agents may be either.
        returns = [r for res in results for r in res["returns"]]
        lowest_agent = min(float(np.mean(res["returns"])) for res in results)
        text = f"{_fmt(float(np.mean(returns)))} ({_fmt(float(np.min(returns)))} / {_fmt(lowest_agent)})"
        return text, len(results)
    return _fmt(statistics.fmean(metric_of(r, "success") for r in results)), len(results)


def tables_md(sweep: Sweep) -> list[str]:
    lines = []
    for table in sweep.data.get("report", {}).get("tables", []):
        columns = table["columns"]
        lines += [f"### {table['title']}", ""]
        lines.append("| | " + " | ".join(f"{c} | paper" for c in columns) + " |")
        lines.append("|---|" + "---|---|" * len(columns))
        for row in table["rows"]:
            paper = row.get("paper", ["—"] * len(columns))
            entries = []
            for ref, p in zip(row["cells"], paper):
                text, n = table_entry(sweep, ref, table.get("value", sweep.metric))
                entries.append(f"{text}{f' [{n}]' if n else ''} | {p}")
            lines.append(f"| {row['name']} | " + " | ".join(entries) + " |")
        lines += ["", "`[n]`: the seeds behind an entry. —: not run yet (or failed).", ""]
        if sweep.scale != 1:
            lines += [
                f"Row and column names give the paper's budgets; these runs had {sweep.scale:g} times them "
                "(a snapshot named 100k was taken at 100k times the scale).",
                "",
            ]
        if table.get("note"):
            lines += [table["note"], ""]
    return lines


def trains(method: Any) -> bool:
    """Whether a run of ``method`` trains (a method the table lacks counts as one that does)."""
    spec = find_method(method)
    return spec is None or spec.trains


def frames_to_threshold_md(sweep: Sweep) -> list[str]:
    from kgrl.reproduce.spec import EXPERIMENTS

    what = "success rate" if sweep.metric == "success" else "mean return"
    lines = [
        f"### Frames to {what} {sweep.threshold:g}",
        "",
        f"The first evaluated frame count at which the periodic evaluation's {what} reached {sweep.threshold:g} "
        "(per seed; the median over the seeds that reached it; — for a seed not finished that has not reached it "
        "yet). Final: the evaluation after training (mean over the finished seeds).",
    ]
    if sweep.name in EXPERIMENTS:  # the paper's own experiment, not a file of the user's or of benchmarks/
        lines[-1] += " The paper publishes these curves as figures only, so there is no paper value to put beside them."
    # A cell that reads other cells' agents (reuse, "@CELL") also counts the frames that trained them, as the
    # paper's claim for Figure 5 does ("even counting the Unlock agent's own frames").
    sources = any(t.deps for t in sweep.tasks)
    if sources:
        lines[-1] += " With the sources' frames: the median plus the frames that trained the agents it reuses."
    lines += [
        "",
        "| env | method | median frames | reached | per seed | final |"
        + (" with the sources' frames |" if sources else ""),
        "|---|---|---|---|---|---|" + ("---|" if sources else ""),
    ]
    for group, labels in sweep.curve_cells().items():
        for label, tasks in labels.items():
            per_seed: list[str] = []
            reached = []
            finals: list[float] = []  # the final evaluation's metric of each finished seed
            undecided = False
            for t in tasks:
                curve = sweep.curve(t)
                hit = sweep.first_reached(t)
                final = read_eval(sweep.run_dir(t), "final")
                if final is not None:
                    finals.append(metric_of(final, sweep.metric))
                if not trains(t.overrides.get("method")) or not curve:
                    hit = None if final is None or finals[-1] < sweep.threshold else 0
                # A run still training has its first crossing if it made one; if not, it is undecided, not
                # "never" (a later evaluation may reach the threshold).
                undecided = undecided or (hit is None and final is None)
                per_seed.append(f"{hit:,}" if hit is not None else "never" if final is not None else "—")
                if hit is not None:
                    reached.append(hit)
            median = f"{int(statistics.median(reached)):,}" if reached else "—" if undecided else "never"
            final = _fmt(statistics.fmean(finals)) if finals else "—"
            row = f"| {group} | {label} | {median} | {len(reached)}/{len(tasks)} | {', '.join(per_seed)} | {final} |"
            if sources:
                row += f" {_with_sources(sweep, tasks, reached)} |"
            lines.append(row)
    return [*lines, ""]


def _with_sources(sweep: Sweep, tasks: list[TaskRecord], reached: list[int]) -> str:
    """The median frames to the threshold plus the training frames of the cells a cell reads agents from."""
    deps = tasks[0].deps
    if not deps:
        return "—"
    if not reached:
        return "never"
    frames = {t.cell_id: int(t.overrides.get("timesteps", 0)) for t in sweep.tasks}
    return f"{int(statistics.median(reached)) + sum(frames.get(d, 0) for d in deps):,}"


def has_curves(sweep: Sweep) -> bool:
    return any(sweep.curve(t) for t in sweep.tasks)


def label_colors(cells: dict[str, dict[str, list[TaskRecord]]]) -> dict[str, str]:
    """One colour a method label, the same in every panel, so that PPO is one colour across the envs even
    where a panel lacks a method that comes before it (BC on an env with no rules to clone)."""
    order = dict.fromkeys(label for labels in cells.values() for label in labels)
    return {label: f"C{i % 10}" for i, label in enumerate(order)}


def plot_curves(sweep: Sweep, path: Path) -> Path | None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import EngFormatter

    cells = sweep.curve_cells()
    groups = [g for g, labels in cells.items() if any(sweep.curve(t) for ts in labels.values() for t in ts)]
    if not groups:
        return None
    cols = min(3, len(groups))
    rows = -(-len(groups) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4.6 * cols, 3.4 * rows), squeeze=False)
    ylabel = "success rate" if sweep.metric == "success" else "mean return"
    colors = label_colors({g: cells[g] for g in groups})
    for ax, group in zip(axes.flat, groups):
        labels = cells[group]
        # The axis spans the panel's budget, so a report of a sweep still running shows how far its runs have
        # got, not an axis as long as the shortest curve (a cell with only its frame-0 evaluation so far).
        x_max = max([1] + [int(t.overrides.get("timesteps", 0)) for ts in labels.values() for t in ts])
        for label, tasks in labels.items():
            color = colors[label]
            curves = [c for c in (sweep.curve(t) for t in tasks) if c]
            if not curves:
                finals = sweep.finals(tasks)
                if finals:  # BC: no training, its evaluation as a level
                    ax.axhline(statistics.fmean(finals), color=color, linestyle="--", label=f"{label} ({len(finals)})")
                continue
            n = min(len(c) for c in curves)  # an unfinished seed cuts every seed's curve to its length
            frames = np.array([f for f, _ in curves[0][:n]])
            values = np.array([[v for _, v in c[:n]] for c in curves])
            ax.plot(frames, values.mean(axis=0), color=color, label=f"{label} ({len(curves)})")
            band = bootstrap_band(values)
            if band is not None:
                ax.fill_between(frames, band[0], band[1], color=color, alpha=0.2, linewidth=0)
            x_max = max(x_max, int(frames[-1]))
        ax.set_title(group)
        ax.set_xlabel("frames")
        ax.xaxis.set_major_formatter(EngFormatter(sep=""))  # 5k, 10k, 1M: no run-together tick labels
        ax.set_ylabel(ylabel)
        ax.set_xlim(0, x_max)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="lower right")
    for ax in list(axes.flat)[len(groups) :]:
        ax.axis("off")
    scale = "" if sweep.scale == 1 else f", budget scale {sweep.scale:g}"
    scale += "" if sweep.profile == "kgrl" else f", profile {sweep.profile}"
    title = f"{sweep.data['title']}{scale}: mean over seeds (n), 95% bootstrap band"
    fig.suptitle(textwrap.fill(title, width=55 * cols), fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_sweeps(sweep: Sweep, out_dir: Path) -> list[tuple[dict[str, Any], Path, list[str]]]:
    """Each ``report.sweeps`` entry: the metric against an evaluation setting, per cell, with its band."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    written = []
    for j, spec in enumerate(sweep.data.get("report", {}).get("sweeps", [])):
        xs = [float(x) for x in spec["points"]]
        keys = list(spec["points"].values())
        fig, ax = plt.subplots(figsize=(5.5, 3.6))
        lines = [f"### {spec['title']}", "", "| method | " + " | ".join(f"{x:g}" for x in xs) + " |"]
        lines.append("|---|" + "---|" * len(xs))
        for i, cell_id in enumerate(spec["cells"]):
            tasks = sweep.seeds_of(cell_id)
            rows = []
            for t in tasks:
                results = [read_eval(sweep.run_dir(t), k) for k in keys]
                if all(r is not None for r in results):
                    rows.append([metric_of(r, sweep.metric) for r in results if r is not None])
            label = tasks[0].label if tasks else cell_id
            if not rows:
                lines.append(f"| {label} | " + " | ".join("—" for _ in xs) + " |")
                continue
            values = np.array(rows)
            style = {"marker": "os^dv"[i % 5], "linestyle": ["-", "--", ":"][i % 3], "markersize": 7 - 1.5 * (i % 3)}
            ax.plot(xs, values.mean(axis=0), color=f"C{i}", label=f"{label} ({len(rows)})", **style)
            band = bootstrap_band(values)
            if band is not None:
                ax.fill_between(xs, band[0], band[1], color=f"C{i}", alpha=0.2, linewidth=0)
            lines.append(f"| {label} [{len(rows)}] | " + " | ".join(_fmt(v) for v in values.mean(axis=0)) + " |")
        ax.set_xlabel(spec.get("x", "setting"))
        ax.set_ylabel("success rate" if sweep.metric == "success" else "mean return")
        ax.set_ylim(-0.02, 1.02)
        ax.grid(alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=8)
        else:
            ax.text(0.5, 0.5, "not run yet", ha="center", va="center", transform=ax.transAxes)
        ax.set_title(spec["title"], fontsize=9)
        fig.tight_layout()
        path = out_dir / f"{sweep.stem}_sweep{j + 1}.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        if spec.get("paper"):
            lines += ["", spec["paper"]]
        written.append((spec, path, [*lines, ""]))
    return written


def missing_cells(sweep: Sweep) -> list[str]:
    """The cells of a built-in experiment that the sweep record has no task of (``--only`` left them out)."""
    from kgrl.reproduce.spec import EXPERIMENTS, load_experiment

    if sweep.name not in EXPERIMENTS:
        return []
    have = {t.cell_id for t in sweep.tasks}
    return [c.id for c in load_experiment(sweep.name).cells if c.id not in have]


# The paper gives per-env training budgets for its two Fetch tasks only (appendix A.2.5: "The training
# timesteps for Reach and Pick-And-Place are 20K and 1M respectively"); for MiniGrid it gives none, so those
# budgets are kgrl's presets (or an experiment file's), and a report must not call them the paper's.
PAPER_BUDGETS = {"FetchReach": 20_000, "FetchPickAndPlace": 1_000_000}


def budgets_text(sweep: Sweep) -> str:
    """The training budgets of a sweep's cells, per env, labelled as the paper's or kgrl's choice."""
    from kgrl.reproduce.spec import scale_frames, short_env

    per_env: dict[str, set[int]] = defaultdict(set)
    for t in sweep.tasks:
        frames = int(t.overrides.get("timesteps") or 0)  # 0: BC trains nothing
        if t.env and frames:
            per_env[short_env(t.env)].add(frames)
    times = "" if sweep.scale == 1 else f"{sweep.scale:g} times "
    by_whose: dict[str, list[str]] = defaultdict(list)
    for env, budgets in per_env.items():
        paper = PAPER_BUDGETS.get(env)
        papers = paper is not None and all(b == scale_frames(paper, sweep.scale) for b in budgets)
        whose = "the paper's (its appendix A.2.5)" if papers else "kgrl's preset budgets (the paper gives none)"
        by_whose[f"{times}{whose}"].append(f"{env} {' or '.join(f'{b:,}' for b in sorted(budgets))}")
    return "; ".join(f"{', '.join(envs)} frames, {whose}" for whose, envs in by_whose.items())


def header_md(sweep: Sweep) -> list[str]:
    d = sweep.data
    done = sum(sweep.finished(t) for t in sweep.tasks)
    seeds = sorted({t.seed for t in sweep.tasks})
    lines = [f"# {d['title']}" + (f" (profile {sweep.profile})" if sweep.profile != "kgrl" else ""), ""]
    if sweep.profile != "kgrl":
        from kgrl.experiments.config import PROFILES

        lines += [
            f"**Profile `{sweep.profile}`: {PROFILES.get(sweep.profile, 'not kgrl')} (`--profile "
            f"{sweep.profile}`), not kgrl's defaults; the differences are in docs/differences.md.**",
            "",
        ]
    if sweep.scale != 1:
        lines += [
            f"**Budget scale {sweep.scale:g}: every training budget is {sweep.scale:g} times the experiment's "
            "(and cells marked `scaled` use smaller networks), so these are NOT the paper's protocol.**",
            "",
        ]
    if sweep.max_frames is not None:
        lines += [
            f"**KGRL_MAX_FRAMES={sweep.max_frames}: every training was cut to at most {sweep.max_frames} frames, "
            "its evaluations to a few episodes and the sweep to one seed, so these are NOT the paper's numbers.**",
            "",
        ]
    lines += [
        f"- Experiment: `{sweep.name}` ({d.get('source', '')}), {len(sweep.tasks)} tasks, {done} finished; "
        f"seeds {', '.join(map(str, seeds))}" + (f"; budgets: {b}." if (b := budgets_text(sweep)) else "."),
        "- Made by:",
    ]
    for c in d.get("commands", []):
        m = c.get("machine", {})
        lines.append(
            f"  - `{c['command']}` on {m.get('cpu', '?')} ({m.get('cpu_count', '?')} cores), {m.get('date', '?')}, "
            f"kgrl {m.get('kgrl', '?')}, torch {m.get('torch', '?')}, SB3 {m.get('stable_baselines3', '?')}"
        )
    lines.append(f"- Report: `kgrl report {sweep.root}`.")
    missing = missing_cells(sweep)
    if missing:
        lines.append(f"- **Not run** (this report covers part of the experiment): {', '.join(missing)}.")
    failed = [t for t in sweep.tasks if t.status in UNFINISHED and not sweep.finished(t)]
    for t in failed:
        lines.append(f"- {t.status.value}: {t.cell_id} seed {t.seed}: {t.error}")
    if d.get("notes"):
        lines += ["", d["notes"]]
    return [*lines, ""]


def write_report(sweep: Sweep, out_dir: Path) -> list[Path]:
    out_dir.mkdir(parents=True, exist_ok=True)
    lines = header_md(sweep)
    written: list[Path] = []
    if has_curves(sweep):
        png = plot_curves(sweep, out_dir / f"{sweep.stem}_curves.png")
        if png:
            lines += ["## Learning curves", "", f"![learning curves]({png.name})", ""]
            written.append(png)
        lines += frames_to_threshold_md(sweep)
    if sweep.data.get("report", {}).get("tables"):
        lines += ["## Tables", "", *tables_md(sweep)]
    for _spec, png, md in plot_sweeps(sweep, out_dir):
        lines += [*md, f"![{png.stem}]({png.name})", ""]
        written.append(png)
    md_path = out_dir / f"{sweep.stem}.md"
    md_path.write_text("\n".join(lines).rstrip() + "\n")
    return [md_path, *written]


def write_reports(root: str | Path, out: str | Path | None = None, experiment: str | None = None) -> list[Path]:
    root = Path(root)
    records = sorted((root / SWEEPS).glob("*.json"))
    if experiment:
        records = [p for p in records if p.stem.rsplit("_x", 1)[0] == experiment]
    if not records:
        raise ConfigError(
            f"'{root}' holds no sweep records ({SWEEPS}/*.json{f' of {experiment}' if experiment else ''}); "
            "run `kgrl reproduce EXPERIMENT --out DIR` first"
        )
    out_dir = Path(out) if out else root / "report"
    written: list[Path] = []
    for path in records:
        written += write_report(Sweep(root, path), out_dir)
    return written
