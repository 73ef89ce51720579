#!/usr/bin/env python3
"""``cell-plot-run``: timeline figure of a recorded run (the code and its options: cell.cli.plot_run)."""
from cell.cli.plot_run import main

if __name__ == "__main__":
    raise SystemExit(main())
