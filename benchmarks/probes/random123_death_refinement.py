"""random-123, equilateral: the reference of random123_reference.py, printing the records of every fine sweep its
refinement runs (why the death refinement "did not find the cage")."""

import logging
import sys
from pathlib import Path

import planner.bruteforce_refine as refine

sys.path.insert(0, str(Path(__file__).parent))
import random123_reference  # noqa: E402

_sweep = refine.sweep


def _logged_sweep(sub, *args, **kwargs):
    out = _sweep(sub, *args, **kwargs)
    if sub.sigma_min > 0.03:
        top = sub.sigma_min + sub.sigma_step * (sub.sigma_layers - 1)
        cells = sub.nx * sub.ny * sub.theta_steps * sub.sigma_layers
        print(f"fine sweep: sigma {sub.sigma_min * 1e3:.3f}..{top * 1e3:.3f} step {sub.sigma_step * 1e3:.3f} mm, "
              f"cells {cells:.2e}, thr {out['thr'] * 1e3:.3f} mm")
        for r in out["records"]:
            death = None if r["death_sigma"] is None else f"{r['death_sigma'] * 1e3:.3f}"
            print(f"   rec birth {r['birth_sigma'] * 1e3:.3f} death {death} vanished {r['vanished']} "
                  f"boundary {r['boundary_death']} merged {r.get('merged_with')}")
    return out


refine.sweep = _logged_sweep

if __name__ == "__main__":
    random123_reference.main(logging.WARNING)
