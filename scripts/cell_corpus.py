#!/usr/bin/env python
"""Pick every outline of the corpus in the simulated cell (an extruded prism of the outline, perceived by the
overhead camera, planned by the caging planner, picked) and summarise the outcomes per gripper.

    python scripts/cell_corpus.py [data/corpus] [--gripper equilateral parallel-jaw] [--workers 2]
                                  [--out out/cell_corpus] [--limit N]

Writes ``OUT/runs.jsonl`` (one line per run, flushed as it finishes; a rerun skips finished runs) and
``OUT/summary.json``; prints a table per gripper: outcome, reason, plan source. Exit 0 always once the runs
are done (it is a measurement, not a test); 2 on bad arguments.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
from collections import Counter
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

from tqdm import tqdm

ROOT = Path(__file__).resolve().parents[1]


def run_one(path: str, gripper: str, seed: int) -> dict:
    """One pick of the outline at ``path`` (a worker process: imports PyBullet itself)."""
    import logging
    logging.basicConfig(level=logging.ERROR)
    from cell.core.config import PickConfig
    from cell.sim.runner import run_pick
    cfg = PickConfig(object=path, gripper=gripper, seed=seed)
    try:
        res = run_pick(cfg)
    except Exception as exc:     # recorded, never lost: the summary lists it
        return {"outline": Path(path).name, "gripper": gripper, "outcome": "error",
                "reason": f"{type(exc).__name__}: {exc}"}
    plan = res.plan
    return {"outline": Path(path).name, "gripper": gripper, "seed": seed, "outcome": res.outcome.value,
            "reason": res.reason, "source": plan.source if plan else None,
            "accepted": sorted(plan.accepted) if plan else None,
            "tolerance_mm": (plan.tolerance * 1e3) if plan and plan.tolerance == plan.tolerance else None,
            "plan_s": plan.wall_s if plan else None, "wall_s": res.wall_s}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("corpus", nargs="?", default=str(ROOT / "data" / "corpus"))
    ap.add_argument("--gripper", nargs="+", default=["equilateral", "parallel-jaw"])
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default=str(ROOT / "out" / "cell_corpus"))
    ap.add_argument("--limit", type=int, default=None)
    args = ap.parse_args(argv)
    files = sorted(Path(args.corpus).glob("*.contour.json"))[: args.limit]
    if not files:
        print(f"error: no *.contour.json in {args.corpus}", file=sys.stderr)
        return 2
    if args.workers < 1:
        print("error: --workers must be at least 1", file=sys.stderr)
        return 2
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    runs_path = out / "runs.jsonl"
    done = {}
    if runs_path.exists():
        for line in runs_path.read_text().splitlines():
            try:
                r = json.loads(line)
                done[(r["outline"], r["gripper"])] = r
            except (json.JSONDecodeError, KeyError):
                continue           # a line cut short by an interrupted run: that run is redone
    todo = [(str(f), g) for g in args.gripper for f in files if (f.name, g) not in done]
    with open(runs_path, "a") as fh, ProcessPoolExecutor(args.workers) as pool:
        futs = [pool.submit(run_one, p, g, args.seed) for p, g in todo]
        for fut in tqdm(as_completed(futs), total=len(futs), file=sys.stderr, desc="picks"):
            r = fut.result()
            done[(r["outline"], r["gripper"])] = r
            fh.write(json.dumps(r) + "\n")
            fh.flush()
            os.fsync(fh.fileno())
    summary = {}
    for g in args.gripper:
        rows = sorted((r for (o, gg), r in done.items() if gg == g and o in {f.name for f in files}),
                      key=lambda r: r["outline"])
        counts = Counter(r["outcome"] for r in rows)
        ok = counts.get("grasped-predicted", 0)
        via = sum(1 for r in rows if r["outcome"] == "grasped-predicted" and r.get("source") == "planner.target")
        summary[g] = {"runs": len(rows), "outcomes": dict(counts), "grasped_predicted": ok,
                      "grasped_predicted_planner_target": via,
                      "rate": ok / len(rows) if rows else None}
        print(f"\n{g}: {ok}/{len(rows)} grasped-predicted ({via} with planner.target); " + ", ".join(
            f"{k} {v}" for k, v in sorted(counts.items())))
        for r in rows:
            print(f"  {r['outline']:<40} {r['outcome']:<18} {r.get('source') or '-':<15} {r['reason'][:90]}")
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
