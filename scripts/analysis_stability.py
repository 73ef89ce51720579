"""Stability of the planner's analysis under a tiny perturbation of the outline's control points.

    python scripts/analysis_stability.py out/stability.json --gripper equilateral two-finger parallel-jaw
    python scripts/analysis_stability.py out/stability_r0.json --gripper equilateral two-finger --finger-radius 0

Every ``*.contour.json`` of ``--corpus`` is analysed as it is and with its control points moved by a seeded
uniform noise of ``--amplitude`` (default 1e-12 m, per coordinate) for each seed of ``--seeds``, before it is
grown by ``--finger-radius``. The fingerprints (scripts/analysis_fingerprint.py) of each perturbed analysis are
compared with the unperturbed one to ``--tol`` (default 1e-9 m) after matching grasps and critical points
one to one (nearest within the tolerance: the list order of mirror twins whose sigma agree to 1e-12 m is not
an answer), with the merge events' grasp indices renumbered accordingly. An analysis is unstable when some
seed differs in its grasps, punctures, escapes, deaths or merges (theta as L theta); critical points that
moved by more than the tolerance (near-degenerate ones move by ~1e-8 m) are counted apart. Prints one line
per unstable analysis and the counts; writes the details as JSON.
"""
from __future__ import annotations

import argparse
import json
import logging
import time
from pathlib import Path

import numpy as np


def _load_fingerprint_module():
    """scripts/analysis_fingerprint.py beside this file (the scripts are not a package)."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("analysis_fingerprint",
                                                  Path(__file__).resolve().parent / "analysis_fingerprint.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


_fp = _load_fingerprint_module()
_diff, fingerprint = _fp._diff, _fp.fingerprint

ROOT = Path(__file__).resolve().parent.parent


def _key(cp: dict | None) -> np.ndarray | None:
    if cp is None:
        return None
    return np.r_[cp["pose"], cp["sigma"]]


def _match(a: list, b: list, key, same) -> list[int] | None:
    """Permutation p with b[p[i]] matching a[i] (nearest key among those ``same`` allows), or None."""
    if len(a) != len(b):
        return None
    ka = [key(x) for x in a]
    kb = [key(x) for x in b]
    free = set(range(len(b)))
    perm = []
    for i, x in enumerate(a):
        best, bd = None, np.inf
        for j in free:
            if not same(x, b[j]):
                continue
            d = float(np.max(np.abs(ka[i] - kb[j]))) if ka[i] is not None and kb[j] is not None else 0.0
            if d < bd:
                best, bd = j, d
        if best is None:
            return None
        perm.append(best)
        free.discard(best)
    return perm


def canonical_pair(a: dict, b: dict) -> tuple[dict, dict]:
    """b reordered to a's grasp and critical-point order (nearest match), merges renumbered and sorted."""
    if "error" in a or "error" in b:
        return a, b
    b = dict(b)

    def same_cp(x, y):
        return x["kind"] == y["kind"] and x["fingers"] == y["fingers"]

    pc = _match(a["critical_points"], b["critical_points"], _key, same_cp)
    if pc is not None:
        b["critical_points"] = [b["critical_points"][j] for j in pc]
    pg = _match(a["grasps"], b["grasps"], lambda g: _key(g["grasp"]), lambda x, y: same_cp(x["grasp"], y["grasp"]))
    if pg is not None:
        inv = {j: i for i, j in enumerate(pg)}
        b["grasps"] = [b["grasps"][j] for j in pg]
        def ren(x):
            return inv.get(x, x) if isinstance(x, int) and x >= 0 else x

        b["merges"] = [[m[0], ren(m[1]), ren(m[2])] for m in b["merges"]]

    def norm(ms):
        pairs = ([m[0], *sorted((m[1], m[2]), key=str)] for m in ms)
        return sorted(pairs, key=lambda m: (round(m[0], 9), str(m[1]), str(m[2])))

    a = dict(a)
    a["merges"], b["merges"] = norm(a["merges"]), norm(b["merges"])
    return a, b


def scaled(fp, L: float):
    """A copy of fingerprint ``fp`` with every pose's theta multiplied by L (rad -> m, the metric's scale)."""
    if isinstance(fp, dict):
        out = {k: scaled(v, L) for k, v in fp.items()}
        if "pose" in fp and isinstance(fp["pose"], list) and len(fp["pose"]) == 3:
            out["pose"] = [fp["pose"][0], fp["pose"][1], fp["pose"][2] * L]
        return out
    if isinstance(fp, list):
        return [scaled(v, L) for v in fp]
    return fp


