"""The rerun export of a recorded run (cell.bench.export_rerun, scripts/export_rerun.py), read back with rerun's
own reader (rerun.chunk.RrdReader): the entity paths, one row per tick / camera frame / phase, the values
against the run log, and the command line's bad input.

The export tests need rerun-sdk (the ``viewer`` extra) and are skipped without it; the message for a
missing rerun-sdk is checked either way. The real run is the demo pick (one PyBullet run, ~10 s)."""
from __future__ import annotations

import collections
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from cell.bench.recording import RunLog

ROOT = Path(__file__).resolve().parents[2]
SCRIPT = ROOT / "scripts" / "export_rerun.py"


def _cli(*args, pre: str = "") -> subprocess.CompletedProcess:
    """The command in a fresh interpreter; ``pre``: Python run first (e.g. to hide rerun)."""
    code = f"{pre}\nimport runpy, sys\nsys.argv = {[str(SCRIPT), *map(str, args)]!r}\n" \
           f"runpy.run_path({str(SCRIPT)!r}, run_name='__main__')"
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, cwd=ROOT)


def _rows(path) -> tuple[dict, dict, object]:
    """(temporal rows per entity, static rows per entity, the ChunkStore) of the .rrd's first recording."""
    import rerun as rr

    reader = rr.chunk.RrdReader(str(path))
    assert len(reader.recordings()) == 1
    store = reader.stream().collect()
    rows, static = collections.Counter(), collections.Counter()
    for c in store.stream():
        (static if c.is_static else rows)[c.entity_path] += c.num_rows
    return rows, static, store


def _column(store, entity: str, component: str):
    """(times (s), values) of one component of one entity, in time order."""
    t, v = [], []
    for c in store.stream():
        if c.entity_path == entity and not c.is_static:
            b = c.to_record_batch()
            if component in b.schema.names:
                t += [x / 1e9 for x in b.column("sim_time").cast("int64").to_pylist()]
                v += b.column(component).to_pylist()
    order = np.argsort(t, kind="stable")
    return np.asarray(t)[order], [v[i] for i in order]


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    """The demo pick recorded, and its export."""
    pytest.importorskip("rerun")
    from cell.bench.export_rerun import export_run
    from cell.core.config import PickConfig
    from cell.sim.runner import run_pick

    folder = tmp_path_factory.mktemp("export")
    log_path = folder / "demo.npz"
    r = run_pick(PickConfig(record=str(log_path)))
    assert r.outcome.value == "grasped-predicted", r.reason
    rrd = export_run(log_path, folder / "demo.rrd")
    return RunLog.load(log_path), rrd


def test_the_export_holds_every_entity_with_one_row_per_sample(demo):
    run, rrd = demo
    assert rrd.is_file() and rrd.suffix == ".rrd"
    assert sorted(p.name for p in rrd.parent.iterdir()) == ["demo.npz", "demo.rrd"]       # no temp file left
    rows, static, store = _rows(rrd)
    n = len(run)
    assert [c.name for c in store.schema().index_columns()] == ["sim_time"]
    # camera frames: one row per recorded frame (rgb and depth), the camera pose and pinhole with each
    n_frames = len(run.frames)
    assert n_frames == 2
    for e in ("/world/camera", "/world/camera/rgb", "/world/camera/depth", "/events/frames"):
        assert rows[e] == n_frames, e
    # per-tick samples: actual fingers, tcp, the part's pose, every scalar channel
    for e in ("/world/fingers", "/world/tcp", "/world/part", *(f"/timeseries/{k}" for k in
              ("q_cmd", "q_meas", "dq_cmd", "dq_meas", "sigma_cmd", "sigma_meas", "finger_force", "tcp", "contacts"))):
        assert rows[e] == n, e
    # one perceived outline and plan, at the perception frame's time; phases; the outcome and the checks
    for e in ("/world/perception/outline", "/world/perception/finger_outline", "/world/camera/outline",
              "/world/plan/target_fingers", "/world/plan/grasp_fingers", "/events/outcome"):
        assert rows[e] == 1, e
    assert rows["/events/phases"] == len(run.phases_present())
    assert rows["/events/checks"] == len(run.meta["checks"])
    for e in ("/world", "/world/table", "/world/tcp_path", "/world/part/mesh", "/world/part/outline", "/run/summary"):
        assert static[e] == 1, e


