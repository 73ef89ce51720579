"""The planner on outlines of real objects (tests/planner/data/real: top views of pybullet_data meshes fitted
as closed quadratic B-splines, some grown by a 5 mm finger radius, one perceived by the cell's camera) and on
degenerate shapes (continuous families of grasps): certification, the physical caging bound, equilibrium,
descents that never enter the object, and regressions of defects found on such outlines."""
from pathlib import Path

import numpy as np
import pytest

from planner import analyze
from planner.descent import Descender
from planner.equilibrium import contact_multipliers
from planner.grippers import EquilateralGripper, ParallelJawGripper, TwoFingerGripper
from planner.io import load_contour, load_gripper
from planner.shapes import circle, ellipse
from planner.topology import assign_punctures

DATA = Path(__file__).parent / "data" / "real"
ROOT = Path(__file__).resolve().parents[2]
REAL = sorted(DATA.glob("*.contour.json"))
GRIPPERS = {"equilateral": EquilateralGripper(0.12), "two-finger": TwoFingerGripper(0.2)}


@pytest.fixture(scope="module")
def reports():
    out = {}
    for f in REAL:
        c = load_contour(f)
        for name, g in GRIPPERS.items():
            out[(f.stem, name)] = analyze(c, g)
    return out


def test_the_real_outlines_are_there():
    assert len(REAL) >= 5


def test_every_grasp_is_certified_and_respects_the_physical_bound(reports):
    """Fingers farther apart than the outline's diameter D touch it with one finger at most: no cage above
    D / sqrt(3) (equilateral) or D (two-finger). A certified grasp's escape lies at or below that bound, and
    a certified grasp without an escape only exists when sigma_max is below the bound."""
    for (name, gname), r in reports.items():
        D = r.contour.diameter
        bound = D / np.sqrt(3) if gname == "equilateral" else D
        assert r.caging_bound == pytest.approx(bound, rel=1e-12)
        if gname == "equilateral":      # a two-finger gripper cannot cage a (nearly) convex outline at all
            assert r.grasps, name
        for g in r.grasps:
            assert g.certified, (name, gname, g.uncertified_reason)
            if g.escape is not None:
                assert g.escape.sigma <= bound + 1e-9, (name, gname)
            else:
                assert r.gripper.sigma_max <= bound, (name, gname, g.sigma0)
            assert g.death_sigma is None or g.death_sigma >= g.sigma0 - 1e-12


def test_grasps_are_equilibria_with_contacts_on_the_curve(reports):
    for (name, gname), r in reports.items():
        for g in r.grasps:
            cp = g.grasp
            F = r.gripper.fingers(np.asarray(cp.pose), cp.sigma)
            for f, s in zip(cp.fingers, cp.contacts):
                assert np.linalg.norm(F[f] - r.contour.eval(np.array(s))) < 1e-9, (name, gname)
            mu, res = contact_multipliers(r.contour, r.gripper, cp.pose, cp.sigma, cp.fingers, cp.contacts)
            assert res < 1e-6 and np.all(mu > 0), (name, gname, mu)
            free = [k for k in range(r.gripper.n_fingers) if k not in cp.fingers]
            if free:
                assert r.contour.signed_distance(F[free])[0].min() > -1e-9


