"""The 5-DOF stage that moves object b: a driver protocol and a synthetic stage.

The stage carries b's gripper: three translations (µm) and two tilts (rad),
the five degrees of freedom the paper's 5x5 gains imply.  Its coordinates are
b's end centre in the world frame and two tilt angles about world x and y,
with the tilt pivot at b's end centre (a simplification: a real stage's
pivot sits elsewhere, which only adds a known translation):

.. math::

    d^b(\\theta_x, \\theta_y) = R_y(\\theta_y) R_x(\\theta_x) \\hat z
    = (\\cos\\theta_x \\sin\\theta_y,\\; -\\sin\\theta_x,\\; \\cos\\theta_x \\cos\\theta_y).

A real stage implements :class:`StageDriver` (``read_state``, ``command``,
``stop``: nothing else is called); :class:`SyntheticStage` is the simulation
used by ``microservo servo``, which follows a :class:`SimulatedClock` that the
servo's source sets to each frame's time.  Its velocity follows the command
``u`` with a first-order lag of time constant :math:`\\tau`,

.. math::

    \\tau \\dot v + v = u,

the model of a carriage of mass :math:`m` and viscous damping :math:`c`
driven by the force :math:`c u` (:math:`\\tau = m / c`), discretised exactly
for a command held over each interval (:func:`first_order_lag`, which the
tracker's prediction uses too).  Two plants (:data:`PLANTS`) read ``u``
differently:

* ``velocity``: a velocity-commanded stage (a motor with its own velocity
  loop): a command beyond the speed limits is clipped (status ``saturated``);
* ``force``: the paper's section III, where ``u`` is the force applied (in
  units of the speed it sustains): nothing clips it.

Both stop at the travel limits, report their position to the resolution
(0.5 µm: the paper's Suguar KWG06030G stages) and take an optional seeded
velocity disturbance.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from microservo._validation import check_array, check_nonnegative, check_positive, check_unit_vector, check_vector
from microservo.recording_format import tilts_of_axis
from pipeline.messages import StageMessage, StageState

__all__ = [
    "PLANTS",
    "StagePose",
    "StageLimits",
    "StageReading",
    "StageDriver",
    "SimulatedClock",
    "SyntheticStage",
    "first_order_lag",
    "axis_and_jacobian",
    "axis_from_tilt",
    "axis_jacobian",
    "tilt_from_axis",
    "tilt_rate_to_omega",
    "tilt_rotation",
    "MotionStageStep",
]


#: How :class:`SyntheticStage` reads a command: a velocity its speed limits clip, or the paper's unclipped force.
PLANTS = ("velocity", "force")


@functools.lru_cache(maxsize=256)  # a run's steps take few distinct interval lengths (float differences of step times)
def first_order_lag(dt_s: float, lag_s: float) -> tuple[float, float, float, float]:
    r"""The exact discretisation of :math:`\tau \dot v + v = u` over ``dt_s`` with ``u`` held constant.

    Returns ``(f_pv, f_vv, b_p, b_v)`` of

    .. math::

        p_{k+1} = p_k + f_{pv} v_k + b_p u_k, \qquad v_{k+1} = f_{vv} v_k + b_v u_k,

    :math:`f_{vv} = e^{-\Delta t/\tau}`, :math:`b_v = 1 - f_{vv}`,
    :math:`f_{pv} = \tau b_v`, :math:`b_p = \Delta t - f_{pv}`; without a lag
    (:math:`\tau = 0`) the velocity is the command at once and the position
    moves by :math:`u \Delta t`.

    Examples
    --------
    >>> first_order_lag(0.02, 0.0)
    (0.0, 0.0, 0.02, 1.0)
    """
    dt = check_positive(dt_s, "dt_s")
    tau = check_nonnegative(lag_s, "lag_s")
    f_vv = math.exp(-dt / tau) if tau > 0 else 0.0
    b_v = 1.0 - f_vv
    f_pv = tau * b_v
    return f_pv, f_vv, dt - f_pv, b_v


def _tilt_trig(tilt_rad) -> tuple[float, float, float, float]:
    """cos theta_x, sin theta_x, cos theta_y, sin theta_y of tilts (theta_x, theta_y) (rad)."""
    return _trig(*check_vector(tilt_rad, "tilt_rad", 2).tolist())


def _trig(theta_x: float, theta_y: float) -> tuple[float, float, float, float]:
    """:func:`_tilt_trig` of two floats the caller has checked (or computed) itself."""
    return math.cos(theta_x), math.sin(theta_x), math.cos(theta_y), math.sin(theta_y)


def _axis(cx: float, sx: float, cy: float, sy: float) -> np.ndarray:
    return np.array([cx * sy, -sx, cx * cy])


def _jacobian(cx: float, sx: float, cy: float, sy: float) -> np.ndarray:
    return np.array([[-sx * sy, cx * cy], [-cx, 0.0], [-sx * cy, -cx * sy]])


def axis_from_tilt(tilt_rad) -> np.ndarray:
    """b's unit axis for tilts (theta_x, theta_y) (rad): ``R_y(theta_y) R_x(theta_x) z``."""
    return _axis(*_tilt_trig(tilt_rad))


