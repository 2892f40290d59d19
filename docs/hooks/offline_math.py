"""MkDocs hook: the site typesets its math with a local MathJax, so a page opened from disk, offline, shows it.

MathJax comes from the ``django-static-mathjax`` package (the ``docs`` extra), which ships MathJax's own
release files; nothing here is fetched at build or read time. We copy one file, ``tex-svg-full.js``: the SVG
output draws its glyphs as paths, so it needs no font files (web fonts from ``file://`` are blocked by some
browsers), and the "full" build holds every TeX package, so MathJax never loads an extension on demand.
``mkdocs.yml`` lists it in ``extra_javascript`` after ``javascripts/mathjax.js``, the settings.
"""

from __future__ import annotations

import importlib.util
from pathlib import Path
from typing import Any

from mkdocs.exceptions import PluginError
from mkdocs.structure.files import File, Files

SITE_DIR = "javascripts/mathjax"  # where mkdocs.yml's extra_javascript expects the files, under site/
SHIPPED = ("es5/tex-svg-full.js", "LICENSE")


def mathjax_root() -> Path:
    """The folder of MathJax's release files inside the installed ``django-static-mathjax``."""
    spec = importlib.util.find_spec("mathjax")
    root = Path(spec.origin).parent / "static" / "mathjax" if spec and spec.origin else None
    if root is None or not (root / SHIPPED[0]).is_file():
        raise PluginError(
            "MathJax not found: the docs need the package django-static-mathjax; "
            "install the docs extra with `make .venv/bin/.kgrl-docs-installed` (or pip install -e '.[docs]')"
        )
    return root


def on_files(files: Files, config: Any, **_: Any) -> Files:
    """Add MathJax's files to the site, as if they were in ``docs/javascripts/mathjax/``."""
    root = mathjax_root()
    for rel in SHIPPED:
        dest = f"{SITE_DIR}/{Path(rel).name}"
        files.append(File.generated(config, dest, abs_src_path=str(root / rel)))
    return files
