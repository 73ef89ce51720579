"""The rerun export's vocabulary: the one timeline (:data:`TIMELINE`), the entity paths written
(:data:`ENTITIES`, documented in cell.bench.export_rerun and docs/viewer.md), the series channels, the errors,
and the two checks every entry point makes first (rerun importable, the output path writable)."""
from __future__ import annotations

import os
from pathlib import Path

__all__ = ["TIMELINE", "ENTITIES", "SERIES", "INSTALL_HINT", "ExportError", "RerunMissingError", "import_rerun",
           "check_output"]

#: the one timeline of the export: simulated time (s)
TIMELINE = "sim_time"

#: the entity paths written (those of derived data only when it could be derived)
ENTITIES = {
    "table": "world/table",
    "camera": "world/camera",
    "rgb": "world/camera/rgb",
    "depth": "world/camera/depth",
    "outline_px": "world/camera/outline",
    "outline": "world/perception/outline",
    "finger_outline": "world/perception/finger_outline",
    "target_fingers": "world/plan/target_fingers",
    "grasp_fingers": "world/plan/grasp_fingers",
    "fingers": "world/fingers",
    "tcp": "world/tcp",
    "tcp_path": "world/tcp_path",
    "part": "world/part",
    "part_mesh": "world/part/mesh",
    "part_outline": "world/part/outline",
    "phases": "events/phases",
    "frames": "events/frames",
    "outcome": "events/outcome",
    "checks": "events/checks",
    "summary": "run/summary",
}
#: scalar channels exported as time series (``timeseries/<name>``)
SERIES = ("q_cmd", "q_meas", "dq_cmd", "dq_meas", "sigma_cmd", "sigma_meas", "finger_force", "tcp", "contacts")

INSTALL_HINT = "install the viewer extra: pip install -e '.[viewer]'"


class ExportError(ValueError):
    """An export that cannot be done (one line naming the file and the problem)."""


class RerunMissingError(ImportError):
    """rerun-sdk is not installed."""


def import_rerun():
    """The rerun module (RerunMissingError without rerun-sdk)."""
    try:
        import rerun as rr
    except ImportError:
        raise RerunMissingError(f"rerun-sdk is not installed: {INSTALL_HINT}") from None
    return rr


def check_output(out_rrd_path) -> Path:
    """The output path, checked before any work: an existing folder to write into, not a folder itself
    (ExportError otherwise)."""
    out = Path(out_rrd_path)
    if out.is_dir():
        raise ExportError(f"output {out}: is a folder, give a file name (e.g. run.rrd)")
    if not out.parent.is_dir():
        raise ExportError(f"output {out}: the folder {out.parent} does not exist")
    if not os.access(out.parent, os.W_OK):
        raise ExportError(f"output {out}: the folder {out.parent} is not writable")
    return out
