"""Three-finger caging planner (Davidson & Blake): pure geometry on numpy/scipy, no PyBullet.

Typical use::

    from planner import analyze, load_contour, gripper_from_dict
    report = analyze(load_contour("pear.contour.json"), gripper_from_dict({"type": "equilateral", "sigma_max": 0.12}))
"""
from .contour import Contour, ContourError
from .grippers import EquilateralGripper, Gripper, GripperError, ParallelJawGripper, TwoFingerGripper, gripper_from_dict
from .io import load_contour, load_gripper, report_to_dict
from .types import CagingReport, ContactChain, CriticalPoint, Grasp


def analyze(contour, gripper, **kwargs):
    """Full caging analysis (see :func:`planner.analyze.analyze`)."""
    from .analysis import analyze as _analyze
    return _analyze(contour, gripper, **kwargs)


__all__ = ["Contour", "ContourError", "Gripper", "GripperError", "EquilateralGripper", "ParallelJawGripper",
           "TwoFingerGripper", "gripper_from_dict", "load_contour", "load_gripper", "report_to_dict",
           "CagingReport", "ContactChain", "CriticalPoint", "Grasp", "analyze"]
