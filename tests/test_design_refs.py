"""docs/design.md keeps its numbering, and every citation of it names something that exists.

Code all over the repository cites the design by section and by item of a section's numbered list, as
``docs/design.md §N`` and ``docs/design.md §N item K`` (also ``§N items K–L``, ``§N items K, L``,
``§N.K``, ``§N–M`` and ``§N, §M``). These tests:

- parse the document's ``## N. Title`` headings and each section's top-level numbered list items
  (``K. `` at the start of a line, outside code fences), and hold the sections of record in place;
- scan every tracked text file (``git ls-files``; the document itself and binary files skipped) and fail
  with ``file:line`` for every citation of a section or item that does not exist;
- fail with ``file:line`` for every mention of the design under another name than docs/design.md (an
  upper-case file name, or a lower-case one outside ``docs/``).

Self-tests run the parser and both scanners on inline examples, so that a broken parser cannot pass
silently.
"""

from __future__ import annotations

import bisect
import functools
import re
import subprocess
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
DOC_PATH = "docs/design.md"

# The sections of record (code cites them by number): number → a phrase its title must contain.
SECTIONS_OF_RECORD = {
    1: "What the stack is",
    2: "Frames, units, time, numbering",
    3: "The paper's model and its errata",
    4: "Two fidelity modes",
    5: "MAVLink contracts",
    6: "Zenoh contracts",
    7: "Recordings and run files",
    8: "The predictor",
    9: "The `quav` command",
    10: "Quality gates",
}
ERRATA_ITEMS = 15  # §3's numbered list: items 1–15, in the order and meaning of the reference design

_HEADING = re.compile(r"^## (\d+)\. +(\S.*?)\s*$")
_OTHER_H2 = re.compile(r"^## ")
_ITEM = re.compile(r"^(\d+)\. +\S")
_FENCE = re.compile(r"^\s*(```|~~~)")

_DASH = "[-–]"  # a hyphen or an en dash
_ITEMS = rf"\d+(?:\s*{_DASH}\s*\d+|\s*,\s*\d+|\s+and\s+\d+)*"
_REFERENCE = re.compile(
    rf"docs/design\.md(?:\s|#)*§(?P<section>\d+)(?:\s*{_DASH}\s*(?P<section_end>\d+))?"
    rf"(?:\.(?P<dot_item>\d+)|\s+item\s+(?P<item>\d+)|\s+items\s+(?P<items>{_ITEMS}))?"
)
_MORE_SECTIONS = re.compile(rf"\s*(?:,|and|&)\s*§(?P<section>\d+)(?:\s*{_DASH}\s*(?P<section_end>\d+))?")
_ANY_NAME = re.compile(r"(?i)(?<![\w-])design\.md(?!\w)")


@dataclass(frozen=True)
class Section:
    number: int
    title: str
    line: int
    items: tuple[int, ...]  # top-level numbered list items, in document order


@dataclass(frozen=True)
class Reference:
    line: int
    section: int
    item: int | None
    text: str  # the citation as written


def parse_sections(text: str) -> list[Section]:
    """The ``## N. Title`` sections in document order, each with its top-level numbered list items.

    Any other ``## `` heading ends the current section; ``###`` and deeper headings do not. Lines inside
    code fences are neither headings nor items; indented numbered lines are nested, not top-level.
    """
    sections: list[Section] = []
    current: tuple[int, str, int] | None = None
    items: list[int] = []
    fenced = False

    def close() -> None:
        if current is not None:
            sections.append(Section(current[0], current[1], current[2], tuple(items)))

    for number, line in enumerate(text.splitlines(), start=1):
        if _FENCE.match(line):
            fenced = not fenced
            continue
        if fenced:
            continue
        heading = _HEADING.match(line)
        if heading:
            close()
            current, items = (int(heading.group(1)), heading.group(2), number), []
        elif _OTHER_H2.match(line):
            close()
            current, items = None, []
        elif current is not None and (item := _ITEM.match(line)):
            items.append(int(item.group(1)))
    close()
    return sections


