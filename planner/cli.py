"""Command line: ``python -m planner cage|target|plot CONTOUR GRIPPER`` (file formats: docs/formats.md).

Errors in the input (files, fields, shapes, option values, output paths) end with one line ``error: ...`` on
stderr and exit status 2, before any analysis is run where they can be known beforehand.
"""
from __future__ import annotations

import argparse
import contextlib
import json
import logging
import math
import os
import shutil
import sys
import textwrap
import time
from pathlib import Path

from .contour import ContourError
from .grippers import GripperError
from .io import InputError, check_scale, load_contour, load_gripper, report_to_dict

log = logging.getLogger("planner")
#: progress of the long steps (offset, analysis, each grasp's target search, figures): a status line on a
#: terminal, INFO lines on stderr with --progress or -v (see _setup_progress)
progress = logging.getLogger("planner.progress")

EXIT_INPUT = 2

#: most samples per span of the three-finger stratum (--samples-per-span); the default is 8
MAX_SAMPLES_PER_SPAN = 64
#: budget of the three-finger stratum: samples per span x n^3 (n control points) at most this (the default 8
#: samples on the largest accepted outline, 300 control points: about 0.6 GB and 10 s)
STRATUM_BUDGET = 8 * 300 ** 3
#: figure suffixes the plots can be written as
FIGURE_SUFFIXES = (".png", ".pdf", ".svg", ".jpg", ".jpeg", ".eps", ".ps", ".tif", ".tiff", ".webp")

EPILOG = "File formats (contour, gripper, caging report, target JSON): see docs/formats.md."


class _Parser(argparse.ArgumentParser):
    """argparse with the CLI's error form: one line ``error: ...`` on stderr, exit status 2."""

    def error(self, message: str):
        sys.stderr.write(f"error: {message} (see {self.prog} --help)\n")
        raise SystemExit(EXIT_INPUT)


class _StatusLine(logging.Handler):
    """Progress on a terminal: one status line on stderr, rewritten by each message and wiped at the end (so
    an error still ends the output with its single line)."""

    def emit(self, record):
        if getattr(record, "done", False):     # a step ended: wipe its status (stdout may print next)
            self.clear()
            return
        try:
            width = max(20, shutil.get_terminal_size((100, 20)).columns - 1)
            sys.stderr.write("\r\033[K" + self.format(record)[:width])
            sys.stderr.flush()
        except Exception:  # pragma: no cover - a closed terminal
            self.handleError(record)

    def clear(self):
        sys.stderr.write("\r\033[K")
        sys.stderr.flush()


def _setup_progress(mode: bool | None, verbose: bool):
    """Where progress goes: ``mode`` True (--progress) or -v: INFO lines on stderr; None (default): a status
    line when stderr is a terminal, nothing otherwise (a pipe or a test keeps the one-line error form);
    False (--no-progress): nothing. Returns the handler (or None)."""
    for h in list(progress.handlers):
        progress.removeHandler(h)
    progress.propagate = False
    if mode is False:
        progress.setLevel(logging.WARNING)
        return None
    if mode or verbose:
        h = logging.StreamHandler(sys.stderr)
        h.setFormatter(logging.Formatter("%(levelname)s planner: %(message)s"))
    elif sys.stderr.isatty():
        h = _StatusLine()
        h.setFormatter(logging.Formatter("planner: %(message)s"))
        for other in logging.getLogger().handlers:      # a warning wipes the status line before it prints
            other.addFilter(lambda record: (h.clear(), True)[1])
    else:
        progress.setLevel(logging.WARNING)
        return None
    progress.setLevel(logging.INFO)
    progress.addHandler(h)
    return h


@contextlib.contextmanager
def _step(what: str):
    """Log ``what ...`` before a long step and ``what: done in T s`` after it."""
    t0 = time.perf_counter()
    progress.info("%s ...", what)
    yield
    progress.info("%s: done in %.1f s", what, time.perf_counter() - t0, extra={"done": True})


def _analyze(contour, gripper, args):
    from .analysis import analyze
    with _step(f"caging analysis of {contour.n} spans ({gripper.type_name} gripper)"):
        report = analyze(contour, gripper, samples_per_span=args.samples_per_span)
    progress.info("%d immobilizing grasp(s), %d uncertified", len(report.grasps),
                  sum(not g.certified for g in report.grasps), extra={"done": True})
    return report


