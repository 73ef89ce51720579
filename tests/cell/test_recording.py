"""Run logs: telemetry buffer, .npz round trip, load errors, phase-by-phase golden-run comparison, timeline
figure, CLIs, and that cell.bench.recording / cell.bench.commissioning stay free of pybullet.

Synthetic runs are built from real ruckig segments (cell.pipeline.motion.plan_segment, dt = 1/240 s) through the
TelemetryBuffer, with 'measured' = commanded through a first-order lag plus seeded noise."""
from __future__ import annotations

import json
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest

from cell.bench.comparison import Tolerances, compare_runs
from cell.bench.recording import (
    CHANNELS,
    DEFAULT_CONTACTS,
    FORMAT_VERSION,
    PHASES,
    RunLog,
    RunLogError,
    TelemetryBuffer,
)
from cell.bench.timeline import plot_timeline
from cell.pipeline.motion import JointLimits, plan_segment

ROOT = Path(__file__).resolve().parents[2]
DT = 1.0 / 240.0
N_J = 7
LIMITS = JointLimits(lower=np.full(N_J, -2.9), upper=np.full(N_J, 2.9),
                     velocity=np.array([1.0, 1.0, 1.2, 1.2, 1.5, 1.5, 2.0]), acceleration=3.0, jerk=20.0)
Q_PARK = np.array([-1.5708, 0.25, 0.0, -1.30, 0.0, 1.20, 0.0])
Q_HOVER = np.array([0.05, 0.65, 0.02, -1.10, 0.01, 1.35, 0.40])
Q_GRASP = Q_HOVER + np.array([0.0, 0.16, 0.0, 0.12, 0.0, -0.05, 0.0])
Q_LIFT = Q_HOVER + np.array([0.0, 0.02, 0.0, 0.01, 0.0, -0.01, 0.0])
TCP = {"park": (0.0, -0.50, 0.40), "hover": (0.55, 0.02, 0.15), "grasp": (0.55, 0.02, 0.03),
       "lift": (0.55, 0.02, 0.13)}
SIGMA_T, SIGMA_0, SIGMA_SQUEEZE = 0.050, 0.045, 0.030
OBJECT = (0.55, 0.02, 0.3, 0.015)


def _scaled(limits: JointLimits, s: float) -> JointLimits:
    """Limits giving the same time-optimal profile s times slower."""
    return JointLimits(limits.lower, limits.upper, limits.velocity / s, limits.acceleration / s ** 2,
                       limits.jerk / s ** 3)


