"""Run one pick of the simulated caging cell (headless by default) and print a short summary: the ``cell-pick``
command (``python scripts/run_cell.py`` is the same command).

    cell-pick                       # pear prism, equilateral gripper, seed 0
    cell-pick --object peanut --gripper parallel-jaw --displace 0.002 0 3
    cell-pick --object teddy        # a part of the pybullet_data library
    cell-pick --object bracket.stl --object-scale 0.001   # your part, file in millimetres
    cell-pick --vibration 0.002 8 --images out/ --json out/result.json
    cell-pick --scenario scenarios/pear_centred.toml --record out/run.npz

With ``--scenario FILE`` the run is described by a scenario file (cell.bench.scenario: the cell layout, the
parts, disturbances, job parameters and expectations); the per-field options are then not allowed.
The script prints the result, the commissioning checks and the verdict, and exits 0 when the scenario's
expectations are met, 1 when they are not, 2 for a bad file (one ``error:`` line on stderr).

Exit status without --scenario: 0 the object was picked in the predicted grasp; 1 the pick failed (other grasp, lost,
finger on the object, physics failure); 2 bad arguments or a run that could not be set up (object not
seen, unreachable target, no grasp), with one line ``error: ...`` on stderr. Everything the run does
lives in cell.pick (run_pick); this command only parses arguments and prints. A file argument that names a
shipped file by its repository path (``--scenario scenarios/pear_centred.toml``, ``--object
data/contours/star.contour.json``) is found from any working directory (cell.core.resources.resolve).
"""
from __future__ import annotations

import argparse
import contextlib
import json
import logging
import math
import os
import signal
import sys
from pathlib import Path


@contextlib.contextmanager
def _quiet_stderr():
    """Silence file descriptor 2 (pybullet prints its build time there at import), so that stderr carries
    nothing but this script's one-line errors."""
    try:
        sys.stderr.flush()
        saved = os.dup(2)
    except (OSError, ValueError):
        yield
        return
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 2)
        yield
    finally:
        os.dup2(saved, 2)
        os.close(saved)
        os.close(devnull)


with _quiet_stderr():
    import pybullet  # noqa: E402,F401

from cell.bench.scenario import ScenarioError, load_scenario, run_scenario
from cell.core import resources
from cell.core.config import ConfigError, PickConfig, Vibration, gui_available
from cell.sim.runner import run_pick

#: options that set PickConfig fields (not allowed with --scenario); their defaults are applied below
_FIELD_OPTIONS = ("object", "object_scale", "object_density", "object_mass", "outline_height", "pose", "height",
                  "gripper", "sigma_max", "c", "finger_radius", "seed", "displace", "vibration", "push",
                  "finger_friction", "lift_friction", "table_friction", "speed", "force", "lift_force", "target",
                  "time_step")

#: the planner's advice when no target clears the fingers, and what this command offers instead
_PLANNER_ADVICE = ": reduce the margin or the finger radius"
_OUR_ADVICE = ("no target keeps the fingers clear of the part inside its cage: try a smaller --finger-radius "
               "(or a part with a deeper cage)")


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # one line on stderr, status 2 (argparse prints usage too)
        sys.stderr.write(f"error: {message}\n")
        raise SystemExit(2)


