"""The repository documents itself (docs/architecture.md §8, habit 17), checked on its
text: every ``docs/<file>.md`` that a module, test, bench script, document or the README
cites exists, with every section it names (``§5``, ``§2, 6``, ``section 5``, across a
line break too); nothing sends the reader to notes outside the clone (a ``shared``
folder beside it, the design notes the code was written against); and a comment's
"STYLE n" names a habit that §8 lists under that number."""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
SCANNED_DIRS = ("gcs", "tests", "bench", "docs")
SCANNED_FILES = ("README.md",)
TEXT_SUFFIXES = {".py", ".md", ".toml", ".txt", ".cfg", ".ini", ".sh", ".html", ".json",
                 ".yml", ".yaml", ".service", ".conf"}
ARCHITECTURE_SECTIONS = [str(n) for n in range(1, 9)]

_SECTION = r"(?:§\s*|section\s+)(\d+(?:\.\d+)*[a-z]?)\b"
CITATION = re.compile(r"docs/([\w.-]+\.md)")
"""A document under docs/ named anywhere: it must exist."""
FIRST_SECTION = re.compile(r"[`'\"\s#*]*" + _SECTION)
"""The section right after a citation (a docstring or comment may break the line there)."""
MORE_SECTIONS = re.compile(r"\s*(?:,|and)\s*(?:§\s*|section\s+)?(\d+(?:\.\d+)*[a-z]?)\b")
"""Further sections of the same citation: ``§2, 6``, ``§5 and §6``."""
HEADING = re.compile(r"^#{1,6}\s+(\d+(?:\.\d+)*[a-z]?)[.)]?\s", re.MULTILINE)
OUTSIDE = (
    (re.compile(r"\.\./shared/"), "a shared folder outside the clone"),
    (re.compile(r"/work" r"/shared\b"), "a path of the machine the project was written on"),
    (re.compile(r"(?<!docs/)\b(?:DESIGN|NOTES|STYLE)\.md\b"),
     "design notes that are not in the repository"),
)
STYLE_CITATION = re.compile(r"\bSTYLE\s+(\d+)\b")
"""``STYLE 10`` in a comment: habit 10 of docs/architecture.md §8."""


def scanned_files() -> list[Path]:
    files = [ROOT / name for name in SCANNED_FILES]
    for folder in SCANNED_DIRS:
        files += [p for p in sorted((ROOT / folder).rglob("*"))
                  if p.is_file() and p.suffix in TEXT_SUFFIXES
                  and "__pycache__" not in p.parts]
    return files


def _line(text: str, index: int) -> int:
    return text.count("\n", 0, index) + 1


def citations(text: str) -> list[tuple[str, tuple[str, ...], int]]:
    """(document, sections named, line) for every ``docs/<file>.md`` in ``text``."""
    found = []
    for match in CITATION.finditer(text):
        sections: list[str] = []
        first = FIRST_SECTION.match(text, match.end())
        if first is not None:
            sections.append(first.group(1))
            end = first.end()
            while (more := MORE_SECTIONS.match(text, end)) is not None:
                sections.append(more.group(1))
                end = more.end()
        found.append((match.group(1), tuple(sections), _line(text, match.start())))
    return found


def sections_of(document: str) -> list[str]:
    """The numbered headings of ``document`` (``## 5. The MAVLink contract`` is "5",
    ``### 3.1 ...`` is "3.1"), in order."""
    return HEADING.findall(document)


def outside_references(text: str) -> list[tuple[int, str, str]]:
    """(line, what was written, why it leaves the repository), in the text's order."""
    found = sorted((m.start(), m.group(0), why)
                   for pattern, why in OUTSIDE for m in pattern.finditer(text))
    return [(_line(text, start), written, why) for start, written, why in found]


def style_habits(architecture: str) -> set[int]:
    """The numbers of the habits listed in §8 of ``architecture``."""
    start = re.search(r"^## 8\.", architecture, re.MULTILINE)
    if start is None:
        return set()
    rest = architecture[start.end():]
    end = re.search(r"^## ", rest, re.MULTILINE)
    body = rest[:end.start()] if end else rest
    return {int(n) for n in re.findall(r"^(\d+)\.\s", body, re.MULTILINE)}