def make_run(seed: int = 0, transfer_scale: float = 1.0, outcome: str = "grasped-predicted",
             frame_shape: tuple[int, int] | None = (48, 64), hold_s: float = 0.5) -> RunLog:
    """A synthetic pick: settle, perception, transfer (ruckig, optionally ``transfer_scale`` x slower),
    descent, closing (fingers stall at SIGMA_0), grasp-settle, lift (object follows the tcp), hold."""
    rng = np.random.default_rng(seed)
    ticks = []   # (phase, q, dq, tcp, sigma_cmd)

    def hold(phase, q, tcp, n, sigma=SIGMA_T):
        ticks.extend((phase, q, np.zeros(N_J), np.asarray(tcp, float), sigma) for _ in range(n))

    def move(phase, qa, qb, ta, tb, limits=LIMITS):
        seg = plan_segment(qa, qb, limits, DT)
        ta, tb = np.asarray(ta, float), np.asarray(tb, float)
        d = qb - qa
        for P, V in zip(seg.positions[1:], seg.velocities[1:]):   # sample 0 is the previous tick's command
            s = float(np.dot(P - qa, d) / np.dot(d, d))
            ticks.append((phase, P, V, ta + s * (tb - ta), SIGMA_T))
        return seg

    hold("settle", Q_PARK, TCP["park"], 48)
    hold("perception", Q_PARK, TCP["park"], 6)
    move("transfer", Q_PARK, Q_HOVER, TCP["park"], TCP["hover"], _scaled(LIMITS, transfer_scale))
    move("descent", Q_HOVER, Q_GRASP, TCP["hover"], TCP["grasp"])
    n_close, n_gs = 240, 72
    k_closing0 = len(ticks)
    for k in range(n_close):   # sigma_cmd ramps down at 2 cm/s to the squeeze opening
        ticks.append(("closing", Q_GRASP, np.zeros(N_J), np.asarray(TCP["grasp"], float),
                      max(SIGMA_T - 0.02 * (k + 1) * DT, SIGMA_SQUEEZE)))
    hold("grasp-settle", Q_GRASP, TCP["grasp"], n_gs, SIGMA_SQUEEZE)
    k_lift0 = len(ticks)
    move("lift", Q_GRASP, Q_LIFT, TCP["grasp"], TCP["lift"])
    for k in range(len(ticks) - k_lift0):
        ph, q, dq, tcp, _ = ticks[k_lift0 + k]
        ticks[k_lift0 + k] = (ph, q, dq, tcp, SIGMA_SQUEEZE)
    hold("hold", Q_LIFT, TCP["lift"], int(round(hold_s / DT)), SIGMA_SQUEEZE)

    buf = TelemetryBuffer(N_J, 3, DEFAULT_CONTACTS, capacity=16)
    q_m, dq_m, s_m, force = Q_PARK.copy(), np.zeros(N_J), SIGMA_T, 0.0
    alpha = DT / (0.004 + DT)            # 4 ms first-order tracking lag
    z_obj0, tcp_z_lift0 = OBJECT[3], TCP["grasp"][2]
    for k, (ph, q, dq, tcp, s_cmd) in enumerate(ticks):
        q_m = q_m + alpha * (q - q_m)
        dq_m = dq_m + alpha * (dq - dq_m)
        s_m = max(s_m + max(-0.02 * DT, s_cmd - s_m), SIGMA_0)     # stalls on the object at SIGMA_0
        touching = k >= k_closing0 and s_m <= SIGMA_0 + 1e-12
        force = force + 0.05 * ((5.0 if touching else 0.0) - force)
        z = z_obj0 + (0.98 * (tcp[2] - tcp_z_lift0) if k >= k_lift0 else 0.0)
        noise = rng.normal(0.0, 2e-5, N_J)
        buf.append(k * DT, ph, q, dq, q_m + noise, dq_m + 1e-4 * rng.normal(size=N_J), s_cmd,
                   s_m + 1e-6 * rng.normal(), force * np.array([1.0, 0.97, 1.03]),
                   tcp + 1e-5 * rng.normal(size=3), (OBJECT[0], OBJECT[1], OBJECT[2], z),
                   {"fingers-workpiece": touching})
    frames = {}
    if frame_shape is not None:
        h, w = frame_shape
        yy, xx = np.mgrid[0:h, 0:w]
        inside = ((xx - w / 2) / (0.2 * w)) ** 2 + ((yy - h / 2) / (0.15 * h)) ** 2 < 1
        rgb = np.where(inside[..., None], np.array([200, 60, 40], np.uint8), np.array([120, 120, 110], np.uint8))
        depth = np.where(inside, 0.885, 0.90).astype(np.float32) + rng.normal(0, 2e-4, (h, w)).astype(np.float32)
        frames["perception"] = {"rgb": rgb.astype(np.uint8), "depth": depth,
                                "calibration": {"width": w, "height": h, "fx": 500.0, "fy": 500.0,
                                                "cx": w / 2 - 0.5, "cy": h / 2 - 0.5, "near": 0.1, "far": 2.0,
                                                "position": [0.55, 0.0, 0.9], "rotation": np.eye(3)}}
    meta = {"scenario": "synthetic-pear", "config": {"object": "pear", "gripper": "equilateral", "seed": seed},
            "seed": seed, "outcome": outcome, "reason": "synthetic run", "dt": DT,
            "plan": {"grasp_index": 0, "pose": [0.55, 0.02, 0.3], "sigma_t": SIGMA_T, "sigma0": SIGMA_0},
            "evaluation": {"finger_errors_mm": [0.31, 0.52, 0.40]},
            "lift": {"held": True, "object_rise": 0.098, "tcp_rise": 0.10},
            "joint_names": [f"lbr_iiwa_joint_{j + 1}" for j in range(N_J)],
            "limits": {k: np.broadcast_to(getattr(LIMITS, k), (N_J,)).tolist()
                       for k in ("lower", "upper", "velocity", "acceleration", "jerk")},
            "versions": {"numpy": np.__version__}}
    return RunLog.from_buffer(buf, meta, frames)


