"""Cross-check of the analysis against the brute-force reference on real outlines (issue 10), through
``scripts/crosscheck_corpus.py``.

Outlines: ``data/corpus/*.contour.json`` (point-finger outlines of real objects, grown here by a 5 mm finger
radius); ``CAGING_CROSSCHECK_CORPUS`` may name another folder. The default suite takes the
``DEFAULT_COUNT`` outlines with the fewest control points (fast, deterministic); ``-m slow`` takes all.

Contract, equilateral and two-finger grippers:

1. every persistent brute-force cage is resolved: the script refines it on local grids (4x, then 8x and 16x
   where needed) until its grid error (birth + death) is at most 1 / DEPTH_FACTOR = 25 % of its depth; a cage
   that cannot be resolved is reported ``unresolved`` and fails here (it would otherwise be accepted at a
   tolerance comparable to its depth);
2. every resolved cage is matched by an analytic grasp (sigma_0 within the birth error + 0.05 mm, the pose
   within three cells or in the cage's component), or its birth is disproved (``reference-not-a-birth``: a
   closing path from just above the reference's birth configuration, monotone in sigma and checked
   penetration-free densely by the exact signed distance, ends below its birth); a matched cage's death is
   matched by the grasp's puncture, or by a later merge
   of the grasp's group when every grasp merged before it is too shallow for the reference (the escape when
   the reference says it merged with the outside), or, when the reference's finer grid resolved the cage
   into a group whose merges it followed (``CageEvent.group_death_sigma``), by the group's escape (or its
   merge with the partner's component). The chain of merges comes from the report's merge events (also the
   merges of two parts of the group that are no grasp's puncture). The tolerance is the reference's own grid
   error on the grid the estimate comes from (see the script's docstring). Where that error is too large a
   part of the depth for a cage that escapes, the death's upper end is the largest opening of a checked
   escape path of the grasp (``escape_certificate``: from the grasp through the analysis' saddles to a freely
   closed gripper, every finger out of the object at points at most 10 um of finger motion apart), and its
   error the width of [reference death - error, that opening]; an escape path below the reference's lower
   bound disproves the reference's death (``reference-late-death``);
3. the physical bound: no grasp's escape above D / sqrt 3 (equilateral) or D (two-finger), D the grown
   outline's diameter; a grasp without an escape while sigma_max exceeds the bound is a violation unless
   it is marked uncertified (``certified`` False).
"""
from __future__ import annotations

import importlib.util
import os
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]
CORPUS = Path(os.environ.get("CAGING_CROSSCHECK_CORPUS", ROOT / "data" / "corpus"))
FINGER_RADIUS = 0.005
GRIPPERS = ("equilateral", "two-finger")
DEFAULT_COUNT = 2
DEPTH_FACTOR = 4.0
ESCAPE_TOL = 1e-5   # m: a checked escape path's largest opening vs the escape (its repair opens by up to ~1 um)


