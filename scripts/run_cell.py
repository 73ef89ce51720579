#!/usr/bin/env python3
"""``cell-pick``: run one pick of the simulated cell (the code and its options: cell.cli.run_cell)."""
from cell.cli.run_cell import _parser, _reason, console_main, main  # noqa: F401

if __name__ == "__main__":
    raise SystemExit(console_main())