@pytest.mark.parametrize("stem", ["teddy-top", "random-005-grown5"])
def test_descents_never_raise_sigma_nor_enter_the_object(stem):
    """Every descent of the topological check: sigma never increases; fingers on the curve or outside at every
    vertex (1e-9 L; within 1e-4 L at a sharp concave spot, whose nanometre rounding the descent models as
    the wedge of its two tangent lines) and at the midpoint of every straight step (2e-5 L)."""
    c = load_contour(DATA / f"{stem}.contour.json")
    g = GRIPPERS["equilateral"]
    r = analyze(c, g)
    topo = assign_punctures(r.contour, g, [x.grasp for x in r.grasps],
                            [x for x in r.critical_points if x.role == "puncture"], list(r.chains))
    L = r.contour.size
    spots = Descender(r.contour, g, []).corners          # (s_lo, s_hi, s_apex, ...) of the sharp spots

    def at_spot(s):      # in a spot's parameter interval (padded by 1e-3 span), across s = 0 too
        lo, hi = spots[:, 0] - 1e-3, spots[:, 1] + 1e-3
        return np.array([np.any(np.where(lo <= hi, (lo <= x) & (x <= hi), (x >= lo) | (x <= hi))) for x in s])

    n_paths = 0
    for rec in topo.records:
        for e in rec.get("ends", []):
            P = e.path
            assert np.all(np.diff(P[:, 3]) <= 1e-12)
            d, s = r.contour.signed_distance(g.fingers(P[:, :3], P[:, 3]).reshape(-1, 2))
            inside = d < -1e-9 * L
            assert d.min() > -1e-4 * L
            assert np.all(at_spot(s[inside])), s[inside]
            M = 0.5 * (P[1:] + P[:-1])
            if len(M):
                dm, sm = r.contour.signed_distance(g.fingers(M[:, :3], M[:, 3]).reshape(-1, 2))
                assert dm.min() > -1e-4 * L
                assert np.all(at_spot(sm[dm < -2e-5 * L]))
            n_paths += 1
    assert n_paths >= 10


def test_a_correction_step_cannot_jump_out_of_a_cage():
    """Regression: on this grown outline a second-order correction at a wedge moved the gripper 337 mm in one
    step, so one side of the saddle at 21.279 mm was labelled outside and the grasp at 21.193 mm got a
    27.7 mm deep cage; its cage is 0.086 mm deep (the saddle is its puncture)."""
    r = analyze(load_contour(DATA / "random-005-grown5.contour.json"), GRIPPERS["equilateral"])
    g = min(r.grasps, key=lambda x: x.sigma0)
    assert g.sigma0 == pytest.approx(0.021193, abs=2e-6)
    assert g.sigma1 == pytest.approx(0.021279, abs=2e-6)
    assert g.persistence < 2e-4


def test_perceived_outline_with_the_parallel_jaw_is_certified():
    """Regression: descents stalled on this camera outline (a contact a hair inside the curve made every
    small step push it out and raise sigma): 14 of 14 grasps were uncertified."""
    r = analyze(load_contour(DATA / "duck-perceived-grown.contour.json"),
                load_gripper(ROOT / "data" / "grippers" / "parallel-jaw.gripper.json"))
    assert r.grasps and all(g.certified for g in r.grasps)


def test_disc_is_one_grasp_family_with_the_closed_form_escape():
    """A disc with the equilateral gripper: a continuous family (any rotation about the centre), reported as
    one grasp with sigma_0 = r and escape 2 r / sqrt(3) (r: the spline circle's radius, sigma_0 itself)."""
    r = analyze(circle(48, 0.04), EquilateralGripper(0.12))
    assert len(r.grasps) == 1 and r.degenerate
    g = r.grasps[0]
    assert g.family_size > 1 and g.certified
    assert np.hypot(*g.grasp.pose[:2]) < 1e-6
    assert g.sigma0 == pytest.approx(0.04, abs=1e-4)
    assert g.escape_sigma == pytest.approx(2 * g.sigma0 / np.sqrt(3), abs=2e-6)


def test_rounded_l_families_lead_out_and_true_cages_stay():
    """The rounded L has two-finger families along its parallel flat sides: they slide out of the arm at
    constant sigma (zero persistence), while its three-finger cages stay (persistence > 5 mm); every grasp
    certified."""
    r = analyze(load_contour(ROOT / "data" / "contours" / "rounded-l.contour.json"), EquilateralGripper(0.12))
    assert all(g.certified for g in r.grasps)
    flat = [g for g in r.grasps if abs(g.sigma0 - 0.04 / np.sqrt(3)) < 1e-6]
    assert flat and all(g.persistence < 1e-6 for g in flat)
    assert sum(g.persistence > 5e-3 for g in r.grasps) >= 2


def test_an_ellipse_grasp_is_listed_once():
    """Each physical grasp appears once, theta in [0, 2 pi / 3): the two mirror grasps of the ellipse, never a
    grasp and its relabelled copy."""
    r = analyze(ellipse(24, 0.05, 0.04), EquilateralGripper(0.12))
    assert len(r.grasps) == 2
    period = 2 * np.pi / 3
    for g in r.grasps:
        assert 0 <= g.grasp.pose[2] < period
    a, b = (np.r_[g.grasp.pose, g.sigma0] for g in r.grasps)
    assert np.linalg.norm(a[:2] - b[:2]) > 1e-3


