#!/usr/bin/env python3
"""``cell-replay``: replay a recorded run (the code and its options: cell.cli.replay_run)."""
from cell.cli.replay_run import main

if __name__ == "__main__":
    raise SystemExit(main())
