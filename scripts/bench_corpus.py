#!/usr/bin/env python
"""Benchmark the caging planner on the corpus of real outlines: per outline (grown by the finger radius) the
spans, grasps, certified grasps, persistent grasps, median analysis time, the target time of the most
persistent grasp, and (``--bruteforce``) the brute-force reference's time at its default grid and the ratio.
Single process; run on an otherwise idle machine (``OPENBLAS_NUM_THREADS=1``).

    python scripts/bench_corpus.py [data/corpus] [--gripper equilateral two-finger] [--repeats 3]
                                   [--finger-radius 0.005] [--bruteforce] [--json out.json] [--markdown out.md]

Also checks, on every outline, the invariants a user relies on: every grasp certified or marked, no escape
above the physical caging bound; the exit status is 1 when one fails.
"""
from __future__ import annotations

import argparse
import json
import logging
import statistics
import sys
import time
from pathlib import Path

from tqdm import tqdm

from planner import analyze
from planner.analysis import prepare_contour
from planner.contour import Contour
from planner.io import load_contour, load_gripper
from planner.offset import offset_contour
from planner.target import DEFAULT_MIN_PERSISTENCE, TargetError, plan_target

ROOT = Path(__file__).resolve().parents[1]
GRIPPERS = ROOT / "data" / "grippers"


def outline_errors(corpus: Path) -> dict[str, float]:
    """Each outline's own error (m): the max distance of its B-spline from the object's sampled outline, as
    the corpus MANIFEST.json records it (``fit_max_error_m``); an outline without one (no manifest, or a manifest
    without the field, e.g. data/holdout's) is taken as exact."""
    man = corpus / "MANIFEST.json"
    if not man.is_file():
        return {}
    return {o["file"]: float(o["fit_max_error_m"]) for o in json.loads(man.read_text()).get("outlines", [])
            if "file" in o and "fit_max_error_m" in o}


def bench_one(path: Path, gripper, rho: float, repeats: int, bruteforce: bool, input_error: float = 0.0) -> dict:
    contour = prepare_contour(load_contour(path))
    offset_s = 0.0
    if rho > 0:
        t0 = time.perf_counter()
        contour = offset_contour(contour, rho, input_error=input_error)
        offset_s = time.perf_counter() - t0
    analyze(Contour(contour.control_points), gripper)   # warm: the kernels' load, reported apart by analyze
    runs = []
    for _ in range(repeats):
        fresh = Contour(contour.control_points)          # a new object: its cached geometry is computed and timed
        t0 = time.perf_counter()
        report = analyze(fresh, gripper)
        runs.append(time.perf_counter() - t0)
    ranked = report.ranked(DEFAULT_MIN_PERSISTENCE)
    row = {"outline": path.name.replace(".contour.json", ""), "spans": contour.n, "grasps": len(report.grasps),
           "certified": sum(g.certified for g in report.grasps), "persistent": len(ranked),
           "analysis_s": statistics.median(runs), "offset_s": offset_s, "input_error_m": input_error,
           "stages_s": report.timings_s,
           "bound_m": report.caging_bound, "violations": []}
    for k, g in enumerate(report.grasps):
        if g.certified and g.escape is not None and g.escape.sigma > report.caging_bound + 1e-7 * contour.size:
            row["violations"].append(f"grasp {k}: escape {g.escape.sigma:.6f} m above the bound")
        if g.certified and g.escape is None and gripper.sigma_max > report.caging_bound:
            row["violations"].append(f"grasp {k}: certified without an escape below the bound")
    row["target_s"] = None
    row["target_error"] = None
    if ranked:
        t0 = time.perf_counter()
        try:
            plan = plan_target(report, ranked[0])
            row["target_s"] = time.perf_counter() - t0
            row["tolerance_mm"] = plan.tolerance * 1e3
        except TargetError as exc:
            row["target_error"] = str(exc)
    if bruteforce:
        from planner.bruteforce import brute_force_cages
        t0 = time.perf_counter()
        brute_force_cages(contour, gripper)
        row["bruteforce_s"] = time.perf_counter() - t0
        row["ratio"] = row["bruteforce_s"] / row["analysis_s"]
    return row


