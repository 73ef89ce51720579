"""Error-tolerance experiments: many pick trials under controlled disturbances, caging against baselines,
the planner's prediction against the physics.

A **trial** (:class:`TrialSpec`) is object, gripper, strategy, seed and disturbance: a displacement
(dx, dy, dtheta) of the object after perception, a vibration (cell.pick.Vibration fields) during the
approach and the closing, depth noise of the camera and a calibration error of the camera's believed
pose (tx, ty, yaw). :func:`run_trial` runs it in its own PyBullet client and returns a JSON-able record:
the observed outcome with the distances that decide it, and the planner's predicted outcome for the same
disturbance. Trials are identified by a hash of their spec (:func:`trial_id`), so a rerun of an
experiment skips what is already in its results file.

Strategies (all judged against the same immobilizing grasp, the one the caging planner targets):

* ``caging``: planner.target's maximal-tolerance target inside the grasp's cage (cell.pick.plan_pick).
* ``direct``: the immobilizing grasp's own pose with the fingers opened ``direct_opening`` beyond
  sigma_0 (what a planner without caging does).
* ``naive``: the perceived centroid, theta = 0, opened to sigma_max - ``naive_margin``.

Predictions (codes and names of planner.target): the disturbance the planner is asked about is the
*effective* displacement, the rigid motion of the true object relative to where perception saw it: the
commanded displacement composed with the calibration error's bias (depth noise is not predicted).
Vibration and pushes are predicted through their displacement envelope (cell.sim.disturbance: the extra
translation of the object relative to the gripper while the fingers come down and close, from the
amplitude, frequency, ramp, push force, rate and duration, the object's mass and the table friction):
the outcome is then the one of the whole set 'effective displacement + envelope' (``PREDICTED`` only if
all of it closes into the grasp, ``finger-on-object`` if a finger meets the object anywhere in it), and
the record says what was assumed (``disturbance_model``, ``envelope``, ``predicted_nominal``,
``predicted_any_direction``, ``uncertain``). Below the grasp's puncture opening sigma_1 the prediction
is the cage-slice lookup (``caging``: planner.target.predict; ``direct``: a cage slice at its own opening, refined near the
grasp): inside the cage it is a guarantee; a finger whose disc overlaps the displaced (perceived)
contour, by the exact signed distance, predicts ``finger-on-object`` whatever the slice's raster cell
says. At or above sigma_1 (``naive``) no cage exists and the
prediction is the planner's quasi-static frictionless closing descent (planner.topology.descend) from
the displaced configuration, a model prediction without guarantee. Every record also holds the descent
prediction of every strategy (``predicted_descent``) as a cross-check of the slices.

Displacement units: ``"m"`` gives (dx, dy, dtheta) in m, m, rad; ``"tolerance"`` gives (a, b, c) in
multiples of the caging plan's tolerance t in the planner's metric (dx, dy, L_c dtheta):
dx = a t, dy = b t, dtheta = c t / L_c (so |(a, b, c)| = 1 is the edge of the tolerance ball).

Running many trials: :func:`run_experiment` expands an :class:`Experiment` (from TOML,
:func:`load_experiment`) and runs the missing trials on a pool of spawned worker processes (one PyBullet
client each) or on Ray, appending each record to ``results.jsonl`` (flush + fsync) as it finishes;
:func:`write_summary` writes ``summary.csv`` per strategy, condition and displacement bin.


Frames and units: the table frame (= the perceived contour's frame), metres, radians, seconds.
"""

from cell.experiments.backends import read_results
from cell.experiments.results import headline, is_error, summarize, wilson_interval, write_summary
from cell.experiments.runner import RunResult, run_experiment
from cell.experiments.schema import Experiment, load_experiment, parse_experiment
from cell.experiments.spec import (
                                   METRICS_FILE,
                                   OBSERVED_CLASSES,
                                   PLANS_DIR,
                                   PREDICTED_CLASSES,
                                   RESULTS_FILE,
                                   STRATEGIES,
                                   SUMMARY_FILE,
                                   ExperimentError,
                                   TrialSpec,
                                   calibration_bias,
                                   effective_displacement,
                                   trial_id,
)
from cell.experiments.trial import observed_class, run_trial

__all__ = [
    "STRATEGIES", "OBSERVED_CLASSES", "PREDICTED_CLASSES", "ExperimentError", "TrialSpec", "trial_id",
    "calibration_bias", "effective_displacement", "RESULTS_FILE", "SUMMARY_FILE", "METRICS_FILE", "PLANS_DIR",
    "run_trial", "observed_class", "Experiment", "load_experiment", "parse_experiment", "read_results",
    "run_experiment", "RunResult", "wilson_interval", "summarize", "write_summary", "headline", "is_error",
]
