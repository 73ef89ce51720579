"""Per-object results of an experiment over several objects (a part library): the headline numbers of each
object, an ``objects.csv`` table, an overview figure and each object's own three figures.

Written by :func:`cell.experiments.runner.run_experiment` when the trials span more than one object:

* ``metrics.json`` gains ``"objects"``: per object the :func:`cell.experiments.results.headline` of its trials;
* ``objects.csv``: one row per object and strategy: trials, crashed trials, success rate, success inside the
  tolerance ball and inside the predicted region (with their counts), agreement of prediction and physics,
  the certain predictions, their agreement and the success inside the certain predicted region, the outcomes
  observed, the median predicted tolerance (mm) and the outline height planned on (mm);
* ``objects.png``: per object, bars of the caging strategy's success, success inside the predicted region,
  agreement and the certain predictions' agreement (the trial counts on the bars);
* ``objects/<object>/``: ``success_vs_displacement.png``, ``tolerance_region.png`` and ``confusion.png`` of
  that object's trials alone (as :mod:`cell.experiments.plots` draws them for the whole experiment).
"""
from __future__ import annotations

import csv
import logging
import re
from collections import Counter
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from cell.experiments.results import headline, is_error

log = logging.getLogger(__name__)

__all__ = ["object_name", "by_object", "object_metrics", "write_object_summary", "make_object_figures",
           "OBJECTS_CSV", "OBJECTS_DIR", "OBJECTS_FIGURE"]

OBJECTS_CSV = "objects.csv"
OBJECTS_DIR = "objects"
OBJECTS_FIGURE = "objects.png"


def object_name(rec: dict) -> str:
    """The object a trial record picked (its spec's ``object``: a name, a part spec or a file path)."""
    return str((rec.get("spec") or {}).get("object", "?"))


def _slug(obj: str) -> str:
    """A folder name for an object (``random_urdfs/004`` -> ``random_urdfs-004``; a file: its stem)."""
    src = obj.partition("?")[0]
    p = Path(src)
    base = p.stem if p.suffix else src
    return re.sub(r"[^A-Za-z0-9_.-]+", "-", base).strip("-") or "object"


def by_object(records: Sequence[dict]) -> dict[str, list[dict]]:
    """The records grouped by object, objects in order of first appearance."""
    out: dict[str, list[dict]] = {}
    for r in records:
        out.setdefault(object_name(r), []).append(r)
    return out


def object_metrics(records: Sequence[dict]) -> dict[str, dict]:
    """Per object, :func:`cell.experiments.results.headline` of its trials."""
    return {obj: headline(rs) for obj, rs in by_object(records).items()}


def _median(vals) -> float | None:
    vals = [float(v) for v in vals if v is not None and np.isfinite(v)]
    return float(np.median(vals)) if vals else None


def write_object_summary(records: Sequence[dict], path: str | Path) -> Path:
    """``objects.csv`` (module doc) from the experiment's records; returns its path."""
    path = Path(path)
    cols = ["object", "strategy", "n", "errors", "success_rate", "n_in_ball", "success_in_ball", "n_in_region",
            "success_in_region", "agreement", "n_certain", "agreement_certain", "n_in_certain_region",
            "success_in_certain_region", "outcomes", "tolerance_mm_median", "outline_height_mm"]
    rows = []
    metrics = object_metrics(records)
    groups = by_object(records)
    for obj, m in metrics.items():
        for s, sm in m["strategies"].items():
            rs = [r for r in groups[obj] if r.get("strategy") == s]
            ok = [r for r in rs if not is_error(r)]
            outcomes = Counter(str(r.get("observed")) for r in ok)
            tol = _median([(r.get("plan") or {}).get("tolerance") for r in ok if s == "caging"])
            heights = [(r.get("plan") or {}).get("outline_height") for r in ok]
            rows.append({"object": obj, "strategy": s, "n": sm["n"], "errors": sm["errors"],
                         "success_rate": sm["success_rate"], "n_in_ball": sm["n_in_ball"],
                         "success_in_ball": sm["success_in_ball"], "n_in_region": sm["n_in_region"],
                         "success_in_region": sm["success_in_region"], "agreement": sm["agreement"],
                         "n_certain": sm["n_certain"], "agreement_certain": sm["agreement_certain"],
                         "n_in_certain_region": sm["n_in_certain_region"],
                         "success_in_certain_region": sm["success_in_certain_region"],
                         "outcomes": "; ".join(f"{k} {v}" for k, v in sorted(outcomes.items())),
                         "tolerance_mm_median": None if tol is None else tol * 1e3,
                         "outline_height_mm": (None if _median(heights) is None else _median(heights) * 1e3)})
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=cols)
        w.writeheader()
        for row in rows:
            w.writerow({k: ("" if v is None else (f"{v:.4g}" if isinstance(v, float) else v)) for k, v in row.items()})
    return path


