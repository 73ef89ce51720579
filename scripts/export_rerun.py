#!/usr/bin/env python3
"""``cell-export-rerun``: export a run log to a rerun recording (the code and its options: cell.bench.export_rerun)."""
from cell.cli.export_rerun import main

if __name__ == "__main__":
    raise SystemExit(main())