def tilt_rotation(tilt_rad) -> np.ndarray:
    """The rotation ``R_y(theta_y) R_x(theta_x)`` (3x3) of tilts (theta_x, theta_y) (rad): b's axis is its last column."""
    cx, sx, cy, sy = _tilt_trig(tilt_rad)
    return np.array([[cy, sy * sx, sy * cx], [0.0, cx, -sx], [-sy, cy * sx, cy * cx]])


def axis_jacobian(tilt_rad) -> np.ndarray:
    """``d axis / d (theta_x, theta_y)`` (3x2) of :func:`axis_from_tilt`; its columns are orthogonal, of norms 1 and cos theta_x."""
    return _jacobian(*_tilt_trig(tilt_rad))


def axis_and_jacobian(theta_x: float, theta_y: float) -> tuple[np.ndarray, np.ndarray]:
    """:func:`axis_from_tilt` (3,) and :func:`axis_jacobian` (3x2) of the same tilts (rad), from one set of sines and cosines.

    The tilts are taken as they are, without :func:`axis_from_tilt`'s check: they are the caller's own state (a filter's,
    at every step).
    """
    trig = _trig(theta_x, theta_y)
    return _axis(*trig), _jacobian(*trig)


def tilt_from_axis(axis) -> np.ndarray:
    """Tilts (theta_x, theta_y) (rad) of a unit axis pointing up (``axis_z > 0``); inverse of :func:`axis_from_tilt`."""
    d = check_unit_vector(axis, "axis")
    if d[2] <= 0.0:
        raise ValueError(f"axis: expected an axis pointing up (z > 0) for the tilt stage, got {d.tolist()}")
    return np.array(tilts_of_axis(d))


def tilt_rate_to_omega(tilt_rad, tilt_rate_rad_s) -> np.ndarray:
    """World angular velocity (rad/s) of b for tilt rates (theta_x', theta_y').

    With ``R = R_y(theta_y) R_x(theta_x)``: ``omega = theta_y' y + theta_x' R_y(theta_y) x``.
    """
    _, ty = tilt_rad
    rx, ry = tilt_rate_rad_s
    return np.array([rx * math.cos(ty), ry, -rx * math.sin(ty)])


@dataclass(frozen=True)
class StagePose:
    """Where the stage holds b: end centre (µm, world) and tilts (rad)."""

    position_um: np.ndarray
    tilt_rad: np.ndarray

    def __post_init__(self):
        object.__setattr__(self, "position_um", check_vector(self.position_um, "position_um"))
        object.__setattr__(self, "tilt_rad", check_vector(self.tilt_rad, "tilt_rad", 2))

    @property
    def axis(self) -> np.ndarray:
        """:func:`axis_from_tilt` of the pose's tilts (checked when the pose was built, or a stage's own finite state)."""
        return _axis(*_trig(*self.tilt_rad.tolist()))

    @property
    def vector(self) -> np.ndarray:
        """The 5-vector (x, y, z in µm, theta_x, theta_y in rad) the controller works on."""
        return np.concatenate([self.position_um, self.tilt_rad])

    @classmethod
    def from_vector(cls, x) -> StagePose:
        x = check_vector(x, "x", 5)
        return cls._of_state(x)

    @classmethod
    def _of_state(cls, x: np.ndarray) -> StagePose:
        """The pose of a finite float64 5-vector (a stage's own state): ``from_vector`` without its checks."""
        pose = object.__new__(cls)
        object.__setattr__(pose, "position_um", x[:3])
        object.__setattr__(pose, "tilt_rad", x[3:])
        return pose


