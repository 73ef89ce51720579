"""Fingerprint of the planner's analysis over a corpus, and the comparison of two fingerprints.

Used to check that a speed change leaves the analysis' answers unchanged:

    python scripts/analysis_fingerprint.py dump out/before.json            # on the code before the change
    python scripts/analysis_fingerprint.py dump out/after.json             # on the code after it
    python scripts/analysis_fingerprint.py compare out/before.json out/after.json --tol 1e-9

``dump`` analyses every ``*.contour.json`` of ``--corpus`` (default ``data/corpus``) grown by ``--finger-radius``
(default 5 mm) with each gripper of ``--gripper`` (default equilateral and two-finger) and writes, per outline and
gripper: every critical point (kind, fingers, sigma, pose, index, equilibrium), every grasp (sigma_0, pose,
puncture, escape and death sigma, certified, family size), the merge events and the wall-clock time of the
analysis (s). ``compare`` matches the two fingerprints outline by outline and prints every difference larger than
``--tol`` (m for sigma and positions, rad x the outline's size for theta); exit 1 if any, else 0.
"""
from __future__ import annotations

import argparse
import json
import logging
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def _cp(cp) -> dict | None:
    if cp is None:
        return None
    return {"kind": cp.kind, "fingers": list(cp.fingers), "sigma": cp.sigma, "pose": list(cp.pose),
            "index": cp.index, "equilibrium": bool(cp.is_equilibrium)}


def fingerprint(report) -> dict:
    """The answers of one caging report as plain JSON (no timings)."""
    return {
        "critical_points": [_cp(c) for c in report.critical_points],
        "grasps": [{"grasp": _cp(g.grasp), "puncture": _cp(g.puncture), "escape": _cp(g.escape),
                    "death_sigma": g.death_sigma, "certified": g.certified, "family_size": g.family_size,
                    "members": len(g.members)} for g in report.grasps],
        "merges": [list(m) for m in report.merges],
    }


def dump(args) -> int:
    from planner import analyze
    from planner.analysis import prepare_contour
    from planner.io import load_contour, load_gripper
    from planner.offset import offset_contour

    out = {}
    files = sorted(Path(args.corpus).glob("*.contour.json"))
    if args.only:
        files = [f for f in files if f.name.split(".")[0] in args.only]
    for gname in args.gripper:
        gripper = load_gripper(ROOT / "data" / "grippers" / f"{gname}.gripper.json")
        for f in files:
            name = f.name.split(".")[0]
            c = prepare_contour(load_contour(f))
            if args.finger_radius > 0:
                c = offset_contour(c, args.finger_radius)
            t = time.perf_counter()
            try:
                rep = analyze(c, gripper)
                entry = fingerprint(rep)
            except Exception as exc:  # noqa: BLE001 - recorded, compared like an answer
                entry = {"error": f"{type(exc).__name__}: {exc}"}
            entry["time_s"] = time.perf_counter() - t
            out[f"{gname}/{name}"] = entry
            print(f"{gname}/{name}: {entry['time_s']:.3f} s", file=sys.stderr)
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(out, indent=1))
    return 0


def _diff(a, b, path: str, tol: float, out: list) -> None:
    if isinstance(a, dict) and isinstance(b, dict):
        for k in sorted(set(a) | set(b)):
            if k == "time_s":
                continue
            if k not in a or k not in b:
                out.append(f"{path}.{k}: only in {'after' if k in b else 'before'}")
                continue
            _diff(a[k], b[k], f"{path}.{k}", tol, out)
    elif isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            out.append(f"{path}: length {len(a)} -> {len(b)}")
            return
        for i, (x, y) in enumerate(zip(a, b)):
            _diff(x, y, f"{path}[{i}]", tol, out)
    elif isinstance(a, float) or isinstance(b, float):
        if a is None or b is None or abs(a - b) > tol:
            out.append(f"{path}: {a!r} -> {b!r}")
    elif a != b:
        out.append(f"{path}: {a!r} -> {b!r}")


def compare(args) -> int:
    a = json.loads(Path(args.before).read_text())
    b = json.loads(Path(args.after).read_text())
    diffs: list[str] = []
    for key in sorted(set(a) | set(b)):
        if key not in a or key not in b:
            diffs.append(f"{key}: only in {'after' if key in b else 'before'}")
            continue
        _diff(a[key], b[key], key, args.tol, diffs)
    for d in diffs:
        print(d)
    ta = sorted(v["time_s"] for v in a.values())
    tb = sorted(v["time_s"] for v in b.values())
    print(f"{len(set(a) & set(b))} analyses compared, {len(diffs)} difference(s) above {args.tol:g}; "
          f"median time {ta[len(ta) // 2]:.3f} s -> {tb[len(tb) // 2]:.3f} s, "
          f"total {sum(ta):.1f} s -> {sum(tb):.1f} s")
    return 1 if diffs else 0


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = p.add_subparsers(dest="cmd", required=True)
    d = sub.add_parser("dump", help="analyse the corpus and write the fingerprint (JSON)")
    d.add_argument("out")
    d.add_argument("--corpus", default=str(ROOT / "data" / "corpus"))
    d.add_argument("--gripper", nargs="+", default=["equilateral", "two-finger"])
    d.add_argument("--finger-radius", type=float, default=0.005, help="m (default 0.005)")
    d.add_argument("--only", nargs="+", help="outline names (default: all)")
    c = sub.add_parser("compare", help="compare two fingerprints")
    c.add_argument("before")
    c.add_argument("after")
    c.add_argument("--tol", type=float, default=0.0, help="largest accepted difference of a float (default 0)")
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.ERROR)
    return dump(args) if args.cmd == "dump" else compare(args)


if __name__ == "__main__":
    raise SystemExit(main())
