"""Export a recorded run (.npz, ``cell-pick --record``) to a rerun recording (.rrd): the ``cell-export-rerun``
command (``python scripts/export_rerun.py`` is the same command).

    cell-export-rerun run.npz                  # writes run.rrd next to the log
    cell-export-rerun run.npz --out out/run.rrd
    rerun out/run.rrd                          # open it in the rerun viewer

Needs rerun-sdk: the optional ``viewer`` extra (``pip install 'caging-pick-cell[viewer]'``, or ``pip install -e
'.[viewer]'`` in a checkout). Entity paths, units and frames: docs/viewer.md. The export and its command line
live in cell.bench.export_rerun; this module is the command's name in cell.cli.
"""
from __future__ import annotations

from cell.bench.export_rerun import main

__all__ = ["main"]

if __name__ == "__main__":
    raise SystemExit(main())
