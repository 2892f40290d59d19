"""Every page runs as written: README.md and each page under docs/, its blocks in order, in a fresh clone.

One test per page (pytest-xdist spreads them over its workers). Each runs in its own temporary copy of the
repository's files (``tests/docs_runner.py`` says which, and how a block runs), with ``KGRL_MAX_FRAMES`` set:
kgrl caps every training at that many frames, every evaluation at a few episodes and ``kgrl reproduce`` at one
seed a cell, so a page's commands run as shown, at a size a test can afford. No page shows the variable.

A page that shows ``source .venv/bin/activate`` starts in a terminal without kgrl on PATH, as a reader does;
every other page starts where the README leaves its reader, with that line run.

Not run: the generated references (``cli.md``, ``api.md``, ``changelog.md``, tested against the code in
``test_docs.py``) and the results records under ``docs/results/`` (each shows the command that made it).
"""

from __future__ import annotations

import re
import warnings
from pathlib import Path

import pytest

from tests.docs_runner import ACTIVATE, ROOT, Block, DocsBlockError, Session, bare_environment, clone, parse

DOCS = ROOT / "docs"
GENERATED = {"cli.md", "api.md", "changelog.md"}
MAX_FRAMES = "1024"  # under one PPO rollout of the MiniGrid presets, which train one; SAC: 24 updates
MAX_SKIPS = 6  # the blocks a reader cannot run here; each gives its reason
WIDTH = 90  # characters: a code line wider than this scrolls sideways on the site at 1280 px


def pages() -> list[Path]:
    found = [ROOT / "README.md"]
    found += sorted(p for p in DOCS.glob("*.md") if p.name not in GENERATED)
    return found


def _runs(page: Path) -> list[Block]:
    """The blocks of a page that run: a page without one (all prose, or only skipped blocks) has no test."""
    return [b for b in parse(page) if b.runs and b.skip is None]


class SkippedBlock(UserWarning):
    """A block a page marks as not run, with its reason (listed in pytest's warnings summary)."""


def _run_page(page: Path, tmp_path: Path) -> Session:
    blocks = parse(page)
    workdir = clone(tmp_path / "clone")
    env = bare_environment(ROOT / ".venv")
    env |= {"KGRL_MAX_FRAMES": MAX_FRAMES, "KGRL_CACHE": str(tmp_path / "cache"), "HOME": str(tmp_path / "home")}
    session = Session(workdir, tmp_path / "state", env)
    if not any(ACTIVATE in b.code for b in blocks if b.runs):
        session.run(Block(page, 0, "bash", ACTIVATE + "\n"))
    for block in blocks:
        if not block.runs:
            continue
        if block.skip is not None:
            warnings.warn(f"{block.where}: not run, because {block.skip}", SkippedBlock, stacklevel=1)
            continue
        session.run(block)
    return session


@pytest.mark.expensive
@pytest.mark.parametrize("page", [p.relative_to(ROOT).as_posix() for p in pages() if any(_runs(p))])
def test_page_runs_in_order(page: str, tmp_path: Path) -> None:
    """Each block of the page exits 0, run top to bottom in one fresh working directory."""
    _run_page(ROOT / page, tmp_path)


def test_skips_are_few_and_each_gives_its_reason() -> None:
    skipped = [b for p in pages() for b in parse(p) if b.runs and b.skip is not None]
    listing = "\n".join(f"{b.where}: {b.skip}" for b in skipped)
    assert len(skipped) <= MAX_SKIPS, f"{len(skipped)} blocks are skipped, at most {MAX_SKIPS}:\n{listing}"
    for block in skipped:
        assert len(block.skip.split()) >= 3, f"{block.where}: say why the block is not run ({block.skip!r})"


def test_no_code_line_is_wider_than_the_page() -> None:
    wide = [
        f"{b.where} (its line {i}): {len(line)} characters: {line[:50]}..."
        for p in pages()
        for b in parse(p)
        if b.runs
        for i, line in enumerate(b.code.splitlines(), 1)
        if len(line) > WIDTH
    ]
    assert not wide, f"code lines over {WIDTH} characters scroll sideways:\n" + "\n".join(wide)


def test_runner_runs_blocks_in_order_and_carries_the_shell(tmp_path: Path) -> None:
    """The runner itself: a shell block's exports and directory reach the next block, includes and markers
    are read, a saved file is importable, and a failing line fails its block with the output."""
    (tmp_path / "snip.py").write_text("print('included')\n")
    page = tmp_path / "page.md"
    page.write_text(
        "```bash\nexport GREETING=hello\nmkdir sub && cd sub\n```\n\n"
        "<!-- docs-test: save as greet.py -->\n\n```python\nWHO = 'world'\n```\n\n"
        '```python\n--8<-- "snip.py"\nimport greet, os\nprint(os.environ["GREETING"], greet.WHO)\n```\n\n'
        "<!-- docs-test: skip because it would fail -->\n```bash\nexit 3\n```\n\n"
        "```text\nnot run\n```\n\n```bash\npwd\nfalse\necho never\n```\n"
    )
    blocks = parse(page, root=tmp_path)
    assert [(b.lang, b.skip, b.save_as) for b in blocks] == [
        ("bash", None, None),
        ("python", None, "greet.py"),
        ("python", None, None),
        ("bash", "it would fail", None),
        ("text", None, None),
        ("bash", None, None),
    ]
    assert blocks[2].code.startswith("print('included')\n")
    (tmp_path / "work").mkdir()
    env = bare_environment(ROOT / ".venv")
    env["PATH"] = f"{ROOT / '.venv' / 'bin'}:{env['PATH']}"  # as if activated: `python` is the venv's
    session = Session(tmp_path / "work", tmp_path / "state", env)
    for block in blocks[:3]:
        session.run(block)
    assert "included\nhello world" in session.log[-1]
    assert (tmp_path / "work" / "sub" / "greet.py").is_file()
    with pytest.raises(DocsBlockError, match=r"page\.md:\d+: the bash block exited 1") as failed:
        session.run(blocks[5])
    assert str(tmp_path / "work" / "sub") in str(failed.value)
    assert "never" not in re.sub(r"echo never", "", str(failed.value))


def test_a_marker_without_its_reason_is_refused(tmp_path: Path) -> None:
    page = tmp_path / "page.md"
    page.write_text("<!-- docs-test: skip -->\n```bash\ntrue\n```\n")
    with pytest.raises(ValueError, match=r"page\.md:2: docs-test marker 'skip'"):
        parse(page, root=tmp_path)


def test_a_skipped_line_leaves_the_rest_of_its_block_to_run(tmp_path: Path) -> None:
    """The README's first block holds `make test`, which is this run: the marker leaves out that line only."""
    page = tmp_path / "page.md"
    page.write_text(
        '<!-- docs-test: skip line "exit 3" because it would fail -->\n'
        "```bash\necho first   # a comment\nexit 3   # left out\nexit 3x\n```\n"
    )
    (block,) = parse(page, root=tmp_path)
    assert block.skip is None and block.skip_line == "exit 3"
    assert block.code == "echo first   # a comment\nexit 3x\n"
    page.write_text('<!-- docs-test: skip line "exit 3" -->\n```bash\ntrue\n```\n')
    with pytest.raises(ValueError, match=r"docs-test marker"):
        parse(page, root=tmp_path)