def copy_run(run: RunLog, **meta) -> RunLog:
    m = json.loads(json.dumps(run.meta))
    m.update(meta)
    return RunLog(m, {k: v.copy() for k, v in run.channels.items()}, dict(run.frames))


@pytest.fixture(scope="module")
def golden() -> RunLog:
    return make_run()


# =========================================================================================== buffer
def test_buffer_grows_by_doubling_and_trims():
    buf = TelemetryBuffer(2, 1, ("a", "b"), capacity=1)
    for k in range(37):
        buf.append(k * DT, PHASES[k % 3], [k, -k], [0, 0], [k, -k], [0, 0], 0.01, 0.01, [float(k)],
                   [0, 0, k], None if k % 2 else (1, 2, 3, 4), {"b": k == 5})
    a = buf.arrays()
    assert len(buf) == 37 and set(a) == set(CHANNELS)
    assert a["t"].shape == (37,) and a["q_cmd"].shape == (37, 2) and a["contacts"].shape == (37, 2)
    assert len(buf._data["t"]) == 64                       # 1 -> 2 -> 4 ... -> 64
    np.testing.assert_array_equal(a["q_meas"][:, 1], -np.arange(37))
    assert a["phase"].dtype == np.int8 and a["phase"][4] == 1
    assert np.isnan(a["object_pose"][1]).all() and np.array_equal(a["object_pose"][2], [1, 2, 3, 4])
    assert a["contacts"][5].tolist() == [False, True] and a["contacts"].sum() == 1
    a["t"][0] = 99.0                                       # a copy
    assert buf.arrays()["t"][0] == 0.0


@pytest.mark.parametrize("change, match", [
    ({"phase": "approach"}, "unknown phase 'approach'"),
    ({"q_cmd": [0.0, 0.0, 0.0]}, r"q_cmd must have shape \(2,\)"),
    ({"contacts": {"arm-tabel": True}}, "unknown contact channel 'arm-tabel'"),
    ({"t": 0.0}, "increasing"),
])
def test_buffer_rejects_bad_ticks(change, match):
    buf = TelemetryBuffer(2, 1, ("a",))
    row = dict(t=0.0, phase="settle", q_cmd=[0, 0], dq_cmd=[0, 0], q_meas=[0, 0], dq_meas=[0, 0], sigma_cmd=0.0,
               sigma_meas=0.0, finger_force=[0.0], tcp=[0, 0, 0], object_pose=None, contacts={})
    buf.append(**row)
    row.update(t=DT)
    row.update(change)
    with pytest.raises(ValueError, match=match):
        buf.append(**row)
    assert len(buf) == 1


# =========================================================================================== phases
def test_phase_helpers_match_the_built_segments(golden):
    assert golden.phases_present() == list(PHASES)
    seg = plan_segment(Q_PARK, Q_HOVER, LIMITS, DT)
    assert golden.duration("transfer") == pytest.approx(seg.duration, abs=1e-9)
    assert golden.duration("settle") == pytest.approx(48 * DT)
    assert golden.duration("closing") == pytest.approx(240 * DT)
    assert sum(golden.duration(p) for p in PHASES) == pytest.approx(golden.cycle_time)
    assert golden.cycle_time == pytest.approx(len(golden) * DT)
    s = golden.phase_slice("descent")
    assert set(golden.channels["phase"][s]) == {PHASES.index("descent")}
    assert golden.phase_start("descent") == pytest.approx(s.start * DT)
    assert golden.channels["phase"][s.start - 1] == PHASES.index("transfer")
    with pytest.raises(ValueError, match="unknown phase"):
        golden.phase_mask("approach")


