"""The pick pipeline: perceive -> plan -> motion -> approach -> close -> evaluate -> lift -> classify.

It drives a cell only through the hardware-shaped interfaces of :mod:`cell.core.interfaces` (camera, arm,
gripper, clock, phase listener, optional ground truth) and never imports PyBullet: the simulated
cell (cell.pick.run_pick) and a real or fake cell run the same code. Entry point:
``run_pipeline(hw, config) -> PickResult``; every stage is a small function with one job
(:func:`perceive_object`, :func:`plan_pick`, :func:`plan_motion`, :func:`approach`,
:func:`close_gripper`, :func:`evaluate_grasp`, :func:`lift_object`, :func:`classify`).

Frames and units: metres, radians, seconds; the table frame (z up, table top z = 0). The perceived
contour is in the table frame at perception time, so the planner's gripper poses are table-frame
gripper poses (x, y, theta), theta = the tcp yaw. After perception the object may move (displaced,
pushed, shaken); its rigid motion since perception, ``M``, comes from the cell's ObjectTruth when it
has one (else the object is assumed where it was perceived) and maps planner (perception-frame)
quantities to the current world.

Outcomes: see cell.core.config.Outcome (the strings are the reported values).
"""

from cell.pipeline.evaluate import GraspEvaluation, LiftCheck, classify, evaluate_grasp, lift_object
from cell.pipeline.execute import ClosingLog, MotionPlan, approach, close_gripper, motion_limits, plan_motion
from cell.pipeline.plan import (
                                STAGES,
                                PerceptionState,
                                PickPlan,
                                PlanError,
                                grasp_angle_tolerance,
                                perceive_object,
                                plan_pick,
)
from cell.pipeline.run import PickResult, PipelineRun, run_pipeline

__all__ = [
    "PerceptionState", "PickPlan", "PlanError", "perceive_object", "plan_pick", "grasp_angle_tolerance", "STAGES",
    "MotionPlan", "ClosingLog", "plan_motion", "approach", "close_gripper", "motion_limits", "GraspEvaluation",
    "LiftCheck", "evaluate_grasp", "lift_object", "classify", "PickResult", "run_pipeline", "PipelineRun",
]