def _relative(path: Path) -> str:
    return str(path.relative_to(ROOT)) if path.is_relative_to(ROOT) else str(path)


def _citation_problems(files: list[Path], docs: Path) -> list[str]:
    problems = []
    headings: dict[str, set[str]] = {}
    for path in files:
        text = path.read_text(encoding="utf-8", errors="replace")
        for document, sections, line in citations(text):
            target = docs / document
            if not target.is_file():
                problems.append(f"{_relative(path)}:{line}: docs/{document} does not exist")
                continue
            if document not in headings:
                headings[document] = set(sections_of(target.read_text(encoding="utf-8")))
            for section in sections:
                if section not in headings[document]:
                    problems.append(f"{_relative(path)}:{line}: docs/{document} has no "
                                    f"section {section}")
    return problems


def test_every_cited_document_and_section_exists():
    problems = _citation_problems(scanned_files(), ROOT / "docs")
    assert not problems, "citations that land nowhere:\n" + "\n".join(problems)


def test_the_architecture_keeps_its_numbered_sections():
    """The code cites §1-§8 by number: they stay, in order, each once (a lettered
    section such as §3b belongs to its number's)."""
    top = [s for s in sections_of((ROOT / "docs" / "architecture.md").read_text())
           if s.isdigit()]
    assert top == ARCHITECTURE_SECTIONS, top


def test_nothing_sends_the_reader_outside_the_repository():
    problems = [f"{_relative(path)}:{line}: {written!r}: {why}"
                for path in scanned_files()
                for line, written, why in outside_references(
                    path.read_text(encoding="utf-8", errors="replace"))]
    assert not problems, "references outside the clone:\n" + "\n".join(problems)


def test_every_style_number_names_a_habit_of_section_8():
    habits = style_habits((ROOT / "docs" / "architecture.md").read_text())
    assert habits == set(range(1, len(habits) + 1)) and len(habits) >= 10, habits
    problems = [f"{_relative(path)}:{_line(text, m.start())}: {m.group(0)} is no habit of "
                f"docs/architecture.md §8 (1-{max(habits)})"
                for path in scanned_files()
                for text in [path.read_text(encoding="utf-8", errors="replace")]
                for m in STYLE_CITATION.finditer(text) if int(m.group(1)) not in habits]
    assert not problems, "\n".join(problems)


def test_the_checks_see_what_they_look_for(tmp_path):
    """The scans are not blind: the real tree's citations are found (the contract cites
    §5), and made-up bad ones in each form are reported."""
    real = {(d, s) for path in scanned_files()
            for d, sections, _ in citations(path.read_text(errors="replace"))
            for s in sections}
    assert ("architecture.md", "5") in real and ("architecture.md", "6") in real

    docs = tmp_path / "docs"
    docs.mkdir()
    (docs / "arch.md").write_text("# A\n\n## 1. One\n\n### 1.2 Sub\n\n## 2. Two\n")
    cited = tmp_path / "module.py"
    d = "docs/"  # spelled apart so this file's own text cites nothing
    cited.write_text(
        f'"""As {d}arch.md §1 and {d}arch.md §2, 3 say, and {d}arch.md\n'
        f'section 4, and ``{d}arch.md`` §1.2, {d}arch.md §1.3 and {d}gone.md."""\n'
        f"# {d}arch.md §2 and §7; {d}arch.md §2's point\n")
    assert citations(cited.read_text())[0] == ("arch.md", ("1",), 1)
    problems = _citation_problems([cited], docs)
    assert [p.split(": ", 1)[1] for p in problems] == [
        f"{d}arch.md has no section 3", f"{d}arch.md has no section 4",
        f"{d}arch.md has no section 1.3", f"{d}gone.md does not exist",
        f"{d}arch.md has no section 7"], problems

    leaving = ("see ../" + "shared/NOTES" + ".md and /work" + "/shared/data; "
               "DESIGN" + ".md §3; " + d + "STYLE" + ".md is ours")
    assert [w for _, w, _ in outside_references(leaving)] == [
        "../" + "shared/", "NOTES" + ".md", "/work" + "/shared", "DESIGN" + ".md"]
    assert style_habits("## 8. Style\n\n1. **a**\n2. **b**\n\n## 9. Next\n3. c\n") == {1, 2}