# =========================================================================================== I/O
def test_save_load_round_trip_is_exact_within_float32(golden, tmp_path):
    path = golden.save(tmp_path / "run.npz")
    assert path.is_file() and [p.name for p in tmp_path.iterdir()] == ["run.npz"]   # no temp file left
    back = RunLog.load(path)
    assert back.source == str(path) and len(back) == len(golden)
    assert back.meta["format_version"] == FORMAT_VERSION
    assert back.meta["plan"] == golden.meta["plan"] and back.meta["contact_names"] == list(DEFAULT_CONTACTS)
    assert back.channels["t"].dtype == np.float64
    np.testing.assert_array_equal(back.channels["t"], golden.channels["t"])
    for k, a in golden.channels.items():
        b = back.channels[k]
        if np.issubdtype(a.dtype, np.floating) and k != "t":
            assert b.dtype == np.float32
            np.testing.assert_array_equal(b, a.astype(np.float32))
            finite = np.isfinite(a)
            assert np.all(np.abs(b[finite] - a[finite]) <= 6e-8 * np.maximum(np.abs(a[finite]), 1e-30))
        else:
            assert b.dtype == a.dtype
            np.testing.assert_array_equal(b, a)
    fr, fb = golden.frames["perception"], back.frames["perception"]
    np.testing.assert_array_equal(fb["rgb"], fr["rgb"])
    np.testing.assert_array_equal(fb["depth"], fr["depth"])
    assert fb["rgb"].dtype == np.uint8 and fb["depth"].dtype == np.float32
    assert fb["calibration"]["rotation"] == np.eye(3).tolist()
    with zipfile.ZipFile(path) as z:
        names = set(z.namelist())
    assert {"meta.npy", "channel/q_cmd.npy", "frame/perception/rgb.npy", "frame/perception/depth.npy",
            "frame/perception/calibration.npy"} <= names
    # saving twice (over the old file) gives the same content
    again = RunLog.load(back.save(path))
    np.testing.assert_array_equal(again.channels["q_meas"], back.channels["q_meas"])


def test_failed_save_leaves_the_old_file_and_no_temp(golden, tmp_path):
    path = golden.save(tmp_path / "run.npz")
    before = path.read_bytes()
    bad = copy_run(golden)
    bad.meta["config"] = {"callback": object()}
    with pytest.raises(RunLogError, match=r"run\.npz: cannot write run log: .*not JSON-able"):
        bad.save(path)
    assert path.read_bytes() == before and [p.name for p in tmp_path.iterdir()] == ["run.npz"]


def _write_members(path, members):
    with open(path, "wb") as fh:
        np.savez_compressed(fh, **members)


def _members(run: RunLog, tmp_path) -> dict:
    p = run.save(tmp_path / "src.npz")
    with np.load(p) as z:
        return {k: z[k] for k in z.files}


def _meta_member(meta) -> np.ndarray:
    return np.frombuffer(json.dumps(meta).encode(), np.uint8)


