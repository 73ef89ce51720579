"""Tests of cell.camera and cell.pipeline.perception on rendered PyBullet frames.

Accuracy bounds checked here (default overhead camera, 0.7 m, fx = fy = 1000 px, about 0.67 mm per
pixel on a 3 cm high top face): Hausdorff distance between the perceived and the true outline
<= 1 mm without noise (measured 0.14 mm pear, 0.21 mm rounded-L, 0.20 mm peanut in the image corner),
<= 1 mm with 1 mm Gaussian depth noise (measured 0.14-0.6 mm over shapes, poses and seeds), and
<= 1 mm + 1.5 x the outline displacement the calibration error itself causes with a perturbed
calibration (1 mm, 1 mrad, 0.2 %, 0.5 px: displacement 0.62 mm, Hausdorff 0.76 mm).
"""
from __future__ import annotations

import logging

import cv2
import numpy as np
import pybullet as p
import pytest

from cell.core.camera import CameraCalibration, CameraError, CameraNoise, Frame, default_overhead_camera
from cell.pipeline.perception import PerceptionError, outline_points, perceive, segment
from cell.sim.objects import spawn_mesh, spawn_prism
from cell.sim.render import render
from cell.sim.simulator import Simulator
from planner import shapes
from planner.contour import Contour

TABLE_Z = 0.0
HEIGHT = 0.03


def _world(contour: Contour, pose) -> Contour:
    """The contour placed at pose (x, y, theta) in the table frame (exact: B-splines are affine invariant)."""
    x, y, th = pose
    R = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
    return Contour(contour.control_points @ R.T + [x, y])


def hausdorff(a: Contour, b: Contour, per_span: int = 64) -> float:
    """Symmetric Hausdorff distance (m) by dense sampling of both curves and exact closest points."""
    _, pa = a.sample(per_span)
    _, pb = b.sample(per_span)
    return float(max(b.closest(pa)[1].max(), a.closest(pb)[1].max()))


CAM = default_overhead_camera(TABLE_Z)


# ------------------------------------------------------------------------------ camera model
def test_view_matrix_matches_pybullet_look_at():
    eye, target, up = [0.1, -0.2, 0.8], [0.02, 0.03, 0.0], [0.0, 1.0, 0.0]
    cal = CameraCalibration.look_at(eye, target, up, fx=900.0)
    ref = p.computeViewMatrix(eye, target, up)
    np.testing.assert_allclose(cal.view_matrix(), ref, atol=1e-6)
    # the default camera: u along +x, v along -y, looking down
    R = CAM.R
    np.testing.assert_allclose(R[:, 0], [1, 0, 0])
    np.testing.assert_allclose(R[:, 1], [0, -1, 0])
    np.testing.assert_allclose(R[:, 2], [0, 0, -1])
    with pytest.raises(CameraError, match="parallel"):
        CameraCalibration.look_at([0, 0, 1], [0, 0, 0], [0, 0, 1], fx=500.0)


def test_projection_round_trip_on_a_tilted_camera():
    cal = CameraCalibration.look_at([0.3, -0.25, 0.6], [0.0, 0.02, 0.0], [0, 0, 1], fx=800.0, fy=820.0,
                                    cx=300.2, cy=250.7)
    rng = np.random.default_rng(3)
    X = np.c_[rng.uniform(-0.1, 0.1, (50, 2)), rng.uniform(0, 0.05, 50)]
    uv, Z = cal.project(X)
    assert np.all(Z > 0)
    back = cal.pixel_to_table(uv[:, 0], uv[:, 1], X[:, 2])
    np.testing.assert_allclose(back, X[:, :2], atol=1e-12)
    # depth round trip: backproject(Z) of a pixel gives the point again
    pts = cal.t + Z[:, None] * cal.rays(uv[:, 0], uv[:, 1])
    np.testing.assert_allclose(pts, X, atol=1e-12)


