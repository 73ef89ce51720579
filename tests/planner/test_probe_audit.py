"""No persistent cage has an immediate way out: an audit of the topological check that does not rely on the critical
points. From every certified grasp deeper than 0.1 mm, :func:`planner.topology.probe_joins` raises the gripper by
1e-6 L and 1e-5 L along 24 seeded directions at four scales (each straight segment checked free) and closes: a
closing that ends in another grasp or outside proves the grasp's component joins another at that opening, so its
puncture cannot lie higher. It caught the twin critical points of holdout2-368 (a puncture reported at 59.57 mm, a
join found at 16.7448 mm; tests/planner/test_twin_critical_points.py) and the parallel jaw's grasps reported without
an escape that a probe lets out at once (before its grasps were probed too). A few outlines by default, the corpus and
both hold-out sets with ``-m slow`` (three grippers; one known miss, KNOWN)."""
from pathlib import Path

import pytest

from planner import analyze
from planner.analysis import prepare_contour
from planner.contour import Contour
from planner.descent import report_descender
from planner.io import load_contour, load_gripper
from planner.offset import offset_contour
from planner.topology import probe_joins

ROOT = Path(__file__).resolve().parents[2]
SETS = ("corpus", "holdout", "holdout2")
DEFAULT = [("holdout2/holdout2-368", "two-finger"), ("corpus/teddy", "equilateral"), ("holdout/holdout-181", "equilateral"),
           ("corpus/random-230", "two-finger"), ("holdout/holdout-500", "parallel-jaw")]
# holdout-906, parallel jaw: grasps 11 and 13 (sigma_0 5.1295 mm) report their puncture at 5.8335 mm, but a probe joins
# them to grasps 7 and 9 at 5.1309 mm: their join goes over the vertex of the sharp corner at s = 53.0, where the
# enumeration has no critical point (the saddle next to them, at 5.130731 mm, lies beyond the corner; open)
KNOWN = {("holdout/holdout-906", "parallel-jaw")}
ALL = [pytest.param(f"{s}/{p.name.split('.')[0]}", g,
                    marks=[pytest.mark.xfail(strict=True, reason="known miss: grasps 11 and 13 of holdout-906 (parallel jaw) "
                                            "join grasps 7 and 9 over a sharp corner's vertex, which the enumeration of critical "
                                            "points does not cover; their puncture is reported 0.7 mm too high")]
                    if (f"{s}/{p.name.split('.')[0]}", g) in KNOWN else [],
                    id=f"{p.name.split('.')[0]}-{g}")
       for s in SETS for p in sorted((ROOT / "data" / s).glob("*.contour.json"))
       for g in ("equilateral", "two-finger", "parallel-jaw")]


def _contradictions(name: str, gname: str) -> tuple[int, list]:
    c = Contour(offset_contour(prepare_contour(load_contour(ROOT / "data" / f"{name}.contour.json")), 0.005)
                .control_points)
    rep = analyze(c, load_gripper(ROOT / "data" / "grippers" / f"{gname}.gripper.json"))
    known = [gr.grasp for gr in rep.grasps]
    desc = report_descender(rep, others=list(rep.critical_points))
    which = [k for k, gr in enumerate(rep.grasps) if gr.certified and gr.persistence > 1e-4]
    bad = []
    for sig, k, j, _q in probe_joins(desc, known, which, c.size, deltas=(1e-6, 1e-5)):
        p = rep.grasps[k].puncture
        if p is None or p.sigma > sig + 1e-9 * c.size:
            bad.append(f"grasp {k} (sigma_0 {rep.grasps[k].sigma0 * 1e3:.4f} mm): puncture "
                       f"{'none' if p is None else f'{p.sigma * 1e3:.4f} mm'}, but it joins "
                       f"{'the outside' if j < 0 else f'grasp {j}'} at {sig * 1e3:.4f} mm")
    return len(which), bad


@pytest.mark.parametrize("name,gname", DEFAULT, ids=[f"{n.split('/')[1]}-{g}" for n, g in DEFAULT])
def test_no_persistent_cage_has_an_immediate_join(name, gname):
    probed, bad = _contradictions(name, gname)
    assert probed > 0
    assert not bad, bad


@pytest.mark.slow
@pytest.mark.parametrize("name,gname", ALL)
def test_no_persistent_cage_has_an_immediate_join_all(name, gname):
    _, bad = _contradictions(name, gname)
    assert not bad, bad
