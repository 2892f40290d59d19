"""MkDocs hook: the changelog's links, written for CHANGELOG.md at the repository's root, work on the site too.

``docs/changelog.md`` includes ``CHANGELOG.md`` with ``--8<--`` (so a plain Markdown viewer shows the include
line, and a build without this hook shows the changelog with links relative to the root). Its links are
relative to the root, ``docs/performance.md``, which is right on a code host; on the site the page lives in
``docs/`` itself. This hook puts the changelog in the page with the ``docs/`` prefix taken off, before
MkDocs reads the links, so ``mkdocs build --strict`` checks every one of them.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

PAGE = "changelog.md"
INCLUDE = '--8<-- "CHANGELOG.md"'
CHANGELOG = Path(__file__).resolve().parents[2] / "CHANGELOG.md"
_DOCS_LINK = re.compile(r"\]\(docs/")


def on_page_markdown(markdown: str, page: Any, **_: Any) -> str:
    if page.file.src_uri != PAGE or INCLUDE not in markdown:
        return markdown
    return markdown.replace(INCLUDE, _DOCS_LINK.sub("](", CHANGELOG.read_text(encoding="utf-8")))
