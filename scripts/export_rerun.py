#!/usr/bin/env python3
"""Export a recorded run (.npz, ``scripts/run_cell.py --record``) to a rerun recording (.rrd).

    python scripts/export_rerun.py run.npz                  # writes run.rrd next to the log
    python scripts/export_rerun.py run.npz --out out/run.rrd
    rerun out/run.rrd                                        # open it in the rerun viewer

Needs rerun-sdk: the optional ``viewer`` extra (``pip install -e '.[viewer]'``). Entity paths, units and
frames: docs/viewer.md. Exit status: 0 written, 2 bad input (an unreadable log, an output path that cannot
be written, rerun-sdk missing: one line ``error: ...`` on stderr). The export is cell.export_rerun.
"""
from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout without installing

from cell.export_rerun import main  # noqa: E402

if __name__ == "__main__":
    sys.exit(main())
