"""The repository is complete: licence, citation, and docs that cite only files that exist."""

from __future__ import annotations

import re
import subprocess
import tomllib
from pathlib import Path

import pytest
import yaml

import vmcbraid
from conftest import ROOT

DOCS = sorted([ROOT / "README.md", *(ROOT / "docs").glob("*.md")])
LINK = re.compile(r"\[[^\]]*\]\(([^)\s]+)\)")


def test_licence_is_the_one_pyproject_names():
    meta = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    assert meta["license"] == "MIT"
    text = (ROOT / "LICENSE").read_text()
    assert text.startswith("MIT License")
    assert "WITHOUT WARRANTY OF ANY KIND" in text


def test_citation_names_this_version_and_the_paper():
    text = (ROOT / "CITATION.cff").read_text()
    assert re.search(r"^cff-version: 1\.2\.0$", text, re.M)
    assert re.search(rf"^version: {re.escape(vmcbraid.__version__)}$", text, re.M)
    assert "Vascular Morphogenesis Controller-guided growth of braided structures" in text


def _paper() -> dict:
    """The paper's title, authors and venue, as CITATION.cff (the one place they are written) has them."""
    cff = yaml.safe_load((ROOT / "CITATION.cff").read_text(encoding="utf-8"))
    paper = cff["preferred-citation"]
    names = [f"{a['given-names']} {a['family-names']}" for a in paper["authors"]]
    return {"title": paper["title"], "names": names, "venue": paper["conference"]["name"], "year": paper["year"]}


def _tracked_text_files() -> list[Path]:
    out = subprocess.run(["git", "ls-files"], cwd=ROOT, capture_output=True, text=True, check=True).stdout
    files = []
    for name in out.splitlines():
        p = ROOT / name
        if p.name == "CITATION.cff" or p.suffix not in {".md", ".py", ".toml", ".txt", ".cfg", ".service", ""}:
            continue
        if p.is_file() and not p.is_symlink():
            files.append(p)
    return files


def _flat(text: str) -> str:
    """Text with comment markers and line breaks folded into single spaces (a mention may wrap)."""
    text = re.sub(r"^\s*(#+|//|\*)\s?", " ", text, flags=re.M)
    return re.sub(r"\s+", " ", text)


def test_the_preferred_citation_is_the_paper_the_project_reproduces():
    paper = _paper()
    assert paper["title"] == "Artificial Plants – Vascular Morphogenesis Controller-guided growth of braided structures"
    assert paper["year"] == 2018 and str(paper["year"]) in paper["venue"]
    # every author has a given name and a family name, and no one is listed twice
    assert all(len(n.split()) >= 2 for n in paper["names"])
    assert len(set(paper["names"])) == len(paper["names"]) >= 2


def test_every_mention_of_the_paper_names_its_authors_title_and_venue_as_the_citation_does():
    """Each mention of the 2018 paper's authors, title or venue matches CITATION.cff exactly.

    A mention is the first author's family name (either "X et al." or the full list, in the
    citation's order and spelling), the venue (its exact spelling, e.g. not "ALife"), or the
    title (which must carry the venue and the authors in the same paragraph).
    """
    paper = _paper()
    names = paper["names"]
    first_family = names[0].split()[-1]
    full_list = ", ".join(names[:-1]) + " and " + names[-1]
    venue_word = paper["venue"].split()[0]
    problems = []
    mentions = 0
    for path in _tracked_text_files():
        rel = path.relative_to(ROOT)
        text = _flat(path.read_text(encoding="utf-8", errors="replace"))
        if path == Path(__file__).resolve():
            continue
        for m in re.finditer(re.escape(venue_word), text, flags=re.I):
            mentions += 1
            if text[m.start() : m.start() + len(paper["venue"])] != paper["venue"]:
                problems.append(f"{rel}: venue written as {text[m.start() : m.end() + 5]!r}, not {paper['venue']!r}")
        for m in re.finditer(rf"\b{re.escape(first_family)}\b", text):
            mentions += 1
            before = text[max(0, m.start() - len(names[0]) - 1) : m.start()]
            after = text[m.end() : m.end() + 40]
            if after.startswith(" et al."):
                # the short form must point at this paper: its year or venue in the same sentence
                sentence = re.split(r"(?<=[.;:])\s(?=[A-Z])", text[m.end() + 8 : m.end() + 120])[0]
                if str(paper["year"]) not in sentence:
                    problems.append(f"{rel}: {first_family} et al. without the year {paper['year']}: {sentence!r}")
                continue
            start = m.start() - (len(names[0]) - len(first_family))
            if text[start : start + len(full_list)] != full_list:
                problems.append(f"{rel}: authors written as {before + text[m.start() : m.end() + 120]!r}")
        for m in re.finditer(re.escape(paper["title"]), text):
            mentions += 1
            paragraph = text[max(0, m.start() - 300) : m.end() + 300]
            if paper["venue"] not in paragraph:
                problems.append(f"{rel}: the title without the venue {paper['venue']!r}")
            if full_list not in paragraph and f"{first_family} et al." not in paragraph:
                problems.append(f"{rel}: the title without its authors")
    assert problems == []
    # the README and docs do mention the paper (an empty scan would pass vacuously)
    readme = _flat((ROOT / "README.md").read_text(encoding="utf-8"))
    assert paper["title"] in readme and full_list in readme and paper["venue"] in readme
    assert mentions >= 5


@pytest.mark.parametrize("doc", DOCS, ids=lambda p: p.name)
def test_relative_links_resolve(doc):
    broken = []
    for target in LINK.findall(doc.read_text()):
        if re.match(r"[a-z]+:", target) or target.startswith("#"):
            continue
        path = (doc.parent / target.split("#", 1)[0]).resolve()
        if not path.exists():
            broken.append(target)
    assert broken == [], f"{doc.name} links to files that do not exist: {broken}"


def test_nothing_cites_a_file_outside_the_repository():
    offenders = []
    for p in [
        *DOCS,
        *(ROOT / "src").rglob("*.py"),
        *(ROOT / "tests").rglob("*.py"),
        *(ROOT / "benchmarks").rglob("*.py"),
    ]:
        if p == Path(__file__).resolve():
            continue
        if "DESIGN.md" in p.read_text(encoding="utf-8"):
            offenders.append(str(p.relative_to(ROOT)))
    assert offenders == []
