"""Run a Markdown page's code blocks as a reader runs them: top to bottom, in one working directory.

A page's ```` ```bash ```` (or ``sh``, ``shell``) and ```` ```python ```` blocks run in order. Shell blocks share
one shell session, as a terminal does: the variables a block exports (``source .venv/bin/activate``) and the
directory it ends in carry over to the next block. Each block runs under ``set -e -o pipefail``, so any line
that fails fails the block. A Python block runs as ``python -`` with the session's ``PATH``, so it uses the
``python`` the page has put there. A block of another language (output, a layout) is not run.

``--8<-- "path"`` lines (pymdownx.snippets, as ``mkdocs.yml`` sets it up: paths from the repository root,
optionally ``path:first:last``) are replaced by the file, as the built page shows it.

An HTML comment just before a block (blank lines between are allowed) changes what happens to it:

- ``<!-- docs-test: skip because REASON -->``: the block is not run; the reason is required.
- ``<!-- docs-test: save as NAME -->``: the block is written to the file ``NAME`` in the working directory,
  where the page's prose tells the reader to save it.
- ``<!-- docs-test: skip line "TEXT" because REASON -->``: the block runs without its lines whose command
  (the line less its ``#`` comment) is exactly ``TEXT``; for ``make test`` in the README, which is this run.

A small runner of our own rather than a library: it needs about 150 lines, it must keep a shell session
across blocks and mix shell with Python on one page, and the pages include their code with pymdownx.snippets,
which the Markdown-test libraries on PyPI do not resolve.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SHELLS = {"bash", "sh", "shell"}
PYTHONS = {"python", "py", "python3"}
FENCE = re.compile(r"^(?P<indent> {0,3})(?P<fence>`{3,}|~{3,})(?P<info>[^\n`]*)$")
INCLUDE = re.compile(r'^\s*--8<--\s+"(?P<path>[^":]+)(?::(?P<first>\d+):(?P<last>\d+))?"\s*$')
MARKER = re.compile(r"^<!--\s*docs-test:\s*(?P<what>.*?)\s*-->$")
SKIP_LINE = re.compile(r'^skip line "(?P<text>[^"]+)" because (?P<reason>\S.*)$')
# What the working directory holds, copied from the repository: the files a reader's commands read
# (the Makefile for `make train`, the pages' snippets, the benchmarks). Copies, so that a page's commands
# that write (`kgrl report --out docs/results`) leave the repository alone. The venv is linked, not copied.
CLONE = ("Makefile", "pyproject.toml", "README.md", "benchmarks", "docs")
TAIL = 4000  # characters of a failing block's output in the error
ACTIVATE = "source .venv/bin/activate"  # the README's line that puts kgrl on PATH


class DocsBlockError(AssertionError):
    """A block of a page exited non-zero."""


@dataclass(frozen=True)
class Block:
    """One fenced code block of a page, its code with the includes resolved."""

    page: Path
    line: int  # of the opening fence, 1-based
    lang: str
    code: str
    skip: str | None = None  # the reason, from a skip marker
    save_as: str | None = None  # the file name, from a save marker
    skip_line: str | None = None  # a command left out of the block, from a skip-line marker

    @property
    def where(self) -> str:
        return f"{self.page.name}:{self.line}"

    @property
    def runs(self) -> bool:
        return self.lang in SHELLS | PYTHONS


def _include(line: str, root: Path) -> str:
    m = INCLUDE.match(line)
    if not m:
        return line + "\n"
    lines = (root / m["path"]).read_text().splitlines(keepends=True)
    if m["first"]:
        lines = lines[int(m["first"]) - 1 : int(m["last"])]
    return "".join(lines)


def _marker(before: list[str]) -> str | None:
    """The docs-test marker in the last non-blank line before a fence, if that line is one."""
    for text in reversed(before):
        if text.strip():
            m = MARKER.match(text.strip())
            return m["what"] if m else None
    return None


def parse(page: Path, root: Path = ROOT) -> list[Block]:
    """Every fenced block of a page, in order, with its marker read and its includes resolved."""
    lines = page.read_text().splitlines()
    blocks: list[Block] = []
    i = 0
    while i < len(lines):
        m = FENCE.match(lines[i])
        if not m:
            i += 1
            continue
        start, fence = i, m["fence"]
        lang = m["info"].strip().split(" ")[0].lower() if m["info"].strip() else ""
        i += 1
        body: list[str] = []
        while i < len(lines) and not (lines[i].strip().startswith(fence) and not lines[i].strip().strip(fence[0])):
            body.append(lines[i])
            i += 1
        i += 1  # past the closing fence
        what = _marker(lines[:start])
        skip = save_as = skip_line = None
        if what is not None:
            if m := SKIP_LINE.match(what):
                skip_line = m["text"].strip()
                body = [text for text in body if text.split("#")[0].strip() != skip_line]
            elif what.startswith("skip because ") and what[len("skip because ") :].strip():
                skip = what[len("skip because ") :].strip()
            elif what.startswith("save as ") and what[len("save as ") :].strip():
                save_as = what[len("save as ") :].strip()
            else:
                raise ValueError(
                    f"{page.name}:{start + 1}: docs-test marker {what!r}: write 'skip because REASON', "
                    "'skip line \"TEXT\" because REASON' or 'save as NAME'"
                )
        code = "".join(_include(text, root) for text in body)
        blocks.append(Block(page, start + 1, lang, code, skip, save_as, skip_line))
    return blocks


def clone(workdir: Path, root: Path = ROOT) -> Path:
    """A working directory that looks like a fresh clone after `make`: the files a reader's commands read,
    and the repository's .venv linked (built by `make`; the pages never install anything themselves)."""
    workdir.mkdir(parents=True, exist_ok=True)
    for name in CLONE:
        src = root / name
        if src.is_dir():
            shutil.copytree(src, workdir / name, ignore=shutil.ignore_patterns("__pycache__"), symlinks=True)
        elif src.exists():
            shutil.copy2(src, workdir / name)
    (workdir / ".venv").symlink_to(root / ".venv", target_is_directory=True)
    return workdir


