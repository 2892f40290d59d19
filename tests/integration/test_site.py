"""The built docs site works where the README says to open it: from disk, offline (``tests/site_check.py``).

The static checks need only the docs extra. The browser checks need Chromium (``apt-get install chromium``)
and skip without it: they open the pages from ``file://`` with every request sent to a local proxy that
records and refuses it.
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest
import yaml

from tests import site_check

pytestmark = [
    pytest.mark.expensive,  # one mkdocs build (about 30 s on 2 cores), and Chromium where it is installed
    pytest.mark.skipif(
        importlib.util.find_spec("mkdocs") is None or importlib.util.find_spec("mathjax") is None,
        reason="needs the docs extra (pip install -e '.[docs]')",
    ),
]
needs_chromium = pytest.mark.skipif(site_check.chromium() is None, reason="needs Chromium (apt-get install chromium)")

REFERENCE_PAGES = {"cli.html", "api.html", "changelog.html"}  # generated, or a record (the changelog)
# The results' pages written for users; every other page under results/ is a record of runs, which may be long.
RESULTS_FOR_USERS = {"results/index.html", "results/CLAIMS.html"}
WORD_LIMIT = 1500


@pytest.fixture(scope="module")
def site(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return site_check.build_site(tmp_path_factory.mktemp("site") / "site")


def _nav_entries(items: list | None = None) -> int:
    """The number of pages mkdocs.yml's navigation names (sections counted by their pages)."""
    if items is None:
        items = yaml.safe_load((site_check.ROOT / "mkdocs.yml").read_text())["nav"]
    count = 0
    for item in items:
        value = next(iter(item.values())) if isinstance(item, dict) else item
        count += _nav_entries(value) if isinstance(value, list) else 1
    return count


def test_site_opens_from_disk_and_loads_nothing_remote(site: Path) -> None:
    """One test, so that one build serves all of its checks (pytest-xdist spreads tests over processes)."""
    # Opened from disk, a link to a folder shows the folder's listing: every link must name a file.
    assert site_check.broken_links(site) == []
    assert site_check.remote_loads(site) == []
    # The math renderer is in the site, and the pages with math load it.
    assert (site / "javascripts" / "mathjax" / "tex-svg-full.js").stat().st_size > 1_000_000
    concepts = (site / "concepts.html").read_text()
    assert 'class="arithmatex"' in concepts and "javascripts/mathjax/tex-svg-full.js" in concepts
    # No page over 1,500 words, but the references and the results' records.
    long = {
        page: words
        for page, words in site_check.word_counts(site).items()
        if words > WORD_LIMIT
        and page not in REFERENCE_PAGES
        and (not page.startswith("results/") or page in RESULTS_FOR_USERS)
    }
    assert long == {}


def test_the_checks_can_fail(tmp_path: Path) -> None:
    """The static checks see a folder link, a CDN script and a Google font; the TeX check sees raw TeX."""
    (tmp_path / "sub").mkdir()
    (tmp_path / "index.html").write_text(
        '<a href="sub/">a folder</a><a href="missing.html">gone</a>'
        '<script src="https://cdn.jsdelivr.net/npm/mathjax@3/es5/tex-mml-chtml.js"></script>'
        '<link rel="stylesheet" href="https://fonts.googleapis.com/css?family=Roboto">'
    )
    assert len(site_check.broken_links(tmp_path)) == 2
    assert len(site_check.remote_loads(tmp_path)) == 2
    assert site_check.raw_tex('<p>a <span class="arithmatex">\\(\\pi_g\\)</span></p>') != []
    assert site_check.raw_tex("<p>ok</p><pre><code>\\(code\\)</code></pre>") == []


@needs_chromium
def test_site_in_chromium_from_disk_offline(site: Path, tmp_path: Path) -> None:
    """Every page of the navigation opened in Chromium from ``file://``, every request refused and recorded."""
    with site_check.observed_network() as observer:
        results = site_check.check_pages(observer, site_check.nav_urls(site), tmp_path)
        # Concepts as a reader's browser opens it, without the driver page and its file access.
        dom = site_check.run_chromium(observer, (site / "concepts.html").as_uri(), "--dump-dom")
    pages = [r for r in results if r["page"]]
    assert len(results) == _nav_entries()
    assert [r["url"] for r in results if not r["page"]] == []  # a folder listing is not a page of the site
    assert [r["url"] for r in pages if r["typeset"] != r["math"]] == []
    assert sum(r["math"] for r in pages) > 10  # Concepts alone has more
    assert "<mjx-container" in dom
    assert site_check.raw_tex(dom) == []
    assert observer.off_machine() == []
    # At a 1280-pixel window no code block, table or formula scrolls sideways.
    assert {r["url"]: r["overflow"] for r in pages if r["overflow"]} == {}


@needs_chromium
def test_the_network_observer_sees_a_request(tmp_path: Path) -> None:
    """A page that loads a script from a CDN is caught: the proxy records the request."""
    page = tmp_path / "cdn.html"
    page.write_text('<p>x</p><script src="https://cdn.jsdelivr.net/npm/mathjax@3/es5/tex-svg.js"></script>')
    with site_check.observed_network() as observer:
        site_check.run_chromium(observer, page.as_uri(), "--dump-dom")
    assert any("cdn.jsdelivr.net" in r for r in observer.off_machine())


@needs_chromium
def test_the_width_check_sees_a_wide_code_block_and_table(tmp_path: Path) -> None:
    """The driver reports a code line and a table wider than the window, and passes a narrow page."""
    wide = tmp_path / "wide.html"
    cells = "".join(f"<td>column_{i}_with_a_long_unbroken_name</td>" for i in range(12))
    # Styled as Material styles them: each scrolls inside its own box, so only the box is wider than it shows.
    wide.write_text(
        '<div class="md-content"><pre><code style="display:block;overflow:auto">'
        + "x = 1  # "
        + "a long comment " * 40
        + "</code></pre>"
        f'<div class="md-typeset__scrollwrap" style="overflow-x:auto"><table><tr>{cells}</tr></table></div></div>'
    )
    narrow = tmp_path / "narrow.html"
    narrow.write_text('<div class="md-content"><pre><code>x = 1</code></pre></div>')
    with site_check.observed_network() as observer:
        results = site_check.check_pages(observer, [wide.as_uri(), narrow.as_uri()], tmp_path)
    assert [r["page"] for r in results] == [True, True]
    assert [o.split(":")[0] for o in results[0]["overflow"]] == ["code", "table"]
    assert results[1]["overflow"] == []
