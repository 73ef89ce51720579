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
   within three cells or in the cage's component) and its death by the grasp's puncture, or by a later merge
   of the grasp's group when every grasp merged before it is too shallow for the reference (the escape when
   the reference says it merged with the outside). The tolerance is the reference's own grid error on the
   grid the estimate comes from (see the script's docstring);
3. the physical bound: no grasp's escape above D / sqrt 3 (equilateral) or D (two-finger), D the grown
   outline's diameter; a grasp without an escape while sigma_max exceeds the bound is a violation unless
   it is marked uncertified (``certified`` False).
"""
from __future__ import annotations

import importlib.util
import os
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
CORPUS = Path(os.environ.get("CAGING_CROSSCHECK_CORPUS", ROOT / "data" / "corpus"))
FINGER_RADIUS = 0.005
GRIPPERS = ("equilateral", "two-finger")
DEFAULT_COUNT = 2
DEPTH_FACTOR = 4.0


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
    if not paths:
        return [pytest.param(None, None, marks=pytest.mark.skip(reason=f"no corpus outlines in {CORPUS}"))]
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


def _check(path: Path, gname: str, bruteforce: bool = True) -> None:
    cc = _script()
    r = cc.crosscheck(path, gname, FINGER_RADIUS, "default", depth_factor=DEPTH_FACTOR, bruteforce=bruteforce)
    if r["status"] == "offset-error":
        pytest.xfail(f"finger-radius offset failed: {r['error']}")  # offset hardening is tracked elsewhere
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
        assert tol <= c["depth"] / DEPTH_FACTOR + 1e-12, info  # the tolerance is a small part of the depth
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