@dataclass(frozen=True)
class StageLimits:
    """Limits of the stage.

    Attributes
    ----------
    max_speed_um_s : float
        Largest speed of each translation axis.
    max_tilt_rate_rad_s : float
        Largest rate of each tilt.
    travel_um : ndarray, shape (3, 2)
        (min, max) of each translation axis, world µm.
    tilt_range_rad : ndarray, shape (2,)
        Largest |tilt| of each tilt axis.
    resolution_um : float
        Smallest step of a translation (the position is a multiple of it).
    resolution_rad : float
        Smallest step of a tilt.
    """

    max_speed_um_s: float = 5000.0
    max_tilt_rate_rad_s: float = 0.2
    travel_um: np.ndarray = field(default_factory=lambda: np.array([[-25_000.0, 25_000.0]] * 3))
    tilt_range_rad: np.ndarray = field(default_factory=lambda: np.array([0.7, 0.7]))
    resolution_um: float = 0.5
    resolution_rad: float = 1e-5

    def __post_init__(self):
        check_positive(self.max_speed_um_s, "max_speed_um_s")
        check_positive(self.max_tilt_rate_rad_s, "max_tilt_rate_rad_s")
        travel = check_array(self.travel_um, "travel_um", (3, 2))
        if np.any(travel[:, 0] >= travel[:, 1]):
            raise ValueError(f"travel_um: expected min < max on every axis, got {travel.tolist()}")
        object.__setattr__(self, "travel_um", travel)
        tilt = check_vector(self.tilt_range_rad, "tilt_range_rad", 2)
        if np.any(tilt <= 0) or np.any(tilt >= math.pi / 2):
            raise ValueError(f"tilt_range_rad: expected values in (0, pi/2), got {tilt.tolist()}")
        object.__setattr__(self, "tilt_range_rad", tilt)
        check_positive(self.resolution_um, "resolution_um")
        check_positive(self.resolution_rad, "resolution_rad")


@dataclass(frozen=True)
class StageReading:
    """What the stage reports: its pose, its velocity (µm/s, rad/s) and a status word.

    ``status`` is ``ok``, ``limit`` (a travel limit stopped an axis),
    ``saturated`` (the last command exceeded a velocity limit and was clipped),
    ``invalid_command`` (the last command was not finite and was replaced by
    zero) or ``stopped``.
    """

    pose: StagePose
    velocity: np.ndarray
    status: str


class StageDriver(Protocol):
    """What microservo needs from a 5-DOF stage; a real stage driver implements these three calls.

    Units: µm, µm/s, rad, rad/s, world frame (DESIGN.md).  Time is the
    driver's own: the loop reads the state once per frame and sends one
    command per frame; it never tells the driver what time it is.
    """

    def read_state(self) -> StageReading:
        """The stage's present pose, velocity and status."""

    def command(self, velocity_um_s, tilt_rate_rad_s) -> StageReading:
        """Set the velocity the stage should move at until the next command; return what it accepted."""

    def stop(self) -> None:
        """Bring the stage to rest (Ctrl-C, lost measurements, end of run)."""


class SimulatedClock:
    """The time (s) a :class:`SyntheticStage` has reached: set by the simulation (the servo's source), read by the stage."""

    def __init__(self, t_s: float = 0.0):
        self.t_s = float(t_s)

    def __call__(self) -> float:
        return self.t_s

    def advance(self, dt_s: float) -> None:
        """Let ``dt_s`` seconds pass."""
        self.t_s += check_nonnegative(dt_s, "dt_s")


