"""The user documentation (README.md, docs/) stays complete and self-contained.

* every field name the planner writes into the caging report JSON and the target JSON (produced on the pear)
  appears, in backticks, in docs/formats.md; so do the optional fields of a grasp entry;
* the cell's file fields (run-config fields, run-log channels, checks, scenario keys, experiment records and
  summaries) appear in docs/cell-formats.md;
* no page of README.md or docs/ points at material outside the repository (``conventions.md``, ``../shared``);
* every relative link of README.md and docs/*.md points to an existing file (and heading, for ``#anchors``).
"""
from __future__ import annotations

import dataclasses
import json
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
DATA = ROOT / "data"
PAGES = [ROOT / "README.md"] + sorted(DOCS.glob("*.md"))
PEAR = DATA / "contours" / "pear.contour.json"
EQUILATERAL = DATA / "grippers" / "equilateral.gripper.json"


def _keys(obj) -> set[str]:
    """Every dict key in a JSON value, recursively; the 1-based finger labels ("1", "2", "3") are data, not
    field names, and are left out."""
    out: set[str] = set()
    if isinstance(obj, dict):
        for k, v in obj.items():
            if not str(k).isdigit():
                out.add(str(k))
            out |= _keys(v)
    elif isinstance(obj, list):
        for v in obj:
            out |= _keys(v)
    return out


def _documented(page: Path, names) -> list[str]:
    """The names that do NOT appear as a whole word inside some backtick span of ``page``."""
    text = re.sub(r"^```.*?^```", "", page.read_text(), flags=re.S | re.M)     # fenced blocks are examples
    spans = re.findall(r"`([^`\n]+)`", text)
    return sorted(n for n in set(names)
                  if not any(re.search(rf"(?<![\w-]){re.escape(n)}(?![\w-])", s) for s in spans))


@pytest.fixture(scope="module")
def planner_outputs(tmp_path_factory):
    """The caging report and target JSON of the pear with the equilateral gripper, written by the CLI."""
    from planner.cli import main

    d = tmp_path_factory.mktemp("docs")
    rep, tgt = d / "report.json", d / "target.json"
    assert main(["cage", str(PEAR), str(EQUILATERAL), "--json", str(rep)]) == 0
    assert main(["target", str(PEAR), str(EQUILATERAL), "--json", str(tgt)]) == 0
    return json.loads(rep.read_text()), json.loads(tgt.read_text())


def test_caging_report_fields_documented(planner_outputs):
    report, _ = planner_outputs
    names = _keys(report)
    assert {"grasps", "puncture", "escape", "persistence", "certified", "copies", "caging_bound"} <= names
    assert not _documented(DOCS / "formats.md", names), "caging report fields missing from docs/formats.md"


def test_optional_grasp_fields_documented():
    """Fields written only for some grasps (uncertified, found by a descent, a family) are documented too:
    force them on the pear's grasp and write the report with the same code the CLI uses."""
    from planner import analyze, gripper_from_dict, load_contour
    from planner.io import report_to_dict

    rep = analyze(load_contour(PEAR), gripper_from_dict({"type": "equilateral", "sigma_max": 0.12}))
    g = dataclasses.replace(rep.grasps[0], certified=False, uncertified_reason="test", found_by_descent=True,
                            family_size=2)
    d = report_to_dict(dataclasses.replace(rep, grasps=(g,)), str(PEAR))
    extra = set(d["grasps"][0])
    assert {"uncertified_reason", "found_by_descent", "family_size"} <= extra
    assert not _documented(DOCS / "formats.md", _keys(d)), "optional grasp fields missing from docs/formats.md"


def test_target_fields_documented(planner_outputs):
    _, target = planner_outputs
    names = _keys(target)
    assert {"target", "tolerance_m", "ranking", "success_grasps"} <= names
    assert not _documented(DOCS / "formats.md", names), "target JSON fields missing from docs/formats.md"