def _numbers(spec: str) -> list[int]:
    """``2–4, 7 and 9`` → [2, 3, 4, 7, 9]."""
    out: list[int] = []
    for part in re.split(r"\s*,\s*|\s+and\s+", spec.strip()):
        bounds = re.split(rf"\s*{_DASH}\s*", part)
        if len(bounds) == 2:
            out.extend(range(int(bounds[0]), int(bounds[1]) + 1))
        else:
            out.append(int(bounds[0]))
    return out


def find_references(text: str) -> list[Reference]:
    """Every citation of the design in ``text``, one `Reference` per section or item it names."""
    starts = [0] + [i + 1 for i, char in enumerate(text) if char == "\n"]
    refs: list[Reference] = []
    for match in _REFERENCE.finditer(text):
        line = bisect.bisect_right(starts, match.start())
        end = match.end()
        first, last = int(match["section"]), int(match["section_end"] or match["section"])
        if match["dot_item"] or match["item"] or match["items"]:
            item_spec = match["dot_item"] or match["item"] or match["items"]
            refs.extend(Reference(line, first, k, match.group(0)) for k in _numbers(item_spec))
        else:
            refs.extend(Reference(line, n, None, match.group(0)) for n in range(first, last + 1))
        while more := _MORE_SECTIONS.match(text, end):  # "§2, §6 and §9"
            first, last = int(more["section"]), int(more["section_end"] or more["section"])
            refs.extend(Reference(line, n, None, more.group(0).strip()) for n in range(first, last + 1))
            end = more.end()
    return refs


def broken_references(refs: list[Reference], sections: list[Section]) -> list[tuple[Reference, str]]:
    """The references that name no section, or no item of their section, with the reason."""
    by_number = {s.number: s for s in sections}
    broken = []
    for ref in refs:
        section = by_number.get(ref.section)
        if section is None:
            broken.append((ref, f"there is no §{ref.section} (sections: {sorted(by_number)})"))
        elif ref.item is not None and ref.item not in section.items:
            have = f"items {section.items[0]}–{section.items[-1]}" if section.items else "no numbered items"
            broken.append((ref, f"§{ref.section} has no item {ref.item} ({have})"))
    return broken


def other_names(text: str) -> list[tuple[int, str]]:
    """(line, mention) for every mention of the design file that is not exactly ``docs/design.md``."""
    starts = [0] + [i + 1 for i, char in enumerate(text) if char == "\n"]
    found = []
    for match in _ANY_NAME.finditer(text):
        if text[max(0, match.start() - 5) : match.end()] == DOC_PATH:  # exactly the path, lower case
            continue
        line = bisect.bisect_right(starts, match.start())
        lo = text.rfind("\n", 0, match.start()) + 1
        hi = text.find("\n", match.end())
        found.append((line, text[lo : hi if hi >= 0 else len(text)].strip()))
    return found


@functools.cache
def _design() -> list[Section]:
    return parse_sections((ROOT / DOC_PATH).read_text(encoding="utf-8"))


@functools.cache
def _tracked_texts() -> tuple[tuple[str, str], ...]:
    """(path, text) of every tracked text file except the design itself."""
    listing = subprocess.run(
        ["git", "ls-files", "-z"], cwd=ROOT, capture_output=True, check=True, timeout=60
    ).stdout.decode("utf-8", "surrogateescape")
    out = []
    for path in sorted(set(filter(None, listing.split("\0")))):
        if path == DOC_PATH:
            continue
        try:
            data = (ROOT / path).read_bytes()
        except (FileNotFoundError, IsADirectoryError):  # deleted in the work tree, or a submodule
            continue
        if b"\0" in data[:8192]:
            continue  # binary
        try:
            out.append((path, data.decode("utf-8")))
        except UnicodeDecodeError:
            continue  # not text
    return tuple(out)


# ---------------------------------------------------------------------------------- self-tests

_SAMPLE_DOC = """\
# A title

Intro. 1. is not an item when it is not at the start of a line.

## 1. First
1. one
2. two
   3. nested, not top-level
   - a bullet

## 2. Second
```text
1. inside a fence
## 7. a heading inside a fence
```
- a bullet
10. ten

### 2.1 a subsection does not end its section
11. eleven

## An unnumbered heading ends the section
12. belongs to no section

## 4. Fourth
"""


