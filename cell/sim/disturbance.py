"""The displacement envelope of the disturbances during the approach and the closing (table shake, pushes),
for the experiment's predictions (cell.experiments) and a single pick's (cell.sim.cell: :func:`caging_outcome`).

**What is modelled, and why an envelope.** The cell (cell.pick) shakes the table sinusoidally along one
horizontal axis ``u`` from the start of the vertical descent (ramped in over ``ramp`` s) until the grasp
settles, and pushes the object's centre of mass with random horizontal force pulses. The gripper is on
the arm, not on the table: relative to the fingers the object therefore translates (rotation and the
motion across ``u`` are below 0.06 mm / 0.06 deg in the simulator for the pear at 4 mm, 5 Hz). While the
fingers come down past the object's top and close, the object sweeps its excursion many times (the
descent crosses the 30 mm prism in about 0.7 s, 3.5 periods at 5 Hz): if a finger is anywhere in the swept
set, the descent ends ``finger-on-object``; once the fingers are at the object's height the cage slice's
component cannot be left without touching a finger, so if the whole swept set lies in the cage the
closing ends in the grasp. The prediction is therefore a set test on the planner's cage slice at
sigma_t: the trial's effective displacement plus every translation of the envelope, a segment
``[lo, hi] u`` (the shake, direction known) grown by a disc of radius ``push`` (pushes, any direction),
or a disc of radius ``max(-lo, hi) + push`` when the shake axis is unknown. A deterministic set test was
chosen over a Monte-Carlo of sampled disturbances because the shake is not a random displacement but a
sweep: every point of the segment is visited, so the outcome is decided by the worst point, not by a
draw; sampling would only add noise around the same answer. Where the closing prediction is the
planner's descent (no cage: the naive strategy) the experiment runs a few descents from the envelope's
extreme points instead (cell.experiments).

**The shake** (:func:`shake_excursion`): a 1-D Coulomb stick-slip model of the object (friction
coefficient mu = the object-table friction, the product PyBullet uses with the object's friction 1) on
the table driven as cell.pick commands it: x_t(t) = A e(t) sin(w t), e(t) = min(1, t / ramp), integrated
at the cell's physics time step or finer (at least 200 steps per period: coarser steps make a sliding
object drift by millimetres that a finer integration does not show). Each step the object takes the
table's velocity if friction can supply that change (|v_t - v_o| <= mu g dt), else it is accelerated
toward it at mu g. While A w^2 <= mu g the object rides the table and the excursion is [-A, A]; above it
the object slides, lags and can drift in the ramp. The envelope is that excursion hulled over this and
every smaller amplitude on a 0.05 mm grid (the amplitude rounded up to it; monotone in the amplitude by
construction, which a sliding object is not: a stronger shake can move it less, and the bound does not
credit that), at least
the table's own travel (the simulated table's PD position control overshoots the command: 1.6 % at 5 Hz,
:func:`sim_table_gain`), and widened for a sliding object, whose drift the 1-D model underestimates
against PyBullet (see :func:`shake_excursion`). 4 mm at 5 Hz on mu = 0.4 (g A w^2 = 1.02 mu g): envelope
[-4.16, 4.56] mm; the simulator's pear moved [-3.92, 4.34] mm (seed 0) and [-4.01, 4.31] mm (seed 1); at
2 mm (sticking) [-2.03, 2.05] mm against [-2.05, 2.04] mm.

**Pushes** (:func:`push_excursion`): a push of force F (N) for ``push_duration`` tau (s, whole physics
steps) on mass m (kg) moves the object only when F / m exceeds the friction deceleration left over by
the shake, dec = mu g - A w^2 (the worst phase; at least mu g / 4 when the shake alone makes the object
slide, an approximation there), by 1/2 a tau^2 + (a tau)^2 / (2 dec) with a = F / m - dec. The number of
pushes in the window is the ``quantile`` (99.9 %) of a Poisson count with mean push_rate x window_s, all
assumed aligned: radius = count x per-push displacement.

Units: m, s, kg, N, rad (world = table frame); the record's ``*_mm`` fields are in mm.
"""
from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from cell.core.config import PREDICTION_FINGER_MARGIN
from planner.target import OUTCOME_NAMES, displaced_gripper_poses, predict