@pytest.mark.parametrize("case, match", [
    ("missing", "no such run log file"),
    ("garbage", "not a readable run log"),
    ("plain-npz", "not a run log \\(no 'meta' member\\)"),
    ("npy", "not an .npz archive"),
    ("bad-meta", "not a run log \\(unreadable meta"),
    ("version", "format version 99, this reader supports 1"),
    ("no-version", "format version None"),
    ("missing-channel", "missing channel\\(s\\) dq_meas"),
    ("short-channel", "channel 'q_meas' has 100 rows, 't' has"),
    ("wrong-width", "channel 'q_meas' has 6 columns, expected 7"),
    ("truncated-file", "not a readable run log"),
])
def test_load_errors_are_one_line_run_log_errors(golden, tmp_path, case, match):
    path = tmp_path / f"{case}.npz"
    if case == "garbage":
        path.write_bytes(b"this is not a zip archive\n" * 20)
    elif case == "plain-npz":
        _write_members(path, {"a": np.arange(3)})
    elif case == "npy":
        np.save(path.with_suffix(".npy"), np.arange(3))
        path.with_suffix(".npy").rename(path)
    elif case == "bad-meta":
        _write_members(path, {"meta": np.frombuffer(b"{not json", np.uint8)})
    elif case == "truncated-file":
        data = golden.save(tmp_path / "full.npz").read_bytes()
        path.write_bytes(data[: len(data) // 2])
    elif case != "missing":
        m = _members(golden, tmp_path)
        meta = json.loads(m["meta"].tobytes())
        if case == "version":
            meta["format_version"] = 99
        elif case == "no-version":
            del meta["format_version"]
        elif case == "missing-channel":
            del m["channel/dq_meas"]
        elif case == "short-channel":
            m["channel/q_meas"] = m["channel/q_meas"][:100]
        elif case == "wrong-width":
            m["channel/q_meas"] = m["channel/q_meas"][:, :6]
        m["meta"] = _meta_member(meta)
        _write_members(path, m)
    with pytest.raises(RunLogError, match=match) as exc:
        RunLog.load(path)
    msg = str(exc.value)
    assert "\n" not in msg and msg.startswith(str(path))


# =========================================================================================== comparison
def test_identical_runs_compare_ok_also_after_a_round_trip(golden, tmp_path):
    c = compare_runs(golden, make_run())
    assert c.ok and c.departures == [] and "no departure beyond tolerance" in c.summary()
    assert all(v == 0.0 for p in c.max_diffs.values() for v in p.values())
    c2 = compare_runs(golden, RunLog.load(golden.save(tmp_path / "g.npz")))
    assert c2.ok
    assert 0 < c2.max_diffs["transfer"]["q_cmd"] < 1e-6            # float32 storage only
    d = c2.to_dict()
    assert json.loads(json.dumps(d))["ok"] is True and set(d["max_diffs"]) == set(PHASES)
    # an unknown object pose (NaN) is skipped, and the JSON stays standard (NaN -> null)
    a, b = copy_run(golden), copy_run(golden)
    for r in (a, b):
        r.channels["object_pose"][r.phase_slice("settle")] = np.nan
    b.channels["object_pose"][b.phase_slice("perception"), 0] = np.nan
    c3 = compare_runs(a, b)
    assert c3.ok and np.isnan(c3.max_diffs["settle"]["object_pose:object_position"])
    assert json.loads(json.dumps(c3.to_dict(), allow_nan=False))["max_diffs"]["settle"][
        "object_pose:object_position"] is None


def test_a_joint_perturbation_in_descent_is_located(golden):
    new = copy_run(golden)
    s = golden.phase_slice("descent")
    k0 = s.start + 20
    t0 = float(golden.t[k0])
    new.channels["q_meas"][k0:s.stop, 3] += 5e-3
    c = compare_runs(golden, new)
    assert not c.ok
    assert [(d.channel, d.phase, d.index) for d in c.departures] == [("q_meas", "descent", 3)]
    d = c.departures[0]
    assert abs(d.t_first - t0) <= DT + 1e-12
    assert d.max_abs == pytest.approx(5e-3, abs=1e-4) and d.tolerance == 2e-3
    assert "joint 4 (lbr_iiwa_joint_4)" in d.detail
    line = c.summary().splitlines()[1]
    assert "descent" in line and "q_meas" in line and f"t={d.t_first:.4f}" in line


def test_a_stretched_transfer_departs_only_where_the_shapes_differ(golden):
    new = make_run(transfer_scale=1.03)
    dur_g, dur_n = golden.duration("transfer"), new.duration("transfer")
    assert dur_n == pytest.approx(1.03 * dur_g, abs=2 * DT)
    # without phase alignment every later phase would be shifted by many ticks
    assert new.phase_start("descent") - golden.phase_start("descent") > 10 * DT
    c = compare_runs(golden, new)
    assert {d.phase for d in c.departures} == {"transfer"}
    dur = [d for d in c.departures if d.channel == "duration"]
    assert len(dur) == 1 and dur[0].max_abs == pytest.approx(dur_n - dur_g, abs=1e-9)
    for p in PHASES:
        if p != "transfer":
            assert c.max_diffs[p]["q_meas"] < 2e-4, p             # noise only (same seed)
    # inside the transfer the 3 % stretch is a real difference at equal phase time (the motion is
    # 3 % behind, up to ~0.05 rad): reported on the motion channels only, never on sigma/force/object
    assert {d.channel for d in c.departures} == {"duration", "q_cmd", "q_meas", "dq_cmd", "dq_meas", "tcp"}
    q = next(d for d in c.departures if d.channel == "q_cmd")
    assert 0.01 < q.max_abs < 0.1 and q.t_first > golden.phase_start("transfer") + 10 * DT
    loose = Tolerances(phase_duration=0.2, joint_position=0.1, joint_velocity=0.25, tcp_position=0.05)
    assert compare_runs(golden, new, loose).ok


def test_meta_and_structure_changes_are_reported(golden):
    new = copy_run(golden, outcome="lost")
    new.meta["plan"] = dict(golden.meta["plan"], grasp_index=2, sigma_t=SIGMA_T + 1e-3,
                            pose=[0.55 + 1e-3, 0.02, 0.3])
    c = compare_runs(golden, new)
    chans = [d.channel for d in c.departures]
    assert chans == ["outcome", "grasp_index", "target_pose", "sigma_t"]
    assert "golden 'grasped-predicted', new 'lost'" in c.departures[0].detail
    assert c.departures[2].max_abs == pytest.approx(1e-3)
    # the new run ended after descent: later phases are missing
    keep = golden.t < golden.phase_start("closing")
    short = RunLog(golden.meta, {k: v[keep] for k, v in golden.channels.items()})
    c = compare_runs(golden, short)
    missing = [d.phase for d in c.departures if d.channel == "phases"]
    assert missing == ["closing", "grasp-settle", "lift", "hold"]
    assert all(d.phase not in ("settle", "perception", "transfer", "descent") for d in c.departures)


def test_contact_differences_are_reported(golden):
    new = copy_run(golden)
    s = golden.phase_slice("descent")
    col = golden.contact_names.index("gripper-table")
    new.channels["contacts"][s.start + 5, col] = True
    c = compare_runs(golden, new)
    assert [(d.channel, d.phase, d.index) for d in c.departures] == [("contacts", "descent", col)]
    assert "gripper-table" in c.departures[0].detail
    assert c.departures[0].t_first == pytest.approx(golden.t[s.start + 5])
    # a 3-tick later finger contact onset is within the 0.05 s contact-time tolerance
    new = copy_run(golden)
    f = golden.contact_names.index("fingers-workpiece")
    k = int(np.argmax(golden.channels["contacts"][:, f]))
    new.channels["contacts"][k:k + 3, f] = False
    assert compare_runs(golden, new).ok


# =========================================================================================== figure and CLIs
def test_timeline_figure_is_written(golden, tmp_path):
    from matplotlib.image import imread
    out = plot_timeline(golden, tmp_path / "fig" / "timeline.png")
    assert out.is_file() and out.stat().st_size > 50_000
    img = imread(out)
    assert img.shape[0] > 1000 and img.shape[1] > 1200
    assert img[..., :3].std() > 0.05                               # not a blank canvas


def _cli(script: str, *args) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(ROOT / "scripts" / script), *map(str, args)],
                          capture_output=True, text=True, timeout=120)


