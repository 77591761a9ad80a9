"""docs/design.md has the sections the code cites, and every link into it resolves."""

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
DESIGN = ROOT / "docs" / "design.md"
README = ROOT / "README.md"
SOURCES = sorted(p for d in ("slipctl", "estimation", "sim", "experiments", "slipctl_ros", "tests",
                             "benchmarks", "examples")
                 for p in (ROOT / d).rglob("*.py")) + [README, ROOT / "docs" / "results.md"]


def _anchor(heading: str) -> str:
    """The anchor GitHub gives a heading: lower case, punctuation dropped, spaces to hyphens."""
    return re.sub(r"[^\w\- ]", "", heading.strip().lower()).replace(" ", "-")


def _anchors() -> set[str]:
    return {_anchor(h) for h in re.findall(r"^#{1,6} (.+)$", DESIGN.read_text(), flags=re.M)}


def test_anchor_rule_hand_cases():
    assert _anchor("§7 Kinematics and the paper's law") == "7-kinematics-and-the-papers-law"
    assert _anchor("§12 Rover integration (ROS 2)") == "12-rover-integration-ros-2"
    assert _anchor("5.5 Soils, wheels and a reference point") == "55-soils-wheels-and-a-reference-point"


def test_sections_one_to_fourteen_in_order():
    numbers = [int(n) for n in re.findall(r"^## §(\d+) ", DESIGN.read_text(), flags=re.M)]
    assert numbers == list(range(1, 15))


def test_every_cited_section_exists():
    sections = {int(n) for n in re.findall(r"^## §(\d+) ", DESIGN.read_text(), flags=re.M)}
    cited = 0
    for path in SOURCES:
        for n in re.findall(r"docs/design\.md §(\d+)", path.read_text()):
            assert int(n) in sections, f"{path.relative_to(ROOT)} cites §{n}"
            cited += 1
    assert cited > 20  # the scan itself must find the citations


def test_nothing_cites_a_design_file_outside_the_repository():
    outside = "DESIGN" + ".md"  # spelt in two parts so that this file does not match itself
    for path in SOURCES:
        assert outside not in path.read_text(), path.relative_to(ROOT)


def test_links_into_the_design_document_resolve():
    anchors = _anchors()
    readme_links = re.findall(r"\]\(docs/design\.md(?:#([^)]*))?\)", README.read_text())
    assert readme_links, "the README links the design document"
    own_links = re.findall(r"\]\(#([^)]*)\)", DESIGN.read_text())
    assert len(own_links) >= 14
    for a in readme_links + own_links:
        assert not a or a in anchors, a


def test_the_readmes_links_to_its_own_sections_resolve():
    text = README.read_text()
    prose = re.sub(r"^```.*?^```", "", text, flags=re.M | re.S)  # "# " in code is no heading
    anchors = {_anchor(h) for h in re.findall(r"^#{1,6} (.+)$", prose, flags=re.M)}
    links = re.findall(r"\]\(#([^)]*)\)", text)
    assert len(links) >= 20  # the contents list and the summary's links
    for a in links:
        assert a in anchors, a


RESULTS = ROOT / "docs" / "results.md"


def _heading_anchors(path: Path) -> list[str]:
    prose = re.sub(r"^```.*?^```", "", path.read_text(), flags=re.M | re.S)
    return [_anchor(h) for h in re.findall(r"^#{1,6} (.+)$", prose, flags=re.M)]


def test_links_between_the_readme_and_the_results_page_resolve():
    results = _heading_anchors(RESULTS)
    # A repeated heading would get a numbered anchor on GitHub that the links below do not use.
    assert len(results) == len(set(results)), "docs/results.md repeats a heading"
    into_results = re.findall(r"\]\(docs/results\.md#([^)]*)\)", README.read_text())
    assert len(into_results) >= 10  # each summary links its full account
    page = RESULTS.read_text()
    checks = [(a, set(results)) for a in into_results]
    checks += [(a, set(results)) for a in re.findall(r"\]\(#([^)]*)\)", page)]
    checks += [(a, set(_heading_anchors(README)))
               for a in re.findall(r"\]\(\.\./README\.md#([^)]*)\)", page)]
    checks += [(a, _anchors()) for a in re.findall(r"\]\(design\.md#([^)]*)\)", page)]
    assert len(checks) > len(into_results)  # the page links back
    for anchor, known in checks:
        assert anchor in known, anchor
