"""Generate the cell's URDF files (arm + grippers, grippers alone, table, camera mount) into urdf/.

    cell-build-urdf            # (re)write urdf/*.urdf (python scripts/build_urdf.py is the same command)
    cell-build-urdf --check    # exit 1 if a committed file differs from the generator
    cell-build-urdf --out DIR  # write elsewhere

Every model passes cell.sim.gripper_model.check_robot (one tree, limits, masses, inertias, mimics,
geometry) before it is written; the models are defined by cell.sim.gripper_model.default_models().
The default folder is the checkout's urdf/ (from any working directory); for an installed package,
which has no checkout, urdf/ in the working directory.
"""
from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

from cell.core.resources import checkout_root
from cell.sim.gripper_model import URDFCheckError, default_models, urdf_xml, write_urdf

#: the checkout's root (None for an installed package: then urdf/ in the working directory)
ROOT = checkout_root()
log = logging.getLogger("build_urdf")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=(ROOT / "urdf") if ROOT is not None else Path("urdf"),
                    help="output directory (default: urdf/)")
    ap.add_argument("--check", action="store_true", help="only compare the files in --out with the generator")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    try:
        models = default_models()
        stale = []
        for stem, model in models.items():
            path = args.out / f"{stem}.urdf"
            if args.check:
                if not path.exists() or path.read_text(encoding="utf-8") != urdf_xml(model):
                    stale.append(path.name)
            else:
                write_urdf(model, path)
                log.info("wrote %s (%d links, %d joints)", path, len(model.links), len(model.joints))
    except (URDFCheckError, ValueError, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if stale:
        print(f"error: stale or missing URDF file(s) in {args.out}: {', '.join(stale)} "
              f"(run python scripts/build_urdf.py)", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
