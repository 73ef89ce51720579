"""Tests of cell.sim.objects: convex decomposition, prism mass properties, dynamic concave prisms, the duck."""
from __future__ import annotations

import os

import numpy as np
import pybullet as p
import pybullet_data
import pytest

from cell.sim import objects as ob
from cell.sim.objects import (
    ObjectError,
    contour_polygon,
    convex_decomposition,
    convex_parts_mass_properties,
    object_pose,
    prism_mesh,
    spawn_mesh,
    spawn_prism,
    triangulate_polygon,
)
from cell.sim.simulator import Simulator
from planner import shapes
from planner.contour import Contour

TABLE_Z = 0.0


@pytest.fixture()
def sim(tmp_path, monkeypatch):
    """A Simulator (dt 1/240 s, 50 solver iterations, g = -9.81) with a 1 m square table, top at TABLE_Z."""
    monkeypatch.setenv("CELL_MESH_DIR", str(tmp_path / "meshes"))
    with Simulator() as s:
        cs = s.collision_shape(s.GEOM_BOX, halfExtents=[0.5, 0.5, 0.02])
        s.multi_body(0, cs, -1, basePosition=[0, 0, TABLE_Z - 0.02])
        yield s


def _area(P):
    return 0.5 * float(np.sum(P[:, 0] * np.roll(P[:, 1], -1) - np.roll(P[:, 0], -1) * P[:, 1]))


def _inside_convex(P, Q, eps=1e-12):
    """Points Q inside the convex CCW polygon P (eps > 0: strictly; eps < 0: closed, with slack)."""
    e = np.roll(P, -1, axis=0) - P
    w = Q[:, None, :] - P[None, :, :]
    cr = e[None, :, 0] * w[..., 1] - e[None, :, 1] * w[..., 0]
    return np.all(cr > eps, axis=1)


def _world(contour, pose):
    x, y, th = pose
    R = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
    return Contour(contour.control_points @ R.T + [x, y])


# ------------------------------------------------------------------------------ pure geometry
@pytest.mark.parametrize("name", ["rounded-l", "peanut", "star", "pear"])
def test_decomposition_is_an_exact_convex_partition(name):
    P = contour_polygon(shapes.by_name(name), 2e-5)
    assert _area(P) > 0
    pieces = convex_decomposition(P)
    concave = np.any(ob._turns(P) < -1e-9 * np.ptp(P, axis=0).max() ** 2)
    assert (len(pieces) > 1) == concave
    assert sum(len(q) for q in pieces) >= P.shape[0]
    for idx in pieces:
        assert ob.is_convex(P[idx]) and _area(P[idx]) > 0
    assert sum(_area(P[idx]) for idx in pieces) == pytest.approx(_area(P), rel=1e-12)
    # every sample point inside the polygon is in exactly one piece, outside points in none
    rng = np.random.default_rng(1)
    lo, hi = P.min(axis=0), P.max(axis=0)
    Q = rng.uniform(lo, hi, size=(4000, 2))
    strict = sum(_inside_convex(P[idx], Q).astype(int) for idx in pieces)
    closed = sum(_inside_convex(P[idx], Q, -1e-12).astype(int) for idx in pieces)
    from matplotlib.path import Path
    inside = Path(P).contains_points(Q)
    assert inside.sum() > 1000
    assert np.all(strict <= 1)  # pieces do not overlap
    assert np.all(closed[inside] >= 1)  # they cover the polygon
    assert np.all(strict[~inside] == 0)  # and nothing outside it


def test_triangulation_of_a_comb():
    # a comb with four deep notches: ear clipping gives k - 2 CCW triangles that tile it exactly
    comb = [(0.0, -0.01), (0.1, -0.01), (0.1, 0.05)]
    for x in (0.08, 0.06, 0.04, 0.02):
        comb += [(x + 0.015, 0.05), (x + 0.01, 0.0), (x + 0.005, 0.05)]
    comb += [(0.0, 0.05)]
    P = np.array(comb)
    assert _area(P) > 0
    T = triangulate_polygon(P)
    assert T.shape == (P.shape[0] - 2, 3)
    areas = [_area(P[t]) for t in T]
    assert min(areas) > 0
    assert sum(areas) == pytest.approx(_area(P), rel=1e-12)
    pieces = convex_decomposition(P)
    assert 5 <= len(pieces) <= 12  # 4 notches need at least 5 convex pieces
    assert all(ob.is_convex(P[i]) for i in pieces)
    assert sum(_area(P[i]) for i in pieces) == pytest.approx(_area(P), rel=1e-12)


