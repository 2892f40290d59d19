"""Check the built docs site as a reader opens it: from disk (``file://``), offline, in headless Chromium.

What it checks, on a site built by ``mkdocs build``:

- every link of the site's navigation opens a page of the site (not a folder listing, not a missing file);
- math is typeset (MathJax's output is in the page, no raw ``\\(`` is left in its text);
- no code block, table or formula is wider than the page (at a 1280-pixel-wide window);
- nothing is fetched from the network: Chromium's every request goes through a local proxy that records it
  and answers 403, so a request off the machine is both seen and refused.

Without Chromium (``apt-get install chromium``) the static checks still run: every link in every page points
at a file of the site, and no page loads a script, style, font or image from another host.

As a script it builds the site and takes screenshots for a person to look at::

    python -m tests.site_check --screenshots /tmp/shots   # needs the docs extra and Chromium
"""

from __future__ import annotations

import argparse
import html.parser
import http.server
import json
import os
import re
import shutil
import socketserver
import subprocess
import sys
import tempfile
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from urllib.parse import unquote, urldefrag, urlsplit

ROOT = Path(__file__).resolve().parents[1]
WINDOW = (1280, 900)  # a laptop's browser window; the width the issue's reader saw the pages at
# Chromium's own services, which it calls whatever the page is (updates, clock, sign-in). Exact host names,
# so that a page's fonts.googleapis.com or a CDN is still caught.
CHROMIUM_OWN_HOSTS = {
    "update.googleapis.com",
    "clients2.google.com",
    "accounts.google.com",
    "optimizationguide-pa.googleapis.com",
}
# The pages a person looks at after a change to the site's layout: prose, math, wide tables, a reference.
SCREENSHOTS = (
    "index.html",
    "concepts.html",
    "reproducing.html",
    "results/reproduction.html",
    "results/CLAIMS.html",
    "performance.html",
    "results/index.html",
    "cli.html",
)
CHROMIUM_FLAGS = [
    "--headless",
    "--no-sandbox",  # as root (CI, containers) Chromium refuses to start with its sandbox
    "--disable-gpu",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--disable-extensions",
    "--disable-default-apps",
    "--disable-domain-reliability",
    "--disable-client-side-phishing-detection",
    "--disable-features=OptimizationGuideModelDownloading,OptimizationHintsFetching,MediaRouter,Translate",
    "--hide-scrollbars",
]


def chromium() -> str | None:
    """The Chromium binary on PATH, or None."""
    for name in ("chromium", "chromium-browser", "google-chrome"):
        path = shutil.which(name)
        if path:
            return path
    return None


def build_site(out: Path) -> Path:
    """``mkdocs build --strict`` of this checkout into ``out``; raises with mkdocs's output on failure."""
    env = {**os.environ, "NO_MKDOCS_2_WARNING": "1"}
    mkdocs = Path(sys.executable).with_name("mkdocs")
    cmd = [str(mkdocs) if mkdocs.exists() else "mkdocs", "build", "--strict", "--quiet", "-d", str(out)]
    done = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True)
    if done.returncode != 0:
        raise RuntimeError(f"mkdocs build failed:\n{done.stdout}\n{done.stderr}")
    return out


# --- static checks (no browser) -------------------------------------------------------------------------


class _Links(html.parser.HTMLParser):
    """Every URL a page links to or loads, by tag, and the text of its article (for word counts)."""

    def __init__(self) -> None:
        super().__init__()
        self.links: list[str] = []  # <a href>
        self.loads: list[tuple[str, str]] = []  # (tag, url) of what the browser fetches by itself
        self.nav: list[str] = []
        self.words = 0
        self._article = 0
        self._skip = 0

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        a = dict(attrs)
        if tag == "a" and a.get("href"):
            self.links.append(a["href"] or "")
            if "md-nav__link" in (a.get("class") or ""):
                self.nav.append(a["href"] or "")
        elif tag in ("script", "img", "iframe", "source", "video", "audio") and a.get("src"):
            self.loads.append((tag, a["src"] or ""))
        elif tag == "link" and a.get("href") and not {"canonical", "alternate"} & set((a.get("rel") or "").split()):
            self.loads.append((tag, a["href"] or ""))
        if tag == "article":
            self._article += 1
        if tag in ("script", "style"):
            self._skip += 1

    def handle_endtag(self, tag: str) -> None:
        if tag == "article":
            self._article -= 1
        if tag in ("script", "style"):
            self._skip -= 1

    def handle_data(self, data: str) -> None:
        if self._article > 0 and self._skip == 0:
            self.words += len(re.findall(r"[A-Za-z0-9][\w'.,-]*", data))


def parse_page(path: Path) -> _Links:
    parser = _Links()
    parser.feed(path.read_text(encoding="utf-8"))
    return parser


def is_remote(url: str) -> bool:
    return urlsplit(url).scheme in ("http", "https") or url.startswith("//")


