#!/usr/bin/env python
"""Pick mesh parts (the pybullet_data part library, or files) in the simulated cell, one run each, and time
their import (mesh -> convex pieces -> stable pose -> settled), first and from the cache.

    python scripts/cell_parts.py                                  # the default library set, equilateral
    python scripts/cell_parts.py teddy mug random_urdfs/004 my_part.stl?scale=0.001 --out out/cell_parts
    python scripts/cell_parts.py --gripper parallel-jaw --workers 2 --fresh

A plan-failure is checked against planner.bruteforce on the perceived outline (``bf_deepest_mm`` against the
cell's persistence threshold ``threshold_mm``: ``correct_plan_failure`` when no persistent cage is deeper).
Each part is imported into a fresh mesh cache (OUT/meshes; ``--fresh`` empties it first), so the first
import time includes the decomposition, then imported again (cached), then picked by
``cell.pick.run_pick`` with the caging target. Writes ``OUT/runs.jsonl`` (one line per part, flushed as
it finishes; a rerun skips finished parts) and ``OUT/summary.json``, and prints a table. Exit 0 once the
runs are done (a measurement, not a test); 2 on bad arguments (one ``error:`` line).
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import time
from collections import Counter
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

#: the default set: the teddy, the mug, the duck and random URDFs 000-015 (the boxes lego and domino have no
#: cage for the equilateral gripper; name them to include them)
DEFAULT_PARTS = ["teddy", "mug", "duck"] + [f"random_urdfs/{i:03d}" for i in range(16)]


def run_one(spec: str, gripper: str, seed: int, mesh_dir: str, fraction: float | None = None,
            margin: float | None = None, check_failures: bool = True) -> dict:
    """Import (first and cached) and pick one part (in a worker process)."""
    import logging

    logging.basicConfig(level=logging.ERROR)
    os.environ["CELL_MESH_DIR"] = mesh_dir
    import cell.core.config
    from cell.core.config import PickConfig
    from cell.sim.parts import PartError, load_part, parse_spec
    from cell.sim.runner import run_pick

    if fraction is not None:      # a measurement knob: the default rule's fraction of the part's height
        cell.core.config.PART_OUTLINE_FRACTION = fraction

    row = {"part": spec, "gripper": gripper, "seed": seed}
    if parse_spec(spec)[0] != "duck":
        try:
            t0 = time.perf_counter()
            first = load_part(spec)
            row["import_first_s"] = time.perf_counter() - t0
            row["first_was_cached"] = first.cache_hit
            t0 = time.perf_counter()
            again = load_part(spec)
            row["import_cached_s"] = time.perf_counter() - t0
            row.update(pieces=len(first.pieces), method=first.method, cache_hit=again.cache_hit,
                       size_mm=[round(float(v) * 1e3, 1) for v in first.size], repairs=list(first.repairs))
        except PartError as exc:
            row.update(outcome="import-error", reason=str(exc))
            return row
    try:
        res = run_pick(PickConfig(object=spec, gripper=gripper, seed=seed, object_margin=margin))
    except Exception as exc:     # recorded, never lost
        row.update(outcome="error", reason=f"{type(exc).__name__}: {exc}")
        return row
    per = res.perception or {}
    row.update(outcome=res.outcome.value, reason=res.reason, outline_height=per.get("outline_height"),
               part_height=per.get("height"), source=res.plan.source if res.plan else None,
               sigma_error_mm=res.evaluation.sigma_error_mm if res.evaluation else None, wall_s=res.wall_s)
    if res.outcome.value == "plan-failure" and check_failures and res.run is not None and res.run.state is not None:
        row.update(_bruteforce_check(res.run.state.perception, res.config))
    return row


def _bruteforce_check(perception, config) -> dict:
    """Whether a plan-failure is correct: planner.bruteforce's deepest persistent cage on the perceived
    (finger-radius grown) outline against the persistence threshold the cell planned with."""
    from planner.bruteforce import brute_force_cages

    params = config.params
    threshold = config.min_persistence if config.min_persistence is not None else max(1e-3, 3 * perception.fit_residual)
    res = brute_force_cages(perception.finger_contour, params.planner_gripper(), relative_error=0.25)
    depths = [ev.death_sigma - ev.birth_sigma for ev in res.events]
    deepest = max(depths, default=0.0)
    return {"bf_cages": len(depths), "bf_deepest_mm": deepest * 1e3, "threshold_mm": threshold * 1e3,
            "correct_plan_failure": bool(deepest < threshold)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("parts", nargs="*", help="part specs (default: teddy, mug, duck and random_urdfs/000-015)")
    ap.add_argument("--gripper", default="equilateral")
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default=str(ROOT / "out" / "cell_parts"))
    ap.add_argument("--fresh", action="store_true", help="empty the mesh cache OUT/meshes first")
    ap.add_argument("--fraction", type=float, default=None,
                    help="fingertip height as this fraction of the part's height (default: the cell's rule)")
    ap.add_argument("--margin", type=float, default=None, help="object margin (m), default the cell's")
    args = ap.parse_args(argv)
    if args.workers < 1:
        print("error: --workers must be at least 1", file=sys.stderr)
        return 2
    parts = args.parts or DEFAULT_PARTS
    out = Path(args.out)
    mesh_dir = out / "meshes"
    if args.fresh and mesh_dir.exists():
        shutil.rmtree(mesh_dir)
    out.mkdir(parents=True, exist_ok=True)
    runs_path = out / "runs.jsonl"
    done = {}
    if runs_path.exists():
        for line in runs_path.read_text().splitlines():
            try:
                r = json.loads(line)
                done[(r["part"], r["gripper"])] = r
            except (json.JSONDecodeError, KeyError):
                continue
    todo = [p for p in parts if (p, args.gripper) not in done]
    with open(runs_path, "a") as fh, ProcessPoolExecutor(args.workers) as pool:
        futs = [pool.submit(run_one, p, args.gripper, args.seed, str(mesh_dir), args.fraction, args.margin)
                for p in todo]
        for fut in as_completed(futs):
            r = fut.result()
            done[(r["part"], r["gripper"])] = r
            fh.write(json.dumps(r) + "\n")
            fh.flush()
            os.fsync(fh.fileno())
            print(f"{r['part']:<22} {r['outcome']:<18} {r.get('reason', '')[:100]}", file=sys.stderr, flush=True)
    rows = [done[(p, args.gripper)] for p in parts if (p, args.gripper) in done]
    counts = Counter(r["outcome"] for r in rows)
    ok = counts.get("grasped-predicted", 0)
    # parts no caging pick can be asked of: no persistent brute-force cage above the perception's threshold
    # (a correct plan-failure), or no resting pose on the table (rolls: a clear import error)
    uncageable = [r["part"] for r in rows if r.get("correct_plan_failure")]
    no_rest = [r["part"] for r in rows if r["outcome"] == "import-error" and "does not come to rest" in r.get("reason", "")]
    pickable = len(rows) - len(uncageable) - len(no_rest)
    summary = {"gripper": args.gripper, "runs": len(rows), "outcomes": dict(counts), "grasped_predicted": ok,
               "rate": ok / len(rows) if rows else None, "correct_plan_failures": uncageable, "no_resting_pose": no_rest,
               "pickable": pickable, "rate_pickable": ok / pickable if pickable else None}
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    print(f"{args.gripper}: {ok}/{len(rows)} grasped-predicted; " + ", ".join(f"{k} {v}" for k, v in sorted(counts.items())))
    print(f"  of the {pickable} parts with a persistent cage and a resting pose: {ok}/{pickable}"
          f"{f' = {ok / pickable:.0%}' if pickable else ''} (no cage deeper than the threshold, by brute force: "
          f"{', '.join(uncageable) or 'none'}; no resting pose: {', '.join(no_rest) or 'none'})")
    print(f"{'part':<22} {'pieces':>6} {'method':<14} {'first s':>8} {'cached s':>8} {'height':>7} {'outline':>7}  outcome")
    for r in rows:
        f = (lambda k, fmt: format(r[k], fmt) if r.get(k) is not None else "-")
        h = f"{r['part_height'] * 1e3:.1f}" if r.get("part_height") is not None else "-"
        o = f"{r['outline_height'] * 1e3:.1f}" if r.get("outline_height") is not None else "-"
        print(f"{r['part']:<22} {f('pieces', 'd'):>6} {r.get('method') or '-':<14} {f('import_first_s', '.2f'):>8} "
              f"{f('import_cached_s', '.3f'):>8} {h:>7} {o:>7}  {r['outcome']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