def test_rectangle_moments_are_analytic():
    a, b = 0.08, 0.03
    P = np.array([[0, 0], [a, 0], [a, b], [0, b]], float) + [0.01, -0.02]
    A, c, S = ob._polygon_moments(P)
    assert A == pytest.approx(a * b)
    np.testing.assert_allclose(c, [0.01 + a / 2, -0.02 + b / 2], atol=1e-15)
    np.testing.assert_allclose(S, [[b * a ** 3 / 12, 0], [0, a * b ** 3 / 12]], atol=1e-15)
    # rotated rectangle: the product moment appears as R S R^T
    th = 0.4
    R = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
    _, _, S2 = ob._polygon_moments(P @ R.T)
    np.testing.assert_allclose(S2, R @ S @ R.T, atol=1e-15)


def test_prism_inertia_of_a_rounded_square_approaches_the_box():
    # a square with many control points per side is nearly a square: inertia close to the box formula
    a, h, m = 0.06, 0.02, 0.3
    con = shapes.regular_polygon(4, radius=a / np.sqrt(2), per_side=40)
    mesh = prism_mesh(con, h, m)
    side = np.sqrt(mesh.area)
    moments, _ = mesh.principal()
    np.testing.assert_allclose(sorted(moments), sorted([m * (2 * side ** 2) / 12, m * (side ** 2 + h ** 2) / 12,
                                                        m * (side ** 2 + h ** 2) / 12]), rtol=0.02)


def test_prism_mesh_matches_the_contour():
    con = shapes.rounded_l()
    mesh = prism_mesh(con, 0.03, mass=0.2)
    assert mesh.area == pytest.approx(con.area, rel=2e-3)  # inscribed polygon, chord tolerance 20 um
    np.testing.assert_allclose(mesh.centroid, con.centroid, atol=5e-5)
    _, d = con.closest(mesh.polygon)
    assert d.max() < 2e-6  # polygon vertices lie on the curve
    moments, phi = mesh.principal()
    assert np.all(moments > 0) and moments[0] + moments[1] >= moments[2] * (1 - 1e-9)
    # the principal moments are the eigenvalues of the inertia tensor
    np.testing.assert_allclose(np.sort(moments), np.sort(np.linalg.eigvalsh(mesh.inertia)), rtol=1e-10)


def test_convex_parts_mass_properties_of_a_box():
    a, b, c, m = 0.1, 0.04, 0.02, 0.5
    V = np.array([[x, y, z] for x in (0, a) for y in (0, b) for z in (0, c)]) + [0.3, -0.1, 0.2]
    com, I = convex_parts_mass_properties([V], m)
    np.testing.assert_allclose(com, [0.3 + a / 2, -0.1 + b / 2, 0.2 + c / 2], atol=1e-14)
    np.testing.assert_allclose(I, np.diag([m * (b * b + c * c), m * (a * a + c * c), m * (a * a + b * b)]) / 12,
                               atol=1e-12)


def test_bad_inputs_raise(sim):
    with pytest.raises(ObjectError, match="height"):
        prism_mesh(shapes.pear(), -0.01)
    with pytest.raises(ObjectError, match="Contour"):
        prism_mesh(np.zeros((5, 2)), 0.01)
    with pytest.raises(ObjectError, match="pose"):
        spawn_prism(sim, shapes.pear(), 0.03, (0.0, 0.0))
    with pytest.raises(ObjectError, match="unknown mesh"):
        spawn_mesh(sim, "teapot")


