"""unseen-906, parallel jaw (analysis only, outside the cross-check): the stalled closing descents that leave 43 of
46 grasps uncertified. Runs the analysis with ``Descender.run`` wrapped so that every descent ending ``stalled``
or ``max-steps`` is kept, then re-runs each from its start with the path recorded and prints its end: the
touching fingers, their multipliers and kernel gaps, the last path vertices, and the sharp concave spots
(``Descender.corners``) near the feet. On 2026-12-18: two descents from the two-finger critical point at 5.833 mm
stall at 5.1295 mm (after about 2000 steps) with one finger 0.04 of the parameter from the sharp concave corner at
s = 53 (the jaw finger in one, the thumb in the other) and the other on a flat (s = 68.33), multipliers 6.92 and
6.92 (an equilibrium of two opposite pushes), the finger by the corner at exactly the penetration tolerance
(gap -1e-9 L = -1.365e-10 m): the kernel's "finger in a wedge while another sits on the penetration
tolerance" case, which its fallback test (a best step within 1e-3 L lowering sigma by less than 1e-11 L) does
not classify as a minimum here.

    PYTHONPATH=. OPENBLAS_NUM_THREADS=1 .venv/bin/python benchmarks/probes/unseen906_parallel_jaw_stall.py \
        [data/holdout/holdout-906.contour.json]
"""

import importlib.util
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
spec_ = importlib.util.spec_from_file_location("crosscheck_corpus", ROOT / "scripts" / "crosscheck_corpus.py")
cc = importlib.util.module_from_spec(spec_)
spec_.loader.exec_module(cc)

import planner.descent as dm  # noqa: E402
from planner.analysis import analyze  # noqa: E402


def main(path: str) -> None:
    stalls = []
    run = dm.Descender.run

    def kept(self, q0, *args, **kwargs):
        res = run(self, q0, *args, **kwargs)
        if res.status in ("stalled", "max-steps"):
            stalls.append((np.array(q0, float), res, self))
        return res

    dm.Descender.run = kept
    try:
        g = cc.load_gripper_named("parallel-jaw")
        c = cc.grown_contour(Path(path), 0.005)
        r = analyze(c, g)
    finally:
        dm.Descender.run = run
    print(f"{Path(path).name}, parallel jaw: {len(r.grasps)} grasps, {sum(not h.certified for h in r.grasps)} "
          f"uncertified; {len(stalls)} stalled descents; L {c.size:.5f} m")
    for q0, res, D in stalls:
        print(f"start {np.round(q0, 6)} -> {res.status} at sigma {res.sigma * 1e3:.4f} mm after {res.steps} steps; "
              f"contacts {res.contacts}, multipliers {res.multipliers}")
        P = np.asarray(run(D, q0, record=True).path, float)
        same = int(np.sum(np.all(np.abs(P - P[-1]) < 1e-12, axis=1)))
        gaps, feet = D.signed_gaps(P[-1])
        print(f"   {len(P)} path vertices, {same} of them at the end configuration {np.round(P[-1], 6)}; kernel gaps "
              f"{np.array2string(np.asarray(gaps), precision=4)} m (-1e-9 L = {-1e-9 * c.size:.4g}), feet {np.round(feet, 4)}")
        for s in np.asarray(feet, float):
            near = D.corners[np.abs(D.corners[:, 0] - s) < 0.1, 0] if len(D.corners) else []
            print(f"   foot {s:.4f}: sharp concave spots within 0.1: {np.round(near, 4)}")


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else "data/holdout/holdout-906.contour.json")
