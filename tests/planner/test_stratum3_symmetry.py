"""PLIST slices derived by the gripper's rotation symmetry (planner.stratum3_plist): the same points as the
slices solved independently."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from planner import shapes
from planner.grippers import EquilateralGripper, ParallelJawGripper, TwoFingerGripper
from planner.io import load_contour
from planner.offset import offset_contour
from planner.stratum3_equations import Equations
from planner.stratum3_plist import _relabel_states, _symmetry_images, compute_plist

CORPUS = Path(__file__).resolve().parents[2] / "data" / "corpus"


class UnsymmetricEquilateral(EquilateralGripper):
    """The equilateral gripper with its symmetry hidden: every slice solved independently."""

    @property
    def symmetry_period(self):
        return 2 * math.pi

    def symmetry_permutation(self):
        return (0, 1, 2)


def _contour(name):
    if name.startswith("corpus:"):
        from planner.analysis import prepare_contour
        c = prepare_contour(load_contour(CORPUS / f"{name[7:]}.contour.json"))
        return offset_contour(c, 0.005)
    return shapes.by_name(name)


@pytest.mark.parametrize("name", ["pear", "star", "rounded-l", "corpus:duck"])
def test_derived_slices_equal_solved_slices(name):
    c = _contour(name)
    sig = 0.12 if not name.startswith("corpus:") else 0.2
    _, a = compute_plist(c, EquilateralGripper(sig), 8)
    _, b = compute_plist(c, UnsymmetricEquilateral(sig), 8)
    assert a.z.shape == b.z.shape and a.z.shape[0] > 100
    np.testing.assert_array_equal(a.axis, b.axis)
    assert set(a.axis.tolist()) == {0, 1, 2}
    np.testing.assert_allclose(a.z[:, 4:7], b.z[:, 4:7], atol=1e-10, rtol=0)
    np.testing.assert_allclose(a.z[:, [0, 1, 3]], b.z[:, [0, 1, 3]], atol=1e-12, rtol=0)
    dth = (a.z[:, 2] - b.z[:, 2] + np.pi) % (2 * np.pi) - np.pi
    assert np.abs(dth).max() < 1e-10
    np.testing.assert_allclose(a.tau, b.tau, atol=1e-9, rtol=0)


def test_relabelled_states_solve_the_equations():
    c = shapes.by_name("peanut")
    g = EquilateralGripper(0.12)
    eq, pl = compute_plist(c, UnsymmetricEquilateral(0.12), 8)
    z = pl.z[pl.axis == 0]
    for m, pm in _symmetry_images(g):
        w = _relabel_states(z, m, pm, g.symmetry_period)
        assert np.abs(Equations(c, g).evaluate(w, jac=False)).max() < 1e-12
        np.testing.assert_array_equal(w[:, 4 + pm[0]], z[:, 4])


def test_symmetry_images_only_for_rotation_symmetric_three_finger_grippers():
    assert _symmetry_images(EquilateralGripper(0.1)) == [(1, (1, 2, 0)), (2, (2, 0, 1))]
    assert _symmetry_images(ParallelJawGripper(0.03, 0.1)) == []
    assert _symmetry_images(TwoFingerGripper(0.1)) == []


# ---------------------------------------------------------------- the analysis with derived slices
def _answers(rep):
    """The analysis' answers as the fingerprint compares them (sigma in m; poses not: they move with the input
    frame in the relabelling test)."""
    cps = [(c.kind, c.index, bool(c.is_equilibrium), c.sigma) for c in rep.critical_points]
    grasps = [(g.grasp.kind, g.grasp.sigma, None if g.puncture is None else g.puncture.sigma,
               None if g.escape is None else g.escape.sigma, g.death_sigma, g.family_size, g.certified)
              for g in rep.grasps]
    return sorted(cps, key=lambda t: (t[3], t[0], t[1])), sorted(grasps, key=lambda t: (t[1], t[2] or 0.0))


def _assert_same(a, b, tol=1e-9):
    for xa, xb in zip(a, b):
        assert len(xa) == len(xb)
        for ra, rb in zip(xa, xb):
            for u, v in zip(ra, rb):
                if isinstance(u, float) or isinstance(v, float):
                    assert u is not None and v is not None and abs(u - v) <= tol, (ra, rb)
                else:
                    assert u == v, (ra, rb)


@pytest.fixture(scope="module")
def equilateral():
    from planner.io import load_gripper
    return load_gripper(CORPUS.parents[1] / "data" / "grippers" / "equilateral.gripper.json")


@pytest.mark.parametrize("name", ["corpus:duck", "corpus:mug"])
def test_analysis_same_with_and_without_derived_slices(name, equilateral, monkeypatch):
    """The derived slices make relabelled copies of every F_123 point exact (before: equal to ~1e-17): the
    analysis (critical points, grasps, punctures, escapes, deaths) is the same as with every slice solved."""
    from planner import analyze, stratum3_plist
    c = _contour(name)
    a = _answers(analyze(c, equilateral))
    monkeypatch.setattr(stratum3_plist, "_symmetry_images", lambda gripper: [])
    b = _answers(analyze(c, equilateral))
    assert len(a[1]) >= 1 and any(g[2] is not None for g in a[1])
    _assert_same(a, b)


@pytest.mark.parametrize("name", ["corpus:duck", "corpus:mug"])
def test_analysis_invariant_to_rotating_and_relabelling_the_input(name, equilateral):
    """Rotating the outline (every float of the input changes at ~1e-17) and starting it at another control
    point (the spans, hence the PLIST slices and chains, relabelled) leave the answers unchanged."""
    from planner import analyze
    from planner.contour import Contour
    c = _contour(name)
    a = _answers(analyze(c, equilateral))
    ang = 0.3
    R = np.array([[math.cos(ang), -math.sin(ang)], [math.sin(ang), math.cos(ang)]])
    for shift in (0, 1):
        P = np.roll(c.control_points @ R.T, shift, axis=0)
        _assert_same(a, _answers(analyze(Contour(P), equilateral)))