# ------------------------------------------------------------------------------ in the simulator
def test_spawn_pose_and_mass_properties(sim):
    con = shapes.rounded_l()
    pose = (0.05, -0.02, 0.7)
    body = spawn_prism(sim, con, 0.03, pose, mass=0.2, friction=0.6, table_z=TABLE_Z)
    x, y, th, z = object_pose(sim, body)
    np.testing.assert_allclose([x, y, th, z], [*pose, TABLE_Z], atol=1e-6)
    info = sim.dynamics_info(body, -1)
    mesh = prism_mesh(con, 0.03, 0.2)
    moments, phi = mesh.principal()
    assert info[0] == pytest.approx(0.2)
    assert info[1] == pytest.approx(0.6)
    np.testing.assert_allclose(info[2], moments, rtol=1e-6)
    np.testing.assert_allclose(info[3], mesh.com, atol=1e-7)
    # the inertial frame sits at the prism centroid in the world
    com_w = sim.body_pose(body)[0]
    R = np.array([[np.cos(0.7), -np.sin(0.7)], [np.sin(0.7), np.cos(0.7)]])
    np.testing.assert_allclose(com_w[:2], R @ mesh.centroid + pose[:2], atol=1e-6)
    assert com_w[2] == pytest.approx(TABLE_Z + 0.015, abs=1e-6)


@pytest.mark.parametrize("name", ["rounded-l", "peanut", "pear"])
def test_dropped_prism_rests_upright_at_the_right_height(sim, name):
    con = shapes.by_name(name)
    pose = (0.03, 0.02, 1.1)
    body = spawn_prism(sim, con, 0.03, pose, mass=0.15, table_z=TABLE_Z, drop=0.02)
    sim.step(480)
    x, y, th, z = object_pose(sim, body)
    assert abs(z - TABLE_Z) < 3e-4  # collision margin 1e-4: rests within 0.3 mm of the table
    _, orn = sim.body_pose(body)
    zaxis = np.array(p.getMatrixFromQuaternion(orn)).reshape(3, 3)[:, 2]
    assert zaxis[2] > np.cos(2e-3)  # upright
    assert np.hypot(x - pose[0], y - pose[1]) < 5e-3 and abs(th - pose[2]) < 0.05
    v, w = sim.body_velocity(body)
    assert np.linalg.norm(v) < 1e-3 and np.linalg.norm(w) < 1e-2
    # top face at the prism height: a ray from above hits at z = table + 0.03 over the centroid
    wc = _world(con, (x, y, th))
    cen = wc.centroid
    if wc.contains(cen[None])[0]:
        hit = p.rayTest([cen[0], cen[1], 0.2], [cen[0], cen[1], 0.001], physicsClientId=sim.client)[0]
        assert hit[0] == body and hit[3][2] == pytest.approx(TABLE_Z + 0.03, abs=3e-4)


def _notch_point(con: Contour):
    """A point inside the convex hull of the contour but outside it, >= 5 mm from the curve."""
    from scipy.spatial import ConvexHull
    _, pts = con.sample(32)
    hull = ConvexHull(pts)
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    g = np.stack(np.meshgrid(np.linspace(lo[0], hi[0], 80), np.linspace(lo[1], hi[1], 80)), -1).reshape(-1, 2)
    in_hull = np.all(g @ hull.equations[:, :2].T + hull.equations[:, 2] < -1e-3, axis=1)
    sd, _ = con.signed_distance(g)
    cand = g[in_hull & (sd > 5e-3)]
    assert len(cand), "shape has no notch"
    return cand[np.argmax(con.signed_distance(cand)[0])]


