#!/usr/bin/env python
"""holdout2-368 (random_urdfs/368), two-finger, grasp 0 (sigma_0 16.7446 mm): an explicit escape path.

    .venv/bin/python benchmarks/probes/holdout2_368_escape_path.py

Per pose along -y from the grasp pose (x and theta fixed, 1 um apart), the smallest free opening (bisection on the
exact signed distance); then the path grasp pose -> opened to U = 16.8097 mm -> slid 7 mm in -y at U -> closed to 0,
re-checked with the cross-check's exact test (`_segment_worst_gaps`: no finger moves more than CERT_STEP between
samples). Its worst gap is 0, so the grasp escapes at or below 16.81 mm; the report said 62.88 mm before the
twin-critical-point fix (tests/planner/test_twin_critical_points.py). Metres, object frame.
"""
from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))
_spec = importlib.util.spec_from_file_location("crosscheck_corpus", ROOT / "scripts" / "crosscheck_corpus.py")
cc = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(cc)

X0, Y0, TH0 = -0.00039615439444913407, -0.04880761089224064, 3.1275339102627386   # grasp 0's pose
S0 = 0.01674461499320961                                                            # its sigma_0


def main() -> None:
    c = cc.grown_contour(ROOT / "data" / "holdout2" / "holdout2-368.contour.json", 0.005)
    gr = cc.load_gripper_named("two-finger")

    def gaps(Q: np.ndarray) -> np.ndarray:
        """Exact signed distances (n, 2) of the fingers at configurations Q (n, 4)."""
        F = np.stack([gr.fingers(q[:3], q[3]) for q in Q])
        return c.signed_distance(F.reshape(-1, 2))[0].reshape(len(Q), -1)

    ys = Y0 - np.linspace(0, 7e-3, 7001)
    lo, hi = np.zeros(len(ys)), np.full(len(ys), 0.03)
    for _ in range(40):             # per pose: the smallest free opening in [0, 30 mm]
        mid = 0.5 * (lo + hi)
        free = (gaps(np.c_[np.full(len(ys), X0), ys, np.full(len(ys), TH0), mid]) >= 0).all(axis=1)
        hi, lo = np.where(free, mid, hi), np.where(free, lo, mid)
    k = int(np.argmax(hi))
    print(f"smallest free opening along the slide: max {hi.max() * 1e3:.4f} mm at dy {(ys[k] - Y0) * 1e3:.3f} mm; "
          f"at the grasp {hi[0] * 1e3:.4f} mm; at the end {hi[-1] * 1e3:.4f} mm")
    print("  every 0.25 mm of dy (mm):", np.round(hi[::250] * 1e3, 4).tolist())
    U = 0.0168097
    P = np.array([[X0, Y0, TH0, S0], [X0, Y0, TH0, U]] + [[X0, y, TH0, U] for y in Y0 - np.linspace(0, 7e-3, 141)[1:]]
                 + [[X0, Y0 - 7e-3, TH0, 0.0]])
    w = cc._segment_worst_gaps(c, gr, P)
    print(f"path of {len(P)} vertices (CERT_STEP {cc.CERT_STEP} m): worst exact gap {w.min():.3e} m "
          f"(segment {int(np.argmin(w))}), largest opening {P[:, 3].max() * 1e3:.4f} mm")
    checked, worst = cc._checked_path(c, gr, P)
    print("the cross-check's _checked_path:", "passes" if checked is not None else "fails", f"(worst gap {worst:.3e} m)")


if __name__ == "__main__":
    main()
