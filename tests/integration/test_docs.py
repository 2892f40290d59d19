"""The docs site's code: every Python snippet a page includes runs, and the generated references match the code.

The pages include their snippets from ``docs/snippets/`` (``--8<--``, pymdownx.snippets), so the code a
reader copies is the code run here; ``mkdocs build --strict`` (``make docs``, run by ``make test``) fails on a
snippet path that does not exist.
"""

from __future__ import annotations

import contextlib
import importlib.util
import io
import re
import runpy
import sys
from pathlib import Path

import pytest

from kgrl.cli import build_parser
from kgrl.knowledge import registry

ROOT = Path(__file__).resolve().parents[2]
DOCS = ROOT / "docs"
SNIPPETS = DOCS / "snippets"
INCLUDE = re.compile(r'--8<--\s+"([^":]+)(?::\d+:\d+)?"')  # a path, and optionally a line range
# Snippets that train for longer than a few seconds here: a whole run with its evaluation twice over
# (reuse), and SAC-KGRL's first updates on MuJoCo's FetchReach (sac_kgrl).
SLOW = {"reuse.py", "sac_kgrl.py"}


def _pages() -> dict[Path, str]:
    return {p: p.read_text() for p in DOCS.rglob("*.md")}


def _snippet_files() -> list[Path]:
    return sorted(SNIPPETS.glob("*.py"))


@pytest.mark.parametrize(
    "name",
    [pytest.param(p.name, marks=pytest.mark.expensive) if p.name in SLOW else p.name for p in _snippet_files()],
)
def test_snippet_runs(name: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Each snippet runs as a reader runs it: in a fresh directory, its sibling files importable."""
    if name == "sac_kgrl.py" and importlib.util.find_spec("gymnasium_robotics") is None:
        pytest.skip("needs the robotics extra (gymnasium-robotics)")
    monkeypatch.chdir(tmp_path)
    monkeypatch.syspath_prepend(str(SNIPPETS))
    with registry.isolated():
        for module in [m for m in sys.modules if m == "cartpole_rule"]:
            monkeypatch.delitem(sys.modules, module)
        with contextlib.redirect_stdout(io.StringIO()):
            runpy.run_path(str(SNIPPETS / name), run_name="__main__")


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


def test_readme_is_short_and_starts_with_the_two_commands() -> None:
    lines = (ROOT / "README.md").read_text().splitlines()
    assert len(lines) <= 150
    first_block = lines[lines.index("```bash") + 1 : lines.index("```bash") + 3]
    assert [line.split()[:2] for line in first_block] == [["make", "train"], ["make", "test"]]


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
        assert out.getvalue().rstrip() in page, f"kgrl {' '.join(argv)} --help differs from the page"