__all__ = ["G", "AMPLITUDE_STEP", "Envelope", "envelope", "shake_excursion", "sim_table_gain", "push_excursion",
           "poisson_quantile", "segment_offsets", "set_offsets", "ENVELOPE_CLEARANCE", "ENVELOPE_MAX_POINTS",
           "envelope_outcome_code", "plan_envelope_step", "fit_offsets", "caging_outcome", "cell_envelope",
           "shallow_contact_uncertainty"]

G = 9.81                     #: m/s^2 (the simulator's gravity)
AMPLITUDE_STEP = 5e-5        #: m, the amplitude grid of the monotone hull (amplitudes are rounded up to it)
DEFAULT_WINDOW_S = 3.0       #: s, descent start to the end of the closing (pear: ~2.2 s descent + ~1 s closing)
DEFAULT_QUANTILE = 0.999     #: of the push count over the window
SIM_TABLE_F0 = 39.0          #: Hz, of the simulated shake table's overshoot model (sim_table_gain)


@dataclass(frozen=True)
class Envelope:
    """The extra object translation (relative to the gripper) the disturbance can cause during the
    descent and the closing, in the world (= table) frame.

    shake_lo <= 0 <= shake_hi (m): the object's excursion along the shake axis ``direction`` (rad from
    world x; None when unknown: then the excursion may be along any axis, either sign). push (m): radius
    of the pushes' displacement (any direction). direction_source: "config" (Vibration.direction),
    "cell" (the axis the cell drew for the trial from its seed, known to the experiment like the
    displacement), "unknown" or "none" (no shake). sliding: the shake alone exceeds friction
    (g A w^2 > mu g). amplitude_bound (m): the amplitude the hull was taken up to. n_pushes, push_each (m):
    the push count bound and the displacement of one push. friction, mass (kg), window_s (s), table_gain
    (the table's travel per commanded amplitude): what the bound assumed."""

    shake_lo: float = 0.0
    shake_hi: float = 0.0
    push: float = 0.0
    direction: float | None = None
    direction_source: str = "none"
    sliding: bool = False
    amplitude_bound: float = 0.0
    n_pushes: int = 0
    push_each: float = 0.0
    friction: float = 0.0
    mass: float = 0.0
    window_s: float = DEFAULT_WINDOW_S
    table_gain: float = 1.0

    @property
    def shake(self) -> float:
        """The shake's excursion radius (m), either sign."""
        return max(-self.shake_lo, self.shake_hi)

    @property
    def radius(self) -> float:
        """Radius (m) of the disc that holds the envelope whatever the shake axis."""
        return self.shake + self.push

    @property
    def zero(self) -> bool:
        return self.radius <= 0.0

    @property
    def known_direction(self) -> bool:
        return self.direction is not None

    def offsets(self, step: float) -> np.ndarray:
        """Translations (n, 2) (m) covering the envelope, on a lattice of ``step`` anchored at 0 (see
        :func:`set_offsets`): exactly [[0, 0]] for a zero envelope."""
        if self.direction is None:
            return set_offsets(None, 0.0, 0.0, self.radius, step)
        return set_offsets(self.direction, self.shake_lo, self.shake_hi, self.push, step)

    def direction_offsets(self, step: float, n_directions: int = 36) -> list[np.ndarray]:
        """For an unknown shake axis: the envelope's translations for each of ``n_directions`` axes evenly
        spaced in [0, pi) (the shake's excursion of either sign along it, plus the pushes' disc)."""
        r = self.shake
        return [set_offsets(math.pi * k / n_directions, -r, r, self.push, step) for k in range(n_directions)]

    def to_dict(self) -> dict:
        return {"shake_lo_mm": self.shake_lo * 1e3, "shake_hi_mm": self.shake_hi * 1e3, "push_mm": self.push * 1e3,
                "radius_mm": self.radius * 1e3, "direction": self.direction, "direction_source": self.direction_source,
                "sliding": self.sliding, "amplitude_bound_mm": self.amplitude_bound * 1e3,
                "n_pushes": self.n_pushes, "push_each_mm": self.push_each * 1e3, "table_friction": self.friction,
                "object_mass_kg": self.mass, "window_s": self.window_s, "table_gain": self.table_gain}


def _vib(vibration) -> dict:
    if vibration is None:
        return {}
    if isinstance(vibration, Mapping):
        return dict(vibration)
    return {k: getattr(vibration, k) for k in ("amplitude", "frequency", "direction", "push_force", "push_rate",
                                               "push_duration", "ramp")}


