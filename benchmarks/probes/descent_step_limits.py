#!/usr/bin/env python
# ruff: noqa: E501  (EDITS holds verbatim lines of planner/_descent_kernel.py, which must match it exactly)
"""Closing descents of the corpus analyses, instrumented: which limit capped each step, why steps were rejected, how
many SOC corrections an accepted step took, how many constraint queries a step made, and the steps per descent.

    python benchmarks/probes/descent_step_limits.py GRIPPER [OUTLINE ...]  [--json OUT.json]

The counting kernel is made from planner/_descent_kernel.py's own descend_kernel source by textual insertions (each
checked to match once, so a changed kernel fails loudly instead of counting something else); it takes the same
branches, so every analysis is the uninstrumented one. Outlines: data/corpus/*.contour.json grown by 5 mm.
"""
from __future__ import annotations

import argparse
import inspect
import json
import logging
import sys
from pathlib import Path

import numpy as np
from numba import njit

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

import planner._descent_kernel as K  # noqa: E402

# counter slots of st (int64)
SLOTS = {0: "descents", 1: "steps (loop iterations)", 2: "accepted", 3: "rejected",
         4: "accepted, step set by the QP's trust radius tau (no cap)", 5: "accepted, capped by h",
         6: "accepted, capped by the concave chord limit", 7: "rejected, step uncapped", 8: "rejected, capped by h",
         9: "rejected, capped by the chord limit", 15: "constraint queries at trial/SOC points",
         16: "constraint queries at midpoints", 17: "constraint queries at q (new window)", 18: "rows reused at q",
         19: "rows shrunk at q (after a rejection)", 20: "accepted after 0 SOC corrections", 21: "... 1 correction",
         22: "... 2 corrections", 23: "... 3 corrections",
         24: "rejected with the SOC exhausted although contracting (|gap_k| < 0.3 |gap_k-1| once)",
         26: "accepted right after a rejection", 27: "rejected right after a rejection",
         31: "rejected: SOC exhausted (4 queries, still inside)", 32: "rejected: correction bound on sigma <= 0",
         33: "rejected: SOC QP infeasible", 34: "rejected: correction moves a finger more than the step",
         35: "rejected: midpoint inside by more than 2 seg_tol"}

EDITS = [
    ("def descend_kernel(q0, A, B, C, spans, corners, table, sig0, dsig, L, grasps, period, sigma_out,\n"
     "                   max_steps, record):",
     "def descend_kernel_stats(q0, A, B, C, spans, corners, table, sig0, dsig, L, grasps, period, sigma_out,\n"
     "                   max_steps, record, st):"),
    ("        if reuse:\n            m = m2", "        prev_rej = shrink\n        if reuse:\n            st[18] += 1\n            m = m2"),
    ("        elif shrink:\n            fingers_at", "        elif shrink:\n            st[19] += 1\n            fingers_at"),
    ("        else:\n            m = _constraints(q, A, B, C, spans, corners, table, sig0, dsig, 2.0 * h + active_tol,",
     "        else:\n            st[17] += 1\n            m = _constraints(q, A, B, C, spans, corners, table, sig0, dsig, 2.0 * h + active_tol,"),
    ("        scale = 1.0\n        if fmax > h:\n            scale = h / fmax",
     "        scale = 1.0\n        cap = 0\n        if fmax > h:\n            scale = h / fmax\n            cap = 1"),
    ("                    if vf * scale > lim:\n                        scale = lim / vf",
     "                    if vf * scale > lim:\n                        scale = lim / vf\n                        cap = 2"),
    ("        for soc in range(4):\n            m2 = _constraints(",
     "        why = 0\n        w_prev = 0.0\n        contr = 0\n        nsoc = 0\n        for soc in range(4):\n"
     "            nsoc = soc\n            st[15] += 1\n            m2 = _constraints("),
    ("            if worst >= -pen_tol and qt[3] < q[3]:\n",
     "            if soc > 0 and w_prev < 0.0 and worst < 0.0 and worst > 0.3 * w_prev:\n                contr = 1\n"
     "            w_prev = worst\n            if worst >= -pen_tol and qt[3] < q[3]:\n                st[16] += 1\n"),
    ("                if mid_ok:\n                    accepted = True\n                break\n            if soc == 3:\n                break",
     "                if mid_ok:\n                    accepted = True\n                else:\n                    why = 5\n                break\n"
     "            if soc == 3:\n                why = 1\n                if contr:\n                    st[24] += 1\n                break"),
    ("            if d2[m2] <= 0.0:\n                break\n            if not _qp(G2, d2, m2 + 1, zero, Minv, 1.0, dq2, mu2, qsc):\n                break",
     "            if d2[m2] <= 0.0:\n                why = 2\n                break\n"
     "            if not _qp(G2, d2, m2 + 1, zero, Minv, 1.0, dq2, mu2, qsc):\n                why = 3\n                break"),
    ("            if cmax > max(hstep, scale * fmax):\n                break",
     "            if cmax > max(hstep, scale * fmax):\n                why = 4\n                break"),
    ("        if accepted:\n            for v in range(4):\n                q[v] = qt[v]",
     "        if accepted:\n            st[2] += 1\n            st[4 + cap] += 1\n            st[20 + nsoc] += 1\n"
     "            if prev_rej:\n                st[26] += 1\n            for v in range(4):\n                q[v] = qt[v]"),
    ("        else:\n            h *= 0.5\n            tau *= 0.5\n            shrink = True",
     "        else:\n            st[3] += 1\n            st[7 + cap] += 1\n            st[30 + why] += 1\n"
     "            if prev_rej:\n                st[27] += 1\n            h *= 0.5\n            tau *= 0.5\n            shrink = True"),
    ("    # final state\n    m = _constraints", "    st[1] += steps\n    st[0] += 1\n    # final state\n    m = _constraints"),
]