def markdown(rows: list[dict], gripper_name: str) -> str:
    head = ("| outline | spans | grasps | certified | persistent | offset ms | analysis ms | target ms | brute force s "
            "| ratio |\n|---|---|---|---|---|---|---|---|---|---|\n")
    lines = []
    for r in rows:
        t = f"{r['target_s'] * 1e3:.0f}" if r.get("target_s") is not None else "-"
        bf = f"{r['bruteforce_s']:.1f}" if "bruteforce_s" in r else "-"
        ra = f"{r['ratio']:.0f}x" if "ratio" in r else "-"
        lines.append(f"| {r['outline']} | {r['spans']} | {r['grasps']} | {r['certified']} | {r['persistent']} | "
                     f"{r.get('offset_s', 0.0) * 1e3:.0f} | {r['analysis_s'] * 1e3:.0f} | {t} | {bf} | {ra} |")
    a = [r["analysis_s"] for r in rows]
    t = [r["target_s"] for r in rows if r.get("target_s") is not None]
    summ = (f"\n{gripper_name}: {len(rows)} outlines; analysis median {statistics.median(a) * 1e3:.0f} ms, "
            f"max {max(a) * 1e3:.0f} ms; target median {statistics.median(t) * 1e3:.0f} ms, max {max(t) * 1e3:.0f} ms"
            if t else "")
    rr = [r["ratio"] for r in rows if "ratio" in r]
    if rr:
        summ += f"; brute force / analysis: median {statistics.median(rr):.0f}x, min {min(rr):.0f}x"
    return head + "\n".join(lines) + summ + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("corpus", nargs="?", default=str(ROOT / "data" / "corpus"), help="folder of *.contour.json")
    ap.add_argument("--gripper", nargs="+", default=["equilateral", "two-finger"])
    ap.add_argument("--finger-radius", type=float, default=0.005, help="m (default 0.005)")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--outline-error", choices=("manifest", "zero"), default="manifest",
                    help="how well each outline is known, which sets the finger-radius offset's tolerance to "
                         "max(0.1 mm, half of it): 'manifest' (each outline's fit error recorded in the corpus "
                         "MANIFEST.json, default) or 'zero' (the file is exact: 0.1 mm)")
    ap.add_argument("--bruteforce", action="store_true", help="also time planner.bruteforce at its default grid")
    ap.add_argument("--limit", type=int, default=None, help="only the first N outlines")
    ap.add_argument("--json", help="write every row to this file")
    ap.add_argument("--markdown", help="write the tables to this file")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.ERROR)
    files = sorted(Path(args.corpus).glob("*.contour.json"))[: args.limit]
    if not files:
        print(f"error: no *.contour.json in {args.corpus}", file=sys.stderr)
        return 2
    out, md, bad = {}, [], 0
    for name in args.gripper:
        gripper = load_gripper(GRIPPERS / f"{name}.gripper.json")
        rows = []
        errors = outline_errors(Path(args.corpus)) if args.outline_error == "manifest" else {}
        # the compiled kernels' first load (numba's disk cache; compiled once per machine) is not the outline's
        # cost: the first outline is run once untimed and its wall time reported apart
        t0 = time.perf_counter()
        try:
            bench_one(files[0], gripper, args.finger_radius, 1, args.bruteforce, errors.get(files[0].name, 0.0))
        except Exception:                     # reported below with the outline's own row
            pass
        print(f"{name}: first outline with the kernels' load (untimed warm-up): {time.perf_counter() - t0:.2f} s",
              file=sys.stderr)
        for f in tqdm(files, desc=name, file=sys.stderr):
            try:
                rows.append(bench_one(f, gripper, args.finger_radius, args.repeats, args.bruteforce,
                                      errors.get(f.name, 0.0)))
            except Exception as exc:          # a benchmark reports every outline, failures included
                rows.append({"outline": f.name, "error": f"{type(exc).__name__}: {exc}", "spans": 0, "grasps": 0,
                             "certified": 0, "persistent": 0, "analysis_s": float("nan"), "violations": [str(exc)]})
        bad += sum(bool(r["violations"]) for r in rows)
        out[name] = rows
        md.append(f"### {name}\n\n" + markdown([r for r in rows if "error" not in r], name))
        for r in rows:
            if r["violations"]:
                print(f"{name} {r['outline']}: " + "; ".join(r["violations"]), file=sys.stderr)
    text = "\n".join(md)
    print(text)
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=2, default=float) + "\n")
    if args.markdown:
        Path(args.markdown).write_text(text)
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