def envelope(vibration, *, table_friction: float, mass: float, direction: float | None = None,
             time_step: float = 1.0 / 240.0, window_s: float = DEFAULT_WINDOW_S,
             quantile: float = DEFAULT_QUANTILE, table_gain: float | None = None) -> Envelope:
    """The displacement envelope of ``vibration`` (a cell.core.config.Vibration or its fields as a mapping;
    None or {} = no disturbance) on an object of ``mass`` (kg) with object-table friction
    ``table_friction``. ``direction`` (rad): the shake axis the cell drew when the vibration leaves it
    open (None: unknown). time_step (s): the physics step the shake is integrated at; window_s (s): the
    time from the descent's start to the end of the closing (pushes); quantile: of the push count;
    table_gain: the table's amplitude per commanded amplitude (None: the simulated table's,
    :func:`sim_table_gain`; 1 for an ideal shaker)."""
    v = _vib(vibration)
    A = float(v.get("amplitude") or 0.0)
    f = float(v.get("frequency") or 0.0)
    ramp = float(v.get("ramp", 0.25) if v.get("ramp") is not None else 0.25)
    F = float(v.get("push_force") or 0.0)
    rate = float(v.get("push_rate") or 0.0)
    tau = float(v.get("push_duration") or 0.05)
    mu = float(table_friction)
    shaking = A > 0 and f > 0
    lo = hi = 0.0
    A_q = 0.0
    src = "none"
    axis = None
    gain = 1.0
    if shaking:
        lo, hi, A_q = shake_excursion(A, f, mu, ramp=ramp, time_step=time_step, window_s=window_s,
                                      table_gain=table_gain)
        gain = sim_table_gain(f) if table_gain is None else float(table_gain)
        if v.get("direction") is not None:
            axis, src = float(v["direction"]), "config"
        elif direction is not None:
            axis, src = float(direction), "cell"
        else:
            src = "unknown"
    acc = gain * A_q * (2 * math.pi * f) ** 2 if shaking else 0.0
    push, n, each = 0.0, 0, 0.0
    if F > 0 and rate > 0:
        push, n, each = push_excursion(F, rate, tau, mass, mu, shake_acceleration=acc, time_step=time_step,
                                       window_s=window_s, quantile=quantile)
    return Envelope(lo, hi, push, axis, src, bool(shaking and acc > mu * G), A_q, n, each, mu, float(mass),
                    float(window_s), gain)


def sim_table_gain(frequency: float) -> float:
    """The simulated shake table's amplitude per commanded amplitude: its PD position control overshoots,
    measured 1.006 at 3 Hz, 1.016 at 5 Hz, 1.058 at 10 Hz; modelled as 1 + (f / 39 Hz)^2 (>= measured)."""
    return 1.0 + (float(frequency) / SIM_TABLE_F0) ** 2


def shake_excursion(amplitude: float, frequency: float, friction: float, *, ramp: float = 0.25,
                    time_step: float = 1.0 / 240.0, window_s: float = DEFAULT_WINDOW_S,
                    table_gain: float | None = None) -> tuple[float, float, float]:
    """(lo, hi, A_q): the object's excursion (m, along the shake axis, lo <= 0 <= hi) over ``window_s``
    (module doc): the stick-slip model's excursion hulled over the amplitudes k x AMPLITUDE_STEP up to A_q
    (the amplitude rounded up to that grid), at least the table's own [-g A_q, g A_q] (g = ``table_gain``,
    None: :func:`sim_table_gain`), and, when the table's peak acceleration g A_q w^2 exceeds mu g (the
    object slides), widened by the factor 1 + min(1, g A_q w^2 / (mu g) - 1): the 1-D model underestimates
    the drift of a sliding object against PyBullet (6 mm at 5 Hz: 8.9 mm measured, 6.7 mm modelled).
    0 amplitude or frequency: (0, 0, 0). Monotone in the amplitude."""
    if amplitude <= 0 or frequency <= 0:
        return 0.0, 0.0, 0.0
    k = max(1, int(math.ceil(amplitude / AMPLITUDE_STEP - 1e-6)))
    gain = sim_table_gain(frequency) if table_gain is None else float(table_gain)
    dt = min(float(time_step), 1.0 / (200.0 * frequency))     # >= 200 steps per period
    lo, hi = _shake_hull(k, float(frequency), float(friction), float(ramp), dt, float(window_s), gain)
    A_q = k * AMPLITUDE_STEP
    lo, hi = min(lo, -gain * A_q), max(hi, gain * A_q)
    ratio = gain * A_q * (2 * math.pi * frequency) ** 2 / max(friction * G, 1e-12)
    if ratio > 1.0:
        widen = 1.0 + min(1.0, ratio - 1.0)
        lo, hi = lo * widen, hi * widen
    return lo, hi, A_q


