#!/usr/bin/env python3
"""``cell-experiment``: run an error-tolerance experiment (the code and its options: cell.cli.tolerance_experiment)."""
from cell.cli.tolerance_experiment import main

if __name__ == "__main__":
    raise SystemExit(main())
