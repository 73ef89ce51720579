"""Turn a mesh part into the contour file the cell's planner would see, to plan offline: the
``cell-mesh-to-contour`` command (``python scripts/mesh_to_contour.py`` is the same command).

    cell-mesh-to-contour teddy teddy.contour.json
    cell-mesh-to-contour data/meshes/bracket.stl bracket.contour.json --scale 0.001
    cell-mesh-to-contour data/meshes/bracket.urdf bracket.contour.json --outline-height 0.01
    planner cage bracket.contour.json data/grippers/equilateral.gripper.json --finger-radius 0.005

PART is a part of the pybullet_data library (duck is not one here; teddy, mug, lego, domino,
random_urdfs/000 .. random_urdfs/999) or an .obj, .stl or .urdf file. It is made into the same part the
cell spawns (convex pieces, resting in its stable pose; cached) and the silhouette of its slab above the
fingertip height (the part the fingers can touch, seen from above) is fitted with a closed quadratic
B-spline and written as a contour file (the planner's ``*.contour.json`` format: metres, counter-clockwise,
in the part's rest frame: origin over its centre of mass, x and y of the resting pose). The fingertip
height is the cell's rule for a 3-D part (30 % of the part's height, at least 5 mm, at least 4 mm below
its top) unless --outline-height gives it. The outline is the point-finger outline: give the planner
the finger radius (``--finger-radius``) as above. Differences to what the cell perceives: no camera
perspective, pixel footprint or depth noise, and no object margin.

Exit status 0 when written; 2 with one ``error: ...`` line for a bad part, option or output path. A shipped
part named by its repository path (``data/meshes/bracket.stl``) is found from any working directory
(cell.core.resources.resolve).
"""
from __future__ import annotations

import argparse
import json
import logging
import sys
from pathlib import Path


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):
        sys.stderr.write(f"error: {message}\n")
        raise SystemExit(2)


def main(argv=None) -> int:
    ap = _Parser(description="Write the contour file (slab silhouette above the fingertip height) the cell's "
                             "planner would see for a mesh part.")
    ap.add_argument("part", help="library part name (teddy, mug, lego, domino, random_urdfs/NNN) or an .obj, "
                                 ".stl or .urdf file")
    ap.add_argument("out", help="the contour file to write (e.g. part.contour.json); its folder must exist")
    ap.add_argument("--scale", type=float, default=None, metavar="S",
                    help="the file's units times S are metres (default 1 for files, e.g. 0.001 for millimetres; a "
                         "URDF's own mesh scale applies first; library parts have their own default)")
    ap.add_argument("--outline-height", type=float, default=None, metavar="M",
                    help="fingertip height above the table (m): the slab above it is outlined (default: the "
                         "cell's rule for the part)")
    ap.add_argument("--fingertip-height", type=float, default=0.005, metavar="M",
                    help="the lowest fingertip height of the cell's rule (m), default 0.005")
    ap.add_argument("--json", metavar="OUT", default=None, help="also write what was done (part, heights) as JSON")
    ap.add_argument("-v", "--verbose", action="count", default=0, help="log warnings (-v) or progress (-vv)")
    args = ap.parse_args(argv)
    logging.basicConfig(level=(logging.ERROR, logging.WARNING, logging.INFO)[min(args.verbose, 2)],
                        format="%(levelname)s %(name)s: %(message)s")
    out = Path(args.out)
    for p, what in ((out, "output"), (Path(args.json) if args.json else None, "--json")):
        if p is None:
            continue
        if p.is_dir():
            sys.stderr.write(f"error: {what} {p}: is a folder (give a file path)\n")
            return 2
        if not p.parent.is_dir():
            sys.stderr.write(f"error: {what} {p}: the folder {p.parent} does not exist\n")
            return 2
    for name, v in (("--scale", args.scale), ("--outline-height", args.outline_height),
                    ("--fingertip-height", args.fingertip_height)):
        if v is not None and not (v > 0 and v < float("inf")):
            sys.stderr.write(f"error: {name} must be a positive number, got {v:g}\n")
            return 2

    from cell.core import resources
    from cell.core.config import MIN_SLAB, PART_OUTLINE_FRACTION
    from cell.sim.parts import PartError, check_spec, load_part, part_spec, slab_contour
    from planner.io import save_contour

    try:
        spec = check_spec(part_spec(resources.resolve(args.part), args.scale))
        if spec.partition("?")[0] == "duck":
            raise PartError("the duck is not a file part here: use its mesh file, e.g. "
                            "pybullet_data/duck_vhacd.obj with --scale 0.05")
        part = load_part(spec)
        if args.outline_height is not None:
            h = float(args.outline_height)
        else:
            h = max(args.fingertip_height, PART_OUTLINE_FRACTION * part.height)
            h = max(min(h, part.height - MIN_SLAB), 0.5 * args.fingertip_height)
        contour = slab_contour(part, h)
    except PartError as exc:
        sys.stderr.write(f"error: {exc}\n")
        return 2
    try:
        save_contour(contour, out)
        if args.json:
            Path(args.json).write_text(json.dumps({
                "part": spec, "source": part.source, "scale": part.scale, "part_height": part.height,
                "outline_height": h, "pieces": len(part.pieces), "method": part.method,
                "repairs": list(part.repairs), "n_control": contour.n, "area": contour.area,
                "contour": str(out)}, indent=2) + "\n")
    except OSError as exc:
        sys.stderr.write(f"error: cannot write {exc.filename or out}: {exc.strerror or exc}\n")
        return 2
    for r in part.repairs:
        print(f"part: {r}")
    print(f"{spec}: {part.height * 1e3:.1f} mm tall, {len(part.pieces)} convex piece(s); slab above "
          f"{h * 1e3:.1f} mm -> {out} ({contour.n} control points, area {contour.area * 1e4:.2f} cm^2)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
