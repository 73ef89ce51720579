#!/usr/bin/env python
"""Benchmark the caging target: median wall time of plan_target (target + tolerance region) and of
10,000 displacement predictions, for a 24-span contour.

    python scripts/bench_target.py [--repeats 5] [--shape pear] [--gripper equilateral]
"""
from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np

from planner import analyze
from planner.io import load_gripper
from planner.shapes import SHAPES
from planner.target import plan_target, predict

DATA = Path(__file__).resolve().parents[1] / "data" / "grippers"
GRIPPERS = sorted(f.name.split(".")[0] for f in DATA.glob("*.gripper.json"))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--shape", default="pear", choices=sorted(SHAPES))
    ap.add_argument("--gripper", default="equilateral", choices=GRIPPERS)
    args = ap.parse_args(argv)
    report = analyze(SHAPES[args.shape](), load_gripper(DATA / f"{args.gripper}.gripper.json"))
    plan_target(report, 0)  # warm-up
    t_plan = []
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        plan = plan_target(report, 0)
        t_plan.append(time.perf_counter() - t0)
    D = np.random.default_rng(0).normal(scale=[0.003, 0.003, 0.05], size=(10_000, 3))
    t_pred = []
    for _ in range(max(args.repeats, 5)):
        t0 = time.perf_counter()
        predict(plan, D)
        t_pred.append(time.perf_counter() - t0)
    print(f"{args.shape} ({report.contour.n} spans), {args.gripper}: plan_target median "
          f"{statistics.median(t_plan) * 1e3:.0f} ms (target <= 1000 ms); 10,000 predictions median "
          f"{statistics.median(t_pred) * 1e3:.1f} ms (target <= 200 ms); tolerance {plan.tolerance * 1e3:.2f} mm")
    return 0


if __name__ == "__main__":
    sys.exit(main())