def _check_output(path, option: str, figure: bool = False) -> None:
    """An output path must name a file in an existing, writable folder (checked before any work)."""
    if path is None:
        return
    p = Path(path)
    if str(path).endswith(os.sep) or p.is_dir():
        raise InputError(f"{option} {path}: is a folder, give a file name")
    folder = p.parent
    if not folder.is_dir():
        raise InputError(f"{option} {path}: folder {folder} does not exist")
    if not os.access(folder, os.W_OK):
        raise InputError(f"{option} {path}: cannot write into folder {folder} (permission denied)")
    if figure and p.suffix.lower() not in FIGURE_SUFFIXES:
        raise InputError(f"{option} {path}: the figure's type comes from the suffix: use one of "
                         f"{', '.join(FIGURE_SUFFIXES)}")


def _check_options(args) -> None:
    """Option values that can be checked before the files are read."""
    spp = args.samples_per_span
    if not 1 <= spp <= MAX_SAMPLES_PER_SPAN:
        raise InputError(f"--samples-per-span must be between 1 and {MAX_SAMPLES_PER_SPAN}, got {spp}")
    if args.finger_radius < 0 or not math.isfinite(args.finger_radius):
        raise InputError(f"--finger-radius must be a non-negative number of metres, got {args.finger_radius}")
    if args.command == "target":
        if not (math.isfinite(args.margin) and args.margin >= 0):
            raise InputError(f"--margin must be a non-negative number of metres (finger clearance), got {args.margin}")
        if not (math.isfinite(args.puncture_margin) and 0 < args.puncture_margin < 1):
            raise InputError(f"--puncture-margin must lie strictly between 0 and 1 (the fraction of the cage depth "
                             f"kept below the puncture), got {args.puncture_margin}")
        if args.char_length is not None and not (math.isfinite(args.char_length) and args.char_length > 0):
            raise InputError(f"--char-length must be a positive number of metres, got {args.char_length}")
        if args.min_persistence < 0 or not math.isfinite(args.min_persistence):
            raise InputError(f"--min-persistence must be a non-negative number of metres, got {args.min_persistence}")
        if args.max_plans < 1:
            raise InputError(f"--max-plans must be at least 1, got {args.max_plans}")
        if args.grasp is not None and args.grasp < 0:
            raise InputError(f"--grasp must be a grasp number (0, 1, ...), got {args.grasp}")
    if args.command == "plot" and args.grasp < 0:
        raise InputError(f"--grasp must be a grasp number (0, 1, ...), got {args.grasp}")
    _check_output(getattr(args, "json", None), "--json")
    _check_output(getattr(args, "plot", None), "--plot", figure=True)
    _check_output(getattr(args, "out", None), "--out", figure=True)