@lru_cache(maxsize=64)
def _shake_hull(k: int, f: float, mu: float, ramp: float, dt: float, window_s: float,
                gain: float = 1.0) -> tuple[float, float]:
    amps = gain * AMPLITUDE_STEP * np.arange(1, k + 1)
    n = max(1, int(round(window_s / dt)))
    w = 2 * math.pi * f
    kk = np.arange(0, n + 1)
    env = np.minimum(1.0, kk * dt / max(ramp, dt))
    env[0] = 0.0
    xt = env * np.sin(w * kk * dt)                    # per unit amplitude
    vt = np.diff(xt) / dt                             # the table's velocity over each step
    dv_max = mu * G * dt
    vo = np.zeros_like(amps)
    xo = np.zeros_like(amps)
    lo = np.zeros_like(amps)
    hi = np.zeros_like(amps)
    for i in range(n):
        rel = amps * vt[i] - vo
        vo = np.where(np.abs(rel) <= dv_max, vo + rel, vo + np.sign(rel) * dv_max)
        xo = xo + vo * dt
        lo = np.minimum(lo, xo)
        hi = np.maximum(hi, xo)
    return float(lo.min()), float(hi.max())


def poisson_quantile(mean: float, q: float) -> int:
    """Smallest n with P(N <= n) >= q for N ~ Poisson(mean)."""
    if mean <= 0:
        return 0
    term = cdf = math.exp(-mean)
    n = 0
    while cdf < q and n < 100000:
        n += 1
        term *= mean / n
        cdf += term
    return n


def push_excursion(force: float, rate: float, duration: float, mass: float, friction: float, *,
                   shake_acceleration: float = 0.0, time_step: float = 1.0 / 240.0,
                   window_s: float = DEFAULT_WINDOW_S, quantile: float = DEFAULT_QUANTILE) -> tuple[float, int, float]:
    """(radius, count, per-push displacement) of the pushes (module doc), in m."""
    if force <= 0 or rate <= 0:
        return 0.0, 0, 0.0
    if mass <= 0:
        raise ValueError(f"object mass must be > 0 kg, got {mass!r}")
    dec = max(friction * G - shake_acceleration, 0.25 * friction * G)
    tau = max(1, int(round(duration / time_step))) * time_step
    a = force / mass - dec
    n = poisson_quantile(rate * window_s, quantile)
    if a <= 0:
        return 0.0, n, 0.0
    if dec <= 0:             # a frictionless table: nothing stops a pushed object
        return math.inf, n, math.inf
    each = 0.5 * a * tau ** 2 + (a * tau) ** 2 / (2 * dec)
    return n * each, n, each


def segment_offsets(direction: float, lo: float, hi: float, step: float) -> np.ndarray:
    """Translations s u (n, 2), u = (cos, sin)(direction), s = j step for j from floor(lo / step) to
    ceil(hi / step): a cover of the segment [lo, hi] u, nested when the segment grows."""
    j = np.arange(math.floor(lo / step + 1e-9), math.ceil(hi / step - 1e-9) + 1)
    u = np.array([math.cos(direction), math.sin(direction)])
    return (j * step)[:, None] * u[None, :]


