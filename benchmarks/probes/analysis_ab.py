#!/usr/bin/env python
"""Interleaved A/B timing of the full analysis on the corpus (each outline grown by 5 mm): rounds alternate an OLD and
a NEW source tree (separate processes, PYTHONPATH set to the tree; the order swaps every round); each process warms up
on every outline, then times each outline REPS times. Per outline the median of all its times; prints per-outline
medians and ratios new/old (JSON on stdout) and a summary line (stderr).

    python benchmarks/probes/analysis_ab.py OLD_TREE NEW_TREE GRIPPER [ROUNDS] [REPS]

OLD_TREE / NEW_TREE: repository roots (e.g. a `git archive` copy of main and this worktree).
"""
from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys
from pathlib import Path

CORPUS = Path(__file__).resolve().parents[2] / "data" / "corpus"


def one(gripper: str, reps: int) -> None:
    """Time every outline with the planner on sys.path (run by ab in a child process)."""
    import logging
    import time

    logging.disable(logging.CRITICAL)
    from planner import analyze
    from planner.analysis import prepare_contour
    from planner.contour import Contour
    from planner.io import load_contour, load_gripper
    from planner.offset import offset_contour

    g = load_gripper(CORPUS.parents[0] / "grippers" / f"{gripper}.gripper.json")
    cs = []
    for f in sorted(CORPUS.glob("*.contour.json")):
        c = offset_contour(prepare_contour(load_contour(f)), 0.005)
        analyze(Contour(c.control_points), g)        # warm (kernels loaded, caches of this process)
        cs.append((f.name.split(".")[0], c))
    out = {}
    for name, c in cs:
        ts = []
        for _ in range(reps):
            fresh = Contour(c.control_points)
            t = time.perf_counter()
            analyze(fresh, g)
            ts.append(time.perf_counter() - t)
        out[name] = ts
    print(json.dumps(out))


def ab(old: str, new: str, gripper: str, rounds: int, reps: int) -> None:
    times: dict = {"old": {}, "new": {}}
    for r in range(rounds):
        for which in (("old", "new") if r % 2 == 0 else ("new", "old")):
            tree = old if which == "old" else new
            env = dict(os.environ, OPENBLAS_NUM_THREADS="1", PYTHONPATH=tree)
            res = subprocess.run([sys.executable, __file__, "--one", gripper, str(reps)], env=env, cwd=tree,
                                 capture_output=True, text=True, check=True)
            got = json.loads(res.stdout.strip().splitlines()[-1])
            for k, v in got.items():
                times[which].setdefault(k, []).extend(v)
            med = statistics.median(statistics.median(v) for v in got.values())
            print(f"round {r} {which}: median outline {med * 1e3:.1f} ms", file=sys.stderr, flush=True)
    names = sorted(times["old"])
    mo = {k: statistics.median(times["old"][k]) for k in names}
    mn = {k: statistics.median(times["new"][k]) for k in names}
    ratio = {k: mn[k] / mo[k] for k in names}
    q = statistics.quantiles(ratio.values(), n=4)
    print(json.dumps({"old": mo, "new": mn, "ratio": ratio}))
    print(f"{gripper}: median analysis old {statistics.median(mo.values()) * 1e3:.1f} ms, new "
          f"{statistics.median(mn.values()) * 1e3:.1f} ms; median of per-outline ratios new/old "
          f"{statistics.median(ratio.values()):.3f} (quartiles {q[0]:.3f}, {q[2]:.3f}); total "
          f"{sum(mn.values()) / sum(mo.values()):.3f}", file=sys.stderr)


if __name__ == "__main__":
    if sys.argv[1] == "--one":
        one(sys.argv[2], int(sys.argv[3]))
    else:
        a = sys.argv[1:]
        ab(a[0], a[1], a[2], int(a[3]) if len(a) > 3 else 4, int(a[4]) if len(a) > 4 else 3)