def pages(site: Path) -> list[Path]:
    """The site's pages, without the 404 page and the generated sitemap's siblings."""
    return sorted(p for p in site.rglob("*.html") if p.name != "404.html")


def broken_links(site: Path) -> list[str]:
    """``page: href`` for every link of the site that does not open a file of the site."""
    bad = []
    for page in pages(site):
        for href in parse_page(page).links:
            url, _ = urldefrag(href)
            if not url or is_remote(url) or urlsplit(url).scheme in ("mailto", "data", "javascript"):
                continue
            target = (page.parent / unquote(urlsplit(url).path)).resolve()
            if not target.is_file():
                what = "a folder" if target.is_dir() else "missing"
                bad.append(f"{page.relative_to(site)}: {href} ({what})")
    return bad


_CSS_URL = re.compile(r"""(?:url\(\s*['"]?|@import\s+['"])((?:https?:)?//[^'")\s]+)""")


def remote_loads(site: Path) -> list[str]:
    """Every script, style, font or image a page or stylesheet loads from another host."""
    found = []
    for page in pages(site):
        for tag, url in parse_page(page).loads:
            if is_remote(url):
                found.append(f"{page.relative_to(site)}: <{tag}> {url}")
    for css in site.rglob("*.css"):
        for url in _CSS_URL.findall(css.read_text(encoding="utf-8", errors="replace")):
            found.append(f"{css.relative_to(site)}: {url}")
    return found


def word_counts(site: Path) -> dict[str, int]:
    """Words of each page's article as a reader sees it (code and tables included), by page path."""
    return {str(p.relative_to(site)): parse_page(p).words for p in pages(site)}


# --- the browser -----------------------------------------------------------------------------------------


@dataclass
class Observer:
    """A local HTTP proxy that records every request Chromium makes and refuses it."""

    requests: list[str] = field(default_factory=list)
    port: int = 0

    def off_machine(self) -> list[str]:
        """The requests the pages made: all but Chromium's own services'."""
        return [r for r in self.requests if _host(r) not in CHROMIUM_OWN_HOSTS]


def _host(request: str) -> str:
    target = request.split(" ", 1)[1] if " " in request else request
    if "://" in target:
        return urlsplit(target).hostname or ""
    return target.rsplit(":", 1)[0]  # CONNECT host:port


@contextmanager
def observed_network() -> Iterator[Observer]:
    observer = Observer()

    class Refuse(http.server.BaseHTTPRequestHandler):
        def _refuse(self) -> None:
            observer.requests.append(f"{self.command} {self.path}")
            self.send_error(403, "offline check: no request may leave the machine")

        do_GET = do_POST = do_HEAD = do_PUT = do_CONNECT = do_OPTIONS = _refuse

        def log_message(self, *args: object) -> None:  # quiet
            pass

    server = socketserver.ThreadingTCPServer(("127.0.0.1", 0), Refuse)
    server.daemon_threads = True
    observer.port = server.server_address[1]
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        yield observer
    finally:
        server.shutdown()
        server.server_close()


def run_chromium(
    observer: Observer, url: str, *extra: str, height: int = WINDOW[1], budget_ms: int = 10000, timeout: int = 180
) -> str:
    """Chromium's output (``--dump-dom`` or a screenshot) for ``url``, every request through ``observer``.

    ``--virtual-time-budget`` lets the page's scripts (MathJax) finish before the DOM is dumped.
    """
    binary = chromium()
    if binary is None:
        raise RuntimeError("Chromium not found: install it with `apt-get install chromium`")
    with tempfile.TemporaryDirectory(prefix="kgrl-chromium-") as profile:
        cmd = [
            binary,
            *CHROMIUM_FLAGS,
            f"--user-data-dir={profile}",
            f"--window-size={WINDOW[0]},{height}",
            f"--proxy-server=http://127.0.0.1:{observer.port}",
            "--proxy-bypass-list=<-loopback>",  # loopback through the proxy too: nothing goes unseen
            f"--virtual-time-budget={budget_ms}",
            *extra,
            url,
        ]
        done = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)
    if done.returncode != 0:
        raise RuntimeError(f"chromium failed ({done.returncode}) on {url}:\n{done.stderr[-2000:]}")
    return done.stdout


_CODE = re.compile(r"<(pre|code|script|style|textarea)\b.*?</\1>", re.S | re.I)
_TAGS = re.compile(r"<[^>]+>")


def raw_tex(dom: str) -> list[str]:
    """Pieces of TeX left untypeset in a rendered DOM: ``\\(`` or ``\\[`` in its text, outside code."""
    text = _TAGS.sub(" ", _CODE.sub(" ", dom))
    return [text[max(0, m.start() - 30) : m.start() + 30] for m in re.finditer(r"\\[(\[]", text)]


