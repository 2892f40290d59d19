"""The one harness every benchmark runs on: ``python -m benchmarks [NAME [run|report] [options]]``.

``python -m benchmarks`` lists the benchmarks, one line each. A benchmark is a module of this package, named in
:data:`BENCHMARKS`, that defines:

- ``add_run_arguments(parser)`` and ``run(args) -> int | None``: train or measure, and write the results;
- optionally ``add_report_arguments(parser)`` and ``report(args) -> int | None``: write the report from what
  ``run`` wrote. Without them, ``report PATH...`` writes :func:`default_report` of the JSON results there.

The first line of the module's docstring is its line in the listing. What is shared lives here: the command
line recorded with each result (:func:`command`, :func:`provenance`), cells that are skipped once finished
(:func:`run_cells`), files written whole or not at all (:func:`write_json`, :func:`write_text`).
Long trainings that are a grid of ``kgrl train`` runs are spec files (``benchmarks/experiments/*.yml``) for
``kgrl reproduce`` / ``kgrl report``, which run those cells and skip the finished ones themselves.

``python -m benchmarks.NAME ...``, the form from before the harness, still runs: :func:`alias_main`.
"""

from __future__ import annotations

import argparse
import ast
import importlib
import json
import os
import shlex
import sys
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType
from typing import Any, NoReturn

HERE = Path(__file__).resolve().parent
RESULTS_DIR = Path("bench-results")
PROG = "python -m benchmarks"

BENCHMARKS: tuple[str, ...] = (
    "throughput",
    "knowledge_cost",
    "sample_efficiency",
    "fetch_reach",
    "pickandplace_throughput",
    "kill_resume",
    "fingerprint",
    "baselines",
    "abstain_regulations",
    "attention_phases",
    "sac_attention",
    "sac_entropy",
    "fig7_protocol",
    "figure5",
    "tutorial_cartpole",
    "authors_code",
    "authors_adapter",
    "knowledge_quality",
)
# Names the benchmarks had as ``python -m benchmarks NAME`` before every module was one.
ALIASES = {"knowledge": "knowledge_cost"}
# Old subcommands that meant what ``run`` means now (authors_code's ``learn``, authors_adapter's ``train``).
RUN_WORDS = {"run", "learn", "train"}

_command: list[str] = []  # the command line of this process, in the harness's form, once main parsed it


def canonical(name: str) -> str:
    """The benchmark's module name for ``name`` (``sample-efficiency`` and ``knowledge`` are accepted too)."""
    name = ALIASES.get(name, name).replace("-", "_")
    if name not in BENCHMARKS:
        raise SystemExit(f"{PROG}: unknown benchmark {name!r}; `{PROG}` lists them: {', '.join(BENCHMARKS)}")
    return name


def summary(name: str) -> str:
    """The first line of the benchmark's docstring, read without importing it (no torch, no optional extras)."""
    doc = ast.get_docstring(ast.parse((HERE / f"{name}.py").read_text())) or ""
    return doc.strip().splitlines()[0] if doc.strip() else ""


def listing() -> str:
    width = max(map(len, BENCHMARKS))
    lines = [
        f"{PROG} NAME run [options]     train or measure; results under {RESULTS_DIR}/ unless --out says otherwise",
        f"{PROG} NAME report [options]  the report from what run wrote",
        "",
    ]
    lines += [f"  {name.ljust(width)}  {summary(name)}" for name in BENCHMARKS]
    lines += ["", f"`{PROG} NAME run --help` shows a benchmark's options."]
    return "\n".join(lines)


def command() -> str:
    """The command that made this process's results, as a reader reruns it (``python -m benchmarks ...``)."""
    return shlex.join([*PROG.split(), *(_command or sys.argv[1:])])


def provenance() -> dict[str, Any]:
    """What each result records: the command, the machine and the date (in ``machine``)."""
    from kgrl.machine import machine_info

    return {"command": command(), "machine": machine_info()}


def _check_target(path: Path) -> None:
    if path.is_symlink():
        raise SystemExit(f"{path} is a symbolic link; the benchmarks write only plain files: remove it or pick --out")