def perturbed(contour, amplitude: float, seed: int):
    from planner.contour import Contour
    P = np.asarray(contour.control_points, float)
    rng = np.random.default_rng(seed)
    return Contour(P + rng.uniform(-amplitude, amplitude, size=P.shape))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("out", help="JSON file of the details")
    p.add_argument("--corpus", default=str(ROOT / "data" / "corpus"))
    p.add_argument("--gripper", nargs="+", default=["equilateral", "two-finger", "parallel-jaw"])
    p.add_argument("--finger-radius", type=float, default=0.005, help="m (default 0.005)")
    p.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    p.add_argument("--amplitude", type=float, default=1e-12, help="m (default 1e-12)")
    p.add_argument("--tol", type=float, default=1e-9)
    p.add_argument("--only", nargs="+", help="outline names (default: all)")
    p.add_argument("--fingerprint", help="also write the unperturbed fingerprint here (analysis_fingerprint.py's)")
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.ERROR)

    from planner import analyze
    from planner.analysis import prepare_contour
    from planner.io import load_contour, load_gripper
    from planner.offset import offset_contour

    files = sorted(Path(args.corpus).glob("*.contour.json"))
    if args.only:
        files = [f for f in files if f.name.split(".")[0] in args.only]
    out: dict = {}
    base: dict = {}
    structural = 0
    unstable = 0
    n_moved = 0
    total = 0
    t_all = time.perf_counter()
    for gname in args.gripper:
        gripper = load_gripper(ROOT / "data" / "grippers" / f"{gname}.gripper.json")
        for f in files:
            name = f.name.split(".")[0]
            raw = load_contour(f)
            fps = []
            for seed in [None, *args.seeds]:
                c = raw if seed is None else perturbed(raw, args.amplitude, seed)
                c = prepare_contour(c)
                if args.finger_radius > 0:
                    c = offset_contour(c, args.finger_radius)
                t = time.perf_counter()
                try:
                    fp = fingerprint(analyze(c, gripper))
                    if seed is None:
                        base[f"{gname}/{name}"] = {**fp, "time_s": time.perf_counter() - t}
                    fps.append(scaled(fp, c.size))
                except Exception as exc:  # noqa: BLE001 - recorded, compared like an answer
                    fps.append({"error": f"{type(exc).__name__}: {exc}"})
            per_seed: dict = {}
            moved: dict = {}
            for seed, fp in zip(args.seeds, fps[1:]):
                a, b = canonical_pair(fps[0], fp)
                diffs: list[str] = []
                _diff({k: v for k, v in a.items() if k != "critical_points"},
                      {k: v for k, v in b.items() if k != "critical_points"}, "", args.tol, diffs)
                if diffs:
                    per_seed[str(seed)] = diffs
                cdiffs: list[str] = []
                _diff(a.get("critical_points"), b.get("critical_points"), "critical_points", args.tol, cdiffs)
                if cdiffs:
                    moved[str(seed)] = cdiffs
            total += 1
            key = f"{gname}/{name}"
            # structural: anything beyond positions (a pose moved by more than tol while every sigma, kind, count,
            # family size and merge pair stayed): another grasp count, puncture, escape, death, fold or merge
            struct = {sd: [x for x in d if ".pose[" not in x] for sd, d in per_seed.items()}
            struct = {sd: d for sd, d in struct.items() if d}
            if struct:
                structural += 1
            if per_seed:
                unstable += 1
                n = {s: len(d) for s, d in per_seed.items()}
                first = next(iter(struct.values()))[0] if struct else next(iter(per_seed.values()))[0]
                print(f"UNSTABLE{' (structural)' if struct else ' (positions)'} {key}: differences per seed {n}; "
                      f"first: {first}")
            if moved:
                n_moved += 1
            out[key] = {"unstable_seeds": sorted(per_seed), "diffs": per_seed, "critical_point_diffs": moved}
    print(f"{unstable} of {total} analyses unstable ({structural} structurally: not only positions) under "
          f"{args.amplitude:g} m perturbations (seeds {args.seeds}, tol {args.tol:g}, radius {args.finger_radius:g} m; "
          f"grasps, punctures, escapes, deaths, merges); critical points moved by more than the tolerance in "
          f"{n_moved}; {time.perf_counter() - t_all:.0f} s")
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    if args.fingerprint:
        Path(args.fingerprint).write_text(json.dumps(base, indent=1))
    Path(args.out).write_text(json.dumps({"unstable": unstable, "structural": structural, "moved": n_moved,
                                          "total": total, "args": vars(args), "analyses": out}, indent=1))
    return 1 if unstable else 0


if __name__ == "__main__":
    raise SystemExit(main())
