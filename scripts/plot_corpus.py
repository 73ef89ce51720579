"""Draw every outline of the corpus (data/corpus/*.contour.json) in one grid PNG.

    .venv/bin/python scripts/plot_corpus.py --out corpus.png
    .venv/bin/python scripts/plot_corpus.py --out corpus.png --raw /tmp/raw.npz   # + the raw points (grey)
    .venv/bin/python scripts/plot_corpus.py --out grown.png --finger-radius 0.005 # + the 5 mm offset (red)

Each panel: the fitted B-spline (blue), its control points (dots), the name, the number of control
points and the fit error from MANIFEST.json; all panels at the same scale (a 10 mm bar).
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]

from planner.io import load_contour  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--corpus", type=Path, default=ROOT / "data" / "corpus")
    ap.add_argument("--out", type=Path, default=Path("corpus.png"))
    ap.add_argument("--raw", type=Path, help="npz of raw points per name (scripts/make_corpus.py --raw)")
    ap.add_argument("--finger-radius", type=float, default=0.0, help="also draw the offset by this radius (m)")
    ap.add_argument("--cols", type=int, default=8)
    args = ap.parse_args(argv)
    man = json.loads((args.corpus / "MANIFEST.json").read_text())["outlines"]
    raw = dict(np.load(args.raw)) if args.raw else {}
    rows = (len(man) + args.cols - 1) // args.cols
    fig, axes = plt.subplots(rows, args.cols, figsize=(2.4 * args.cols, 2.5 * rows), squeeze=False)
    half = 0.5 * max(max(e["size_m"]) for e in man) * 1.15
    if args.finger_radius:
        half += args.finger_radius
    for ax in axes.ravel():
        ax.set_axis_off()
    for ax, e in zip(axes.ravel(), man):
        c = load_contour(args.corpus / e["file"])
        if e["name"] in raw:
            X = raw[e["name"]]
            ax.plot(*np.vstack([X, X[:1]]).T, color="0.6", lw=2.0)
        _, p = c.sample(32)
        ax.plot(*np.vstack([p, p[:1]]).T, color="tab:blue", lw=0.9)
        ax.plot(*c.control_points.T, ".", color="tab:orange", ms=2)
        if args.finger_radius:
            from planner.offset import offset_contour
            try:
                o = offset_contour(c, args.finger_radius)
                _, q = o.sample(32)
                ax.plot(*np.vstack([q, q[:1]]).T, color="tab:red", lw=0.7)
            except ValueError as exc:
                ax.text(0, 0, f"offset failed:\n{exc}"[:80], fontsize=5, color="red", ha="center")
        ax.plot([-half * 0.9, -half * 0.9 + 0.01], [-half * 0.92] * 2, "k-", lw=1.5)
        ax.set_xlim(-half, half)
        ax.set_ylim(-half, half)
        ax.set_aspect("equal")
        ax.set_title(f"{e['name']} n={e['control_points']} {e['fit_max_error_m'] * 1e3:.2f}mm", fontsize=7)
    fig.tight_layout()
    fig.savefig(args.out, dpi=110)
    print(f"wrote {args.out} ({len(man)} outlines)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