def _overview(records: Sequence[dict], out: Path, name: str) -> Path:
    import matplotlib.pyplot as plt

    metrics = object_metrics(records)
    objs = list(metrics)
    bars = [("success", "success_rate", "n", "tab:blue"),
            ("success inside the predicted region", "success_in_region", "n_in_region", "tab:green"),
            ("prediction agrees with physics", "agreement", "n", "tab:gray"),
            ("certain predictions agree", "agreement_certain", "n_certain", "black")]
    fig, ax = plt.subplots(figsize=(max(7.0, 0.75 * len(objs) + 2.5), 4.8), layout="constrained")
    x = np.arange(len(objs))
    w = 0.8 / len(bars)
    for j, (label, key, nkey, col) in enumerate(bars):
        vals, ns = [], []
        for o in objs:
            sm = metrics[o]["strategies"].get("caging") or next(iter(metrics[o]["strategies"].values()), {})
            v = sm.get(key)
            vals.append(np.nan if v is None else v)
            ns.append(sm.get(nkey, 0))
        xs = x + (j - (len(bars) - 1) / 2) * w
        ax.bar(xs, np.nan_to_num(vals, nan=0.0), width=w, color=col, label=label)
        for xi, v, n in zip(xs, vals, ns):
            ax.text(xi, (0.0 if np.isnan(v) else v) + 0.01, f"{n}", ha="center", va="bottom", fontsize=6)
    ax.set_xticks(x, [o.replace("random_urdfs/", "r/") for o in objs], rotation=40, ha="right", fontsize=8)
    ax.set_ylim(0, 1.12)
    ax.set_ylabel("fraction of the object's trials (caging target)")
    ax.grid(axis="y", alpha=0.3)
    ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.25), ncol=4, frameon=False,
              title="numbers on the bars: trials counted", title_fontsize=7)
    ax.set_title(f"{name}: per object", fontsize=10)
    path = out / OBJECTS_FIGURE
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return path


def make_object_figures(out: str | Path, records: Sequence[dict], unit: str = "tolerance", name: str = "",
                        bins: Sequence[float] = ()) -> list[Path]:
    """``objects.png`` and each object's three figures under ``objects/<object>/`` (module doc); the
    experiment's plan maps (``plans/``) are shared. Returns the paths written."""
    from cell.experiments.plots import load_maps, plot_confusion, plot_success, plot_tolerance_region

    out = Path(out)
    maps = load_maps(out)
    paths = [_overview(records, out, name)]
    for obj, rs in by_object(records).items():
        d = out / OBJECTS_DIR / _slug(obj)
        d.mkdir(parents=True, exist_ok=True)
        title = f"{name}: {obj}"
        paths += [plot_success(rs, d / "success_vs_displacement.png", unit, title, bins),
                  plot_tolerance_region(rs, maps, d / "tolerance_region.png", title),
                  plot_confusion(rs, d / "confusion.png", title)]
    log.info("per-object figures written under %s", out / OBJECTS_DIR)
    return paths
