"""The docs site's code: every snippet is on a page, and the generated references match the code.

The pages include their snippets from ``docs/snippets/`` (``--8<--``, pymdownx.snippets), so the code a
reader copies is the code run, on its page, by ``test_docs_run.py``; ``mkdocs build --strict`` (``make docs``,
run by ``make test``) fails on a snippet path that does not exist.
"""

from __future__ import annotations

import contextlib
import importlib.util
import io
import re
from pathlib import Path

import pytest

from kgrl.cli import build_parser

ROOT = Path(__file__).resolve().parents[2]
DOCS = ROOT / "docs"
SNIPPETS = DOCS / "snippets"
INCLUDE = re.compile(r'--8<--\s+"([^":]+)(?::\d+:\d+)?"')  # a path, and optionally a line range


def _pages() -> dict[Path, str]:
    return {p: p.read_text() for p in DOCS.rglob("*.md")}


def _snippet_files() -> list[Path]:
    return sorted(SNIPPETS.glob("*.py"))


def test_every_snippet_is_on_a_page_and_every_include_exists() -> None:
    included = {m for text in _pages().values() for m in INCLUDE.findall(text)}
    for p in _snippet_files():
        assert f"docs/snippets/{p.name}" in included, f"{p.name} is on no page"
    for path in included:
        assert (ROOT / path).is_file(), f"a page includes {path}, which does not exist"


def test_readme_python_is_the_quickstart_snippet() -> None:
    """README's ten lines of Python are the tested quick start, character for character."""
    readme = (ROOT / "README.md").read_text()
    blocks = re.findall(r"```python\n(.*?)```", readme, re.S)
    assert blocks == [(SNIPPETS / "quickstart.py").read_text()]


def test_readme_is_short_and_starts_with_make_train_make_test_and_the_venv() -> None:
    """The README opens with the two commands that do everything on a fresh machine, then the PATH line."""
    lines = (ROOT / "README.md").read_text().splitlines()
    assert len(lines) <= 150
    first_block = lines[lines.index("```bash") + 1 : lines.index("```bash") + 4]
    assert [line.split("#")[0].split() for line in first_block] == [
        ["make", "train"],
        ["make", "test"],
        ["source", ".venv/bin/activate"],
    ]


def _hook():
    spec = importlib.util.spec_from_file_location("cli_reference", DOCS / "hooks" / "cli_reference.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_cli_reference_is_every_commands_help(monkeypatch: pytest.MonkeyPatch) -> None:
    """The generated page holds each command's --help, as the parser prints it at the page's width."""
    hook = _hook()
    page = hook.on_page_markdown(f"# CLI\n\n{hook.MARKER}\n", page=None)
    assert hook.MARKER not in page
    monkeypatch.setenv("COLUMNS", hook.WIDTH)
    parser = build_parser()
    commands = [["train"], ["eval"], ["explain"], ["knowledge"], ["knowledge", "list"], ["knowledge", "export"]]
    commands += [["reproduce"], ["report"]]
    for argv in [[], *commands]:
        out = io.StringIO()
        with contextlib.redirect_stdout(out), pytest.raises(SystemExit):
            parser.parse_args([*argv, "--help"])
        assert f"## `{' '.join(['kgrl', *argv])}`" in page
        # as the page shows it: an example line too wide for the page has its comment moved above it
        assert hook.fit(out.getvalue().rstrip()) in page, f"kgrl {' '.join(argv)} --help differs from the page"