def test_the_exported_values_match_the_run_log(demo):
    run, rrd = demo
    _, _, store = _rows(rrd)
    n = len(run)
    t, F = _column(store, "/world/fingers", "Points3D:positions")
    np.testing.assert_allclose(t, run.t, atol=1e-9)                     # sim_time, ns resolution
    F = np.asarray(F, dtype=float)
    assert F.shape == (n, 3, 3)
    # the actual fingers at the judged grasp (end of the grasp settle) = the evaluation's, to 0.5 mm
    k = run.phase_slice("grasp-settle").stop - 1
    np.testing.assert_allclose(F[k, :, :2], run.meta["evaluation"]["fingers_world"], atol=5e-4)
    assert np.allclose(F[k, :, 2], run.channels["tcp"][k, 2], atol=2e-5)     # in the (slightly tilted) fingertip plane
    # the planned fingers: the predicted grasp = the evaluation's prediction (the part barely moved)
    _, G = _column(store, "/world/plan/grasp_fingers", "Points3D:positions")
    np.testing.assert_allclose(np.asarray(G[0])[:, :2], run.meta["evaluation"]["predicted_world"], atol=2e-3)
    # the joint series and the part's pose
    _, Q = _column(store, "/timeseries/q_meas", "Scalars:scalars")
    np.testing.assert_allclose(np.asarray(Q), run.channels["q_meas"], atol=1e-6)
    _, P = _column(store, "/world/part", "Transform3D:translation")
    np.testing.assert_allclose(np.asarray(P)[:, 0], run.channels["object_pose"][:, [0, 1, 3]], atol=1e-6)
    # the fitted outline lies on the part's outline (the top face of the pear) at the perceived height
    _, O = _column(store, "/world/perception/outline", "LineStrips3D:strips")
    outline = np.asarray(O[0][0])
    assert outline.shape[1] == 3 and np.allclose(outline[:, 2], 0.03, atol=1.5e-3)
    from cell.core.config import object_contour

    x, y, th, _ = run.channels["object_pose"][0]
    c, s = np.cos(-th), np.sin(-th)
    local = (outline[:, :2] - (x, y)) @ np.array([[c, s], [-s, c]])
    assert np.abs(object_contour("pear").signed_distance(local)[0]).max() < 1e-3
    # phases and outcome as text entries on the timeline
    tp, texts = _column(store, "/events/phases", "TextLog:text")
    assert [v[0] for v in texts] == [f"phase {p}" for p in run.phases_present()]
    np.testing.assert_allclose(tp, [run.phase_start(p) for p in run.phases_present()], atol=1e-9)
    _, out = _column(store, "/events/outcome", "TextLog:text")
    assert out[0][0].startswith("outcome grasped-predicted: closed into grasp 0")


def test_the_preview_is_drawn_from_the_recording_and_the_cli_writes_one(demo, tmp_path):
    from matplotlib.image import imread

    from cell.bench.export_rerun import preview

    run, rrd = demo
    png = preview(rrd, tmp_path / "preview.png")
    img = imread(png)
    assert img.shape[0] > 800 and img.shape[1] > 1400 and img[..., :3].std() > 0.05
    # the command: the same export without the perception replay, into a new file
    r = _cli(rrd.with_suffix(".npz"), "--out", tmp_path / "cli.rrd", "--no-perception")
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == str(tmp_path / "cli.rrd")
    rows, _, _ = _rows(tmp_path / "cli.rrd")
    assert rows["/world/fingers"] == len(run) and "/world/perception/outline" not in rows


def test_bad_input_is_one_error_line_and_exit_2(tmp_path):
    pytest.importorskip("rerun")
    log = tmp_path / "run.npz"
    log.write_bytes(b"not a zip archive\n" * 10)
    (tmp_path / "folder.rrd").mkdir()
    cases = [
        ((tmp_path / "missing.npz", "--out", tmp_path / "x.rrd"), "no such run log file"),
        ((log, "--out", tmp_path / "x.rrd"), "not a readable run log"),
        ((log, "--out", tmp_path / "nowhere" / "x.rrd"), "does not exist"),
        ((log, "--out", tmp_path / "folder.rrd"), "is a folder"),
        ((log, "--out", tmp_path / "x.png"), "must be a .rrd file"),
        ((log, "--out", tmp_path / "x.rrd", "--preview", tmp_path / "nowhere" / "p.png"), "does not exist"),
    ]
    code = "\n".join(["from cell.bench.export_rerun import main", "codes = []"] + [
        f"codes.append(main({[str(a) for a in args]!r}))" for args, _ in cases] + ["print(codes)"])
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert r.stdout.strip() == str([2] * len(cases)), r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == len(cases), r.stderr
    for line, (_, want) in zip(lines, cases):
        assert line.startswith("error: ") and want in line, line
    assert not (tmp_path / "x.rrd").exists()


def test_without_rerun_the_command_says_how_to_install_it(tmp_path):
    log = tmp_path / "run.npz"
    log.write_bytes(b"x")
    r = _cli(log, "--out", tmp_path / "run.rrd", pre="import sys\nsys.modules['rerun'] = None")
    assert r.returncode == 2
    assert r.stderr.strip() == ("error: rerun-sdk is not installed: install the viewer extra: "
                                "pip install -e '.[viewer]'")
    assert not (tmp_path / "run.rrd").exists()


def test_a_log_without_a_usable_config_exports_its_channels(tmp_path):
    pytest.importorskip("rerun")
    from cell.bench.export_rerun import export_run
    from tests.cell.test_recording import copy_run, make_run

    run = copy_run(make_run(), config="not a config")
    src = run.save(tmp_path / "synthetic.npz")
    rrd = export_run(src, tmp_path / "synthetic.rrd")
    rows, static, _ = _rows(rrd)
    assert rows["/timeseries/q_meas"] == len(run) and rows["/world/tcp"] == len(run)
    assert rows["/world/camera/rgb"] == len(run.frames) == 1
    assert "/world/fingers" not in rows and "/world/perception/outline" not in rows
    assert static["/run/summary"] == 1
