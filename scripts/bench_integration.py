#!/usr/bin/env python3
"""Benchmark the integration bench: recording overhead, log size, replay, the fake cell, the numpy
kinematics and the shipped scenario suite.

    python scripts/bench_integration.py [--repeats 3]

Prints medians (wall seconds on this machine); BENCHMARKS.md quotes them.
"""
from __future__ import annotations

import argparse
import math
import statistics
import sys
import tempfile
import time
import timeit
from pathlib import Path

import numpy as np  # noqa: E402


def _median_timeit(fn, number: int = 200, repeat: int = 7) -> float:
    return statistics.median(timeit.repeat(fn, number=number, repeat=repeat)) / number


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args(argv)
    root = Path(__file__).resolve().parents[1]

    from cell.bench.comparison import compare_runs
    from cell.bench.recording import RunLog
    from cell.bench.replay import replan
    from cell.core.config import PickConfig
    from cell.sim.runner import run_pick

    plain, rec, sizes = [], [], []
    with tempfile.TemporaryDirectory() as tmp:
        for seed in range(args.repeats):
            plain.append(run_pick(PickConfig(seed=seed)).wall_s)
            path = Path(tmp) / f"run{seed}.npz"
            r = run_pick(PickConfig(seed=seed, record=str(path)))
            rec.append(r.wall_s)
            sizes.append(path.stat().st_size)
        ticks = len(r.log)
        t0 = time.perf_counter()
        lg = RunLog.load(path)
        t_load = time.perf_counter() - t0
        t0 = time.perf_counter()
        replan(lg)
        t_replan = time.perf_counter() - t0
        t0 = time.perf_counter()
        compare_runs(lg, r.log)
        t_cmp = time.perf_counter() - t0
    print(f"demo run_pick: median {statistics.median(plain):.2f} s plain, {statistics.median(rec):.2f} s recorded "
          f"(telemetry every step + 2 frames + checks + save); log {statistics.median(sizes) / 1e6:.2f} MB "
          f"for {ticks} ticks")
    print(f"run log load {t_load * 1e3:.0f} ms, replan from the recorded frame {t_replan:.2f} s, "
          f"compare_runs {t_cmp * 1e3:.0f} ms")

    from cell.pipeline.plan import perceive_object, plan_pick
    from cell.sim.cell import build_cell

    for obj in ("tapered-l", "star"):
        cfg = PickConfig(object=obj)
        cell = build_cell(cfg)
        st = perceive_object(cell.hardware, cfg)
        cell.close()
        ts = []
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            plan = plan_pick(st, cfg.params, cfg)
            ts.append(time.perf_counter() - t0)
        print(f"planning on the perceived {obj} ({st.perception.finger_contour.n} control points): plan_pick median "
              f"{statistics.median(ts):.2f} s, tolerance {plan.tolerance * 1e3:.2f} mm")

    from cell.core.config import PickConfig as PC
    from cell.fake import FakeCell
    from cell.pipeline.run import run_pipeline
    from planner import shapes

    fake = []
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        fc = FakeCell(shapes.pear(), pose=(0.55, 0.0, 0.4))
        res = run_pipeline(fc.hardware, PC(object="pear", object_pose=(0.55, 0.0, 0.4), depth_noise=0.0))
        fake.append(time.perf_counter() - t0)
    print(f"fake cell (no simulator) full pick: median {statistics.median(fake):.2f} s ({res.outcome.value}; "
          f"planning {res.timings['planning_s']:.2f} s of it)")

    from cell.core.gripper_params import HOME_Q, GripperParams
    from cell.pipeline.motion import IKSolver
    from cell.sim.gripper_model import build_robot, cached_urdf
    from cell.sim.kinematics import UrdfKinematics
    from cell.sim.robot import Kinematics

    ours = UrdfKinematics.for_gripper(GripperParams())
    pb = Kinematics(cached_urdf(build_robot(GripperParams())))
    q = np.array(HOME_Q)
    for name, k in (("numpy UrdfKinematics", ours), ("PyBullet Kinematics", pb)):
        fk = _median_timeit(lambda: k.fk(q))
        jac = _median_timeit(lambda: k.jacobian(q))
        ik = IKSolver(k, seed=0)
        rng = np.random.default_rng(0)
        poses = np.column_stack([rng.uniform(0.45, 0.65, 20), rng.uniform(-0.1, 0.1, 20), rng.uniform(0.01, 0.15, 20),
                                 rng.uniform(-math.pi, math.pi, 20)])
        t0 = time.perf_counter()
        for x, y, z, yaw in poses:
            ik.tcp_pose_to_joints(x, y, z, yaw, q_seed=HOME_Q)
        t_ik = (time.perf_counter() - t0) / len(poses)
        print(f"{name}: fk {fk * 1e6:.0f} us, jacobian {jac * 1e6:.0f} us, IKSolver tcp pose {t_ik * 1e3:.2f} ms")
    pb.close()

    from cell.bench.scenario import discover, load_scenario, run_scenario

    total = 0.0
    for f in discover(root / "scenarios"):
        t0 = time.perf_counter()
        res = run_scenario(load_scenario(f))
        dt = time.perf_counter() - t0
        total += dt
        print(f"  scenario {f.stem}: {dt:.1f} s, {res.result.outcome.value}, {'passed' if res.passed else 'FAILED'}")
    print(f"shipped scenario suite: {total:.1f} s in one process")
    return 0


if __name__ == "__main__":
    sys.exit(main())