def test_rendered_pixels_match_the_pinhole_model(sim):
    # a thin plate at a generic pose: the rendered mask is exactly the set of pixel centres whose ray
    # meets the plate (checks column-major matrices, v downward, the pixel-centre convention)
    he = [0.043, 0.021, 0.0005]
    vs = sim.visual_shape(sim.GEOM_BOX, halfExtents=he, rgbaColor=[1, 0, 0, 1])
    th, c0 = 0.37, np.array([0.0317, -0.0123])
    q = [0, 0, np.sin(th / 2), np.cos(th / 2)]
    body = sim.multi_body(0, -1, vs, basePosition=[c0[0], c0[1], 0.01], baseOrientation=q)
    f = render(sim, CAM)
    v, u = np.mgrid[0:CAM.height, 0:CAM.width]
    xy = CAM.pixel_to_table(u, v, 0.01 + 0.0005)
    R = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
    loc = (xy - c0) @ R
    inside = (np.abs(loc[..., 0]) < he[0]) & (np.abs(loc[..., 1]) < he[1])
    rendered = f.seg == body
    assert inside.sum() > 5000
    mism = rendered ^ inside
    assert mism.sum() <= 4, f"{mism.sum()} pixels disagree with the pinhole model"
    # the table is seen at its true distance everywhere
    table = f.seg != body
    np.testing.assert_allclose(f.depth_m[table], 0.7, atol=2e-5)
    np.testing.assert_allclose(CAM.height_map(f.depth_m, TABLE_Z)[table], 0.0, atol=2e-5)
    assert f.rgb.shape == (480, 640, 3) and f.rgb.dtype == np.uint8
    assert np.all(f.rgb[rendered][:, 0] > f.rgb[rendered][:, 2])  # red plate


def test_depth_to_metric_inverts_the_opengl_depth():
    z = np.array([CAM.near, 0.3, 0.7, CAM.far])
    n, f = CAM.near, CAM.far
    d = (1.0 / z - 1.0 / n) / (1.0 / f - 1.0 / n)  # OpenGL window depth in [0, 1]
    np.testing.assert_allclose(CAM.depth_to_metric(d), z, rtol=1e-12)


# ------------------------------------------------------------------------------ perception accuracy
POSES = {"pear": (0.03, -0.02, 0.6), "rounded-l": (-0.04, 0.03, 2.0)}


@pytest.mark.parametrize("name", ["pear", "rounded-l"])
def test_perceived_outline_within_1mm(sim, name):
    con = shapes.by_name(name)
    pose = POSES[name]
    spawn_prism(sim, con, HEIGHT, pose, table_z=TABLE_Z)
    f = render(sim, CAM)
    f_noseg = Frame(f.rgb, f.depth_m, np.full_like(f.seg, -1), f.render_s)  # perception must not need seg
    per = perceive(f_noseg, CAM, TABLE_Z)
    truth = _world(con, pose)
    h = hausdorff(truth, per.contour)
    logging.getLogger(__name__).info("%s: Hausdorff %.3f mm, n=%d", name, h * 1e3, per.contour.n)
    assert h < 1e-3
    assert per.contour.is_ccw
    assert per.height == pytest.approx(HEIGHT, abs=2e-4)
    # no systematic bias (a half-pixel or side-wall error would show as a mean offset of >= 0.1 mm)
    _, pts = per.contour.sample(32)
    sd, _ = truth.signed_distance(pts)
    assert abs(sd.mean()) < 5e-5
    # the corrected outline points run CCW in the table frame and lie near the true curve
    xy = per.outline_xy
    assert np.sum(xy[:, 0] * np.roll(xy[:, 1], -1) - np.roll(xy[:, 0], -1) * xy[:, 1]) > 0
    assert truth.closest(xy)[1].max() < 0.6e-3
    assert per.contour.area == pytest.approx(truth.area, rel=0.01)
    assert set(per.timings_s) >= {"segment", "outline", "fit", "offset", "total"}