def set_offsets(direction: float | None, lo: float, hi: float, radius: float, step: float) -> np.ndarray:
    """Translations (n, 2) covering the segment [lo, hi] u grown by a disc of ``radius`` (m): the segment
    cover of :func:`segment_offsets` when radius = 0, else every point of the lattice step Z^2 within
    radius + step / sqrt(2) of the segment (a direction of None: a disc of ``radius`` around 0). Sets
    grow with lo, hi and radius (nested covers): a set test on them is monotone."""
    if step <= 0:
        raise ValueError("step must be > 0")
    if radius <= 0:
        if direction is None or (lo >= 0 and hi <= 0):
            return np.zeros((1, 2))
        return segment_offsets(direction, lo, hi, step)
    if direction is None:
        lo = hi = 0.0
        u = np.array([1.0, 0.0])
    else:
        u = np.array([math.cos(direction), math.sin(direction)])
    reach = max(-lo, hi) + radius + step
    m = int(math.ceil(reach / step))
    g = np.arange(-m, m + 1) * step
    P = np.stack(np.meshgrid(g, g, indexing="xy"), -1).reshape(-1, 2)
    s = np.clip(P @ u, lo, hi)
    d = np.linalg.norm(P - s[:, None] * u[None, :], axis=1)
    return P[d <= radius + step / math.sqrt(2) + 1e-12]


#: m: an envelope point (and a displacement without disturbance) counts as clear of the part only if every finger
#: is this far from the perceived outline (cell.core.config.PREDICTION_FINGER_MARGIN; the cage slice's free space
#: has no such margin)
ENVELOPE_CLEARANCE = PREDICTION_FINGER_MARGIN
#: at most this many envelope points per set test (the lattice step doubles until it fits)
ENVELOPE_MAX_POINTS = 20000


def envelope_outcome_code(codes) -> int:
    """One outcome code (planner.target's: 0 predicted grasp, 1 other grasp, 2 escapes, 3 finger on the
    object) for a set of displacements the object sweeps: 0 when every one closes into the grasp; else 3 when
    a finger meets the object at any of them (it passes there while the fingers come down); else the most
    frequent of the others."""
    codes = np.asarray(codes, dtype=np.int64).ravel()
    if codes.size == 0 or (codes == 0).all():
        return 0
    if (codes == 3).any():
        return 3
    return int(np.bincount(codes[codes != 0], minlength=4).argmax())


def plan_envelope_step(plan) -> float:
    """Lattice step (m) of the envelope's set test on a planner.target.Plan: half the finest cell of its cage
    slices (1.5e-4 m without one)."""
    steps = list(plan.slice.steps[:2]) + (list(plan.fine_slice.steps[:2]) if plan.fine_slice is not None else [])
    return 0.5 * min(steps) if steps else 1.5e-4


def fit_offsets(make, step: float) -> tuple[np.ndarray, float]:
    """``make(step)`` -> envelope translations (n, 2); the step doubled until at most ENVELOPE_MAX_POINTS
    points. Returns (offsets, step used)."""
    offs = make(step)
    while len(offs) > ENVELOPE_MAX_POINTS:
        step *= 2.0
        offs = make(step)
    return offs, step


def caging_outcome(plan, contour, gripper, displacement, env: Envelope | None,
                   margin: float = ENVELOPE_CLEARANCE) -> dict:
    """The caging target's predicted outcome for ``displacement`` (dx, dy, dtheta; m, m, rad, object
    frame) plus the disturbance's envelope ``env``: the set test of the module doc on the cage slice of
    ``plan`` (a planner.target.Plan of the planner's ``contour`` and ``gripper``) at its opening, every finger
    ``margin`` (m, default ENVELOPE_CLEARANCE) clear of the perceived outline.
    Returns {"code", "outcome" (planner.target's name), "samples", "step_mm", "min_clearance_mm",
    "envelope" (env.to_dict())}; with a zero envelope the cage slice's own answer for the displacement, with the
    same finger ``margin``."""
    d0 = np.asarray(displacement, dtype=float)
    if env is None or env.zero:
        code = int(predict(plan, [list(d0)], contour, margin)[0])
        return {"code": code, "outcome": OUTCOME_NAMES.get(code, str(code)), "samples": 1, "step_mm": 0.0,
                "min_clearance_mm": None, "envelope": None if env is None else env.to_dict()}
    offs, step = fit_offsets(env.offsets, plan_envelope_step(plan))
    D = np.repeat(d0[None, :], len(offs), 0)
    D[:, :2] += offs
    poses = displaced_gripper_poses(plan.pose, D, tuple(float(v) for v in contour.centroid))
    clr = contour.signed_distance(gripper.fingers(poses, plan.sigma_t))[0].min(axis=-1)
    codes = np.where(clr - margin <= 0, 3, predict(plan, D)).astype(np.int64)
    code = envelope_outcome_code(codes)
    return {"code": code, "outcome": OUTCOME_NAMES.get(code, str(code)), "samples": int(len(offs)),
            "step_mm": step * 1e3, "min_clearance_mm": float(clr.min()) * 1e3, "envelope": env.to_dict()}