def test_the_parser_reads_headings_and_top_level_items_only() -> None:
    sections = parse_sections(_SAMPLE_DOC)
    assert [(s.number, s.title, s.items) for s in sections] == [
        (1, "First", (1, 2)),
        (2, "Second", (10, 11)),
        (4, "Fourth", ()),
    ]
    assert [s.line for s in sections] == [5, 11, 25]


def test_the_reference_scanner_finds_every_form_and_the_broken_ones() -> None:
    d = DOC_PATH
    text = (
        f"a {d} §1 and {d} §2 item 10;\n"
        f"# {d} §3 (no such section)\n"
        f"x {d} §1 item 4 (no such item), {d} §1.2\n"
        f"{d} §1 items 1–2, {d} §2 items 10, 12 and {d} §1-2\n"
        f"{d} §2, §9 and §4\n"
        f"{d}\n# §1 item 2 (wrapped in a comment)\n"
        f"not a citation: design §3, docs/design.md §x\n"
    )
    refs = find_references(text)
    assert [(r.line, r.section, r.item) for r in refs] == [
        (1, 1, None), (1, 2, 10),
        (2, 3, None),
        (3, 1, 4), (3, 1, 2),
        (4, 1, 1), (4, 1, 2), (4, 2, 10), (4, 2, 12), (4, 1, None), (4, 2, None),
        (5, 2, None), (5, 9, None), (5, 4, None),
        (6, 1, 2),
    ]  # fmt: skip
    broken = broken_references(refs, parse_sections(_SAMPLE_DOC))
    assert [(r.line, r.section, r.item) for r, _ in broken] == [
        (2, 3, None),
        (3, 1, 4),
        (4, 2, 12),
        (5, 9, None),
    ]
    assert "§1 has no item 4 (items 1–2)" in broken[1][1]


def test_the_name_scanner_allows_only_the_docs_path() -> None:
    upper, lower, mixed = "DESIGN" + ".md", "design" + ".md", "Design" + ".Md"
    text = (
        f"see {upper} §5\n"
        f"fine: {DOC_PATH} and ../{DOC_PATH}\n"
        f"docs/{upper} and notes/{lower}\n"
        f"re{lower} and {lower}x are other files\n"
        f"{mixed}\n"
    )
    assert [line for line, _ in other_names(text)] == [1, 3, 3, 5]
    assert other_names(text)[0][1] == f"see {upper} §5"


# ---------------------------------------------------------------------------------- the document


def test_the_sections_of_record_keep_their_numbers_and_subjects() -> None:
    sections = _design()
    numbers = [s.number for s in sections]
    assert numbers == list(range(1, len(numbers) + 1)), f"sections must be numbered 1, 2, 3 …: {numbers}"
    titles = {s.number: s.title for s in sections}
    for number, subject in SECTIONS_OF_RECORD.items():
        assert number in titles, f"{DOC_PATH} has no '## {number}. {subject}'"
        assert subject in titles[number], f"§{number} is '{titles[number]}', not about '{subject}'"


def test_section_3_lists_the_errata_as_items_1_to_15() -> None:
    errata = next(s for s in _design() if s.number == 3)
    assert errata.items == tuple(range(1, ERRATA_ITEMS + 1))


def test_every_numbered_list_counts_1_2_3() -> None:
    for section in _design():
        if section.items:
            assert section.items == tuple(range(1, len(section.items) + 1)), (
                f"§{section.number}'s numbered list skips or repeats: {section.items}"
            )


# ---------------------------------------------------------------------------------- the repository


def test_the_scan_sees_the_repository() -> None:
    paths = {path for path, _ in _tracked_texts()}
    assert {"README.md", "pyproject.toml"} <= paths
    assert DOC_PATH not in paths


def test_every_citation_names_a_section_or_item_that_exists() -> None:
    sections = _design()
    problems = []
    for path, text in _tracked_texts():
        for ref, why in broken_references(find_references(text), sections):
            problems.append(f"{path}:{ref.line}: '{ref.text}': {why}")
    assert not problems, "citations of missing sections or items:\n" + "\n".join(problems)


def test_no_file_names_the_design_otherwise() -> None:
    problems = [
        f"{path}:{line}: {mention}" for path, text in _tracked_texts() for line, mention in other_names(text)
    ]
    assert not problems, f"cite the design as {DOC_PATH} (§N, §N item K):\n" + "\n".join(problems)