def write_text(path: Path | str, text: str) -> Path:
    """Write ``text`` to ``path`` whole or not at all (a temporary file, then a rename); make its folder."""
    path = Path(path)
    _check_target(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(text)
    tmp.replace(path)
    return path


def write_json(path: Path | str, data: Any) -> Path:
    """:func:`write_text` of ``data`` as indented JSON."""
    return write_text(path, json.dumps(data, indent=2) + "\n")


@dataclass(frozen=True)
class Cell:
    """One unit of a benchmark's work: its name in messages, where its result goes, and how to make it.

    ``make`` returns the result, which :func:`run_cells` writes to ``path`` as JSON; or None when it wrote
    ``path`` itself (a ``kgrl train`` run directory), and then ``done`` says when that is finished.
    """

    name: str
    path: Path
    make: Callable[[], dict[str, Any] | None]
    done: Callable[[Path], bool] = Path.is_file

    @property
    def finished(self) -> bool:
        return self.done(self.path)


def run_cells(cells: Iterable[Cell]) -> tuple[int, int]:
    """Make every cell not finished yet, in order, and skip the finished ones, so that an interrupted
    benchmark goes on where it stopped. A result ``make`` returns is written whole (:func:`write_json`) with
    :func:`provenance` under ``"run"``. Returns how many cells were made and how many skipped."""
    made = skipped = 0
    todo = list(cells)
    for i, cell in enumerate(todo, 1):
        if cell.finished:
            print(
                f"[{i}/{len(todo)}] skipped {cell.name}: finished ({cell.path}; delete it to make it again)", flush=True
            )
            skipped += 1
            continue
        print(f"[{i}/{len(todo)}] {cell.name}", flush=True)
        result = cell.make()
        if result is not None:
            write_json(cell.path, {**result, "run": provenance()})
        made += 1
    return made, skipped


def read_cells(folder: Path | str, pattern: str = "*.json") -> list[dict[str, Any]]:
    """The finished cells' results under ``folder``, in name order."""
    return [json.loads(p.read_text()) for p in sorted(Path(folder).rglob(pattern)) if p.is_file()]


def _leaves(data: Any, prefix: str = "") -> list[tuple[str, Any]]:
    if isinstance(data, dict):
        return [leaf for k, v in data.items() for leaf in _leaves(v, f"{prefix}.{k}" if prefix else str(k))]
    if isinstance(data, (list, tuple)):
        return [(prefix, f"{len(data)} values")] if data else []
    return [(prefix, data)]


def default_report(name: str, paths: Sequence[Path]) -> str:
    """Markdown of the JSON results at ``paths`` (files, or folders of them): per file, how it was made
    (command, machine, date) and its values, one row each; lists are counted, not printed."""
    files = sorted({f for p in paths for f in ([p] if p.is_file() else p.rglob("*.json"))})
    lines = [f"# {name}", "", summary(name), ""]
    for f in files:
        data = json.loads(f.read_text())
        if not isinstance(data, dict):
            continue
        made = data.get("run", data)
        machine = made.get("machine", {})
        lines += [f"## {f.name}", ""]
        if made.get("command"):
            lines.append(f"`{made['command']}`")
        if isinstance(machine, dict) and machine:
            lines.append(f"on {machine.get('cpu', '?')} ({machine.get('cpu_count', '?')} cores), {machine.get('date')}")
        lines += ["", "| value | |", "|---|---|"]
        skip = ("run", "machine", "command", "benchmark")
        lines += [f"| {k} | {v} |" for k, v in _leaves({k: v for k, v in data.items() if k not in skip})]
        lines.append("")
    if not files:
        lines.append(f"No results in {', '.join(map(str, paths))}; `{PROG} {name} run` writes them.")
    return "\n".join(lines)


def _default_report_arguments(name: str) -> Callable[[argparse.ArgumentParser], None]:
    def add(p: argparse.ArgumentParser) -> None:
        p.add_argument("paths", nargs="*", type=Path, default=[RESULTS_DIR], help="JSON results or folders of them")
        p.add_argument("--out", type=Path, default=None, help=f"the Markdown report (default: print it; {name}.md)")

    return add


def _default_report(name: str) -> Callable[[argparse.Namespace], int]:
    def report(args: argparse.Namespace) -> int:
        paths = [p for p in args.paths if p.exists()]
        files = [f for p in paths for f in ([p] if p.is_file() else p.rglob("*.json"))]
        # A folder of every benchmark's results: only this one's (write_result names them NAME-<time>.json).
        mine = [f for f in files if f.name.startswith(name.replace("_", "-")) or f.name.startswith(name)]
        text = default_report(name, mine or paths)
        if args.out:
            print(f"wrote {write_text(args.out, text)}")
        else:
            print(text)
        return 0

    return report


def fail(message: str) -> NoReturn:
    """Stop with ``message`` as argparse's errors do (exit status 2, on stderr): bad options or inputs."""
    print(f"{PROG}: error: {message}", file=sys.stderr)
    raise SystemExit(2)


def load(name: str) -> ModuleType:
    return importlib.import_module(f"benchmarks.{name}")


def run_parser(name: str) -> argparse.ArgumentParser:
    """A parser of ``python -m benchmarks NAME run``'s options alone (what a test reads the defaults of)."""
    p = argparse.ArgumentParser(prog=f"{PROG} {name} run")
    load(name).add_run_arguments(p)
    return p


def parser_for(name: str) -> argparse.ArgumentParser:
    module = load(name)
    p = argparse.ArgumentParser(
        prog=f"{PROG} {name}", description=module.__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    sub = p.add_subparsers(dest="action", required=True)
    run = sub.add_parser("run", help="train or measure, and write the results", description=module.__doc__,
                         formatter_class=argparse.RawDescriptionHelpFormatter)  # fmt: skip
    module.add_run_arguments(run)
    run.set_defaults(func=module.run)
    rep = sub.add_parser("report", help="the report from what run wrote")
    getattr(module, "add_report_arguments", _default_report_arguments(name))(rep)
    rep.set_defaults(func=getattr(module, "report", _default_report(name)))
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m benchmarks``: the listing; ``NAME run|report ...``: that benchmark."""
    global _command
    args = list(sys.argv[1:] if argv is None else argv)
    if not args or args[0] in ("-h", "--help", "list"):
        print(listing())
        return 0
    name = canonical(args[0])
    rest = args[1:]
    if rest and rest[0] in RUN_WORDS:
        rest = ["run", *rest[1:]]
    elif not rest or rest[0] not in ("report", "-h", "--help"):
        rest = ["run", *rest]  # ``python -m benchmarks throughput --sac``, as before the harness
    _command = [name, *rest]
    parsed = parser_for(name).parse_args(rest)
    rc = parsed.func(parsed)
    return rc if isinstance(rc, int) else 0  # some return their results, for a caller in Python


def alias_main(name: str) -> int:
    """``python -m benchmarks.NAME ARGS`` as ``python -m benchmarks NAME ARGS`` (``run`` when no action given)."""
    return main([name, *sys.argv[1:]])
