"""A grasp whose component of free space is bounded (random-369, equilateral: the gripper across the outline's
waist, two fingers in one side notch and one in the other, interlocked with the object) has no index-1 point and
no escape at any opening: the physical bound's "no escape found" must then name the local maxima of sigma over
free space (three-finger F_123 maxima where every finger pulls) that top its component, and the grasp stays
uncertified (that the component is bounded is not proven). See benchmarks/probes/random369_missing_saddle.py
for the slices that show the components vanish at ~27.3 mm. keyhole-plate, equilateral: the grasps across the
bottom bar with two fingers in the keyhole's cavity and the third below the plate are topped by TWO-finger maxima
(two fingers pulling at opposite corners of the cavity, the third free; benchmarks/probes/keyhole_plate_escape.py)."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from planner import analyze
from planner.analysis import prepare_contour
from planner.contour import Contour
from planner.io import load_contour, load_gripper
from planner.offset import offset_contour
from planner.topology import is_top
from planner.types import THREE_FINGER, TWO_FINGER, CriticalPoint

ROOT = Path(__file__).resolve().parents[2]


def _cp(index, multipliers, eq=False):
    return CriticalPoint(kind=THREE_FINGER, fingers=(0, 1, 2), contacts=(0.0, 1.0, 2.0), pose=(0.0, 0.0, 0.0),
                         sigma=0.02, index=index, multipliers=multipliers, is_equilibrium=eq)


def test_is_top():
    assert is_top(_cp(1, (-0.9, -0.8, -0.4)))
    assert not is_top(_cp(1, (-0.9, 0.8, -0.4)))       # one finger pushes: a false maximum, not a top
    assert not is_top(_cp(0, (-0.9, -0.8, -0.4)))      # a minimum of its chain
    assert not is_top(_cp(1, (0.3, 0.3, 0.4), eq=True))   # an index-1 equilibrium (a puncture candidate)


def _cp2(index, multipliers, degenerate=False):
    return CriticalPoint(kind=TWO_FINGER, fingers=(0, 1), contacts=(0.0, 1.0), pose=(0.0, 0.0, 0.0), sigma=0.02,
                         index=index, multipliers=multipliers, is_equilibrium=False, hessian_eigs=(-2e-3, -1e-3),
                         degenerate=degenerate)


def test_is_top_two_finger():
    assert is_top(_cp2(2, (-0.577, -0.577)))                 # a maximum of X_ij, both fingers pulling
    assert not is_top(_cp2(2, (-0.577, 0.577)))              # one finger pushes
    assert not is_top(_cp2(1, (-0.577, -0.577)))             # a saddle of X_ij
    assert not is_top(_cp2(2, (-0.577, -0.577), degenerate=True))   # index not meaningful


@pytest.fixture(scope="module")
def report():
    path = ROOT / "data" / "corpus" / "random-369.contour.json"
    c = offset_contour(prepare_contour(load_contour(path)), 0.005)
    return analyze(Contour(c.control_points), load_gripper(ROOT / "data" / "grippers" / "equilateral.gripper.json"))


def test_bounded_components_named(report):
    lost = [g for g in report.grasps if not g.certified]
    assert lost, "random-369's waist grasps are expected without an escape"
    for g in lost:
        assert g.escape is None
        assert abs(g.sigma0 - 0.0212) < 5e-4
        why = g.uncertified_reason
        assert why.startswith("no escape found below the physical bound")
        assert "local maxima of sigma over free space" in why and "not proven" in why
        tops = [float(t) for t in why.split("free space at ")[1].split(" mm")[0].split(", ")]
        assert tops and all(26.5 < t < 28.0 for t in tops)
        assert max(tops) < report.caging_bound * 1e3
    # the tops named are the analysis' own critical points
    top_sigmas = {round(c.sigma * 1e3, 3) for c in report.critical_points if is_top(c)}
    assert {27.484, 27.704} <= top_sigmas
    # every certified grasp keeps an escape (no answer converted)
    assert all(g.escape is not None for g in report.grasps if g.certified)
    assert np.isfinite(report.caging_bound)


def test_keyhole_plate_two_finger_tops():
    """keyhole-plate, equilateral: the two grasps across the bottom bar with two fingers on the cavity's floor and
    the third below the plate (22.852 / 22.869 mm) have no escape at any opening: their component vanishes at the
    two-finger maxima at 37.982 / 37.985 mm (fingers pulling at opposite corners of the cavity, the third below the
    plate). The reason must name them; the grasps stay uncertified."""
    path = ROOT / "data" / "corpus" / "keyhole-plate.contour.json"
    c = offset_contour(prepare_contour(load_contour(path)), 0.005)
    rep = analyze(Contour(c.control_points), load_gripper(ROOT / "data" / "grippers" / "equilateral.gripper.json"))
    lost = [g for g in rep.grasps if not g.certified]
    assert sorted(round(g.sigma0 * 1e3, 1) for g in lost) == [22.9, 22.9]
    for g in lost:
        assert g.escape is None
        why = g.uncertified_reason
        assert why.startswith("no escape found below the physical bound") and "not proven" in why
        tops = [float(t) for t in why.split("free space at ")[1].split(" mm")[0].split(", ")]
        assert tops and all(37.9 < t < 38.1 for t in tops)
    two = [c for c in rep.critical_points if is_top(c) and c.kind == TWO_FINGER and 37.9e-3 < c.sigma < 38.1e-3]
    assert len(two) >= 2
    assert all(g.escape is not None for g in rep.grasps if g.certified)