def test_cell_fields_documented():
    """The cell's file fields, from the code that defines them (no simulator run)."""
    from cell.bench.commissioning import CHECK_NAMES, Check
    from cell.bench.recording import CHANNELS, PHASES
    from cell.bench.scenario import SECTIONS
    from cell.core.config import CellLayout, PickConfig, Vibration
    from cell.core.gripper_params import GripperParams
    from cell.experiments.results import headline, summarize
    from cell.experiments.spec import OBSERVED_CLASSES, TrialSpec
    from cell.experiments.trial import run_trial

    names: set[str] = set()
    for cls in (PickConfig, GripperParams, CellLayout, Vibration, TrialSpec):
        names |= {f.name for f in dataclasses.fields(cls)}
    names |= set(CHANNELS) | set(PHASES) | set(CHECK_NAMES) | set(OBSERVED_CLASSES)
    names |= set(Check("x", True, 0.0, 1.0, "s", "").to_dict())
    for section, keys in SECTIONS.items():
        names |= {section, *keys}

    def crash(spec):
        raise RuntimeError("documentation test")

    rec = run_trial(TrialSpec(), trial_fn=crash)       # an error record: every top-level record field
    names |= set(rec) | set(rec["timing"])
    rec.update(observed="grasped-predicted", observed_class="predicted-grasp", agree=True, error=None,
               disturbance={"magnitude_rel": 0.5, "magnitude": 0.001}, timing={"wall_s": 1.0},
               prediction={"predicted": "predicted-grasp", "predicted_basis": "cage-slice"})
    names |= set(summarize([rec], [0.0, 1.0], "tolerance")[0])
    names |= _keys(headline([rec]))
    missing = _documented(DOCS / "cell-formats.md", names - {"x"})
    assert not missing, f"cell fields missing from docs/cell-formats.md: {missing}"


@pytest.mark.parametrize("page", PAGES, ids=lambda p: str(p.relative_to(ROOT)))
def test_no_reference_outside_the_repository(page):
    text = page.read_text()
    for bad in ("conventions.md", "../shared", "/work/shared", "three-finger-caging.md"):
        assert bad not in text, f"{page.name} mentions {bad!r}, which a user's clone does not have"


def _slug(heading: str) -> str:
    """GitHub's anchor of a heading: lower case, punctuation other than '-' and '_' dropped, spaces -> '-'."""
    s = re.sub(r"[`*]", "", heading.strip().lower())
    s = re.sub(r"\[([^\]]*)\]\([^)]*\)", r"\1", s)
    s = re.sub(r"[^\w\- ]", "", s)
    return s.replace(" ", "-")


def _anchors(page: Path) -> set[str]:
    out, seen = set(), {}
    in_code = False
    for line in page.read_text().splitlines():
        if line.startswith("```"):
            in_code = not in_code
            continue
        m = re.match(r"#{1,6}\s+(.*)", line)
        if m and not in_code:
            s = _slug(m.group(1))
            n = seen.get(s, 0)
            seen[s] = n + 1
            out.add(s if n == 0 else f"{s}-{n}")
    return out


@pytest.mark.parametrize("page", PAGES, ids=lambda p: str(p.relative_to(ROOT)))
def test_relative_links_resolve(page):
    text = re.sub(r"```.*?```", "", page.read_text(), flags=re.S)
    links = re.findall(r"\]\(([^)\s]+)\)", text)
    bad = []
    for link in links:
        if re.match(r"[a-z][a-z0-9+.-]*:", link):       # http:, https:, mailto:
            continue
        path, _, anchor = link.partition("#")
        target = (page.parent / path).resolve() if path else page
        if not target.exists():
            bad.append(f"{link} (no such file)")
        elif anchor and target.suffix == ".md" and anchor not in _anchors(target):
            bad.append(f"{link} (no such heading in {target.name})")
    assert not bad, f"{page.name}: broken links: {bad}"