def test_parallel_jaw_has_no_finger_distance_bound_when_the_bar_is_shorter():
    """A bar (the two fixed fingers) shorter than the object can be trapped around a neck at any opening: no
    bound; a bar longer than the object touches it with one finger at most, and the thumb beyond D of
    both fingers cannot touch with them: sqrt(D^2 - c^2 / 4)."""
    c = load_contour(DATA / "teddy-top.contour.json")
    assert ParallelJawGripper(0.05, 0.15).caging_bound(c.diameter) == np.inf
    assert ParallelJawGripper(0.12, 0.15).caging_bound(0.1) == pytest.approx(np.sqrt(0.1 ** 2 - 0.06 ** 2))


def test_a_finger_in_an_offset_wedge_ends_its_descent_as_a_minimum():
    """Regression (teddy slab grown by 5 mm, parallel jaw): the descents from a saddle at 5.42 mm end where a
    bar finger sits in a sharp concave corner of the offset (a wedge) while the thumb rests on the penetration
    tolerance, so every step is rejected. That point is the known grasp at 5.318 mm (3 rows, positive
    multipliers); it was reported as a stall, which left 22 grasps uncertified and the part without a plan."""
    c = load_contour(DATA / "teddy-slab-grown5.contour.json")
    r = analyze(c, ParallelJawGripper(c=0.07, sigma_max=0.15))
    assert len(r.grasps) >= 10
    assert all(g.certified for g in r.grasps), [g.uncertified_reason for g in r.grasps if not g.certified]
    wedge = [g for g in r.grasps if abs(g.sigma0 - 0.005318) < 2e-6]
    assert wedge and all(g.puncture is not None and g.puncture.sigma == pytest.approx(0.005419, abs=2e-6)
                         for g in wedge)


def test_a_finger_beside_an_offset_wedge_is_not_held_by_its_lines():
    """Regression (the cell's perceived random-713 grown by 5 mm, parallel jaw): descents from the two-finger
    saddle at 31.72 mm stopped at 31.59-31.61 mm with a single finger in the sharp concave spot at s = 14.0006,
    because the other jaw's finger, 1e-4 L outside the curve beside another such spot (s 88.77-88.97), got that
    spot's two wedge lines as rows although it lies behind one of them: a blocked step, a 'minimum' with one
    contact, and all 73 grasps uncertified (no plan for the part). A further foot in a spot the finger is behind
    one of whose lines gives no rows."""
    c = load_contour(DATA / "random-713-perceived-grown.contour.json")
    r = analyze(c, ParallelJawGripper(c=0.07, sigma_max=0.15))
    assert len(r.grasps) >= 40
    assert all(g.certified for g in r.grasps), [g.uncertified_reason for g in r.grasps if not g.certified][:1]
    bound = r.caging_bound
    assert all(g.escape is None or g.escape.sigma <= bound + 1e-9 for g in r.grasps)


@pytest.mark.parametrize("stem", ["teddy", "u-bracket", "keyhole-plate"])
def test_point_gaps_are_the_exact_signed_distance_outside_the_part(stem):
    """Descender.point_gaps (the compiled gaps the target's tolerance checks the finger margin with) equals the
    contour's exact signed distance at every point outside the grown outline, and has its sign inside (where a
    sharp concave spot's wedge may give another negative value)."""
    from planner.analysis import prepare_contour
    from planner.offset import offset_contour

    c = offset_contour(prepare_contour(load_contour(ROOT / "data" / "corpus" / f"{stem}.contour.json")), 0.005)
    d = Descender(c, EquilateralGripper(0.12), [])
    P = np.random.default_rng(3).uniform(-0.6, 0.6, (20000, 2)) * c.size + np.asarray(c.centroid)
    g, s = d.point_gaps(P), c.signed_distance(P)[0]
    out = s > 0
    assert out.sum() > 10000 and (~out).sum() > 1000
    np.testing.assert_allclose(g[out], s[out], rtol=0, atol=1e-12)
    assert np.all(g[~out] <= 0)