def _parser() -> argparse.ArgumentParser:
    ap = _Parser(allow_abbrev=False, description="Perceive, plan, approach, close, evaluate and lift one object in the "
                             "simulated caging pick cell.")
    ap.add_argument("--scenario", metavar="FILE", default=None,
                    help="run a scenario file (TOML: cell layout, parts, disturbances, job, expectations); "
                         "excludes the per-field options below")
    ap.add_argument("--object", default=None,
                    help="what to pick: a shape name of planner.shapes (pear, peanut, rounded-l, star, ellipse, ...), "
                         "a *.contour.json file (an extruded prism), a part of the pybullet_data library (duck, "
                         "teddy, mug, lego, domino, random_urdfs/000 .. random_urdfs/999), or your own part "
                         "as an .obj, .stl or .urdf file (default: pear)")
    ap.add_argument("--object-scale", type=float, default=None, metavar="S",
                    help="for a mesh or URDF part: the file's units times S are metres (default 1 for files, e.g. "
                         "0.001 for a file in millimetres; a URDF's own mesh scale applies first; library parts "
                         "have their own default)")
    ap.add_argument("--object-density", type=float, default=None, metavar="KG_M3",
                    help="for a mesh or URDF part: density (kg/m^3); its mass is then density x its volume")
    ap.add_argument("--object-mass", type=float, default=None, metavar="KG",
                    help="the object's mass (kg), default 0.1 (a given --object-density replaces it)")
    ap.add_argument("--outline-height", type=float, default=None, metavar="M",
                    help="fingertip height at the grasp (m above the table): the planner plans on the outline of "
                         "the part above it (default: chosen per part, 30%% of a 3-D part's height, at least 5 mm; "
                         "5 mm and the top-face outline for a prism); the run report states it")
    ap.add_argument("--pose", nargs=3, type=float, metavar=("X", "Y", "THETA_DEG"), default=None,
                    help="object pose on the table: x, y (m) and theta (degrees); default 0.55 0 22.9")
    ap.add_argument("--height", type=float, default=None, help="prism height (m), default 0.03")
    ap.add_argument("--gripper", default=None, help="equilateral, parallel-jaw or two-finger (default: equilateral)")
    ap.add_argument("--sigma-max", type=float, default=None, help="gripper stroke (m)")
    ap.add_argument("--c", type=float, default=None, help="parallel-jaw finger spacing (m), default 0.07")
    ap.add_argument("--finger-radius", type=float, default=None, metavar="M",
                    help="radius of the gripper's cylindrical fingers (m), default 0.005")
    ap.add_argument("--seed", type=int, default=None, help="seeds every random draw of the run (default 0)")
    ap.add_argument("--displace", nargs=3, type=float, metavar=("DX", "DY", "DTHETA_DEG"), default=None,
                    help="move the object after perception: turn it by DTHETA (degrees) about its centroid, then "
                         "shift it by DX, DY (m)")
    ap.add_argument("--vibration", nargs=2, type=float, metavar=("AMP", "FREQ"), default=None,
                    help="shake the table during approach and closing: amplitude (m), frequency (Hz)")
    ap.add_argument("--push", nargs=2, type=float, metavar=("FORCE", "RATE"), default=None,
                    help="random pushes on the object during approach and closing: force (N), pushes per second")
    ap.add_argument("--finger-friction", type=float, default=None,
                    help="finger friction while closing (default 0: frictionless, as the theory assumes)")
    ap.add_argument("--lift-friction", type=float, default=None, help="finger friction for the lift (default 1.0)")
    ap.add_argument("--table-friction", type=float, default=None, help="object-table friction (default 0.4)")
    ap.add_argument("--speed", type=float, default=None, help="closing speed (m/s of sigma), default 0.01")
    ap.add_argument("--force", type=float, default=None,
                    help="finger drive force cap while closing (N); default 20 for a prism, 3 for a 3-D part "
                         "(a firm squeeze tips a light part over)")
    ap.add_argument("--lift-force", type=float, default=None, metavar="N",
                    help="finger drive force cap from the lift on (N); default the closing force for a prism, "
                         "20 for a 3-D part")
    ap.add_argument("--target", choices=("auto", "planner", "midpoint"), default=None,
                    help="caging target: planner.target if available (auto, the default), required, or the midpoint rule")
    ap.add_argument("--time-step", type=float, default=None, help="physics step (s), default 1/240")
    ap.add_argument("--gui", action="store_true", help="show the PyBullet GUI (needs a display)")
    ap.add_argument("--json", metavar="OUT", default=None, help="write the full result as JSON")
    ap.add_argument("--record", metavar="PATH", default=None,
                    help="write the run log (.npz: telemetry, camera frames, checks) there; its folder must exist")
    ap.add_argument("--images", metavar="DIR", default=None,
                    help="write camera.png (contour and planned fingers), grasp.png, final.png and run.gif into "
                         "the folder DIR (created if missing)")
    ap.add_argument("-v", "--verbose", action="count", default=0, help="log warnings (-v) or progress (-vv)")
    return ap


