"""Timeline figure of a recorded run: joints (commanded dashed, measured solid), velocities, sigma,
finger forces, contacts and phases: the ``cell-plot-run`` command (``python scripts/plot_run.py`` is the same).

    cell-plot-run run.npz               # writes run.png next to the log
    cell-plot-run run.npz -o out/timeline.png

Exit status: 0 written, 2 an unreadable log or bad arguments (one line ``error: ...`` on stderr).
The figure is drawn by cell.bench.timeline.plot_timeline.
"""
from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

from cell.bench.recording import RunLog, RunLogError
from cell.bench.timeline import plot_timeline


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # one line on stderr, status 2
        sys.stderr.write(f"error: {message}\n")
        raise SystemExit(2)


def main(argv=None) -> int:
    ap = _Parser(description="Plot the timeline of a recorded run log.")
    ap.add_argument("log", help="run log (.npz written by RunLog.save)")
    ap.add_argument("-o", "--output", default=None, help="PNG to write (default: the log's name with .png)")
    ap.add_argument("--title", default=None, help="figure title (default: scenario, outcome, seed, cycle time)")
    ap.add_argument("-v", "--verbose", action="count", default=0, help="log progress")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.ERROR,
                        format="%(levelname)s %(name)s: %(message)s")
    out = Path(args.output) if args.output else Path(args.log).with_suffix(".png")
    if out.suffix.lower() != ".png":
        sys.stderr.write(f"error: output {out} must be a .png file\n")
        return 2
    if out.is_dir() or not out.parent.is_dir():
        sys.stderr.write(f"error: output {out}: " + ("is a folder, give a file name\n" if out.is_dir()
                                                      else f"folder {out.parent} does not exist\n"))
        return 2
    try:
        run = RunLog.load(args.log)
        plot_timeline(run, out, title=args.title)
    except (RunLogError, OSError) as exc:
        sys.stderr.write(f"error: {' '.join(str(exc).split())}\n")
        return 2
    print(out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
