#!/usr/bin/env python3
"""``cell-compare``: compare a run log with a golden one (the code and its options: cell.cli.compare_runs)."""
from cell.cli.compare_runs import main

if __name__ == "__main__":
    raise SystemExit(main())
