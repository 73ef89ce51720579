"""Golden-run regression: compare a new run log against a golden one, phase by phase: the ``cell-compare``
command (``python scripts/compare_runs.py`` is the same command).

    cell-compare golden.npz new.npz
    cell-compare golden.npz new.npz --joint-tol 5e-3 --duration-tol 0.1 --json

Prints the summary (one line per departure, or "no departure beyond tolerance"); with --json the
comparison as JSON instead. Exit status: 0 no departure, 1 departures, 2 an unreadable log or bad
arguments (one line ``error: ...`` on stderr). The comparison lives in cell.bench.comparison.compare_runs.
"""
from __future__ import annotations

import argparse
import json
import logging
import sys

from cell.bench.comparison import Tolerances, compare_runs
from cell.bench.recording import RunLog, RunLogError

#: option -> (Tolerances field, help)
_TOL_OPTIONS = {
    "--joint-tol": ("joint_position", "joint position (rad)"),
    "--velocity-tol": ("joint_velocity", "joint velocity (rad/s)"),
    "--sigma-tol": ("sigma", "gripper opening (m)"),
    "--tcp-tol": ("tcp_position", "tcp position per component (m)"),
    "--force-tol": ("finger_force", "finger force (N)"),
    "--object-tol": ("object_position", "object position (m)"),
    "--object-angle-tol": ("object_angle", "object angle (rad)"),
    "--duration-tol": ("phase_duration", "phase duration (s)"),
    "--target-tol": ("target_position", "plan target position (m)"),
    "--target-angle-tol": ("target_angle", "plan target angle (rad)"),
    "--sigma-t-tol": ("sigma_t", "plan target opening sigma_t (m)"),
    "--contact-time-tol": ("contact_time", "mismatched contact time per channel and phase (s)"),
}


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # one line on stderr, status 2
        sys.stderr.write(f"error: {message}\n")
        raise SystemExit(2)


def _parser() -> argparse.ArgumentParser:
    ap = _Parser(description="Compare a new run log against a golden one (phase-by-phase alignment).")
    ap.add_argument("golden", help="golden run log (.npz written by RunLog.save)")
    ap.add_argument("new", help="new run log")
    defaults = Tolerances()
    for opt, (name, what) in _TOL_OPTIONS.items():
        ap.add_argument(opt, dest=name, type=float, default=None, metavar="TOL",
                        help=f"tolerance on {what}, default {getattr(defaults, name):g}")
    ap.add_argument("--json", action="store_true", help="print the comparison as JSON")
    ap.add_argument("-v", "--verbose", action="count", default=0, help="log progress")
    return ap


def main(argv=None) -> int:
    args = _parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.ERROR,
                        format="%(levelname)s %(name)s: %(message)s")
    try:
        tol = Tolerances(**{name: getattr(args, name) for name, _ in _TOL_OPTIONS.values()
                            if getattr(args, name) is not None})
        golden, new = RunLog.load(args.golden), RunLog.load(args.new)
    except (RunLogError, ValueError) as exc:
        sys.stderr.write(f"error: {' '.join(str(exc).split())}\n")
        return 2
    result = compare_runs(golden, new, tol)
    if args.json:
        print(json.dumps(result.to_dict(), indent=2))
    else:
        print(result.summary())
    return 0 if result.ok else 1


if __name__ == "__main__":
    sys.exit(main())