def _script():
    spec = importlib.util.spec_from_file_location("crosscheck_corpus", ROOT / "scripts" / "crosscheck_corpus.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _outlines() -> list[Path]:
    return sorted(CORPUS.glob("*.contour.json")) if CORPUS.is_dir() else []


def _control_points(p: Path) -> int:
    import json
    try:
        return len(json.loads(p.read_text()).get("control_points", []))
    except (OSError, ValueError):
        return 10 ** 9


def _default_outlines() -> list[Path]:
    return sorted(_outlines(), key=lambda p: (_control_points(p), p.name))[:DEFAULT_COUNT]


def _params(paths):
    if not paths:        # the corpus ships with the repository: its absence fails the tests (_require), never skips them
        return [pytest.param(None, None, id="no-corpus")]
    return [pytest.param(p, g, id=f"{p.name.removesuffix('.contour.json')}-{g}") for g in GRIPPERS for p in paths]


def _describe(r: dict) -> str:
    lines = [f"{r['outline']} {r['gripper']}: tolerance {r.get('tolerance_mm')}"]
    for g in r.get("grasps", []):
        lines.append(f"  grasp s0={g['sigma0'] * 1e3:.3f} s1={g['sigma1']} escape={g['escape']} "
                     f"pose={[round(v, 4) for v in g['pose']]} certified={g['certified']}")
    for c in r.get("cages", []):
        lines.append(f"  cage birth={c['birth_sigma'] * 1e3:.3f}+-{c['birth_tol'] * 1e3:.3f} death="
                     f"{c['death_sigma']}+-{c['death_tol'] * 1e3:.3f} {c['merged_with']} checked={c['checked']} "
                     f"{c['status']} ({c.get('match_status')}) error/depth={c['error_fraction']:.2f} "
                     f"grasp={c.get('grasp')} chain={c.get('chain')}")
    return "\n".join(lines)


def _require(path: Path | None) -> None:
    if path is None:
        pytest.fail(f"no corpus outlines in {CORPUS}: the corpus ships with the repository "
                    "(python scripts/make_corpus.py regenerates it)")


def _check(path: Path, gname: str, bruteforce: bool = True) -> None:
    _require(path)
    cc = _script()
    r = cc.crosscheck(path, gname, FINGER_RADIUS, "default", depth_factor=DEPTH_FACTOR, bruteforce=bruteforce)
    assert r["status"] != "offset-error", f"finger-radius offset failed: {r['error']}"
    assert r["status"] == "ok", r.get("error")
    info = _describe(r)
    assert not r["bound_violations"], f"physical bound broken: {r['bound_violations']}\n{info}"
    if not bruteforce:
        return
    unresolved = [c for c in r["cages"] if not c["resolved"]]
    assert not unresolved, f"cages whose grid error stays above 1/{DEPTH_FACTOR:g} of their depth\n{info}"
    checked = [c for c in r["cages"] if c["checked"]]
    for c in checked:
        end = c["death_sigma"] if c["death_sigma"] is not None else None
        tol = c["birth_tol"] + c["death_tol"]
        if c["status"] == "reference-not-a-birth":   # the reference's birth disproved by a checked closing path
            cert = c["certificate"]
            assert cert["worst_gap"] >= -1e-9 and cert["end_sigma"] < c["birth_sigma"] - c["birth_tol"], info
            assert cert["start_sigma"] <= c["birth_sigma"] + c["birth_tol"] + 1e-12, info
            continue
        if c["status"] == "reference-late-death":    # the reference's death disproved by a checked escape path
            cert = c["escape_certificate"]
            assert cert["worst_gap"] >= -1e-9 and cert["end_sigma"] < c["birth_sigma"], info
            assert cert["max_sigma"] < c["death_sigma"] - c["death_tol"], info
            assert c["birth_tol"] <= (cert["max_sigma"] - c["birth_sigma"]) / DEPTH_FACTOR + 1e-12, info
            continue
        assert tol <= c["depth"] / DEPTH_FACTOR + 1e-12, info  # the tolerance is a small part of the depth
        if c.get("death_certified"):  # the death's upper end is a checked escape path's largest opening
            cert = c["escape_certificate"]
            assert cert["worst_gap"] >= -1e-9 and c["death_sigma"] <= cert["max_sigma"] + 1e-12, info
        assert c["status"] == "matched", (
            f"brute-force cage born at {c['birth_sigma'] * 1e3:.3f} mm (death {end}) not matched: "
            f"{c['status']}\n{info}")


@pytest.mark.parametrize("path,gname", _params(_default_outlines()))
def test_crosscheck_real(path, gname):
    _check(path, gname)


@pytest.mark.slow
@pytest.mark.parametrize("path,gname", _params(_outlines()))
def test_crosscheck_real_all(path, gname):
    _check(path, gname)


@pytest.mark.parametrize("path,gname", _params(_default_outlines()))
def test_physical_bound(path, gname):
    _check(path, gname, bruteforce=False)


@pytest.mark.slow
@pytest.mark.parametrize("path,gname", _params(_outlines()))
def test_physical_bound_all(path, gname):
    _check(path, gname, bruteforce=False)


def test_script_uses_the_reference_unpatched():
    """The script once patched the reference's error formula and raster sign; those defects are fixed in
    planner.bruteforce (tests/planner/test_bruteforce.py), and the script now runs the reference as it is."""
    from planner import bruteforce as bfm
    from planner import bruteforce_geometry as geo
    from planner import bruteforce_grid as grid

    def reference():
        return (bfm.error_function, bfm.Raster, grid.error_function, geo.polyline_signed_distance, geo.Raster)

    before = reference()
    cc = _script()
    assert not hasattr(cc, "capped_reference_error") and not hasattr(cc, "polygon_signed_distance")
    assert reference() == before


def test_a_reference_birth_is_disproved_only_by_a_checked_closing_path_below_it():
    # random-762, two-finger: the reference's grid sees a cage born at 27.334 +- 0.176 mm where a closing motion
    # lets finger 2 leave the curve tangentially (its gap stays below 0.07 mm over 0.6 mm of sigma) and slides
    # down to the grasp at 17.23 mm
    from planner.analysis import prepare_contour
    from planner.io import load_contour, load_gripper
    from planner.offset import offset_contour

    cc = _script()
    g = load_gripper(ROOT / "data" / "grippers" / "two-finger.gripper.json")
    c = prepare_contour(offset_contour(prepare_contour(load_contour(CORPUS / "random-762.contour.json")), FINGER_RADIUS))
    pose = (-0.03108851991298149, -0.029071124297463453, 2.563077708628923)
    cert = cc.birth_certificate(c, g, pose, 0.027333661806217515, 1.7633585129194542e-4, [])
    assert cert is not None
    assert cert["end_sigma"] < 0.0175 and cert["worst_gap"] >= -1e-9 and cert["steps"] > 10
    # a true minimum cannot be disproved: from just above the grasp the closing returns to it
    from planner import analyze

    r = analyze(c, g)
    k = min(range(len(r.grasps)), key=lambda i: r.grasps[i].sigma0)
    gr = r.grasps[k]
    assert cc.birth_certificate(c, g, gr.grasp.pose, gr.sigma0, 1e-4, r.grasps) is None
    # nor a start with a finger inside the object
    assert cc.birth_certificate(c, g, gr.grasp.pose, gr.sigma0 - 3e-3, 1e-4, []) is None


def test_a_certificate_path_is_repaired_where_the_descent_cuts_into_a_sharp_concave_notch():
    # random-466, two-finger: the reference's 4x grid sees a cage born at 65.258 +- 0.856 mm beside the grasp at
    # 63.804 mm whose fingers sit in two narrow concave notches of the grown outline (the nearest exactly free 4x
    # cell opens at 65.374 mm, more than its stated error above the grasp; benchmarks/probes/random466_notch_birth.py).
    # The descent from its birth + error closes into that grasp, but it takes each notch as the wedge of its tangent
    # lines and ends 4.4 um of sigma below the grasp with the fingers 1.6 and 2.9 um inside the exact curve; the
    # certificate moves its configurations onto the exact free space (at their own sigma) and splits its segments
    from planner import analyze
    from planner.descent import Descender

    cc = _script()
    g = cc.load_gripper_named("two-finger")
    c = cc.grown_contour(CORPUS / "random-466.contour.json", FINGER_RADIUS)
    r = analyze(c, g)
    k = next(i for i, h in enumerate(r.grasps) if abs(h.sigma0 - 0.063804) < 2e-6)
    pose, sb, tb = (-0.010441425841937524, 0.0010148699082781218, 1.5651459802956345), 0.06525816149598626, 8.5625e-4
    res = Descender(c, g, [h.grasp for h in r.grasps]).run(np.r_[pose, sb + tb], record=True)
    assert res.label == k and float(cc._exact_gaps(c, g, res.path).min()) < -1e-6   # the descent alone: no proof
    cert = cc.birth_certificate(c, g, pose, sb, tb, r.grasps)
    assert cert is not None and cert["end_label"] == k and "repaired" in cert
    assert cert["end_sigma"] < sb - tb and cert["worst_gap"] >= -1e-9 and cert["start_sigma"] <= sb + tb
    # the repaired path itself: monotone, and free when re-checked 10x more densely than the certificate does
    R = cc._repair_path(c, g, np.asarray(res.path, float), sb - tb)
    assert R is not None and np.all(np.diff(R[:, 3]) <= 0.0) and R[-1, 3] < sb - tb
    t = np.linspace(0.0, 1.0, 201)[:, None]
    assert min(float(cc._exact_gaps(c, g, a + t * (b - a)).min()) for a, b in zip(R[:-1], R[1:])) >= -1e-9
    # the grasp itself stays a minimum: from just above it the repair cannot get below it, although the
    # descent's wedges end 4.4 um lower
    gr = r.grasps[k]
    for tol in (1e-4, 3e-6):
        assert cc.birth_certificate(c, g, gr.grasp.pose, gr.sigma0, tol, r.grasps) is None


def test_merge_chain_has_every_merge_of_the_grasps_component():
    """The chain of a grasp's merges holds the merges of its own component that are no grasp's puncture (a
    join of two parts of its group, each already holding merged grasps): random-745, equilateral, grasp 0
    joins grasps 6 and 7 at 35.324 mm, then escapes at 36.078 mm."""
    from types import SimpleNamespace as NS

    cc = _script()
    esc = NS(sigma=0.036078)
    s1 = {0: 0.030695, 2: 0.030431, 4: 0.030431, 6: 0.033862, 7: 0.033862}
    grasps = [NS(sigma1=s1.get(k), escape=esc, escape_sigma=esc.sigma) for k in range(8)]
    merges = [(0.030431, 4, 2), (0.030695, 0, 2), (0.033862, 7, 6), (0.035324, 6, 0), (0.036078, 2, -1)]
    report = NS(grasps=grasps, merges=merges)
    chain = cc.merge_chain(report, grasps[0], 0.1)
    assert chain[0] == (0.030695, "puncture") and chain[-1] == (0.036078, "escape")
    assert (0.035324, "group-merge") in chain
    assert (0.035324, "group-merge") not in cc.merge_chain(NS(grasps=grasps, merges=[]), grasps[0], 0.1)


@pytest.mark.parametrize("shape,gname", [("peanut", "two-finger"), ("pear", "equilateral"), ("star", "two-finger"),
                                         ("ellipse", "equilateral"), ("rounded-l", "equilateral"), ("square", "equilateral")])
def test_every_escape_has_a_checked_escape_path(shape, gname):
    """The escape certificate (an exact, densely re-checked path from the grasp to a freely closed gripper) exists
    for every cage of the textbook shapes (escape above sigma_0) and its largest opening is the analysis' escape:
    the analysis' escapes are physically realisable and the certificate is as tight as the analysis."""
    from planner import analyze, shapes
    cc = _script()
    rep = analyze(shapes.by_name(shape), cc.load_gripper_named(gname))
    done = 0
    for k, g in enumerate(rep.grasps):
        if g.escape_sigma is None or g.escape_sigma - g.sigma0 <= 1e-6:
            continue    # no cage (a flat family sliding off its side at its own opening: nothing to prove)
        cert = cc.escape_certificate(rep, k, g.escape_sigma)
        assert cert is not None, f"grasp {k} (sigma_0 {g.sigma0:.6f}): no checked escape path"
        assert cert["worst_gap"] >= -1e-9
        assert abs(cert["max_sigma"] - g.escape_sigma) < 1e-6, (k, cert, g.escape_sigma)
        assert cert["end_sigma"] < min(h.sigma0 for h in rep.grasps)
        done += 1
    assert done >= 1


def _check_escape_paths(path: Path, gname: str) -> None:
    _require(path)
    from planner import analyze
    cc = _script()
    rep = analyze(cc.grown_contour(path, FINGER_RADIUS), cc.load_gripper_named(gname))
    missing = []
    for k, g in enumerate(rep.grasps):
        if g.escape_sigma is None or not g.certified or g.escape_sigma - g.sigma0 <= 1e-6:
            continue
        cert = cc.escape_certificate(rep, k, g.escape_sigma)
        if cert is None or cert["worst_gap"] < -1e-9 or abs(cert["max_sigma"] - g.escape_sigma) > ESCAPE_TOL:
            missing.append((k, g.sigma0, g.escape_sigma, cert))
    assert not missing, f"cages without a checked escape path at their escape: {missing}"


@pytest.mark.parametrize("path,gname", _params(_default_outlines()))
def test_escape_paths(path, gname):
    """Every certified cage of the outline (escape above sigma_0) has a checked escape path whose largest opening
    is its escape (within ESCAPE_TOL): the analysis' escapes are physically realisable."""
    _check_escape_paths(path, gname)


@pytest.mark.slow
@pytest.mark.parametrize("path,gname", _params(_outlines()))
def test_escape_paths_all(path, gname):
    _check_escape_paths(path, gname)


def test_no_escape_path_below_the_true_escape():
    """Soundness: the peanut's waist grasp (two-finger) escapes only at its saddle; with the critical points below
    that opening alone there is no checked escape path, and a path to the outside is never lower than the escape."""
    from planner import analyze, shapes
    cc = _script()
    rep = analyze(shapes.peanut(), cc.load_gripper_named("two-finger"))
    for k, g in enumerate(rep.grasps):
        if g.escape_sigma is None or g.escape_sigma - g.sigma0 < 1e-3:
            continue
        assert cc.escape_certificate(rep, k, g.escape_sigma - 1e-4) is None
        cert = cc.escape_certificate(rep, k, g.escape_sigma + 1e-2)
        assert cert is not None and cert["max_sigma"] >= g.escape_sigma - 1e-9


def test_a_path_through_the_object_fails_the_dense_recheck():
    """The dense re-check sees a finger passing through the object between two free configurations (a straight
    slide of the closed two-finger gripper across the peanut), and the repair does not accept it as it is."""
    from planner import shapes
    cc = _script()
    c = shapes.peanut()
    g = cc.load_gripper_named("two-finger")
    a = np.array([-0.12, 0.0, 0.0, 0.01])
    b = np.array([0.12, 0.0, 0.0, 0.01])
    assert cc._exact_gaps(c, g, np.array([a, b])).min() > 0
    assert cc._segment_worst_gaps(c, g, np.array([a, b]))[0] < -0.01
    R, _ = cc._checked_path(c, g, np.array([a, b]))
    if R is not None:   # a repaired path goes around the object: every point of it is free
        assert cc._segment_worst_gaps(c, g, R).min() >= -1e-9
        assert np.abs(R[:, 1]).max() > 0.02


def test_a_polished_birth_whose_opening_pushes_a_finger_in_is_disproved_from_itself():
    """holdout-471, parallel jaw: the reference's polished birth (10.878 mm) has only the thumb touching, and opening
    moves the thumb into the part, so the certificate's usual start (the birth plus its error) is inside it; from the
    polished configuration itself the closing path drops below the birth (the thumb moves away): no cage is born
    there. Without ``polished`` there is no certificate."""
    from planner import analyze
    cc = _script()
    g = cc.load_gripper_named("parallel-jaw")
    c = cc.grown_contour(ROOT / "data" / "holdout" / "holdout-471.contour.json", FINGER_RADIUS)
    r = analyze(c, g)
    pose, sb, tb = [0.009045134957102977, 0.002558555129194079, 5.430594073459998], 0.010877952040699603, 5.5397e-05
    assert cc.birth_certificate(c, g, pose, sb, tb, list(r.grasps)) is None
    cert = cc.birth_certificate(c, g, pose, sb, tb, list(r.grasps), polished=True)
    assert cert is not None and cert["worst_gap"] >= -1e-9
    assert cert["start_sigma"] <= sb + 1e-15 and cert["end_sigma"] < sb - tb
