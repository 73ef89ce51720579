"""Replay a recorded run (a cell.bench.recording RunLog, written by ``run_cell.py --record``): the ``cell-replay``
command (``python scripts/replay_run.py`` is the same command).

    cell-replay run.npz                      # re-plan from the recorded camera frame
    cell-replay run.npz --timeline run.png --gif run.gif

The recorded camera frame goes back through the pipeline's perception and planner (no simulator) and
the new plan is compared with the recorded one. ``--timeline``: figure of the joints, sigma, finger
forces, contacts and phases over time. ``--gif``: kinematic playback of the measured motion.
Exit status: 0 the plan is reproduced within tolerance, 1 it departs (each departure on one line),
2 an unreadable log or bad arguments (one ``error:`` line on stderr).
"""
from __future__ import annotations

import argparse
import json
import logging
import math
import sys
from pathlib import Path


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):
        sys.stderr.write(f"error: {message}\n")
        raise SystemExit(2)


def main(argv=None) -> int:
    ap = _Parser(description="Replay a recorded pick: re-plan from its camera frame, plot it, play it back.")
    ap.add_argument("log", help="run log (.npz) written by run_cell.py --record")
    ap.add_argument("--timeline", metavar="PNG", help="write the timeline figure there")
    ap.add_argument("--gif", metavar="GIF", help="write a kinematic playback there (PyBullet renderer)")
    ap.add_argument("--position-tol", type=float, default=5e-4, help="target position tolerance (m), default 5e-4")
    ap.add_argument("--sigma-tol", type=float, default=5e-4, help="opening tolerance (m), default 5e-4")
    ap.add_argument("--json", action="store_true", help="print the result as JSON")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    for opt, v in (("--position-tol", args.position_tol), ("--sigma-tol", args.sigma_tol)):
        if not (math.isfinite(v) and v >= 0):
            ap.error(f"{opt} must be a finite number >= 0 (m), got {v}")
    for opt, out in (("--timeline", args.timeline), ("--gif", args.gif)):
        if out is not None and (Path(out).is_dir() or not Path(out).parent.is_dir()):
            ap.error(f"{opt} {out}: " + ("is a folder, give a file name" if Path(out).is_dir()
                                         else f"folder {Path(out).parent} does not exist"))

    from cell.bench.recording import RunLog, RunLogError
    from cell.bench.replay import plan_departures, playback_gif, replan
    from cell.bench.timeline import plot_timeline

    try:
        run_log = RunLog.load(args.log)
    except RunLogError as exc:
        sys.stderr.write(f"error: {exc}\n")
        return 2
    meta = run_log.meta
    try:
        _, plan = replan(run_log)
        departures = plan_departures(meta.get("plan"), plan, position_tol=args.position_tol, sigma_tol=args.sigma_tol)
    except RunLogError as exc:  # the log itself is broken (its config or frame): not a departure
        sys.stderr.write(f"error: {' '.join(str(exc).split())}\n")
        return 2
    except Exception as exc:   # perception / plan failure of the replay: that is a departure too
        plan = None
        departures = [f"re-planning failed: {str(exc).splitlines()[0] if str(exc) else type(exc).__name__}"]
        if meta.get("plan") is None:
            departures = []    # the run failed there as well
    files = {}
    if args.timeline:
        files["timeline"] = str(plot_timeline(run_log, args.timeline))
    if args.gif:
        files["gif"] = str(playback_gif(run_log, args.gif))
    if args.json:
        print(json.dumps({"log": args.log, "outcome": meta.get("outcome"), "departures": departures,
                          "plan": plan.to_dict() if plan is not None else None, "files": files}, indent=2))
    else:
        print(f"recorded run: {meta.get('outcome')} ({meta.get('reason')}), {len(run_log)} ticks, "
              f"{run_log.cycle_time:.2f} s")
        print("re-planned from the recorded frame: " + ("plan reproduced within tolerance" if not departures
                                                         else f"{len(departures)} departure(s)"))
        for line in departures:
            print(f"  {line}")
        for k, v in files.items():
            print(f"{k}: {v}")
    return 1 if departures else 0


if __name__ == "__main__":
    raise SystemExit(main())