def test_compare_cli_exit_codes(golden, tmp_path):
    g = golden.save(tmp_path / "golden.npz")
    same = make_run().save(tmp_path / "same.npz")
    bad = copy_run(golden)
    s = golden.phase_slice("descent")
    bad.channels["q_cmd"][s, 1] += 5e-3
    bad = bad.save(tmp_path / "bad.npz")
    r = _cli("compare_runs.py", g, same)
    assert r.returncode == 0 and "no departure beyond tolerance" in r.stdout, r.stderr
    r = _cli("compare_runs.py", g, bad)
    assert r.returncode == 1 and "q_cmd" in r.stdout and "descent" in r.stdout
    r = _cli("compare_runs.py", g, bad, "--joint-tol", "0.01", "--json")
    assert r.returncode == 0 and json.loads(r.stdout)["ok"] is True
    (tmp_path / "junk.npz").write_bytes(b"junk")
    for args in [(g, tmp_path / "junk.npz"), (g, tmp_path / "absent.npz"), (g,), (g, same, "--joint-tol", "-1"),
                 (g, same, "--joint-tol", "abc")]:
        r = _cli("compare_runs.py", *args)
        assert r.returncode == 2, args
        assert r.stderr.startswith("error: ") and len(r.stderr.strip().splitlines()) == 1, r.stderr
        assert "Traceback" not in r.stderr


def test_plot_cli(golden, tmp_path):
    g = golden.save(tmp_path / "golden.npz")
    r = _cli("plot_run.py", g)
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "golden.png").stat().st_size > 50_000
    r = _cli("plot_run.py", tmp_path / "absent.npz")
    assert r.returncode == 2 and r.stderr.startswith("error: ") and "absent.npz" in r.stderr


def test_modules_do_not_import_pybullet():
    code = ("import sys, cell.bench.recording, cell.bench.commissioning; "
            "bad = [m for m in ('pybullet', 'cell.sim.robot', 'cell.sim.simulator', 'cell.pick') if m in sys.modules]; "
            "print(bad); sys.exit(1 if bad else 0)")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert r.returncode == 0, r.stdout + r.stderr