def main(argv=None) -> int:
    args = _parser().parse_args(argv)
    level = (logging.ERROR, logging.WARNING, logging.INFO)[min(args.verbose, 2)]
    logging.basicConfig(level=level, format="%(levelname)s %(name)s: %(message)s")
    logging.captureWarnings(True)
    if args.gui and not gui_available():
        sys.stderr.write("error: --gui needs a display (neither DISPLAY nor WAYLAND_DISPLAY is set)\n")
        return 2
    bad = _check_outputs(args)
    if bad:
        sys.stderr.write(f"error: {bad}\n")
        return 2
    if args.scenario is not None:
        given = [f"--{k.replace('_', '-')}" for k in _FIELD_OPTIONS if getattr(args, k) is not None]
        if given:
            sys.stderr.write(f"error: --scenario excludes {', '.join(given)} (set them in the scenario file)\n")
            return 2
        return _run_scenario(args)
    try:
        obj = _object_spec(args)
    except ValueError as exc:
        sys.stderr.write(f"error: {exc}\n")
        return 2
    gripper = args.gripper or "equilateral"
    if args.finger_radius is not None:
        gripper = {"kind": gripper, "finger_radius": args.finger_radius}
    kw = {"object": obj, "gripper": gripper, "sigma_max": args.sigma_max,
          "c": args.c, "seed": 0 if args.seed is None else args.seed, "target": args.target or "auto",
          "gui": args.gui, "images_dir": args.images, "record": args.record}
    pose = None if args.pose is None else (args.pose[0], args.pose[1], math.radians(args.pose[2]))
    displace = None if args.displace is None else (args.displace[0], args.displace[1], math.radians(args.displace[2]))
    optional = {"object_pose": pose, "object_height": args.height, "object_mass": args.object_mass,
                "outline_height": args.outline_height, "displacement": displace,
                "finger_friction": args.finger_friction, "lift_friction": args.lift_friction,
                "table_friction": args.table_friction, "closing_speed": args.speed, "force_limit": args.force,
                "lift_force": args.lift_force,
                "time_step": args.time_step}
    kw.update({k: v for k, v in optional.items() if v is not None})
    try:
        vib = {}
        if args.vibration is not None:
            vib.update(amplitude=args.vibration[0], frequency=args.vibration[1])
        if args.push is not None:
            vib.update(push_force=args.push[0], push_rate=args.push[1])
        config = PickConfig(vibration=Vibration(**vib), **kw)
    except ConfigError as exc:
        sys.stderr.write(f"error: {exc}\n")
        return 2
    if config.is_mesh_part and config.object.partition("?")[0] != "duck":
        from cell.sim.parts import PartError, load_part

        try:                          # import (or load from the cache) now: a bad part is one error line
            part = load_part(config.object)
        except PartError as exc:
            sys.stderr.write(f"error: {exc}\n")
            return 2
        for r in part.repairs:
            print(f"part: {r}")
    result = run_pick(config)
    _print_summary(result)
    if args.record is not None:
        _print_checks(result)
    if args.json and not _write_json(args.json, result.to_dict()):
        return 2
    for name, path in result.images.items():
        print(f"image {name}: {path}")
    if result.exit_code == 2:
        sys.stderr.write(f"error: {result.outcome.value}: {_reason(result.reason)}\n")
    return result.exit_code


def _object_spec(args) -> str:
    """The object spec of --object with --object-scale / --object-density folded in (ValueError if they are
    given for an object that is not a mesh part)."""
    from cell.core.meshes import MESHES
    from cell.sim.parts import PartError, part_spec

    obj = resources.resolve(args.object) if args.object else "pear"
    if args.object_scale is None and args.object_density is None:
        return obj
    if obj not in MESHES:
        raise ValueError(f"--object-scale and --object-density apply to mesh parts (.obj, .stl, .urdf files and the "
                         f"library), not {obj!r}")
    try:
        return part_spec(obj, args.object_scale, args.object_density)
    except PartError as exc:
        raise ValueError(f"--object-scale / --object-density: {exc}") from None


