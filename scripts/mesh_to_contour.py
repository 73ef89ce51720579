#!/usr/bin/env python3
"""``cell-mesh-to-contour``: the contour file of a mesh part (the code and its options: cell.cli.mesh_to_contour)."""
from cell.cli.mesh_to_contour import main

if __name__ == "__main__":
    raise SystemExit(main())
