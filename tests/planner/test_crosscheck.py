"""Cross-check of the analytic planner (planner.analyze) against the independent brute-force reference
(planner.bruteforce), which sweeps the sublevel sets of free space on a grid.

Contract checked for every generic test shape and gripper:

1. every persistent brute-force cage matches an analytic immobilizing grasp: sigma_0 within the cage's birth
   error, and the pose close (within a few grid cells after canonicalising theta by the symmetry period) or
   lying in that cage's component just above sigma_0;
2. its death matches that grasp's puncture sigma_1 within the death error (None <-> None, allowing for the top
   of the sweep). One principled exception: the reference absorbs cages too shallow for its grid (younger than
   the cage and dying within ``min_persistence`` steps), so it may see a death LATER than sigma_1 when the
   grasp's puncture joins it to such a shallow cage. That is accepted only if the analytic report has such a
   shallow grasp and it lies in the brute-force cage's component just above sigma_1;
3. every analytic grasp whose cage depth sigma_1 - sigma_0 exceeds three grid errors is found by the reference;
4. no brute-force cage dies by reaching the edge of its box (the box is large enough).
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from planner import shapes
from planner.bruteforce import GridSpec, brute_force_cages
from planner.grippers import EquilateralGripper, ParallelJawGripper, TwoFingerGripper

SHAPES = ["pear", "peanut", "tapered-l", "star", "ellipse"]
GRIPPERS = {
    "equilateral": lambda: EquilateralGripper(sigma_max=0.12),
    "parallel-jaw": lambda: ParallelJawGripper(c=0.03, sigma_max=0.15),
    "two-finger": lambda: TwoFingerGripper(sigma_max=0.15),
}
ANALYTIC_TOL = 5e-5  # m: allowance for the analytic planner's own numerical error
DEFAULT_SCALE = 1.15  # grid steps relative to GridSpec.auto's defaults (coarser: the whole file stays ~1 min)
FINE_SCALE = 0.75


def _spec(contour, gripper, scale: float) -> GridSpec:
    base = GridSpec.auto(contour, gripper)
    return GridSpec.auto(contour, gripper, xy_step=base.xy_step * scale, sigma_step=base.sigma_step * scale,
                         sigma_top=gripper.sigma_max)


def _radius(gripper, sigma: float) -> float:
    """Largest finger distance from the palm centre at opening sigma (m)."""
    return float(np.max(np.linalg.norm(gripper.fingers(np.zeros(3), sigma), axis=-1)))


def _pose_distance(gripper, p, q, sigma: float) -> float:
    """|dx, dy| + R(sigma) |dtheta| with theta compared modulo the symmetry period (m)."""
    P = gripper.symmetry_period
    dth = (q[2] - p[2] + P / 2) % P - P / 2
    return math.hypot(q[0] - p[0], q[1] - p[1]) + _radius(gripper, sigma) * abs(dth)


def _in_component(bf, pose, sigma: float, label: int) -> bool:
    """Is any of the 27 grid cells around ``pose`` in component ``label`` at ``sigma``?"""
    s = bf.spec
    for dx in (-1, 0, 1):
        for dy in (-1, 0, 1):
            for dt in (-1, 0, 1):
                q = (pose[0] + dx * s.xy_step, pose[1] + dy * s.xy_step, pose[2] + dt * s.theta_step)
                if bf.component_at(q, sigma) == label:
                    return True
    return False


def _depth(grasp, gripper) -> float:
    return (grasp.sigma1 if grasp.sigma1 is not None else gripper.sigma_max) - grasp.sigma0


def _describe(report, bf) -> str:
    lines = ["analytic grasps:"]
    for g in report.grasps:
        lines.append(f"  sigma0={g.sigma0:.5f} sigma1={g.sigma1} pose={np.round(g.grasp.pose, 4).tolist()}")
    lines.append("brute-force cages:")
    for e in bf.events:
        lines.append(f"  birth={e.birth_sigma:.5f}+-{e.birth_error:.5f} death={e.death_sigma}+-{e.death_error:.5f}"
                     f" pose={np.round(e.birth_pose, 4).tolist()} {e.merged_with}")
    return "\n".join(lines)


def _crosscheck(shape: str, gname: str, scale: float) -> None:
    from planner import analyze  # the analytic planner (imported here so that this file always collects)

    contour = shapes.by_name(shape)
    gripper = GRIPPERS[gname]()
    report = analyze(contour, gripper)
    spec = _spec(contour, gripper, scale)
    bf = brute_force_cages(contour, gripper, spec)
    info = _describe(report, bf)
    grasps = list(report.grasps)
    pose_tol = lambda s: 3 * (spec.xy_step + _radius(gripper, s) * spec.theta_step)  # noqa: E731
    thr = 2 * spec.sigma_step  # the reference's persistence threshold (min_persistence = 2 steps)

    assert not any(e.boundary_death for e in bf.events), info

    def matches(e, g) -> bool:
        if abs(g.sigma0 - e.birth_sigma) > e.birth_error + ANALYTIC_TOL:
            return False
        return (_pose_distance(gripper, e.birth_pose, g.grasp.pose, g.sigma0) <= pose_tol(g.sigma0)
                or _in_component(bf, g.grasp.pose, g.sigma0 + 2 * e.birth_error, e.label))

    # 1 + 2: every persistent brute-force cage is an analytic grasp with the same puncture
    for e in bf.events:
        cands = [g for g in grasps if matches(e, g)]
        assert cands, f"brute-force cage born at {e.birth_sigma:.5f} has no analytic grasp\n{info}"
        g = min(cands, key=lambda g: abs(g.sigma0 - e.birth_sigma))
        err = e.death_error + ANALYTIC_TOL
        top = spec.sigma_top
        if g.sigma1 is None:
            assert e.death_sigma is None or e.death_sigma >= top - err, info
        elif e.death_sigma is None:
            assert g.sigma1 >= top - err, info
        elif abs(e.death_sigma - g.sigma1) > err:
            assert e.death_sigma > g.sigma1, (
                f"cage of the grasp at sigma0={g.sigma0:.5f} dies at {e.death_sigma:.5f} in the brute force, "
                f"before its analytic puncture {g.sigma1:.5f}\n{info}")
            shallow = [s for s in grasps if s is not g and s.sigma0 < g.sigma1 + err
                       and _depth(s, gripper) < thr + 2 * err
                       and _in_component(bf, s.grasp.pose, g.sigma1 + 2 * err, e.label)]
            assert shallow, (
                f"cage of the grasp at sigma0={g.sigma0:.5f} dies at {e.death_sigma:.5f} in the brute force, "
                f"after its analytic puncture {g.sigma1:.5f}, and no shallow grasp explains it\n{info}")

    # 3: every deep analytic cage is found
    for g in grasps:
        if _depth(g, gripper) <= 3 * bf.error_at(g.sigma0):
            continue
        assert any(matches(e, g) for e in bf.events), (
            f"analytic grasp sigma0={g.sigma0:.5f} sigma1={g.sigma1} (depth {_depth(g, gripper):.4f} m) "
            f"not found by the brute force\n{info}")


# shapes.rounded_l has exactly parallel flat sides: continuous families of "grasps" that slide along the arm
# at constant sigma (no cage, confirmed by hand with the brute force). The analysis must say so (degenerate)
# instead of certifying punctures; the generic tapered_l stands for the rounded L in the cross-check.
@pytest.mark.parametrize("gname", sorted(GRIPPERS))
def test_flat_sided_l_is_reported_degenerate(gname):
    from planner import analyze
    r = analyze(shapes.rounded_l(), GRIPPERS[gname]())
    assert r.degenerate


def _cases():
    for shape in SHAPES:
        for gname in GRIPPERS:
            yield pytest.param(shape, gname, id=f"{shape}-{gname}")


@pytest.mark.parametrize("shape,gname", list(_cases()))
def test_crosscheck(shape, gname):
    _crosscheck(shape, gname, DEFAULT_SCALE)


@pytest.mark.slow
@pytest.mark.parametrize("shape,gname", list(_cases()))
def test_crosscheck_fine(shape, gname):
    _crosscheck(shape, gname, FINE_SCALE)
