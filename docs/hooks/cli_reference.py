"""MkDocs hook: the CLI reference page is generated from ``kgrl.cli.build_parser()`` at every build.

``docs/cli.md`` holds the marker ``<!-- kgrl-cli-reference -->``; this hook replaces it with every command's
``--help``, so the page cannot drift from the parser. The repository's ``src/`` goes first on ``sys.path``, so a
build from a checkout documents that checkout's code rather than an installed kgrl.
"""

from __future__ import annotations

import argparse
import os
import re
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

MARKER = "<!-- kgrl-cli-reference -->"
WIDTH = "88"  # columns argparse wraps at: fixed, so the page does not depend on the terminal that built it, and
# narrow enough that a line fits the page at a 1280-pixel-wide window (tests/site_check.py measures it)
SRC = Path(__file__).resolve().parents[2] / "src"
_TRAILING_COMMENT = re.compile(r"^(?P<indent> *)(?P<code>\S.*?\S) {2,}# (?P<comment>.*)$")


def fit(text: str, width: int = int(WIDTH)) -> str:
    """``text`` with each example line wider than ``width`` split in two: its ``# comment`` above its command.

    argparse wraps its own text at ``WIDTH``, but not an epilog's examples (``RawDescriptionHelpFormatter``);
    those are a command and a comment, and a comment on its own line above reads the same.
    """
    lines = []
    for line in text.splitlines():
        m = _TRAILING_COMMENT.match(line)
        if len(line) > width and m:
            lines += [f"{m['indent']}# {m['comment']}", f"{m['indent']}{m['code']}"]
        else:
            lines.append(line)
    return "\n".join(lines)


def _subcommands(parser: argparse.ArgumentParser, path: tuple[str, ...]) -> Iterator[tuple[tuple[str, ...], Any]]:
    yield path, parser
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, child in action.choices.items():
                yield from _subcommands(child, (*path, name))


def cli_markdown() -> str:
    """Markdown with one section per command: its one-line help and its full ``--help`` text."""
    if str(SRC) not in sys.path:
        sys.path.insert(0, str(SRC))
    from kgrl.cli import build_parser

    before = os.environ.get("COLUMNS")
    os.environ["COLUMNS"] = WIDTH
    try:
        parts = []
        for path, parser in _subcommands(build_parser(), ("kgrl",)):
            title = " ".join(path)
            parts.append(f"## `{title}`\n\n```text\n{fit(parser.format_help().rstrip())}\n```\n")
        return "\n".join(parts)
    finally:
        if before is None:
            del os.environ["COLUMNS"]
        else:
            os.environ["COLUMNS"] = before


def on_page_markdown(markdown: str, page: Any, **_: Any) -> str:
    """Put the generated reference where ``cli.md`` has the marker."""
    return markdown.replace(MARKER, cli_markdown()) if MARKER in markdown else markdown
