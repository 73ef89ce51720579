#!/usr/bin/env python
"""Benchmark the pick cell: the demo's wall time (run_pick with the defaults, in-process and as the
script), the physics real-time factor headless without the camera (arm + gripper + object, free
stepping, and the pick's own physics phases), and perception time per image (render, then perceive).

    python scripts/bench_cell.py [--repeats 3]
"""
from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from cell.core.camera import default_overhead_camera
from cell.core.config import TABLE_CENTRE, PickConfig
from cell.pipeline.perception import perceive
from cell.sim.objects import spawn_prism
from cell.sim.render import render
from cell.sim.robot import Robot
from cell.sim.runner import run_pick
from cell.sim.simulator import Simulator
from planner.shapes import pear


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args(argv)
    root = Path(__file__).resolve().parents[1]

    walls, rtfs = [], []
    for seed in range(args.repeats):
        res = run_pick(PickConfig(seed=seed))
        walls.append(res.wall_s)
        rtfs.append(res.timings["physics_sim_s"] / res.timings["physics_s"])
    t0 = time.perf_counter()
    subprocess.run([sys.executable, str(root / "scripts" / "run_cell.py")], check=True, capture_output=True)
    script_s = time.perf_counter() - t0
    print(f"demo run_pick (pear, equilateral): median wall {statistics.median(walls):.2f} s; "
          f"`python scripts/run_cell.py` {script_s:.2f} s (imports included)")
    print(f"pick physics phases (approach, close, lift; no camera): median real-time factor {statistics.median(rtfs):.1f}x")

    with Simulator(seed=0) as sim:
        sim.load_table()
        Robot(sim)
        spawn_prism(sim, pear(), 0.03, (TABLE_CENTRE[0], 0.0, 0.3))
        n = 2400
        t0 = time.perf_counter()
        sim.step(n)
        free_rtf = n * sim.time_step / (time.perf_counter() - t0)
    with Simulator(seed=0) as sim:  # the camera view without the arm hanging over the table
        sim.load_table()
        spawn_prism(sim, pear(), 0.03, (TABLE_CENTRE[0], 0.0, 0.3))
        sim.step(10)
        calib = default_overhead_camera(center=TABLE_CENTRE)
        t_render, t_perc = [], []
        rng = np.random.default_rng(0)
        for _ in range(5):
            t0 = time.perf_counter()
            frame = render(sim, calib, rng=rng)
            t1 = time.perf_counter()
            perceive(frame, calib, finger_radius=0.005)
            t2 = time.perf_counter()
            t_render.append(t1 - t0)
            t_perc.append(t2 - t1)
    print(f"free stepping, arm + gripper + prism, dt 1/240 s: real-time factor {free_rtf:.0f}x")
    print(f"perception per 640x480 image: render {statistics.median(t_render) * 1e3:.0f} ms, "
          f"perceive (segment, outline, fit, 5 mm offset) {statistics.median(t_perc) * 1e3:.0f} ms")
    return 0


if __name__ == "__main__":
    sys.exit(main())