def test_object_far_off_axis_has_no_side_wall_bias(sim):
    # near the image corner a 3 cm wall is seen ~8 mm wide; back-projecting the silhouette at the top
    # height would put the outline millimetres off
    con = shapes.peanut()
    pose = (0.15, -0.105, -0.5)
    spawn_prism(sim, con, HEIGHT, pose, table_z=TABLE_Z)
    f = render(sim, CAM)
    per = perceive(f, CAM, TABLE_Z)
    truth = _world(con, pose)
    assert per.mode == "top"
    assert hausdorff(truth, per.contour) < 1e-3
    assert (~per.top_edge).sum() > 50  # many points came from visible side-wall pixels
    assert truth.closest(per.outline_xy)[1].max() < 0.5e-3
    seg = segment(f, CAM, TABLE_Z)
    cs, _ = cv2.findContours(seg.mask.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    sil = max(cs, key=len).reshape(-1, 2)
    naive = CAM.pixel_to_table(sil[:, 0], sil[:, 1], TABLE_Z + per.height)
    assert truth.closest(naive)[1].max() > 3e-3
    # the top-rim outline has no gap; the silhouette one jumps across the self-occluded neck
    def max_gap(xy):
        return float(np.linalg.norm(np.diff(np.vstack([xy, xy[:1]]), axis=0), axis=1).max())
    assert max_gap(per.outline_xy) < 4 * CAM.pixel_footprint(TABLE_Z)
    mode, _, xy_sil, _ = outline_points(seg, CAM, TABLE_Z, mode="silhouette")
    assert mode == "silhouette" and max_gap(xy_sil) > 5e-3


@pytest.mark.parametrize("name", ["pear", "rounded-l"])
def test_perceived_outline_with_depth_noise(sim, name):
    con = shapes.by_name(name)
    pose = POSES[name]
    spawn_prism(sim, con, HEIGHT, pose, table_z=TABLE_Z)
    rng = np.random.default_rng(7)
    f = render(sim, CAM, noise=CameraNoise(depth_sigma=1e-3), rng=rng)
    per = perceive(f, CAM, TABLE_Z)
    assert per.noise_sigma == pytest.approx(1e-3, rel=0.1)  # estimated on the table
    assert hausdorff(_world(con, pose), per.contour) < 1e-3  # documented bound with 1 mm depth noise
    assert per.height == pytest.approx(HEIGHT, abs=5e-4)
    # seeded: the same seed gives the same answer
    f2 = render(sim, CAM, noise=CameraNoise(depth_sigma=1e-3), rng=np.random.default_rng(7))
    np.testing.assert_array_equal(f.depth_m, f2.depth_m)


def test_calibration_error_moves_the_outline_by_its_own_displacement(sim):
    con = shapes.pear()
    pose = POSES["pear"]
    spawn_prism(sim, con, HEIGHT, pose, table_z=TABLE_Z)
    f = render(sim, CAM)
    wrong = CAM.perturbed(np.random.default_rng(11), position_sigma=1e-3, rotation_sigma=1e-3,
                          focal_sigma=2e-3, principal_sigma=0.5)
    per = perceive(f, wrong, TABLE_Z)
    truth = _world(con, pose)
    # displacement the calibration error causes on the true top outline
    _, pts = truth.sample(16)
    uv, _ = CAM.project(np.c_[pts, np.full(len(pts), TABLE_Z + HEIGHT)])
    moved = wrong.pixel_to_table(uv[:, 0], uv[:, 1], TABLE_Z + HEIGHT)
    disp = float(np.linalg.norm(moved - pts, axis=1).max())
    assert disp > 5e-4  # the perturbation matters
    h = hausdorff(truth, per.contour)
    assert h < 1e-3 + 1.5 * disp
    # and the perceived outline follows the displaced outline, not the true one
    _, d_moved = per.contour.closest(moved)
    assert d_moved.max() < 1.2e-3


def test_finger_radius_offset(sim):
    con = shapes.pear()
    spawn_prism(sim, con, HEIGHT, POSES["pear"], table_z=TABLE_Z)
    f = render(sim, CAM)
    rho = 0.008
    per = perceive(f, CAM, TABLE_Z, finger_radius=rho)
    assert per.finger_radius == rho
    _, pts = per.finger_contour.sample(16)
    sd, _ = per.contour.signed_distance(pts)
    np.testing.assert_allclose(sd, rho, atol=3e-4)
    assert per.finger_contour.is_ccw and per.finger_contour.area > per.contour.area
    per0 = perceive(f, CAM, TABLE_Z)
    assert per0.finger_contour is per0.contour


def test_duck_outline(sim):
    body = spawn_mesh(sim, "duck", (0.02, -0.01, 0.8), table_z=TABLE_Z)
    f = render(sim, CAM)
    per = perceive(f, CAM, TABLE_Z)
    assert per.mode == "silhouette"
    # compare with the silhouette of the simulator's ground-truth mask (test-only use of seg)
    mask = f.seg == body
    rows, cols = np.nonzero(mask)
    assert per.height == pytest.approx(0.0774, abs=2e-3)
    assert abs(per.contour.area - mask.sum() * CAM.pixel_footprint(TABLE_Z + 0.04) ** 2) < 0.15 * per.contour.area
    cen = CAM.pixel_to_table(cols.mean(), rows.mean(), TABLE_Z + 0.04)
    assert per.contour.contains(cen[None])[0]


# ------------------------------------------------------------------------------ failures
def test_no_object_is_an_error(sim):
    f = render(sim, CAM)
    with pytest.raises(PerceptionError, match="no object visible"):
        perceive(f, CAM, TABLE_Z)
    # depth noise alone is not an object
    fn = render(sim, CAM, noise=CameraNoise(1e-3), rng=np.random.default_rng(0))
    with pytest.raises(PerceptionError, match="no object visible"):
        perceive(fn, CAM, TABLE_Z)


@pytest.mark.parametrize("where,side", [((0.24, 0.0), "right"), ((0.0, 0.18), "top"), ((-0.22, -0.16), "left")])
def test_object_at_the_image_border_is_an_error(sim, where, side):
    spawn_prism(sim, shapes.pear(), HEIGHT, (*where, 0.3), table_z=TABLE_Z)
    f = render(sim, CAM)
    with pytest.raises(PerceptionError, match=f"border \\(.*{side}"):
        perceive(f, CAM, TABLE_Z)


def test_several_objects(sim):
    spawn_prism(sim, shapes.pear(), HEIGHT, (-0.08, 0.0, 0.0), table_z=TABLE_Z)
    small = Contour(shapes.ellipse().control_points * 0.5)
    spawn_prism(sim, small, 0.02, (0.1, 0.05, 0.4), table_z=TABLE_Z)
    f = render(sim, CAM)
    with pytest.raises(PerceptionError, match="2 objects visible"):
        perceive(f, CAM, TABLE_Z)
    per = perceive(f, CAM, TABLE_Z, multiple="largest")
    assert hausdorff(_world(shapes.pear(), (-0.08, 0.0, 0.0)), per.contour) < 1e-3


def test_bad_arguments(sim):
    f = Frame(np.zeros((10, 10, 3), np.uint8), np.zeros((10, 10)), np.zeros((10, 10), np.int32))
    with pytest.raises(PerceptionError, match="shape"):
        segment(f, CAM)
    with pytest.raises(ValueError, match="multiple"):
        segment(f, CAM, multiple="all")
    with pytest.raises(ValueError, match="finger_radius"):
        perceive(f, CAM, finger_radius=-1.0)
    with pytest.raises(CameraError, match="near"):
        CameraCalibration(640, 480, 500, 500, 320, 240, 1.0, 0.5, (0, 0, 1), np.eye(3))
    with pytest.raises(CameraError, match="rotation"):
        CameraCalibration(640, 480, 500, 500, 320, 240, 0.1, 2.0, (0, 0, 1), np.diag([1, 1, -1.0]))
    with pytest.raises(CameraError, match="Generator"):
        render(sim, CAM, noise=CameraNoise())


def test_raised_table_and_tilted_camera():
    # table surface at z = 0.25 m seen by a camera tilted 10 degrees: table_z is used consistently
    tz = 0.25
    with Simulator() as sim:
        he = [0.6, 0.6, 0.02]
        cs = sim.collision_shape(sim.GEOM_BOX, halfExtents=he)
        vs = sim.visual_shape(sim.GEOM_BOX, halfExtents=he, rgbaColor=[0.5, 0.5, 0.5, 1])
        sim.multi_body(0, cs, vs, basePosition=[0, 0, tz - 0.02])
        eye = [0.0, -0.7 * np.sin(np.radians(10)), tz + 0.7 * np.cos(np.radians(10))]
        cam = CameraCalibration.look_at(eye, [0.0, 0.0, tz], [0, 1, 0], fx=1000.0)
        con, pose = shapes.rounded_l(), (0.01, 0.02, -0.8)
        spawn_prism(sim, con, HEIGHT, pose, table_z=tz)
        per = perceive(render(sim, cam), cam, tz)
        assert hausdorff(_world(con, pose), per.contour) < 1e-3
        assert per.height == pytest.approx(HEIGHT, abs=3e-4)
