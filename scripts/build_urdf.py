#!/usr/bin/env python3
"""``cell-build-urdf``: generate the cell's URDF files (the code and its options: cell.cli.build_urdf)."""
from cell.cli.build_urdf import main

if __name__ == "__main__":
    raise SystemExit(main())
