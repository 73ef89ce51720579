"""The public entry point of the simulated cell: ``run_pick(PickConfig(...), keep_log=False) -> PickResult``.

A facade: the names below live in cell.core.config (the configuration and outcomes), cell.pipeline (the
hardware-independent stages) and cell.sim (the PyBullet cell and :func:`run_pick`).
"""
from cell.core.config import (
                              GRIPPER_DEFAULTS,
                              MESH_MARGIN,
                              PARK_Q,
                              SETUP_FAILURES,
                              CellLayout,
                              ConfigError,
                              Fault,
                              ObjectSpec,
                              Outcome,
                              PickConfig,
                              Vibration,
                              gui_available,
                              make_gripper_params,
                              object_contour,
)
from cell.pipeline.evaluate import GraspEvaluation, LiftCheck, classify, evaluate_grasp, lift_object
from cell.pipeline.execute import ClosingLog, MotionPlan, approach, close_gripper, plan_motion
from cell.pipeline.plan import PerceptionState, PickPlan, PlanError, grasp_angle_tolerance, perceive_object, plan_pick
from cell.pipeline.run import PickResult
from cell.sim.cell import Cell, apply_displacement, build_cell
from cell.sim.devices import CONTACT_CHANNELS, SimArm, SimCamera, SimClock, SimGripperDevice, SimTruth
from cell.sim.runner import run_pick

__all__ = [
    "Outcome", "Vibration", "PickConfig", "CellLayout", "ObjectSpec", "ConfigError", "PlanError", "Fault",
    "PickPlan", "MotionPlan", "ClosingLog", "GraspEvaluation", "LiftCheck", "PickResult", "Cell",
    "GRIPPER_DEFAULTS", "PARK_Q", "run_pick", "build_cell", "perceive_object", "plan_pick", "apply_displacement",
    "plan_motion", "approach", "close_gripper", "evaluate_grasp", "lift_object", "classify",
    "grasp_angle_tolerance", "gui_available", "make_gripper_params", "object_contour", "MESH_MARGIN",
    "SETUP_FAILURES", "PerceptionState", "SimCamera", "SimArm", "SimGripperDevice", "SimClock", "SimTruth",
    "CONTACT_CHANNELS",
]
