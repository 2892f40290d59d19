"""docs/results/CLAIMS.md and its details page quote only numbers their linked reports hold.

CLAIMS.md has a table, one row a claim, whose last cell links the claim's details section on
claims_details.md (``[n](claims_details.md#cn)``); that page has one details section a claim
(``### n. Title {#cn}``). A row's reports are the files its details section links.
The rules (the details page's footer says the same):

- every row has a details section and every details section a row; each links at least one report, and
  every linked file exists;
- every number in a row's table cells and details is in one of the row's reports, where a number may be
  quoted rounded: a decimal to fewer places (0.934 as 0.93), a whole number to the nearest 10 or 100
  (7,504 as 7,500, never 7,000);
- a ratio written ``2.3x (17,504 / 7,504)`` must be that quotient to the places shown; any other number
  written with x (``0.1x``) must be in a report;
- on a details line that starts ``- Paper``, numbers and quotes are the paper's: each quote must be on the
  paper line it names (``line 128``, ``lines 143-145``) and each number on those lines. That part needs the
  paper's text, which is not in the repository: it runs where ``KGRL_PAPER_TEXT`` names the file;
- not checked: whole numbers up to 10 (seeds, shares such as 2/3), budgets written with k or M (50k, 1M),
  numbers inside code spans, and the section headings.
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass, field
from decimal import ROUND_HALF_UP, Decimal
from pathlib import Path

import pytest

RESULTS = Path(__file__).resolve().parents[2] / "docs" / "results"
CLAIMS = RESULTS / "CLAIMS.md"
DETAILS = RESULTS / "claims_details.md"

# A number not glued to a word (KG1, 8x8, v0, 50k, A.2.5 are not numbers here); an x right after it makes it
# a ratio or a scale (2.3x, 0.1x).
NUMBER = re.compile(r"(?<![\w.,/])(\d{1,3}(?:,\d{3})+|\d+)(\.\d+)?(x)?(?![\w]|,\d{3}|\.\d)")
# A ratio's quotient: the next bracket on its line, within a few words ("2.3x on Empty-5x5 (17,504 / 7,504)").
# The few words between must not hold another ratio, a comma or a semicolon.
QUOTIENT = re.compile(r"^(?:(?!\d+(?:\.\d+)?x\b)[^();,]){0,30}\(\s*(\d[\d,]*(?:\.\d+)?)\s*/\s*(\d[\d,]*(?:\.\d+)?)")
LINK = re.compile(r"\[([^\]]*)\]\(([^)\s]+)\)")
CODE = re.compile(r"`[^`]*`")
QUOTE = re.compile(r'"([^"]+)"')
LINE_REF = re.compile(r"\blines? (\d+)(?:-(\d+))?")
SMALL = 10


@dataclass
class Claim:
    number: int
    cells: list[str] = field(default_factory=list)
    details: list[str] = field(default_factory=list)
    links: list[str] = field(default_factory=list)


def parse(text: str, details: str | None = None) -> dict[int, Claim]:
    """The claims of a table page ``text`` whose details are on the same page, or on ``details`` (the text of
    ``DETAILS``, which the rows then link)."""
    target = "#c{n}" if details is None else DETAILS.name + "#c{n}"
    claims: dict[int, Claim] = {}
    current: Claim | None = None
    for line in (text + "\n" + (details or "")).splitlines():
        row = re.match(r"^\| (\d+) \|(.*)\|\s*$", line)
        head = re.match(r"^### (\d+)\. .*\{#c(\d+)\}\s*$", line)
        if row:
            n = int(row.group(1))
            cells = [c.strip() for c in row.group(2).split("|")]
            link = f"[{n}]({target.format(n=n)})"
            assert cells[-1] == link, f"row {n}'s last cell must link its details: {link}"
            claims.setdefault(n, Claim(n)).cells = cells[:-1]
        elif head:
            n = int(head.group(1))
            assert head.group(2) == str(n), f"section {n} must have the anchor {{#c{n}}}"
            current = claims.setdefault(n, Claim(n))
        elif line.startswith("## "):
            current = None
        elif current is not None and line.strip():
            current.details.append(line)
            current.links += [t for _, t in LINK.findall(line) if not t.startswith(("#", "http"))]
    return claims


def _plain(line: str, code: bool = False) -> str:
    """A line with each link replaced by its text, and its code spans removed unless ``code``."""
    return LINK.sub(lambda m: m.group(1), line if code else CODE.sub(" ", line))


@dataclass(frozen=True)
class Quoted:
    text: str  # as written, without the x
    ratio: bool
    after: str  # what follows it on the line (a ratio's quotient)

    @property
    def value(self) -> Decimal:
        return Decimal(self.text.replace(",", ""))

    @property
    def places(self) -> int:
        return len(self.text.split(".")[1]) if "." in self.text else 0


def numbers_in(line: str, code: bool = False) -> list[Quoted]:
    """The checked numbers of a line; ``code``: those in its code spans too (a report's command holds some)."""
    line = _plain(line, code)
    out = []
    for m in NUMBER.finditer(line):
        text = m.group(1) + (m.group(2) or "")
        q = Quoted(text, bool(m.group(3)), line[m.end() :])
        if q.places == 0 and q.value <= SMALL and not (q.ratio and QUOTIENT.match(q.after)):
            continue
        out.append(q)
    return out


def _round(value: Decimal, places: int) -> Decimal:
    return value.quantize(Decimal(1).scaleb(-places), rounding=ROUND_HALF_UP)


def matches(q: Quoted, held: list[Quoted]) -> bool:
    """Whether ``q`` is one of ``held`` as written, or rounded as the module's docstring allows."""
    for r in held:
        if q.text == r.text or (q.places == r.places and q.value == r.value):
            return True
        if q.places and r.places > q.places and _round(r.value, q.places) == q.value:
            return True
        if not q.places and not r.places and q.value >= 100:
            for step in (10, 100):
                if q.value % step == 0 and _round(r.value / step, 0) * step == q.value:
                    return True
    return False


def check_ratio(q: Quoted) -> str | None:
    """A ratio followed by its quotient ``(a / b``: None when it is that quotient; else what is wrong."""
    m = QUOTIENT.match(q.after)
    if not m:
        return None if not q.ratio else "no quotient"
    a, b = (Decimal(g.replace(",", "")) for g in m.groups())
    return None if _round(a / b, q.places) == q.value else f"{a} / {b} is not {q.text}"


def problems(claims: dict[int, Claim], results: Path, paper: list[str] | None) -> list[str]:
    """Every way the page breaks the rules of the module's docstring, one line each."""
    out = []
    for n, claim in sorted(claims.items()):
        if not claim.cells:
            out.append(f"claim {n}: a details section without a row in the table")
        if not claim.details:
            out.append(f"claim {n}: no details section (### {n}. ... {{#c{n}}})")
            continue
        if not claim.links:
            out.append(f"claim {n}: its details link no report")
        held: list[Quoted] = []
        for target in claim.links:
            path = (results / target.split("#")[0]).resolve()
            if not path.is_file():
                out.append(f"claim {n}: links {target}, which does not exist")
                continue
            held += [q for line in path.read_text(errors="replace").splitlines() for q in numbers_in(line, code=True)]
        for line in claim.cells + claim.details:
            if line.lstrip().startswith("- Paper"):
                if paper is not None:
                    out += [f"claim {n}: {p}" for p in paper_problems(line, paper)]
                continue
            for q in numbers_in(line):
                if q.ratio and QUOTIENT.match(q.after):
                    if (bad := check_ratio(q)) is not None:
                        out.append(f"claim {n}: ratio {q.text}x: {bad}")
                elif not matches(q, held):
                    out.append(f"claim {n}: {q.text}{'x' if q.ratio else ''} is in none of its reports")
    return out


def paper_problems(line: str, paper: list[str]) -> list[str]:
    """A ``- Paper`` line: each part after a line reference is checked against those lines of the paper."""
    refs = list(LINE_REF.finditer(line))
    if not refs:
        return [f"a Paper line names no line of the paper: {line[:60]}"]
    out = []
    for i, ref in enumerate(refs):
        first, last = int(ref.group(1)), int(ref.group(2) or ref.group(1))
        text = " ".join(paper[first - 1 : last])
        norm = " ".join(text.split())
        part = line[ref.end() : refs[i + 1].start() if i + 1 < len(refs) else len(line)]
        for quote in QUOTE.findall(part):
            if " ".join(quote.split()) not in norm:
                out.append(f'"{quote[:50]}" is not on line(s) {first}-{last} of the paper')
        in_paper = numbers_in(text)
        for q in numbers_in(QUOTE.sub(" ", part)):
            if not matches(q, in_paper):
                out.append(f"{q.text} is not on line(s) {first}-{last} of the paper")
    return out


def _paper() -> list[str] | None:
    path = os.environ.get("KGRL_PAPER_TEXT")
    return Path(path).read_text().splitlines() if path else None


# ----------------------------------------------------------------------------------------------- the page


def _real(details: str | None = None) -> dict[int, Claim]:
    return parse(CLAIMS.read_text(), DETAILS.read_text() if details is None else details)


def test_every_claim_has_a_row_details_and_existing_reports() -> None:
    claims = _real()
    assert len(claims) >= 20
    assert all(c.cells and c.details and c.links for c in claims.values())


def test_every_number_on_the_claims_page_is_in_its_rows_reports() -> None:
    assert problems(_real(), RESULTS, None) == []


def test_the_papers_numbers_and_quotes_are_on_the_lines_the_page_names() -> None:
    paper = _paper()
    if paper is None:
        pytest.skip("KGRL_PAPER_TEXT does not name the paper's text (it is not in the repository)")
    assert problems(_real(), RESULTS, paper) == []


def test_every_row_has_an_authors_column() -> None:
    header = next(line for line in CLAIMS.read_text().splitlines() if line.startswith("| # |"))
    assert [c.strip() for c in header.strip("|").split("|")] == ["#", "claim", "kgrl", "paper", "authors", "details"]


# ------------------------------------------------------------------------------ the checker catches misquotes

PAGE = """| # | claim | kgrl | paper | authors | details |
|---|---|---|---|---|---|
| 1 | A claim | **holds**: a clause | not run | not run yet | [1](#c1) |

## Details

### 1. A claim {#c1}

- Paper (line 2): "learns in 3M steps" and 0.94 (0.77).
- kgrl: {body}
- Reports: [r](r.md).
"""

REPORT = "| env | PPO | 7,504 | 3/3 | 7,504, 0, 10,000 | 0.934 |\nFrames to mean return 0.9; budget scale 0.1.\n"
PAPER = ["intro", "It learns in 3M steps, PPO-KGRL 0.94 (0.77)."]


def _problems(tmp_path: Path, body: str, report: str | None = REPORT, paper: list[str] | None = None) -> list[str]:
    if report is not None:
        (tmp_path / "r.md").write_text(report)
    return problems(parse(PAGE.replace("{body}", body)), tmp_path, paper)


@pytest.mark.parametrize(
    "body",
    [
        "7,504 frames, final 0.934",
        "7,500 frames, final 0.93",  # rounded as allowed
        "10,000 at 0.1x; 1.3x (10,000 / 7,504); 1x (7,504 / 7,504)",  # a scale the report names; ratios
        "3/3 seeds, 5 agents, 50k frames, `--seeds 17`",  # small counts, budgets, code: not checked
    ],
)
def test_numbers_the_report_holds_pass(tmp_path: Path, body: str) -> None:
    assert _problems(tmp_path, body) == []


@pytest.mark.parametrize(
    ("body", "wrong"),
    [
        ("7,604 frames", "7,604"),  # a misquote
        ("7,000 frames", "7,000"),  # rounded too far
        ("final 0.94", "0.94"),  # 0.934 rounds to 0.93
        ("final 0.9340", "0.9340"),  # more places than the report has
        ("1.4x (10,000 / 7,504)", "1.4x"),  # a wrong quotient
        ("0.2x the range", "0.2x"),  # a scale no report names
    ],
)
def test_a_misquoted_number_fails(tmp_path: Path, body: str, wrong: str) -> None:
    found = _problems(tmp_path, body)
    assert len(found) == 1 and wrong in found[0] and found[0].startswith("claim 1:")


def test_a_link_to_a_missing_report_fails(tmp_path: Path) -> None:
    assert _problems(tmp_path, "no number", report=None) == ["claim 1: links r.md, which does not exist"]


def test_a_row_without_details_and_details_without_a_row_fail(tmp_path: Path) -> None:
    page = PAGE.replace("{body}", "0.9").replace("{#c1}", "{#c2}").replace("### 1.", "### 2.")
    (tmp_path / "r.md").write_text(REPORT)
    found = problems(parse(page), tmp_path, None)
    assert found == [
        "claim 1: no details section (### 1. ... {#c1})",
        "claim 2: a details section without a row in the table",
    ]


def test_the_papers_quotes_and_numbers_are_checked_on_their_line(tmp_path: Path) -> None:
    assert _problems(tmp_path, "0.9", paper=PAPER) == []
    wrong_line = PAPER[::-1]  # the quote and the numbers are now on line 1, not line 2
    found = _problems(tmp_path, "0.9", paper=wrong_line)
    assert any('"learns in 3M steps" is not on line(s) 2-2' in p for p in found)
    assert any("0.94 is not on line(s) 2-2" in p for p in found)
    misquoted = ["intro", "It learns in 3M steps, PPO-KGRL 0.84 (0.77)."]
    assert _problems(tmp_path, "0.9", paper=misquoted) == ["claim 1: 0.94 is not on line(s) 2-2 of the paper"]


def test_a_misquote_on_the_real_page_fails() -> None:
    page = DETAILS.read_text()
    assert "(final 0.85 against 0.96)" in page  # DoorKey-5x5's PPO-KGRL against PPO, claims 2 and 4
    found = problems(_real(page.replace("(final 0.85 against 0.96)", "(final 0.87 against 0.96)")), RESULTS, None)
    assert found == ["claim 2: 0.87 is in none of its reports"]