def _prepare(args):
    _check_options(args)
    contour = load_contour(args.contour)
    gripper = load_gripper(args.gripper)
    check_scale(contour, gripper, where=str(args.contour))
    if args.finger_radius > 0:
        from .analysis import prepare_contour
        from .offset import offset_contour
        with _step(f"growing the outline by the finger radius {args.finger_radius * 1e3:.1f} mm"):
            contour = offset_contour(prepare_contour(contour), args.finger_radius)
    work = args.samples_per_span * contour.n ** 3
    if work > STRATUM_BUDGET:
        most = max(1, STRATUM_BUDGET // contour.n ** 3)
        raise InputError(f"--samples-per-span {args.samples_per_span} with {contour.n} control points is beyond the "
                         f"planner's budget (samples per span x n^3 <= {STRATUM_BUDGET:.3g}): use at most {most}")
    return contour, gripper


def _fmt_pose(p):
    return f"({p[0] * 1e3:7.2f}, {p[1] * 1e3:7.2f}) mm {math.degrees(p[2]):7.2f} deg"


def cmd_cage(args) -> int:
    contour, gripper = _prepare(args)
    report = _analyze(contour, gripper, args)
    d = report_to_dict(report, str(args.contour))
    print(f"contour {args.contour}: {report.contour.n} spans; gripper {gripper.to_dict()}; "
          f"finger radius {args.finger_radius * 1e3:.1f} mm")
    print(f"{len(report.grasps)} immobilizing grasp(s)"
          + (f" ({gripper.copies} relabelled copies each, one listed)" if gripper.copies > 1 else "")
          + ("; DEGENERATE shape (continuous families of critical points)" if report.degenerate else ""))
    print(f"{'#':>2} {'sigma0 mm':>9}  {'grasp pose':<36} {'puncture':<12} {'sigma1 mm':>9} {'depth mm':>8} "
          f"{'escape mm':>9} {'persist mm':>10}")
    for k, g in enumerate(report.grasps):
        if not g.certified:
            print(f"{k:>2} {g.sigma0 * 1e3:9.3f}  {_fmt_pose(g.grasp.pose):<36} UNCERTIFIED: {g.uncertified_reason}")
            continue
        kind = g.puncture.kind if g.puncture else "none"
        s1 = f"{g.sigma1 * 1e3:9.3f}" if g.puncture else f"{'-':>9}"
        esc = f"{g.escape_sigma * 1e3:9.3f}" if g.escape is not None else f"{'-':>9}"
        per = f"{g.persistence * 1e3:10.3f}" if g.death_sigma is not None else f"{'-':>10}"
        print(f"{k:>2} {g.sigma0 * 1e3:9.3f}  {_fmt_pose(g.grasp.pose):<36} {kind:<12} {s1} {g.cage_depth * 1e3:8.3f} "
              f"{esc} {per}" + (f"  (family of {g.family_size})" if g.family_size > 1 else ""))
    t = report.timings_s
    print("timings: " + ", ".join(f"{k} {v * 1e3:.0f} ms" for k, v in t.items()))
    if any(g.certified and g.puncture is None for g in report.grasps):
        bound = (f" (no cage exists above {report.caging_bound * 1e3:.1f} mm)" if math.isfinite(report.caging_bound)
                 else "")
        print(f"note: a grasp without a puncture has no escape below sigma_max = {gripper.sigma_max * 1e3:.1f} mm"
              f"{bound}: any opening up to sigma_max cages it")
    if any(not g.certified for g in report.grasps):
        print("note: an UNCERTIFIED grasp's cage could not be established; it is not a result and is never "
              "used for a target")
    if args.json:
        Path(args.json).write_text(json.dumps(d, indent=2) + "\n")
        print(f"report written to {args.json}")
    return 0


def cmd_plot(args) -> int:
    from .plot import plot_report
    contour, gripper = _prepare(args)
    report = _analyze(contour, gripper, args)
    if report.grasps and not (0 <= args.grasp < len(report.grasps)):
        raise InputError(f"--grasp {args.grasp} does not exist: the object has {len(report.grasps)} grasp(s) "
                         f"(0..{len(report.grasps) - 1})")
    with _step(f"drawing {args.out}"):
        out = plot_report(report, args.out, grasp=args.grasp)
    print(f"figure written to {out}")
    return 0


#: width of the ranking table's note column before it wraps onto continuation lines
NOTE_WIDTH = 60


def ranking_lines(report, rows, chosen, note_width: int = NOTE_WIDTH) -> list[str]:
    """The ranking table of ``target``: one line per ranked grasp; a note longer than ``note_width`` wraps at
    word boundaries onto continuation lines under the note column (no word is ever cut)."""
    head = f"{'rank':>4} {'grasp':>5} {'sigma0 mm':>9} {'cage top':>9} {'persist mm':>10} {'tolerance mm':>12}  "
    lines = [head + "note"]
    indent = " " * len(head)
    for k, r in enumerate(rows):
        g = report.grasps[r["grasp"]]
        top = f"{g.death_sigma * 1e3:9.3f}" if g.death_sigma is not None else f"{'stroke':>9}"
        per = f"{g.persistence * 1e3:10.3f}" if g.death_sigma is not None else f"{'-':>10}"
        note = "chosen" if r["grasp"] == chosen else (r["error"] or "")
        wrapped = textwrap.wrap(note, width=note_width, break_long_words=False, break_on_hyphens=False) or [""]
        lines.append(f"{k:>4} {r['grasp']:>5} {g.sigma0 * 1e3:9.3f} {top} {per} {r['tolerance'] * 1e3:12.3f}  "
                     f"{wrapped[0]}".rstrip())
        lines += [indent + w for w in wrapped[1:]]
    return lines


def cmd_target(args) -> int:
    from .target import TargetError, plan_target, rank_grasps
    contour, gripper = _prepare(args)
    report = _analyze(contour, gripper, args)
    if not report.grasps:
        raise TargetError("the object has no immobilizing grasp for this gripper: nothing to target")
    kw = dict(margin=args.margin, puncture_margin=args.puncture_margin, char_length=args.char_length)
    chosen = args.grasp
    if chosen is not None and not (0 <= chosen < len(report.grasps)):
        raise TargetError(f"grasp {chosen} does not exist: the report has {len(report.grasps)} grasp(s) "
                          f"(0..{len(report.grasps) - 1})")
    rows = rank_grasps(report, min_persistence=args.min_persistence, max_plans=args.max_plans, **kw)
    if chosen is None:
        chosen = next((r["grasp"] for r in rows if r["plan"] is not None), None)
        if chosen is None:
            why = "; ".join(f"grasp {r['grasp']}: {r['error']}" for r in rows) or (
                f"no certified grasp has a cage deeper than {args.min_persistence * 1e3:.2f} mm (--min-persistence)")
            raise TargetError("no grasp has a feasible target: " + why)
    row = next((r for r in rows if r["grasp"] == chosen), None)
    if row is None:   # a grasp asked for by --grasp outside the ranking (shallow): plan it anyway
        g = report.grasps[chosen]
        try:
            with _step(f"target search of grasp {chosen} (asked for, not ranked)"):
                p = plan_target(report, chosen, **kw)
            row = {"grasp": chosen, "plan": p, "tolerance": p.tolerance, "persistence": g.persistence,
                   "cage_depth": g.cage_depth, "error": None}
        except TargetError as e:
            raise TargetError(f"grasp {chosen}: {e}") from None
        rows.append(row)
    if row["plan"] is None:
        raise TargetError(f"grasp {chosen}: {row['error']}")
    plan = row["plan"]
    for line in ranking_lines(report, rows, chosen):
        print(line)
    shallow = len(report.grasps) - len(report.ranked(args.min_persistence))
    if shallow:
        print(f"({shallow} grasp(s) uncertified or with cages shallower than {args.min_persistence * 1e3:.2f} mm "
              "not ranked)")
    if len(plan.success) > 1:
        print(f"closing from the target ends in one of grasps {sorted(plan.success)} (grasp {chosen}'s cage has "
              "absorbed the others' below sigma_t)")
    print(f"target of grasp {chosen}: pose {_fmt_pose(plan.pose)}, sigma_t {plan.sigma_t * 1e3:.3f} mm")
    print(f"tolerance: {plan.tolerance * 1e3:.2f} mm ball (dx, dy, L_c dtheta; L_c = {plan.char_length * 1e3:.1f} mm), "
          f"{plan.tolerance_xy * 1e3:.2f} mm pure translation, {math.degrees(plan.tolerance_theta):.2f} deg pure rotation; "
          f"finger clearance {plan.clearance * 1e3:.2f} mm; naive target {plan.naive_tolerance * 1e3:.2f} mm")
    if args.json:
        doc = {"contour": str(args.contour), "gripper": gripper.to_dict(), "grasp": chosen,
               "target": {"pose": list(plan.pose), "sigma": plan.sigma_t},
               "tolerance_m": plan.tolerance, "tolerance_xy_m": plan.tolerance_xy,
               "tolerance_theta_rad": plan.tolerance_theta, "char_length_m": plan.char_length,
               "clearance_m": plan.clearance, "naive_tolerance_m": plan.naive_tolerance,
               "success_grasps": sorted(int(k) for k in plan.success),
               "min_persistence_m": args.min_persistence,
               "ranking": [{"grasp": r["grasp"], "tolerance_m": r["tolerance"], "cage_depth_m": r["cage_depth"],
                            "persistence_m": (None if not math.isfinite(r["persistence"]) else r["persistence"]),
                            "error": r["error"]} for r in rows]}
        Path(args.json).write_text(json.dumps(doc, indent=2) + "\n")
        print(f"target written to {args.json}")
    if args.plot:
        from .plot import plot_cage_slice
        with _step(f"drawing the cage slice {args.plot}"):
            fig = plot_cage_slice(report, plan, args.plot)
        print(f"figure written to {fig}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    ap = _Parser(prog="planner", description="Three-finger caging planner", epilog=EPILOG)
    ap.add_argument("-v", "--verbose", action="store_true",
                    help="debug logging (the details behind warnings) and progress lines on stderr")

    sub = ap.add_subparsers(dest="command", required=True)

    def common(p):
        p.add_argument("contour", help="*.contour.json (closed quadratic B-spline, metres; at most 300 control "
                                       "points, size 1 mm to 10 m, within 100 m of the origin)")
        p.add_argument("gripper", help="*.gripper.json (type and fields, metres)")
        p.add_argument("--finger-radius", type=float, default=0.0, metavar="R",
                       help="finger radius in metres: the outline is grown by R first (default 0: point fingers)")
        p.add_argument("--progress", dest="progress", action="store_true", default=None,
                       help="progress of the long steps (offset, analysis, each grasp's target search, figures) as "
                            "INFO lines on stderr (default: a status line only when stderr is a terminal)")
        p.add_argument("--no-progress", dest="progress", action="store_false", help="no progress output")
        p.add_argument("--samples-per-span", type=int, default=8, metavar="N",
                       help=f"samples per span for the three-finger stratum, 1..{MAX_SAMPLES_PER_SPAN} (default 8)")

    p = sub.add_parser("cage", help="immobilizing grasps and their punctures", epilog=EPILOG)
    common(p)
    p.add_argument("--json", metavar="OUT", help="write the caging report (JSON) to OUT")
    p.set_defaults(func=cmd_cage)
    p = sub.add_parser("target", help="caging target with maximal displacement tolerance, and the grasp ranking",
                       epilog=EPILOG)
    common(p)
    p.add_argument("--grasp", type=int, default=None, help="grasp to target (default: the most tolerant)")
    p.add_argument("--margin", type=float, default=0.0005,
                   help="finger clearance at the target and at every displacement the tolerance counts, m, >= 0 "
                        "(default 0.0005)")
    p.add_argument("--puncture-margin", type=float, default=0.15,
                   help="keep sigma_t below sigma_1 - this fraction of the cage depth, strictly between 0 and 1 "
                        "(default 0.15)")
    p.add_argument("--char-length", type=float, default=None,
                   help="L_c weighting dtheta, m, > 0 (default: the object's mean radius)")
    p.add_argument("--min-persistence", type=float, default=1e-3,
                   help="rank only grasps whose cage is at least this deep before it joins an older grasp's or the "
                        "outside, m (default 0.001: deeper than the ripples a camera outline carries)")
    p.add_argument("--max-plans", type=int, default=3, help="plan targets for the N most persistent grasps (default 3)")
    p.add_argument("--json", metavar="OUT", help="write the target and ranking as JSON")
    p.add_argument("--plot", metavar="PNG", help="draw the cage slice at sigma_t")
    p.set_defaults(func=cmd_target)
    p = sub.add_parser("plot", help="contact space, cage and grasp figure", epilog=EPILOG)
    common(p)
    p.add_argument("--grasp", type=int, default=0, help="which grasp's cage to shade (default 0)")
    p.add_argument("--out", default="cage.png", help="output image, type by suffix (.png, .pdf, .svg; default cage.png)")
    p.set_defaults(func=cmd_plot)
    return ap


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.WARNING,
                        format="%(levelname)s %(name)s: %(message)s")
    status = _setup_progress(getattr(args, "progress", None), args.verbose)
    try:
        return args.func(args)
    except (InputError, ContourError, GripperError) as e:
        _clear(status)
        print(f"error: {e}", file=sys.stderr)
        return EXIT_INPUT
    except ValueError as e:  # PlannerError and other meaningful refusals
        _clear(status)
        print(f"error: {e}", file=sys.stderr)
        return EXIT_INPUT
    finally:
        _clear(status)


def _clear(status) -> None:
    if isinstance(status, _StatusLine):
        status.clear()


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