@pytest.mark.parametrize("name", ["rounded-l", "peanut"])
def test_concave_collision_shape_is_not_the_convex_hull(sim, name):
    con = shapes.by_name(name)
    pose = (0.0, 0.0, 0.3)
    body = spawn_prism(sim, con, 0.03, pose, table_z=TABLE_Z)
    sim.step()  # refresh bounding boxes after creation
    wc = _world(con, pose)
    q = _notch_point(wc)
    clearance = float(wc.signed_distance(q[None])[0][0])
    hit = p.rayTest([q[0], q[1], 0.2], [q[0], q[1], TABLE_Z + 0.002], physicsClientId=sim.client)[0]
    assert hit[0] == -1, "a ray into the notch hit the object: the collision shape fills the concavity"
    probe_r = 2e-3
    sph = sim.collision_shape(p.GEOM_SPHERE, radius=probe_r)
    probe = sim.multi_body(0, sph, -1, basePosition=[q[0], q[1], TABLE_Z + 0.015])
    sim.step()
    cp = p.getClosestPoints(body, probe, 0.05, physicsClientId=sim.client)
    assert cp and min(c[8] for c in cp) == pytest.approx(clearance - probe_r, abs=3e-4)
    # the same query against the convex hull of the prism does collide: the test can tell them apart
    P = contour_polygon(wc, 1e-4)
    V = np.vstack([np.c_[P, np.zeros(len(P))], np.c_[P, np.full(len(P), 0.03)]])
    hull_cs = sim.collision_shape(sim.GEOM_MESH, vertices=V.tolist())
    hull_body = sim.multi_body(0, hull_cs, -1, basePosition=[0, 0, TABLE_Z + 0.1])
    sim.step()
    hit2 = p.rayTest([q[0], q[1], 0.3], [q[0], q[1], TABLE_Z + 0.102], physicsClientId=sim.client)[0]
    assert hit2[0] == hull_body
    # a point inside the outline does hit the concave body
    s_in, _ = wc.closest(q[None])
    inner = wc.eval(s_in)[0] - 4e-3 * wc.normal(s_in)[0]
    hit3 = p.rayTest([inner[0], inner[1], 0.05], [inner[0], inner[1], TABLE_Z + 0.002], physicsClientId=sim.client)[0]
    assert hit3[0] == body and hit3[3][2] == pytest.approx(TABLE_Z + 0.03, abs=3e-4)


def test_collision_margin_is_small(sim):
    con = shapes.pear()
    body = spawn_prism(sim, con, 0.03, (0.0, 0.0, 0.0), table_z=TABLE_Z)
    sph = sim.collision_shape(p.GEOM_SPHERE, radius=1e-3)
    probe = sim.multi_body(0, sph, -1, basePosition=[0, 0, 1])
    for s in (0.3, 5.0, 13.7):
        x, n = con.eval(s), con.normal(s)
        for gap in (0.5e-3, 2e-3):
            qpt = x + n * (gap + 1e-3)
            sim.reset_body(probe, [qpt[0], qpt[1], 0.015], [0, 0, 0, 1])
            sim.step()
            d = min(c[8] for c in p.getClosestPoints(body, probe, 0.01, physicsClientId=sim.client))
            assert d == pytest.approx(gap, abs=1.5e-4)  # ~1 mm too close with PyBullet's default margin


def test_duck_spawns_and_rests(sim):
    body = spawn_mesh(sim, "duck", (0.02, -0.01, 0.8), table_z=TABLE_Z, mass=0.1, drop=0.01)
    x0, y0, th0, _ = object_pose(sim, body)
    assert (x0, y0, th0) == pytest.approx((0.02, -0.01, 0.8), abs=1e-6)
    info = sim.dynamics_info(body, -1)
    I = np.array(info[2])
    assert info[0] == pytest.approx(0.1)
    # a ~8 cm duck of 0.1 kg: principal moments around 1e-5..1e-4 kg m^2 (the URDF's 1.0 is absurd)
    assert np.all((I > 1e-6) & (I < 5e-4)) and I.sum() - 2 * I.max() >= -1e-12
    sim.step(720)
    v, w = sim.body_velocity(body)
    assert np.linalg.norm(v) < 5e-3 and np.linalg.norm(w) < 5e-2
    x, y, th, _ = object_pose(sim, body)
    assert np.hypot(x - 0.02, y + 0.01) < 0.01
    # resting ON the table: the lowest collision vertex is within 0.5 mm of it
    parts = ob.obj_parts(os.path.join(pybullet_data.getDataPath(), "duck_vhacd.obj"))
    V = np.vstack(parts) * 0.05
    pos, orn = sim.body_pose(body)
    lp, lo = p.multiplyTransforms(pos, orn, *p.invertTransform(info[3], info[4]))
    R = np.array(p.getMatrixFromQuaternion(lo)).reshape(3, 3)
    zmin = (V @ R.T + lp)[:, 2].min()
    assert abs(zmin - TABLE_Z) < 5e-4
    assert R[2, 1] > 0.99  # the mesh's y (up) axis points up