def bare_environment(venv: Path) -> dict[str, str]:
    """The environment of a new terminal: this process's, without the venv on PATH or pytest's and make's
    variables (the pages must put kgrl on PATH themselves, as the README tells the reader)."""
    env = {k: v for k, v in os.environ.items() if not k.startswith(("PYTEST_", "MAKE", "MFLAGS", "VIRTUAL_ENV"))}
    bins = {(venv / "bin").resolve()}
    path = [p for p in env.get("PATH", "").split(os.pathsep) if p and Path(p).resolve() not in bins]
    env["PATH"] = os.pathsep.join(path)
    return env


def _one_core() -> None:
    """Run a block on one core, the one of this pytest-xdist worker (none given: every core).

    The suite runs one xdist worker a core, so a page's training has one core either way; on one core
    kgrl's vec env is the in-process one (``resolve_vec_env``), which saves each short training the start of
    worker processes. The shared-memory vec env has its own tests.
    """
    worker = os.environ.get("PYTEST_XDIST_WORKER", "")
    if worker.startswith("gw") and worker[2:].isdigit() and hasattr(os, "sched_setaffinity"):
        cpus = sorted(os.sched_getaffinity(0))
        os.sched_setaffinity(0, {cpus[int(worker[2:]) % len(cpus)]})


class Session:
    """A reader's terminal: one working directory, and the shell state that carries from block to block."""

    def __init__(self, workdir: Path, state: Path, env: dict[str, str], timeout: float = 600) -> None:
        self.workdir, self.timeout = workdir, timeout
        state.mkdir(parents=True, exist_ok=True)
        self.exports, self.cwd = state / "exports.sh", state / "cwd"
        self.exports.write_text("")
        self.cwd.write_text(str(workdir))
        self.env = env
        self.log: list[str] = []

    def _script(self, code: str, lang: str) -> str:
        prelude = f'source "{self.exports}"\ncd "$(cat "{self.cwd}")"\nset -e -o pipefail\n'
        if lang in PYTHONS:  # the session's python, reading the block from a here-document
            return prelude + "python - <<'KGRL_DOCS_PYTHON'\n" + code + "KGRL_DOCS_PYTHON\n"
        # What the block leaves behind, for the next one; only reached when every line succeeded.
        return prelude + code + f'\nset +e\nexport -p > "{self.exports}"\npwd > "{self.cwd}"\n'

    def run(self, block: Block) -> None:
        """Run (or save) one block; raise DocsBlockError with its output if it exits non-zero."""
        if block.save_as is not None:
            target = Path(self.cwd.read_text().strip()) / block.save_as
            target.write_text(block.code)
            self.log.append(f"--- {block.where}: saved as {block.save_as}")
            return
        proc = subprocess.run(
            ["bash", "-c", self._script(block.code, block.lang)],
            cwd=self.workdir,
            env=self.env,
            preexec_fn=_one_core,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            timeout=self.timeout,
        )
        self.log.append(f"--- {block.where} ({block.lang}), exit {proc.returncode}\n{proc.stdout}")
        if proc.returncode != 0:
            raise DocsBlockError(
                f"{block.where}: the {block.lang} block exited {proc.returncode}\n{block.code}\n"
                f"--- its output (the end) ---\n{proc.stdout[-TAIL:]}"
            )