class SyntheticStage:
    """A simulated 5-DOF stage (implements :class:`StageDriver`).

    The stage follows its ``clock``: every call first moves it from the time
    of the previous call to ``clock()`` under the command then in force.  The
    velocity follows the command with a first-order lag of time constant
    ``lag_s`` (:func:`first_order_lag`); the pose stops at the travel limits
    and is reported in multiples of the resolution (an encoder's steps: b
    itself moves continuously, :meth:`true_pose`).  With
    ``plant="velocity"`` a command beyond the speed limits is clipped; with
    ``plant="force"`` (the paper's) it is not.  ``disturbance_um_s`` adds
    seeded white velocity noise of that standard deviation to each
    translation, once per interval the stage moves.

    Parameters
    ----------
    pose : StagePose
        Initial pose.
    limits : StageLimits, optional
    lag_s : float, optional
        Time constant of the velocity response (s), >= 0.
    plant : str, optional
        One of :data:`PLANTS`.
    disturbance_um_s : float, optional
        Standard deviation of the velocity disturbance (µm/s), >= 0.
    seed : int, optional
        Seed of the disturbance.
    clock : callable, optional
        The simulated time in s (default: a new :class:`SimulatedClock` at 0, as ``self.clock``).
    """

    def __init__(
        self,
        pose: StagePose,
        limits: StageLimits | None = None,
        *,
        lag_s: float = 0.02,
        plant: str = "velocity",
        disturbance_um_s: float = 0.0,
        seed: int = 0,
        clock: Callable[[], float] | None = None,
    ):
        self.limits = limits or StageLimits()
        self.lag_s = check_nonnegative(lag_s, "lag_s")
        if plant not in PLANTS:
            raise ValueError(f"plant: expected one of {', '.join(PLANTS)}, got {plant!r}")
        self.plant = plant
        self.disturbance_um_s = check_nonnegative(disturbance_um_s, "disturbance_um_s")
        self.clock = clock if clock is not None else SimulatedClock()
        lim = self.limits  # per-axis forms of the limits, for the 5-vectors of every step
        self._resolution = np.array([lim.resolution_um] * 3 + [lim.resolution_rad] * 2)
        self._max_rate = np.array([lim.max_speed_um_s] * 3 + [lim.max_tilt_rate_rad_s] * 2) if plant == "velocity" else np.inf
        self._min_rate = -self._max_rate
        self._lo = np.concatenate([lim.travel_um[:, 0], -lim.tilt_range_rad])
        self._hi = np.concatenate([lim.travel_um[:, 1], lim.tilt_range_rad])
        self._x = pose.vector  # the stage's actual (continuous) state, 5
        self._v = np.zeros(5)
        self._cmd = np.zeros(5)
        self._status = "ok"
        self._rng = np.random.default_rng(seed)
        self._t = self.clock()

    def _quantize(self, x: np.ndarray) -> np.ndarray:
        return (x / self._resolution).round() * self._resolution

    def _follow_clock(self) -> None:
        """Move from the last call's time to the clock's: the lagged velocity moves the pose, limits apply."""
        now = self.clock()
        dt = now - self._t
        if dt <= 0:
            return
        self._t = now
        f_pv, f_vv, b_p, b_v = first_order_lag(dt, self.lag_s)
        x = self._x + f_pv * self._v + b_p * self._cmd
        self._v = f_vv * self._v + b_v * self._cmd
        if self.disturbance_um_s > 0:
            self._v[:3] += self._rng.normal(0.0, self.disturbance_um_s, 3)
        at_limit = (x < self._lo) | (x > self._hi)
        if at_limit.any():
            x = np.clip(x, self._lo, self._hi)
            self._v[at_limit] = 0.0
            self._status = "limit"
        self._x = x

    def read_state(self) -> StageReading:
        self._follow_clock()
        return StageReading(StagePose._of_state(self._quantize(self._x)), self._v.copy(), self._status)

    def true_pose(self) -> StagePose:
        """Where the stage really holds b (the simulation's ground truth; :meth:`read_state` reports it to the resolution)."""
        self._follow_clock()
        return StagePose._of_state(self._x)

    def command(self, velocity_um_s, tilt_rate_rad_s) -> StageReading:
        self._follow_clock()
        cmd = np.concatenate([np.asarray(velocity_um_s, float).reshape(3), np.asarray(tilt_rate_rad_s, float).reshape(2)])
        status = "ok"
        if not np.isfinite(cmd).all():
            cmd = np.zeros(5)
            status = "invalid_command"
        clipped = np.minimum(np.maximum(cmd, self._min_rate), self._max_rate)  # np.clip, without its dispatch
        if status == "ok" and (clipped != cmd).any():
            status = "saturated"
        self._cmd = clipped
        self._status = status
        reading = self.read_state()
        return StageReading(reading.pose, clipped.copy(), reading.status)

    def stop(self) -> None:
        self._follow_clock()
        self._cmd = np.zeros(5)
        self._v = np.zeros(5)
        self._status = "stopped"


class MotionStageStep:
    """The plant's step function (node ``plant`` of :data:`pipeline.loop.GRAPH`).

    Sends ``/control``'s command to a :class:`StageDriver`, through its protocol only.

    Writes ``/stage``: ``commanded`` is what the driver accepted (the pose
    when it accepted it, and the velocity it will move at until the next
    command), ``actual`` what it reports right after.  A NaN or
    out-of-range command never reaches a synthetic stage: it replaces or
    clips it and the status says so.
    """

    def __init__(self, stage: StageDriver):
        self.stage = stage
        # a synthetic stage's readings are the simulation's own finite float arrays and status words (Record.own: without
        # the checks); any other driver's go through the messages' checks
        own = isinstance(stage, SyntheticStage)
        self._state, self._message = (StageState.own, StageMessage.own) if own else (StageState, StageMessage)

    def __call__(self, step) -> StageMessage | None:
        control = step.messages.get("/control")
        if control is None:
            return None
        accepted = self.stage.command(control.u, control.u_tilt_rad_s or (0.0, 0.0))
        commanded = self._state(accepted.pose.position_um, accepted.velocity[:3], accepted.pose.tilt_rad, accepted.velocity[3:])
        reading = self.stage.read_state()
        actual = self._state(reading.pose.position_um, reading.velocity[:3], reading.pose.tilt_rad, reading.velocity[3:])
        status = accepted.status if accepted.status != "ok" else reading.status
        return self._message(step.t_ns, step.frame, status, commanded, actual)