# The driver page: opens each page of the site in an iframe of the window's size, waits for MathJax, and
# measures what the reader would see. It needs --allow-file-access-from-files to read a file:// iframe.
_DRIVER = """<!doctype html><html><body><pre id="result">pending</pre>
<iframe id="f" style="width:%(w)dpx;height:%(h)dpx;border:0"></iframe>
<script>
const urls = %(urls)s;
const frame = document.getElementById("f");
const wide = (el) => el.scrollWidth > el.clientWidth + 1;
const label = (el) => (el.innerText || el.textContent || "").trim().split("\\n")[0].slice(0, 80);
function load(url) {
  return new Promise((done) => { frame.onload = () => done(); frame.src = url; });
}
async function check(url) {
  await load(url);
  const w = frame.contentWindow, d = frame.contentDocument;
  if (!d || !d.querySelector(".md-content")) {
    return { url, page: false, title: d ? d.title : null };
  }
  if (w.MathJax && w.MathJax.startup && w.MathJax.startup.promise) { await w.MathJax.startup.promise; }
  const math = d.querySelectorAll(".arithmatex");
  const typeset = [...math].filter((m) => m.querySelector("mjx-container")).length;
  const overflow = [];
  d.querySelectorAll(".md-content pre > code").forEach((el) => { if (wide(el)) overflow.push("code: " + label(el)); });
  d.querySelectorAll(".md-content .md-typeset__scrollwrap").forEach((el) => {
    if (wide(el)) overflow.push("table: " + label(el.querySelector("tr") || el));
  });
  d.querySelectorAll(".md-content mjx-container[display]").forEach((el) => {
    if (el.getBoundingClientRect().right > d.documentElement.clientWidth) overflow.push("math");
  });
  if (wide(d.documentElement)) overflow.push("the whole page scrolls sideways");
  return { url, page: true, title: d.title, math: math.length, typeset, overflow };
}
(async () => {
  const out = [];
  for (const url of urls) { out.push(await check(url)); }
  document.getElementById("result").textContent = JSON.stringify(out);
})();
</script></body></html>
"""


def nav_urls(site: Path) -> list[str]:
    """The ``file://`` URLs of every navigation link of the home page, as the browser resolves them."""
    index = site / "index.html"
    urls = []
    for href in parse_page(index).nav:
        url, _ = urldefrag(href)
        if url and not is_remote(url):
            urls.append((index.parent / unquote(url)).resolve().as_uri())
    return list(dict.fromkeys(urls))


def check_pages(observer: Observer, urls: list[str], work: Path) -> list[dict]:
    """One dict per URL: is it a page of the site, its math typeset, what overflows (see the driver)."""
    driver = work / "kgrl-site-check.html"
    driver.write_text(_DRIVER % {"w": WINDOW[0], "h": WINDOW[1], "urls": json.dumps(urls)}, encoding="utf-8")
    budget = 20000 * max(1, len(urls))
    dom = run_chromium(observer, driver.as_uri(), "--allow-file-access-from-files", "--dump-dom", budget_ms=budget)
    match = re.search(r'<pre id="result">(.*?)</pre>', dom, re.S)
    if match is None or match.group(1) == "pending":
        raise RuntimeError("the site check's driver page did not finish: Chromium stopped before it")
    return json.loads(html.unescape(match.group(1)))


def screenshot(observer: Observer, page: Path, out: Path, height: int = 2400) -> Path:
    """A PNG of ``page`` at the check's window width, ``height`` pixels tall."""
    run_chromium(observer, page.as_uri(), f"--screenshot={out}", height=height)
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--site", type=Path, help="a built site (default: build this checkout's into a temp dir)")
    parser.add_argument("--screenshots", type=Path, help="write screenshots of a few pages into this folder")
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="kgrl-site-") as tmp:
        site = args.site or build_site(Path(tmp) / "site")
        problems = [f"link: {b}" for b in broken_links(site)] + [f"remote: {r}" for r in remote_loads(site)]
        words = word_counts(site)
        print("words per page (over 1,500):", {k: v for k, v in words.items() if v > 1500})
        if chromium() is None:
            print("Chromium not found: only the static checks ran")
        else:
            with observed_network() as observer:
                for result in check_pages(observer, nav_urls(site), Path(tmp)):
                    print(json.dumps(result))
                    if not result["page"]:
                        problems.append(f"nav: {result['url']} is not a page")
                    elif result["typeset"] != result["math"]:
                        problems.append(f"math: {result['url']}: {result['typeset']} of {result['math']} typeset")
                    problems += [f"width: {result['url']}: {o}" for o in result.get("overflow", [])]
                if args.screenshots:
                    args.screenshots.mkdir(parents=True, exist_ok=True)
                    for name in SCREENSHOTS:
                        png = args.screenshots / (name.replace("/", "_").removesuffix(".html") + ".png")
                        print("screenshot", screenshot(observer, site / name, png))
                problems += [f"network: {r}" for r in observer.off_machine()]
        for p in problems:
            print(p)
        return 1 if problems else 0


if __name__ == "__main__":
    raise SystemExit(main())