def outline_error_reasons(code: int, clearance: float, margin: float, error: float, code_grown: int) -> list[str]:
    """Why the perceived outline's error bound ``error`` (m) can change a prediction ``code`` (empty: it cannot):
    a finger passes ``clearance`` (m, the smallest over the displacement and envelope) within the error of the
    outline (-error < clearance < max(error, the set test's finger ``margin``)), or the set grown by a disc of
    radius ``error`` (raw finger test) gives ``code_grown`` != code. The one rule of a single pick's and an
    experiment's prediction."""
    reasons = []
    if error > 0 and -error < clearance < max(error, margin):
        reasons.append(f"a finger passes {clearance * 1e3:+.2f} mm from the perceived outline, within its error "
                       f"{error * 1e3:.2f} mm")
    if error > 0 and code_grown != code:
        reasons.append(f"{OUTCOME_NAMES.get(code_grown, str(code_grown))} within the outline's error of the "
                       "displacement")
    return reasons


def shallow_contact_uncertainty(code: int, shallow) -> list[str]:
    """Why a prediction ``code`` is uncertain because of the planned grasp's shallow contacts (PickPlan.shallow,
    cell.pipeline.contact_walls): only a prediction that the closing ends in the planned grasp (code 0) rests
    on those contacts; the lines say which fingers."""
    if code != 0 or not shallow:
        return []
    return [f"the planned grasp has a shallow contact: {line}" for line in shallow]


def caging_certainty(plan, contour, gripper, displacement, env: Envelope | None, error: float,
                     outcome: Mapping | None = None, shallow=()) -> dict:
    """Whether the perceived outline's error bound ``error`` (m) can change :func:`caging_outcome`'s prediction
    (:func:`outline_error_reasons`), or the planned grasp's ``shallow`` contacts (PickPlan.shallow) make it
    uncertain (:func:`shallow_contact_uncertainty`): {"uncertain", "uncertain_reasons", "outline_error_mm"}.
    ``outcome``: that prediction when the caller has it already (caging_outcome's dict for the same arguments)."""
    d0 = np.asarray(displacement, dtype=float)
    res = outcome if outcome is not None and "code" in outcome else caging_outcome(plan, contour, gripper, d0, env)
    code = res["code"]
    zero = env is None or env.zero
    if zero:
        pose = displaced_gripper_poses(plan.pose, [d0], tuple(float(v) for v in contour.centroid))
        clearance = float(contour.signed_distance(gripper.fingers(pose, plan.sigma_t))[0].min())
        margin = ENVELOPE_CLEARANCE
    else:
        clearance, margin = res["min_clearance_mm"] * 1e-3, ENVELOPE_CLEARANCE
    reasons = []
    if error > 0:
        grown = Envelope(push=error) if zero else dataclasses.replace(env, push=env.push + error)
        code_grown = caging_outcome(plan, contour, gripper, d0, grown, margin=0.0)["code"]
        reasons = outline_error_reasons(code, clearance, margin, error, code_grown)
    reasons += shallow_contact_uncertainty(code, shallow)
    return {"uncertain": bool(reasons), "uncertain_reasons": reasons, "outline_error_mm": error * 1e3}


def cell_envelope(config, cell) -> Envelope | None:
    """The Envelope of a pick's vibration and pushes (None when there are none) in the simulated ``cell``
    (cell.sim.cell.Cell): the object's true mass from the simulator, the object-table friction of the config
    (the object's own friction is 1, PyBullet multiplies them), the shake axis the config gives or, when it
    leaves it open, the one the cell drew for this pick."""
    vib = config.vibration
    if not vib.active:
        return None
    mass = float(config.object_mass)
    try:
        mass = float(cell.sim.dynamics_info(cell.object, -1)[0])
    except Exception:                                   # a cell without a PyBullet body: the config's mass
        pass
    drawn = float(cell.shake_dir) if vib.shaking and vib.direction is None else None
    return envelope(vib, table_friction=config.table_friction, mass=mass, direction=drawn, time_step=config.time_step)