def _check_outputs(args) -> str | None:
    """Why an output path cannot be written (checked before any work), or None."""
    if args.record is not None:
        rec = Path(args.record)
        if rec.is_dir():
            return f"--record {args.record}: is a folder (give a file path, e.g. run.npz)"
        if not rec.parent.is_dir():
            return f"--record {args.record}: the folder {rec.parent} does not exist"
        if not os.access(rec.parent, os.W_OK):
            return f"--record {args.record}: the folder {rec.parent} is not writable"
    if args.images is not None:
        img = Path(args.images)
        if img.exists() and not img.is_dir():
            return f"--images {args.images}: is a file, not a folder"
        anc = next((a for a in (img, *img.parents) if a.exists()), None)
        if anc is not None and not anc.is_dir():
            return f"--images {args.images}: {anc} is a file, not a folder"
    if args.json is not None and Path(args.json).is_dir():
        return f"--json {args.json}: is a folder (give a file path)"
    return None


def _reason(reason: str) -> str:
    """The run's reason with the planner's per-grasp advice said once, naming this command's options."""
    if _PLANNER_ADVICE not in reason:
        return reason
    return reason.replace(_PLANNER_ADVICE, "") + f" ({_OUR_ADVICE})"


def _print_summary(result) -> None:
    """The result's summary; a run that could not be set up (exit 2) gives its reason once, on stderr."""
    lines = result.summary().splitlines()
    if result.exit_code == 2:
        lines[0] = f"outcome: {result.outcome.value}"
    print("\n".join(lines))


def _write_json(path: str, data) -> bool:
    """Write ``data`` as JSON to ``path``; False (after one ``error:`` line) if it cannot be written."""
    try:
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        Path(path).write_text(json.dumps(data, indent=2) + "\n")
    except OSError as exc:
        sys.stderr.write(f"error: cannot write {path}: {exc}\n")
        return False
    return True


def _print_checks(result) -> None:
    from cell.bench.commissioning import format_checks

    if getattr(result, "checks", None):
        print(format_checks(result.checks))


def _run_scenario(args) -> int:
    """--scenario FILE: load (exit 2 on a bad file), run, print result, checks and verdict; 0 met, 1 not."""
    import dataclasses

    try:
        scenario = load_scenario(resources.resolve(args.scenario))
    except ScenarioError as exc:
        sys.stderr.write(f"error: {exc}\n")
        return 2
    if args.gui:
        scenario = dataclasses.replace(scenario, config=dataclasses.replace(scenario.config, gui=True))
    try:
        sr = run_scenario(scenario, record=args.record, images_dir=args.images)
    except OSError as exc:
        sys.stderr.write(f"error: cannot write the run log {args.record}: {exc}\n")
        return 2
    print(f"scenario {scenario.name}: {scenario.description}" if scenario.description else f"scenario {scenario.name}")
    lines = sr.result.summary().splitlines()
    lines[0] = f"outcome: {sr.result.outcome.value} ({_reason(sr.result.reason)})"
    print("\n".join(lines))
    _print_checks(sr.result)
    if args.json and not _write_json(args.json, sr.to_dict()):
        return 2
    for name, path in sr.result.images.items():
        print(f"image {name}: {path}")
    if args.record is not None:
        print(f"run log: {args.record}")
    print(sr.verdict())
    return 0 if sr.passed else 1


def console_main() -> int:
    """The command (``cell-pick``, ``python scripts/run_cell.py``): :func:`main` on ``sys.argv``, with SIGPIPE at
    its default so that ``cell-pick | head`` ends quietly instead of a BrokenPipeError traceback."""
    if hasattr(signal, "SIGPIPE"):
        signal.signal(signal.SIGPIPE, signal.SIG_DFL)
    return main()


if __name__ == "__main__":
    raise SystemExit(console_main())
