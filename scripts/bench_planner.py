#!/usr/bin/env python
"""Benchmark the caging analysis: median wall time per stage for 12/24/48-span contours, and the brute-force
grid check of the same shape timed beside it (ratio). Single process; run on an otherwise idle machine.

    python scripts/bench_planner.py [--repeats 7] [--shape pear] [--gripper equilateral] [--json out.json]
"""
from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

from planner import analyze
from planner.io import load_gripper
from planner.shapes import SHAPES

DATA = Path(__file__).resolve().parents[1] / "data" / "grippers"
GRIPPERS = sorted(f.name.split(".")[0] for f in DATA.glob("*.gripper.json"))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--shape", default="pear", choices=[k for k in SHAPES if k not in ("circle", "square", "rounded-l")])
    ap.add_argument("--gripper", default="equilateral", choices=GRIPPERS)
    ap.add_argument("--spans", type=int, nargs="+", default=[12, 24, 48])
    ap.add_argument("--no-bruteforce", action="store_true")
    ap.add_argument("--json", help="write the medians to this file")
    args = ap.parse_args(argv)
    gripper = load_gripper(DATA / f"{args.gripper}.gripper.json")
    results = {}
    for n in args.spans:
        contour = SHAPES[args.shape](n)
        analyze(contour, gripper)  # warm-up (imports, caches)
        runs = [analyze(contour, gripper).timings_s for _ in range(args.repeats)]
        med = {k: statistics.median(r[k] for r in runs) for k in runs[0]}
        results[n] = med
        print(f"{args.shape} {n:3d} spans, {args.gripper}: total {med['total'] * 1e3:7.1f} ms  ("
              + ", ".join(f"{k} {v * 1e3:.1f}" for k, v in med.items() if k != "total") + ")")
    if not args.no_bruteforce and 24 in args.spans:
        from planner.bruteforce import GridSpec, brute_force_cages
        contour = SHAPES[args.shape](24)
        spec = GridSpec.auto(contour, gripper)
        t0 = time.perf_counter()
        brute_force_cages(contour, gripper, spec)
        tb = time.perf_counter() - t0
        ratio = tb / results[24]["total"]
        results["bruteforce_24_s"] = tb
        results["bruteforce_ratio"] = ratio
        print(f"brute-force grid check, 24 spans: {tb:.2f} s ({ratio:.0f}x the analytic planner)")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(results, f, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