def counting_kernel():
    src = inspect.getsource(K.descend_kernel.py_func)
    src = src[src.index("def descend_kernel("):]          # without the decorator (compiled here, uncached)
    for a, b in EDITS:
        if src.count(a) != 1:
            raise SystemExit(f"the kernel changed: {a[:60]!r}... found {src.count(a)} times")
        src = src.replace(a, b)
    ns = dict(vars(K))
    exec(compile(src, "<descend_kernel_stats>", "exec"), ns)
    return njit(error_model="numpy")(ns["descend_kernel_stats"])


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("gripper")
    p.add_argument("outlines", nargs="*")
    p.add_argument("--json")
    args = p.parse_args()
    logging.disable(logging.CRITICAL)
    from planner import analyze
    from planner.analysis import prepare_contour
    from planner.io import load_contour, load_gripper
    from planner.offset import offset_contour

    kern = counting_kernel()
    st = np.zeros(64, np.int64)
    per: list = []
    cur = [None]

    def counted(*a):
        out = kern(*a, st)
        per.append((cur[0], int(out[2]), int(out[0])))
        return out

    K.descend_kernel = counted          # planner.descent calls it through the module
    g = load_gripper(ROOT / "data" / "grippers" / f"{args.gripper}.gripper.json")
    for f in sorted((ROOT / "data" / "corpus").glob("*.contour.json")):
        name = f.name.split(".")[0]
        if args.outlines and name not in args.outlines:
            continue
        cur[0] = name
        analyze(offset_contour(prepare_contour(load_contour(f)), 0.005), g)
    for k, label in SLOTS.items():
        print(f"{label:90s} {st[k]:>9d}")
    steps = np.array([s for _, s, _ in per])
    edges = [0, 10, 30, 100, 300, 1000, 3000, 10000, 10 ** 9]
    print("steps per descent: bin, descents, their steps")
    for lo, hi in zip(edges[:-1], edges[1:]):
        m = (steps >= lo) & (steps < hi)
        print(f"  [{lo}, {hi}) {int(m.sum()):6d} {int(steps[m].sum()):8d}")
    print("longest:", sorted(per, key=lambda r: -r[1])[:10])
    if args.json:
        Path(args.json).write_text(json.dumps({"st": st.tolist(), "per_descent": per}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
