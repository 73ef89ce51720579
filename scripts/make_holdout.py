#!/usr/bin/env python3
"""Write the hold-out sets of outlines: parts the corpus does not contain, made the way the cell sees a mesh part.

    python scripts/make_holdout.py [--out data/holdout]                  # the first set
    python scripts/make_holdout.py --batch 2 [--out data/holdout2]       # the second set

Batch 1 (``data/holdout``): every 29th mesh of pybullet_data's ``random_urdfs`` from 007 on (``random_urdfs/007``,
``/036``, ... ``/964``), skipping the 30 the corpus (``data/corpus``) already holds and any that cannot be outlined
(``/297`` is 0.7 mm tall), 32 tried, 31 written. Batch 2 (``data/holdout2``, files ``holdout2-NNN``): every 29th from
020 on (``/020``, ``/049``, ... ``/977``), skipping the corpus' and batch 1's, 31 tried, 30 written (``/223`` rolls
off: it does not come to rest on the table). Each part is made into the part the cell spawns and outlined as the
silhouette of its slab above the fingertip height, fitted with a closed quadratic B-spline (``cell-mesh-to-contour``,
i.e. :mod:`cell.cli.mesh_to_contour`; point-finger outlines, metres). The outlines were chosen by index, not by
shape, and are not used to tune anything: they are the benchmark of parts the planner has not been developed on
(BENCHMARKS.md, "Hold-out parts"). ``MANIFEST.json`` lists each file's part and the command.

The parts are imported into an empty, temporary part cache (``CELL_MESH_DIR``): regenerated files then equal the
shipped ones to the bit. With a warm cache they can differ (8 of 31 on 2026-12-18, control points up to 2.5 mm
apart, one fit of 64 control points instead of 79): a cached part's convex pieces are read back rounded from its OBJ
file, and the outline fit's choice of the number of control points can flip on such a change, both fits within
their tolerance. Nothing is downloaded.
"""
from __future__ import annotations

import argparse
import json
import logging
import os
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent



def corpus_indices() -> set[int]:
    """The random_urdfs indices the corpus already holds (its MANIFEST.json's ``source`` fields)."""
    man = json.loads((ROOT / "data" / "corpus" / "MANIFEST.json").read_text())["outlines"]
    return {int(o["source"].split("random_urdfs/")[1].split("/")[0]) for o in man
            if "random_urdfs/" in o.get("source", "")}


def holdout_indices() -> set[int]:
    """The random_urdfs indices of the first hold-out set (``data/holdout/MANIFEST.json``)."""
    man = json.loads((ROOT / "data" / "holdout" / "MANIFEST.json").read_text())["outlines"]
    return {int(o["part"].split("random_urdfs/")[1]) for o in man}


#: per batch: (first index, how many indices are tried, file-name prefix, default folder)
BATCHES = {1: (7, 32, "holdout", "holdout"), 2: (20, 34, "holdout2", "holdout2")}


def indices(count: int = 32, start: int = 7, skip: set[int] = frozenset()) -> list[int]:
    """The random_urdfs indices tried: every 29th from ``start``, not in the corpus nor in ``skip``, the first
    ``count``."""
    taken = corpus_indices() | set(skip)
    return [i for i in range(start, 1000, 29) if i not in taken][:count]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--batch", type=int, choices=sorted(BATCHES), default=1,
                    help="which hold-out set: 1 (data/holdout, the default) or 2 (data/holdout2)")
    ap.add_argument("--out", default=None, help="folder to write (default data/holdout or data/holdout2)")
    args = ap.parse_args(argv)
    start, count, prefix, folder = BATCHES[args.batch]
    skip = holdout_indices() if args.batch == 2 else set()
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    with tempfile.TemporaryDirectory(prefix="holdout_parts_") as cache:
        os.environ["CELL_MESH_DIR"] = cache          # an empty part cache: every part imported afresh
        return _write(Path(args.out) if args.out else ROOT / "data" / folder, indices(count, start, skip), prefix)


def _write(out: Path, which: list[int], prefix: str) -> int:
    from cell.cli.mesh_to_contour import main as mesh_to_contour

    out.mkdir(parents=True, exist_ok=True)
    manifest = []
    for i in which:
        part, path = f"random_urdfs/{i:03d}", out / f"{prefix}-{i:03d}.contour.json"
        rc = mesh_to_contour([part, str(path)])
        if rc != 0:
            logging.warning("%s: skipped (cell-mesh-to-contour exit %d)", part, rc)
            continue
        manifest.append({"name": path.name.removesuffix(".contour.json"), "file": path.name, "part": part,
                         "command": f"cell-mesh-to-contour {part} {path.name}"})
    (out / "MANIFEST.json").write_text(json.dumps({"outlines": manifest}, indent=1) + "\n")
    print(f"{len(manifest)} outlines -> {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
