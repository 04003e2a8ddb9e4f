r"""Tracking each cylinder with Kalman filters (filterpy), and smoothing.

One object's measurement is the reconstructed end centre :math:`p` (µm) and
axis :math:`d`, with their 6x6 covariance.  Two kinds of filter estimate it.

**Driven by the stage** (b, when what moves it is known): a
:class:`~filterpy.kalman.KalmanFilter` with a control input,

.. math::

    s_{k+1} = F s_k + B u_k + w_k,

where every coordinate the input drives follows the stage's first-order lag
(:func:`pipeline.motion_stage.first_order_lag`, time constant
``stage_lag_s``): :math:`q_{k+1} = q_k + f_{pv} \dot q_k + b_p u_k`,
:math:`\dot q_{k+1} = f_{vv} \dot q_k + b_v u_k`.

* In ``servo`` (``driven="command"``) the state is the stage's own,
  :math:`s = (p, \dot p, \theta, \dot \theta)` with the tilts
  :math:`\theta = (\theta_x, \theta_y)` of :mod:`pipeline.motion_stage`, and
  :math:`u` is the velocity and the tilt rates the stage accepted at the
  previous step.  The prediction follows every commanded move exactly as the
  stage makes it, so the gate does not reject b while the controller pushes
  it.  The axis is measured through :math:`d = d(\theta)`, linearised at the
  prediction (an extended Kalman update: :math:`H = \partial d / \partial
  \theta`, :func:`pipeline.motion_stage.axis_jacobian`).
  The noise :math:`w` is white acceleration of ``driven_accel_um_s2`` (and
  ``driven_axis_accel_per_s2``, rad/s²): the motion the commands do not
  explain (``servo`` sets it from the stage's velocity disturbance).
* In ``process`` with the recording's stage columns
  (``driven="stage_position"``) b is where the recorded stage position
  :math:`s_k` puts it: :math:`p_k = s_k + o + j_k`, with the gripper's
  offset :math:`o` (constant up to a drift of ``driven_accel_um_s2``) and
  the recorded position's own error :math:`j_k` (white), as the state
  :math:`(o, j, d, \dot d)`; the measurement is :math:`z - s_k`.  The
  error's variance is what the recording shows: the spread of
  :math:`z - s` beyond the measurements' covariance, after 10 frames
  (``stage_noise_um`` before).  A stage that reports its position better
  than the images measure it makes :math:`p` as good as the average of all
  frames; a stage that reports it worse adds nothing (and is not rejected
  for it).  With the stage's tilts recorded too (:math:`\theta_k`, ``driven="stage_pose"``), the
  axis is b's axis in the gripper :math:`a` (constant up to the fixed
  model's drift ``fixed_axis_drift``: b sits in its gripper as a on its
  platform) turned by the stage, plus the recorded
  tilts' own error :math:`e_k` (white, in the state as :math:`j_k` is):
  :math:`d_k = R(\theta_k) a + e_k`
  (:func:`pipeline.motion_stage.tilt_rotation`: linear, :math:`H =
  (R(\theta_k), I)`); the error's variance is what the spread of
  :math:`R(\theta_k)^T d_k` shows, as for the position
  (``stage_tilt_noise_rad`` before), in the state
  :math:`(o, j, a, e)`.  Tilts better than the images make the
  axis as good as the average of all frames; without them it comes from
  the images alone (the IMM below, run beside it).

**A part that nothing moves** (a in ``servo``, ``a_fixed``: the platform
is never commanded): a :class:`~filterpy.kalman.KalmanFilter` on
:math:`s = (p, d)` with :math:`s_{k+1} = s_k + w_k`, a random walk of
``fixed_drift_um`` (and ``fixed_axis_drift``) per square root of a second
(:func:`fixed_model`).  Every frame adds to the average, and while b hides
a's end in both views the track keeps a where it was instead of losing it.

**From images alone** (a, and b without an input): filterpy's
:class:`~filterpy.kalman.IMMEstimator` on the state
:math:`(p, \dot p, \ddot p, d, \dot d, \ddot d)` of four models: constant
velocity (white acceleration ``accel_um_s2``; it carries the acceleration
along unused); two constant-acceleration models under a continuous white
jerk (:func:`_white_jerk`), a slow move's (``jerk_um_s3``) and a fast
manoeuvre's (``fast_jerk_um_s3``); and the stage's lag (Singer's model:
the acceleration dies out with ``stage_lag_s``, as a stage with a
first-order velocity lag approaches a new commanded velocity).  A model is
left with probability ``switch_probability`` per step; the lag model is
entered with ``lag_entry_probability`` and left with
``lag_exit_probability``.  One setting serves a part standing still and a
steady move (the CV model, whose small noise averages many frames), a move
from rest (the lag model follows the stage's approach to its speed, which
the CV model would take for its velocity and keep for twenty frames), an
accelerating one (the slow CA model follows it without lag and still
averages) and a fast one (the fast CA model: without it, a move faster than
the slow model's noise admits is rejected by the gate and the track
restarts again and again).

Gating: a measurement whose squared Mahalanobis distance from the
prediction :math:`y^T S^{-1} y` (the IMM's: from the nearest of its models'
predictions) exceeds the gate (the chi-square quantile at
``gate_probability`` for 6 degrees of freedom) is rejected and the filter
only predicts, as it does without a measurement.  After ``max_rejections``
rejections in a row the track restarts from the measurement.  The axis is
re-normalised in the reported pose; its covariance has no variance along
itself, so ``axis_floor`` is added there to keep :math:`S` invertible.

**Smoothing** (:func:`smooth`, offline), over each stretch from one
(re)start of the track to the next, through the steps without a
measurement.  The driven and the fixed filter: the Rauch-Tung-Striebel
backward pass with the input, :math:`x^s_k = x_k + C_k (x^s_{k+1} - F x_k -
B u_{k+1})`; with recorded stage positions, over a forward pass run again
with the position error's variance that the whole recording shows (the
first 10 frames were filtered with ``stage_noise_um``: kept, it let those
frames' estimates be their raw measurements).  The
IMM: a two-filter smoother, the forward IMM's estimate fused with the prior
of the same IMM run backwards over the reversed stretch (:func:`_fuse`;
for one linear model this equals the RTS smoother), where the two agree
(over the whole state); the backward IMM has no lag model (backwards in
time a stage's approach to its speed is no exponential decay).  The alternatives were
measured and lose (docs/servo-dynamics.md): each model's own RTS pass
combined with the mode probabilities carries the constant-velocity model's
straight line through an acceleration (errors of tens of µm on a
minimum-jerk move wherever that model's probability is not zero; Kim's
cross-model form still spikes at every mode switch); a fixed-lag smoother
only helps where the smoothed pose is needed while the run goes on, and
``process``, the smoother's user, has the whole sequence.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from filterpy.kalman import IMMEstimator, KalmanFilter
from numpy.linalg import _umath_linalg
from scipy.stats import chi2

from microservo._validation import check_array, check_positive
from pipeline.messages import ObjectPose, PosesMessage
from pipeline.motion_stage import axis_and_jacobian, axis_jacobian, first_order_lag, tilt_from_axis, tilt_rate_to_omega, tilt_rotation

__all__ = ["DRIVEN", "TrackConfig", "TrackParams", "TrackEstimate", "Tracker", "TrackStage", "smooth", "driven_model", "fixed_model",
           "imm_models"]

#: What drives b's filter: nothing (images alone: the IMM), the stage's commands (servo), the recorded stage positions,
#: the recorded stage positions and tilts.
DRIVEN = ("none", "command", "stage_position", "stage_pose")


@dataclass(frozen=True)
class TrackConfig:
    """Parameters of one object's filter.

    Attributes
    ----------
    dt_s : float
        Sample time (s).
    accel_um_s2, axis_accel_per_s2 : float
        The IMM's constant-velocity model: standard deviation of the white
        acceleration of the end centre (µm/s²) and of the axis (1/s²).
    jerk_um_s3, axis_jerk_per_s3 : float
        The IMM's constant-acceleration model of a slow move (a few hundred µm
        in 1-2 s): the continuous white jerk's intensity, the square root of
        its spectral density (µm/s³ and 1/s³ times √s: the standard deviation
        the acceleration's random walk reaches after one second).
    fast_jerk_um_s3, fast_axis_jerk_per_s3 : float
        The same for the IMM's second constant-acceleration model: a fast
        stage manoeuvre (a few hundred µm in half a second, whose minimum-jerk
        profile peaks at ``60 D / T³`` = 1.4e5-2.9e5 µm/s³).
    switch_probability : float
        The IMM's probability of leaving a model between two steps (spread over the others).
    lag_entry_probability, lag_exit_probability : float
        The IMM's probabilities of entering the lag model (out of
        ``switch_probability``) and of leaving it, per step.
    a_fixed : bool
        a stands on a platform that nothing moves (``servo``): a's filter is
        the fixed model (a constant pose with a slow drift) instead of the IMM,
        and it coasts through missing measurements without losing a.
    fixed_drift_um, fixed_axis_drift : float
        The fixed model's drift: standard deviation of the random walk of the
        end centre (µm) and of the axis (1) after one second.
    driven : str
        What drives b's filter (:data:`DRIVEN`); a is never driven.
    stage_lag_s : float
        Time constant of the stage's velocity response (s): the driven
        filter's (``driven="command"``) and the IMM's lag model (none at 0).
    driven_accel_um_s2, driven_axis_accel_per_s2 : float
        The driven filter's white acceleration: the motion the input does not explain.
    stage_noise_um : float
        The recorded stage positions' error per frame (µm, standard deviation
        per axis) until the recording itself shows it (``driven="stage_position"``).
    stage_tilt_noise_rad : float
        The same for the recorded tilts (rad): five times the images' axis
        error (0.0012°), a stage taken as worse than the images until the
        recording shows otherwise.
    gate_probability : float
        Probability mass inside the Mahalanobis gate.
    max_rejections : int
        Rejections in a row after which the track restarts.
    max_coast_steps : int
        Steps without an accepted measurement after which the track is ``lost``.
    axis_floor : float
        Variance added along the measured axis (1).
    start_velocity_std_um_s, start_accel_std_um_s2 : float
        Prior standard deviations of the end centre's velocity and acceleration
        at a (re)start: an unknown velocity of the order of a stage's speed
        (5 mm/s) and the acceleration of a fast micro-stage move (3000 µm/s²).
    start_axis_rate_std_per_s, start_axis_accel_std_per_s2 : float
        The same for the axis's rates (1/s, 1/s²).
    """

    dt_s: float = 0.02
    accel_um_s2: float = 1.0
    axis_accel_per_s2: float = 5e-4
    jerk_um_s3: float = 316.0
    axis_jerk_per_s3: float = 0.0316
    fast_jerk_um_s3: float = 2e5
    fast_axis_jerk_per_s3: float = 10.0
    switch_probability: float = 0.01
    lag_entry_probability: float = 0.0005
    lag_exit_probability: float = 0.2
    a_fixed: bool = False
    fixed_drift_um: float = 0.001
    fixed_axis_drift: float = 1e-7
    driven: str = "none"
    stage_lag_s: float = 0.02
    driven_accel_um_s2: float = 5.0
    driven_axis_accel_per_s2: float = 5e-4
    stage_noise_um: float = 0.5
    stage_tilt_noise_rad: float = 1e-4
    gate_probability: float = 0.9999
    max_rejections: int = 5
    max_coast_steps: int = 10
    axis_floor: float = 1e-8
    start_velocity_std_um_s: float = 5000.0
    start_accel_std_um_s2: float = 3000.0
    start_axis_rate_std_per_s: float = 0.2
    start_axis_accel_std_per_s2: float = 0.5

    def __post_init__(self):
        for name in ("dt_s", "accel_um_s2", "axis_accel_per_s2", "jerk_um_s3", "axis_jerk_per_s3", "fast_jerk_um_s3",
                     "fast_axis_jerk_per_s3", "fixed_drift_um", "fixed_axis_drift", "driven_accel_um_s2", "driven_axis_accel_per_s2",
                     "stage_noise_um", "stage_tilt_noise_rad", "axis_floor", "start_velocity_std_um_s", "start_accel_std_um_s2",
                     "start_axis_rate_std_per_s",
                     "start_axis_accel_std_per_s2"):
            check_positive(getattr(self, name), name)
        if not self.stage_lag_s >= 0:
            raise ValueError(f"stage_lag_s: expected a number >= 0, got {self.stage_lag_s}")
        if self.driven not in DRIVEN:
            raise ValueError(f"driven: expected one of {', '.join(DRIVEN)}, got {self.driven!r}")
        for name in ("gate_probability", "switch_probability", "lag_entry_probability", "lag_exit_probability"):
            if not 0.0 < getattr(self, name) < 1.0:
                raise ValueError(f"{name}: expected a number in (0, 1), got {getattr(self, name)}")
        if not self.lag_entry_probability < self.switch_probability:
            raise ValueError(f"lag_entry_probability: expected less than switch_probability ({self.switch_probability}), "
                             f"got {self.lag_entry_probability}")
        for name in ("max_rejections", "max_coast_steps"):
            if int(getattr(self, name)) != getattr(self, name) or getattr(self, name) < 1:
                raise ValueError(f"{name}: expected an integer >= 1, got {getattr(self, name)!r}")

    @functools.cached_property
    def gate(self) -> float:
        """Largest accepted squared Mahalanobis distance (computed once: the filters read it at every step)."""
        return _chi2(self.gate_probability, 6)


@dataclass(frozen=True)
class TrackParams(TrackConfig):
    """The track stage's parameters: :class:`TrackConfig` plus ``keep_history``.

    Attributes
    ----------
    keep_history : bool
        Remember every step, for :meth:`TrackStage.smoothed` (an offline run).
    """

    keep_history: bool = False


@dataclass(frozen=True)
class TrackEstimate:
    """One object's filtered estimate at one step.

    Attributes
    ----------
    end_center_um, velocity_um_s, axis, axis_rate_per_s : ndarray, shape (3,)
        Filtered state (``axis`` normalised).
    cov : ndarray, shape (6, 6)
        Covariance of (end centre, axis).
    status : str
        ``ok`` (updated with a measurement), ``predicted`` (no measurement),
        ``rejected`` (the measurement failed the gate), ``restarted``, or
        ``lost`` (no accepted measurement for ``max_coast_steps`` steps).
    nis : float
        The measurement's squared Mahalanobis distance (NaN without one).
    coast_steps : int
        Steps since the last accepted measurement.
    """

    end_center_um: np.ndarray
    velocity_um_s: np.ndarray
    axis: np.ndarray
    axis_rate_per_s: np.ndarray
    cov: np.ndarray
    status: str
    nis: float
    coast_steps: int


@functools.lru_cache(maxsize=16)
def _chi2(probability: float, dof: int) -> float:
    """The chi-square quantile at ``probability`` for ``dof`` degrees of freedom (a gate)."""
    return float(chi2.ppf(probability, dof))


class _Recorded(NamedTuple):
    """The recorded stage at one frame (``driven="stage_position"`` or ``"stage_pose"``): b's end centre (µm) and its
    velocity from the frame before (µm/s); with tilts (``stage_pose``), the tilts (rad), their rotation
    (:func:`pipeline.motion_stage.tilt_rotation`) and b's angular velocity from the frame before (rad/s, world)."""

    position_um: np.ndarray
    velocity_um_s: np.ndarray
    tilt_rad: np.ndarray | None = None
    rotation: np.ndarray | None = None
    omega_rad_s: np.ndarray | None = None


_NO_STAGE = _Recorded(np.zeros(3), np.zeros(3))


@dataclass(frozen=True)
class _Layout:
    """Where a filter's state keeps the end centre, its velocity, the axis (or the tilts) and its rate.

    With ``jitter`` the state holds b's offset from the recorded stage
    position in ``p`` and the recorded position's error of this frame in
    ``jitter``; the end centre is the stage position plus both, its velocity
    the stage's (``v`` is empty).  With ``axis_jitter`` too, ``d`` is the
    axis in the gripper, turned by the recorded tilts, and ``axis_jitter``
    their error at this frame.  ``dim`` is the state's length.
    """

    p: np.ndarray
    v: np.ndarray
    d: np.ndarray
    dv: np.ndarray
    dim: int
    tilt: bool = False  # d holds the stage's two tilts, dv their rates (the measured axis is d(theta))
    jitter: np.ndarray | None = None
    axis_jitter: np.ndarray | None = None

    @functools.cached_property
    def _measured(self) -> np.ndarray:
        """The state entries a measurement depends on: the end centre's (``p``, ``jitter``) and the axis's (``d``,
        ``axis_jitter``)."""
        none = np.arange(0)
        return np.concatenate([self.p, self.jitter if self.jitter is not None else none, self.d,
                               self.axis_jitter if self.axis_jitter is not None else none])

    @functools.cached_property
    def _h(self) -> np.ndarray:
        """The measurement Jacobian (6 x dim) without the tilts' block (read-only; the whole Jacobian when not ``tilt``)."""
        h = np.zeros((6, self.dim))
        h[np.arange(3), self.p] = 1.0
        if self.jitter is not None:
            h[np.arange(3), self.jitter] = 1.0
        if self.axis_jitter is not None:
            h[np.arange(3, 6), self.axis_jitter] = 1.0
        if not self.tilt:
            h[np.arange(3, 6), self.d] = 1.0
        h.flags.writeable = False
        return h

    @functools.cached_property
    def _whole(self) -> bool:
        """The measured entries are the whole state, in order (the fixed model's (p, d))."""
        return np.array_equal(self._measured, np.arange(self.dim))

    @functools.cached_property
    def _tilt_columns(self) -> slice:
        """The tilts' columns of the Jacobian (``d``, consecutive)."""
        return slice(int(self.d[0]), int(self.d[-1]) + 1)

    def measure(self, x: np.ndarray, stage: _Recorded = _NO_STAGE) -> tuple[np.ndarray, np.ndarray]:
        """The predicted measurement (end centre, axis) of state ``x`` and its Jacobian H (6 x dim); ``stage`` is the
        frame's recorded stage (``jitter`` layouts)."""
        if self.jitter is not None:
            center = x[self.p] + x[self.jitter] + stage.position_um
            if self.axis_jitter is None:
                return np.concatenate([center, x[self.d]]), self._h
            rotation = stage.rotation
            h = self._h.copy()
            h[3:, self.d] = rotation
            return np.concatenate([center, rotation @ x[self.d] + x[self.axis_jitter]]), h
        if self.tilt:
            axis, jacobian = axis_and_jacobian(*x[self.d].tolist())
            h = self._h.copy()
            h[3:, self._tilt_columns] = jacobian
            return np.concatenate([x[self.p], axis]), h
        return x.copy() if self._whole else x[self._measured], self._h

    @functools.cached_property
    def _measured_cov(self) -> tuple[np.ndarray, np.ndarray]:
        return np.ix_(self._measured, self._measured)

    def project(self, h: np.ndarray, p: np.ndarray) -> np.ndarray:
        """``h p h^T`` (6 x 6) of a Jacobian from :meth:`measure` and a state covariance, over the measured entries only
        (the IMM's ``h`` selects them: the block itself)."""
        block = p.copy() if self._whole else p[self._measured_cov]
        if not self.tilt and self.jitter is None:
            return block
        hm = h[:, self._measured]
        return hm @ block @ hm.T

    def pose(self, x: np.ndarray, p: np.ndarray, stage: _Recorded = _NO_STAGE) -> tuple:
        """End centre, velocity, unit axis, axis rate and the 6x6 covariance of (end centre, axis) of a state.

        ``stage`` is the frame's recorded stage (``jitter`` layouts).
        """
        measured, t = self.measure(x, stage)
        center = measured[:3]
        velocity = stage.velocity_um_s.copy() if self.jitter is not None else x[self.v] if len(self.v) else np.zeros(3)
        if self.tilt:
            axis, rate = measured[3:], t[3:, self.d] @ x[self.dv]  # (an F-ordered copy: matmul's numbers depend on the order)
        elif self.axis_jitter is not None:
            d = measured[3:]
            # d = R a: d' = omega x d (a is constant in the gripper)
            axis, rate = d / math.sqrt(d.dot(d)), np.cross(stage.omega_rad_s, d)
        else:
            d = x[self.d]
            axis, rate = d / math.sqrt(d.dot(d)), x[self.dv] if len(self.dv) else np.zeros(3)  # np.linalg.norm's dot
        return center, velocity, axis, rate, self.project(t, p)


#: (p, p', theta, theta'): b driven by the stage's commands
_COMMAND_LAYOUT = _Layout(np.arange(0, 3), np.arange(3, 6), np.arange(6, 8), np.arange(8, 10), 10, tilt=True)
#: (offset, jitter, d, d'): b at the recorded stage position plus a constant offset and the position's error
_STAGE_LAYOUT = _Layout(np.arange(0, 3), np.arange(0), np.arange(6, 9), np.arange(9, 12), 12, jitter=np.arange(3, 6))
#: (offset, jitter, a, axis jitter): the same, and b's axis in the gripper turned by the recorded tilts plus their error
_POSE_LAYOUT = _Layout(np.arange(0, 3), np.arange(0), np.arange(6, 9), np.arange(0), 12, jitter=np.arange(3, 6),
                       axis_jitter=np.arange(9, 12))
#: (p, d): a part that nothing moves (its rates are zero)
_FIXED_LAYOUT = _Layout(np.arange(0, 3), np.arange(0), np.arange(3, 6), np.arange(0), 6)
#: (p, p', p'', d, d', d''): the IMM
_IMM_LAYOUT = _Layout(np.arange(0, 3), np.arange(3, 6), np.arange(9, 12), np.arange(12, 15), 18)


def _inverse(a: np.ndarray) -> np.ndarray:
    """``np.linalg.inv`` of a float matrix: numpy's own LAPACK call (the same numbers, to the bit) without the
    error-state wrapper around it, which costs three times the 6x6 inverse itself.  A singular matrix goes to
    ``np.linalg.inv``, which raises its ``LinAlgError``: LAPACK's failure fills the whole result with NaN, so its first
    entry tells (a NaN there for any other reason goes to ``np.linalg.inv`` too, which gives what it gives)."""
    out = _umath_linalg.inv(a, signature="d->d")
    first = out.item(0)
    return out if first == first else np.linalg.inv(a)


def _solve(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``np.linalg.solve(a, b)`` of a float matrix and vector, as :func:`_inverse` is ``np.linalg.inv``."""
    out = _umath_linalg.solve1(a, b, signature="dd->d")
    first = out.item(0)
    return out if first == first else np.linalg.solve(a, b)


class _KalmanFilter(KalmanFilter):
    """filterpy's filter with the measurement's log-likelihood from its own ``S^-1`` (the IMM reads it at every update),
    and :func:`_inverse` as its inverse (filterpy's ``inv`` hook; its default, ``np.linalg.inv``, gives the same numbers).

    filterpy computes the log-likelihood through scipy's ``multivariate_normal``,
    which decomposes ``S`` again and costs half of an IMM step.
    """

    def __init__(self, **dims):
        super().__init__(**dims)
        self.inv = _inverse

    @property
    def log_likelihood(self) -> float:
        if self._log_likelihood is None:
            _, logdet = np.linalg.slogdet(2.0 * np.pi * self.S)
            self._log_likelihood = -0.5 * (float(self.y @ self.SI @ self.y) + logdet)
        return self._log_likelihood


def _white_accel(dt: float) -> np.ndarray:
    """Covariance of (p, p') after ``dt`` under a unit acceleration held over the step (discrete white acceleration)."""
    return np.array([[dt**4 / 4, dt**3 / 2], [dt**3 / 2, dt**2]])


def _white_jerk(dt: float) -> np.ndarray:
    r"""Covariance of (p, p', p'') after ``dt`` under a continuous white jerk of unit spectral density.

    :math:`Q = \int_0^{\Delta t} e^{A s} G G^T e^{A^T s} ds` with the
    integrator chain :math:`A` and :math:`G = (0, 0, 1)`: the continuous
    Wiener-process acceleration model (Bar-Shalom, Li and Kirubarajan,
    *Estimation with Applications to Tracking and Navigation*, 2001, §6.2.3).
    Unlike a jerk held constant over the step (whose :math:`Q` has rank one),
    it does not explain one frame's surprise as one jerk that moved position,
    velocity and acceleration in fixed proportion: a frame early in a fast
    stop no longer throws the acceleration estimate past the stop.
    """
    return np.array([[dt**5 / 20, dt**4 / 8, dt**3 / 6], [dt**4 / 8, dt**3 / 3, dt**2 / 2], [dt**3 / 6, dt**2 / 2, dt]])


def _blocks(*blocks: tuple[np.ndarray, int]) -> np.ndarray:
    """Block-diagonal matrix of per-coordinate blocks, each repeated for its coordinates (``kron(block, I_n)``)."""
    rows = sum(b.shape[0] * n for b, n in blocks)
    cols = sum(b.shape[1] * n for b, n in blocks)
    out = np.zeros((rows, cols))
    i = j = 0
    for b, n in blocks:
        out[i : i + n * b.shape[0], j : j + n * b.shape[1]] = np.kron(b, np.eye(n))
        i, j = i + n * b.shape[0], j + n * b.shape[1]
    return out


def _lagged(dt: float, lag_s: float) -> tuple[np.ndarray, np.ndarray]:
    """One coordinate's (F, B) blocks under the stage's first-order lag."""
    f_pv, f_vv, b_p, b_v = first_order_lag(dt, lag_s)
    return np.array([[1.0, f_pv], [0.0, f_vv]]), np.array([[b_p], [b_v]])


def driven_model(config: TrackConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(F, B, Q)`` of b's driven filter (see the module docstring).

    ``driven="command"``: state (p, p', theta, theta') (10), input (velocity,
    tilt rates) (5), every coordinate through the stage's lag.
    ``driven="stage_position"``: state (offset, jitter, d, d') (12), no input
    in the dynamics (the recorded position enters the measurement); the offset
    drifts by the driven noise, the jitter is white of ``stage_noise_um`` (the
    tracker replaces it by what the recording shows, :class:`Tracker`), the
    axis constant-velocity with a fast manoeuvre's acceleration (it only
    keeps the gate open: :class:`TrackStage` reports the IMM's axis).
    ``driven="stage_pose"``: state (offset, jitter, a, axis jitter) (12): the
    same, b's axis in the gripper as the fixed model's (a random walk of
    ``fixed_axis_drift``) and the recorded tilts' error, white of
    ``stage_tilt_noise_rad`` (replaced as the jitter is).
    """
    dt = config.dt_s
    qp, qd = config.driven_accel_um_s2**2 * _white_accel(dt), config.driven_axis_accel_per_s2**2 * _white_accel(dt)
    if config.driven == "command":
        f, b = _lagged(dt, config.stage_lag_s)
        return _blocks((f, 3), (f, 2)), _blocks((b, 3), (b, 2)), _blocks((qp, 3), (qd, 2))
    cv, white, jitter = np.array([[1.0, dt], [0.0, 1.0]]), np.zeros((1, 1)), np.full((1, 1), config.stage_noise_um**2)
    if config.driven == "stage_position":
        # the axis here only keeps the gate open for a turning part (a fast manoeuvre's acceleration); the
        # reported axis is the IMM's (TrackStage)
        f = _blocks((np.eye(1), 3), (white, 3), (cv, 3))
        q_axis = (config.fast_axis_jerk_per_s3 * dt) ** 2 * _white_accel(dt)
        q = _blocks((qp[:1, :1], 3), (jitter, 3), (q_axis, 3))
        return f, np.zeros((12, 0)), q
    if config.driven == "stage_pose":
        f = _blocks((np.eye(1), 3), (white, 3), (np.eye(1), 3), (white, 3))
        drift = np.full((1, 1), config.fixed_axis_drift**2 * dt)
        q = _blocks((qp[:1, :1], 3), (jitter, 3), (drift, 3), (np.full((1, 1), config.stage_tilt_noise_rad**2), 3))
        return f, np.zeros((12, 0)), q
    raise ValueError(f"driven_model: expected a driven configuration, got driven={config.driven!r}")


def fixed_model(config: TrackConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(F, B, Q)`` of the fixed model: state (p, d) (6), no input, each a random walk of its drift per second.

    :math:`s_{k+1} = s_k + w_k`, :math:`w_k` white with variances
    ``fixed_drift_um² dt`` and ``fixed_axis_drift² dt``.
    """
    dt = config.dt_s
    q = np.diag([config.fixed_drift_um**2 * dt] * 3 + [config.fixed_axis_drift**2 * dt] * 3)
    return np.eye(6), np.zeros((6, 0)), q


def _lag_transition(dt: float, lag_s: float) -> np.ndarray:
    r"""One coordinate's (p, p', p'') transition when the acceleration dies out with time constant ``lag_s`` (Singer's model).

    A stage with a first-order velocity lag (:func:`pipeline.motion_stage.first_order_lag`) approaching a held
    command :math:`u` has the acceleration :math:`\ddot p = (u - \dot p) / \tau`; in (p, p', p'') its exact step is
    :math:`\ddot p_{k+1} = f_{vv} \ddot p_k`, :math:`\dot p_{k+1} = \dot p_k + \tau b_v \ddot p_k`,
    :math:`p_{k+1} = p_k + \Delta t \dot p_k + \tau b_p \ddot p_k`.
    """
    _, f_vv, b_p, b_v = first_order_lag(dt, lag_s)
    return np.array([[1.0, dt, lag_s * b_p], [0.0, 1.0, lag_s * b_v], [0.0, 0.0, f_vv]])


def imm_models(config: TrackConfig, *, lag: bool = True) -> list[tuple[np.ndarray, np.ndarray]]:
    """``[(F, Q)]`` of the IMM's models, state (p, p', p'', d, d', d'') (18).

    Constant velocity; constant acceleration with a slow move's white jerk;
    constant acceleration with a fast manoeuvre's; with ``lag`` (and a
    ``stage_lag_s`` > 0), the stage's approach to a new velocity: the
    acceleration dies out with the stage's time constant
    (:func:`_lag_transition`) under the CV model's white acceleration.
    """
    dt = config.dt_s
    # the CV model carries the acceleration along without using it (a random walk of the slow CA model's white
    # jerk): the CA model, mixed from a CV track, keeps the acceleration it last knew instead of a zero
    cv = np.array([[1.0, dt, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
    ca = np.array([[1.0, dt, dt**2 / 2], [0.0, 1.0, dt], [0.0, 0.0, 1.0]])
    q_cv, q_cv_axis = (np.zeros((3, 3)), np.zeros((3, 3)))
    q_cv[:2, :2] = config.accel_um_s2**2 * _white_accel(dt)
    q_cv_axis[:2, :2] = config.axis_accel_per_s2**2 * _white_accel(dt)
    q_cv[2, 2], q_cv_axis[2, 2] = config.jerk_um_s3**2 * dt, config.axis_jerk_per_s3**2 * dt
    models = [
        (_blocks((cv, 3), (cv, 3)), _blocks((q_cv, 3), (q_cv_axis, 3))),
        *((_blocks((ca, 3), (ca, 3)), _blocks((jerk**2 * _white_jerk(dt), 3), (axis_jerk**2 * _white_jerk(dt), 3)))
          for jerk, axis_jerk in ((config.jerk_um_s3, config.axis_jerk_per_s3), (config.fast_jerk_um_s3, config.fast_axis_jerk_per_s3))),
    ]
    if lag and config.stage_lag_s > 0:
        q_lag, q_lag_axis = q_cv.copy(), q_cv_axis.copy()
        q_lag[2, 2], q_lag_axis[2, 2] = config.accel_um_s2**2, config.axis_accel_per_s2**2
        f_lag = _lag_transition(dt, config.stage_lag_s)
        models.append((_blocks((f_lag, 3), (f_lag, 3)), _blocks((q_lag, 3), (q_lag_axis, 3))))
    return models


def _switch_matrix(config: TrackConfig, n: int, *, lag: bool) -> np.ndarray:
    """The IMM's Markov matrix ``[from, to]`` over ``n`` models.

    Each model is left with ``switch_probability``, spread evenly over the
    others; with ``lag`` (the last model is the lag model) that model is
    entered with ``lag_entry_probability`` (out of the leaving model's
    ``switch_probability``) and left with ``lag_exit_probability``: a stage's
    approach to a new velocity is rare and lasts a few time constants.
    """
    p = config.switch_probability
    if not lag:
        return np.full((n, n), p / (n - 1)) + (1.0 - p - p / (n - 1)) * np.eye(n)
    m = np.full((n, n), (p - config.lag_entry_probability) / (n - 2))
    m[:, -1] = config.lag_entry_probability
    m[-1, :] = config.lag_exit_probability / (n - 1)
    np.fill_diagonal(m, 0.0)
    np.fill_diagonal(m, 1.0 - m.sum(axis=1))
    return m


@dataclass
class _Spread:
    """The spread of a residual that is constant between two starts of the track (b's offset from the recorded stage
    position; b's axis in the gripper), beyond the measurement's own variance.

    Each stretch's count ``n`` and running ``mean`` (Welford's), over all
    stretches the sum ``m2`` of squared deviations from their means, its
    degrees of freedom, the count of frames and the sum of the measurement's
    variance per dimension.  ``dims``: the residual's dimensions that carry
    the error (a unit axis: the two across it).
    """

    dims: int
    n: int = 0
    mean: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(3))
    m2: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(3))
    dof: int = 0
    count: int = 0
    r_sum: float = 0.0

    def restart(self) -> None:
        """A new stretch: a new offset (axis) about which the residual spreads."""
        self.n, self.mean = 0, np.zeros(3)

    def observe(self, e: np.ndarray, r_var: float) -> None:
        """One frame's residual ``e`` (3,) and its measurement's variance per dimension."""
        self.n += 1
        delta = e - self.mean
        self.mean = self.mean + delta / self.n
        self.m2 = self.m2 + delta * (e - self.mean)
        self.dof += self.n > 1
        self.count += 1
        self.r_sum += r_var

    def variance(self, prior: float, floor: float) -> float:
        """The error's variance per dimension that the spread shows, once 10 frames show it (``prior`` before), at
        least ``floor``."""
        if self.dof < 9:
            return prior
        return max(float(np.sum(self.m2)) / self.dims / self.dof - self.r_sum / self.count, floor)


class Tracker:
    """One object's filter: driven by an input (``driven``), the fixed model (``fixed``) or the IMM from images alone.

    Call :meth:`step` once per frame with the measurement or ``None`` (and,
    when driven, the input that moved the object since the previous frame).
    With ``keep_history`` it keeps what :func:`smooth` needs (an offline
    run); a closed loop does not.  A fixed track is never ``lost``: without
    measurements it stays where the part was.  ``jitter_var_um2`` (µm²) and
    ``tilt_var_rad2`` (rad²), if given, are the recorded stage position's and
    tilts' error variances at every frame instead of what the frames show as
    they come (the smoother's re-run).
    """

    def __init__(self, config: TrackConfig | None = None, *, driven: bool = False, fixed: bool = False, keep_history: bool = True,
                 jitter_var_um2: float | None = None, tilt_var_rad2: float | None = None, lag_model: bool = True):
        self.config = config or TrackConfig()
        self._pinned = (jitter_var_um2, tilt_var_rad2)
        self.driven = driven and self.config.driven != "none"
        self.fixed = fixed and not self.driven
        self.imm = not (self.driven or self.fixed)
        self.keep_history = keep_history
        if self.driven:
            self.layout = {"command": _COMMAND_LAYOUT, "stage_position": _STAGE_LAYOUT, "stage_pose": _POSE_LAYOUT}[self.config.driven]
            f, self._b, q = driven_model(self.config)
            self.models = [(f, q)]
        elif self.fixed:
            self.layout = _FIXED_LAYOUT
            f, self._b, q = fixed_model(self.config)
            self.models = [(f, q)]
        else:
            self.layout = _IMM_LAYOUT
            self.models = imm_models(self.config, lag=lag_model)
            # [from, to]; a fourth model is the lag model
            self._switch = _switch_matrix(self.config, len(self.models), lag=len(self.models) == 4)
        self._dim = self.models[0][0].shape[0]
        if not self.imm:
            self._no_input = np.zeros(self._b.shape[1])  # the input of a prediction without one (filterpy only reads it)
            self._no_input.flags.writeable = False
        self._filter: KalmanFilter | IMMEstimator | None = None
        self._rejections = 0
        self._coast = 0
        # the recorded stage (stage_position, stage_pose): this frame's position, tilts and rates; the spreads of
        # (measured end centre - stage position) and of the measured axis turned into the gripper (stage_pose)
        self._stage = _NO_STAGE
        self._spread, self._tilt_spread = _Spread(3), _Spread(2)
        #: after each step: the filtered (x, P), the input's effect B u that led to it, the measurement (z, R)
        #: it was given (None without one), the recorded stage (:class:`_Recorded`) and the Q it was predicted with
        self.history: list[tuple] = []
        self.statuses: list[str] = []  # the filter's status at each history entry
        self.starts: list[int] = []  # history entries at which the track started or restarted

    # -- the filters ---------------------------------------------------------------------------------------------

    @property
    def jitter_var_um2(self) -> float:
        """The recorded stage position's error variance (µm²) as the tracker now takes it: what (end centre - stage
        position) spreads about its mean beyond the measurement, once 10 frames show it (the spread of each
        stretch between two starts about its own mean: a restart may be a new offset); ``stage_noise_um`` squared
        before (at least 1e-6 µm²); the ``jitter_var_um2`` the tracker was built with, if any (the smoother's)."""
        pinned = self._pinned[0]
        return pinned if pinned is not None else self._spread.variance(self.config.stage_noise_um**2, 1e-6)

    @property
    def tilt_var_rad2(self) -> float:
        """The recorded tilts' error variance (rad² per direction across the axis), as :attr:`jitter_var_um2`: what
        the measured axis turned into the gripper spreads about its mean beyond the measurement; ``stage_tilt_noise_rad``
        squared before (at least 1e-14 rad²: 0.1 µrad)."""
        pinned = self._pinned[1]
        return pinned if pinned is not None else self._tilt_spread.variance(self.config.stage_tilt_noise_rad**2, 1e-14)

    def _observe_spread(self, z: np.ndarray, r: np.ndarray) -> None:
        self._spread.observe(z[:3] - self._stage.position_um, float(np.trace(r[:3, :3])) / 3)
        if self.layout.axis_jitter is not None:
            d = z[3:] / math.sqrt(z[3:].dot(z[3:]))
            across = float(np.trace(r[3:, 3:]) - d @ r[3:, 3:] @ d)  # the two directions across the axis (not the floor)
            self._tilt_spread.observe(self._stage.rotation.T @ d, across / 2)  # (unit: no spread along it)

    def _start(self, z: np.ndarray, r: np.ndarray) -> bool:
        """(Re)start from a measurement; False when the driven filter's tilts cannot hold its axis (pointing down) or no
        stage position was recorded yet to measure b's offset from."""
        lay = self.layout
        if lay.jitter is not None and self._stage is _NO_STAGE:
            return False
        x0 = np.zeros(self._dim)
        p0 = np.zeros((self._dim, self._dim))
        x0[lay.p] = z[:3]
        p0[np.ix_(lay.p, lay.p)] = r[:3, :3]
        if lay.jitter is not None:
            # the offset from this frame (its error: the measurement's and the stage's), the stage's error unknown;
            # the spread about a new offset starts again
            self._spread.restart()
            self._tilt_spread.restart()
            var = self.jitter_var_um2 * np.eye(3)
            x0[lay.p] = z[:3] - self._stage.position_um
            p0[np.ix_(lay.p, lay.p)] = r[:3, :3] + var
            p0[np.ix_(lay.jitter, lay.jitter)] = var
            p0[np.ix_(lay.p, lay.jitter)] = p0[np.ix_(lay.jitter, lay.p)] = -var
        if lay.axis_jitter is not None:
            # the measured axis turned back into the gripper (its error: the measurement's and the tilts'), as the offset
            rotation, var = self._stage.rotation, self.tilt_var_rad2
            x0[lay.d] = rotation.T @ z[3:]
            p0[np.ix_(lay.d, lay.d)] = rotation.T @ (r[3:, 3:] + var * np.eye(3)) @ rotation
            p0[np.ix_(lay.axis_jitter, lay.axis_jitter)] = var * np.eye(3)
            p0[np.ix_(lay.d, lay.axis_jitter)] = -var * rotation.T
            p0[np.ix_(lay.axis_jitter, lay.d)] = -var * rotation
        elif lay.tilt:
            if not z[5] > 0:
                return False
            x0[lay.d] = tilt_from_axis(z[3:] / np.linalg.norm(z[3:]))
            pinv = np.linalg.pinv(axis_jacobian(x0[lay.d]))
            p0[np.ix_(lay.d, lay.d)] = pinv @ r[3:, 3:] @ pinv.T
        else:
            x0[lay.d] = z[3:]
            p0[np.ix_(lay.d, lay.d)] = r[3:, 3:]
        p0[lay.v, lay.v] = self.config.start_velocity_std_um_s**2
        p0[lay.dv, lay.dv] = self.config.start_axis_rate_std_per_s**2
        if not self.imm:
            kf = _KalmanFilter(dim_x=self._dim, dim_z=6, dim_u=self._b.shape[1])
            (kf.F, q), kf.B = self.models[0], self._b
            kf.Q = q.copy()
            kf.x, kf.P = x0, p0
            self._filter = kf
            return True
        p0[lay.v + 3, lay.v + 3] = self.config.start_accel_std_um_s2**2
        p0[lay.dv + 3, lay.dv + 3] = self.config.start_axis_accel_std_per_s2**2
        filters = []
        for f, q in self.models:
            kf = _KalmanFilter(dim_x=self._dim, dim_z=6)
            kf.F, kf.Q, kf.H = f, q, self.layout.measure(x0)[1]
            kf.x, kf.P = x0.copy(), p0.copy()
            filters.append(kf)
        self._filter = IMMEstimator(filters, np.full(len(filters), 1.0 / len(filters)), self._switch)
        return True

    def _filters(self) -> list[KalmanFilter]:
        return self._filter.filters if self.imm else [self._filter]

    def _predict(self, u: np.ndarray | None) -> None:
        """Predict one step (with the driven filter's input ``u``; none: zeros)."""
        if not self.imm:
            if self.layout.jitter is not None:
                q, lay = self._filter.Q, self.layout
                q[lay.jitter, lay.jitter] = self.jitter_var_um2
                if lay.axis_jitter is not None:
                    q[lay.axis_jitter, lay.axis_jitter] = self.tilt_var_rad2
                self._filter.predict()
                return
            self._filter.predict(u=self._no_input if u is None else u)
            return
        self._filter.predict()

    def _input_effect(self, u: np.ndarray | None) -> np.ndarray:
        """``B u`` of the input a prediction was made with (zeros without one, and for the filters without an input)."""
        if u is None or self.imm or self.layout.jitter is not None:
            return np.zeros(self._dim)
        return self._b @ u

    def _nis(self, z: np.ndarray, r: np.ndarray) -> tuple[float, tuple[np.ndarray, np.ndarray]]:
        """The measurement's squared Mahalanobis distance from the prediction (the smallest over the IMM's models),
        and the last filter's predicted measurement and Jacobian (for :meth:`_update`)."""
        best = math.inf
        for kf in self._filters():
            hx, h = self.layout.measure(kf.x, self._stage)
            y = z - hx
            best = min(best, float(y @ _solve(self.layout.project(h, kf.P) + r, y)))
        return best, (hx, h)

    def _gated_update(self, z: np.ndarray, r: np.ndarray) -> float:
        """Update with the measurement if it passes the gate; its squared Mahalanobis distance from the prediction.

        The IMM's distance is its nearest model's (:meth:`_nis`).  A single
        filter's is filterpy's own, :math:`y^T S^{-1} y` of the update it
        computes anyway (the same :math:`S = H P H^T + R`): its update runs
        first and is undone when the gate rejects the measurement (the
        prediction that filterpy keeps, ``x_prior`` and ``P_prior``).
        """
        if self.imm:
            nis, linearised = self._nis(z, r)
            if nis <= self.config.gate:
                self._update(z, r, linearised)
            return nis
        kf = self._filter
        self._update(z, r, self.layout.measure(kf.x, self._stage))
        nis = float(kf.y @ kf.SI @ kf.y)
        if not nis <= self.config.gate:
            kf.x, kf.P = kf.x_prior.copy(), kf.P_prior.copy()
        return nis

    def _update(self, z: np.ndarray, r: np.ndarray, linearised: tuple[np.ndarray, np.ndarray]) -> None:
        """Update with an accepted measurement (the driven filter's tilts: linearised at the prediction, ``linearised``
        = :meth:`_Layout.measure` there)."""
        if not self.imm:
            hx, h = linearised
            # filterpy's linear update on the linearised measurement: z - h(x) + H x has innovation z - h(x); R set as the
            # filter's own (given as an argument, filterpy first asks numpy whether it is a scalar: a third of the 6x6 inverse)
            kf = self._filter
            kf.R = r
            kf.update(z - hx + h @ kf.x, H=h)
            return
        for kf in self._filter.filters:
            kf.R = r
        self._filter.update(z)

    def _coast_imm(self) -> None:
        """The IMM without a measurement: the mode probabilities follow the Markov chain (filterpy's predict does not)."""
        if self.imm:
            imm = self._filter
            imm.mu = imm.cbar.copy()
            imm._compute_mixing_probabilities()  # filterpy's own mixing step, as its update() runs it
            imm._compute_state_estimate()

    def backward_priors(self, measurements: list) -> list[tuple[np.ndarray, np.ndarray] | None]:
        """The IMM run backwards over ``measurements`` ((z, R) or None per step, in time order): each step's prior.

        The prior of step k is the backward filter's prediction from the
        steps after k, with the rates turned back to forward time; None for
        the last step, where the filter has not started, and where the step's
        measurement fails its gate (the backward filter then predicts through
        it, like the forward one).
        """
        # run backwards in time, a stage's approach to a new velocity is no exponential decay: no lag model
        back = Tracker(self.config, keep_history=False, lag_model=False)
        flip = np.ones(self._dim)
        flip[np.concatenate([self.layout.v, self.layout.dv])] = -1.0
        out: list[tuple[np.ndarray, np.ndarray] | None] = [None] * len(measurements)
        for k in range(len(measurements) - 1, -1, -1):
            meas = measurements[k]
            if back._filter is None:
                if meas is not None:
                    back._start(*meas)
                continue
            back._predict(None)
            prior = (back._filter.x * flip, back._filter.P * np.outer(flip, flip))
            # the mixed prediction is what is fused: fused only where the step's measurement agrees with it (a model
            # the motion has left predicts confidently and wrongly; the forward estimate then stands alone)
            out[k] = prior if meas is None or _nis_of(self.layout, prior, *meas) <= self.config.gate else None
            nis, linearised = back._nis(*meas) if meas is not None else (math.inf, None)
            if nis <= self.config.gate:
                back._update(*meas, linearised)
            else:
                back._coast_imm()
        return out

    # -- one step --------------------------------------------------------------------------------------------------

    def step(self, end_center_um=None, axis=None, cov=None, *, u=None) -> TrackEstimate | None:
        """Advance one frame; update with the measurement if one is given and passes the gate.

        Parameters
        ----------
        end_center_um, axis : array_like, shape (3,), optional
            The measurement (both or neither).
        cov : array_like, shape (6, 6), optional
            Its covariance; required with a measurement.
        u : array_like, optional
            The driven filter's input (:func:`driven_model`): the velocity
            (µm/s) and tilt rates (rad/s) the stage was commanded over the
            interval since the previous frame, or the stage position recorded
            at this frame (µm; ``stage_pose``: followed by its tilts, rad;
            without one, the last).  Ignored by the IMM.

        Returns
        -------
        TrackEstimate or None
            None until the first measurement the filter can start from arrives.
        """
        z = r = None
        if end_center_um is not None:
            z = np.concatenate([np.asarray(end_center_um, float), np.asarray(axis, float)])
            r = np.array(check_array(cov, "cov", (6, 6)))
            if not (np.isfinite(z).all() and np.isfinite(r).all()):
                z = r = None
        return self._advance(z, r, None if u is None else np.asarray(u, float))

    def _advance(self, z: np.ndarray | None, r: np.ndarray | None, u: np.ndarray | None) -> TrackEstimate | None:
        """:meth:`step` on a measurement known to be finite: z (6,) and its covariance R (6 x 6, a new array: the axis
        floor is added to it), or both None; ``u`` a float array or None."""
        has = z is not None
        if has:
            d = z[3:]
            d = d / math.sqrt(d.dot(d))  # np.linalg.norm's dot
            r[3:, 3:] += self.config.axis_floor * (d[:, None] * d)  # np.outer's product
        if self.layout.jitter is not None and u is not None:
            self._stage = self._recorded(u)
            u = None
        if self._filter is None:
            if not has or not self._start(z, r):
                return None
            self._coast = 0
            return self._record("ok", float("nan"), None, (z, r), start=True)
        self._predict(u)
        status, nis = "predicted", float("nan")
        if has:
            nis = self._gated_update(z, r)
            if nis <= self.config.gate:
                status = "ok"
                if self.layout.jitter is not None:
                    self._observe_spread(z, r)
                self._rejections = 0
            else:
                self._rejections += 1
                status = "rejected"
                if self._rejections >= self.config.max_rejections and self._start(z, r):
                    self._rejections = 0
                    status = "restarted"
        if status in ("predicted", "rejected"):
            self._coast_imm()
        self._coast = 0 if status in ("ok", "restarted") else self._coast + 1
        if self._coast >= self.config.max_coast_steps and not self.fixed:
            status = "lost"
        restarted = status == "restarted"
        return self._record(status, nis, None if restarted else u, (z, r) if has else None, start=restarted)

    def _recorded(self, u: np.ndarray) -> _Recorded:
        """The recorded stage of this frame from its position (and tilts) ``u``, the rates from the frame before."""
        dt, last, first = self.config.dt_s, self._stage, not self.history
        position = u[:3]
        velocity = np.zeros(3) if first else (position - last.position_um) / dt
        if len(u) == 3:
            return _Recorded(position, velocity)
        tilt = u[3:]
        rate = np.zeros(2) if first or last.tilt_rad is None else (tilt - last.tilt_rad) / dt
        return _Recorded(position, velocity, tilt, tilt_rotation(tilt), tilt_rate_to_omega(tilt, rate))

    def _record(self, status: str, nis: float, u: np.ndarray | None, measurement, *, start: bool = False) -> TrackEstimate:
        """The step's estimate (and, with ``keep_history``, its history entry); ``u`` the input the step was predicted
        with (None: none, or the filter (re)started)."""
        x, p = self._filter.x, self._filter.P
        if self.keep_history:
            if start:
                self.starts.append(len(self.history))
            q = None if self.imm else self._filter.Q.copy()
            self.history.append((x.copy(), p.copy(), self._input_effect(u), measurement, self._stage, q))
            self.statuses.append(status)
        return _estimate_of(self.layout, x, p, status, nis, self._coast, self._stage)


def _estimate_of(lay: _Layout, x, p, status, nis, coast, stage) -> TrackEstimate:
    center, velocity, axis, axis_rate, cov = lay.pose(x, p, stage)
    return TrackEstimate(center, velocity, axis, axis_rate, cov, status, nis, coast)


def _refiltered(tracker: Tracker, part: list, statuses: list[str]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The forward pass over one stretch of a stage-position track again, with the recorded position's and tilts' error
    variances the whole recording shows (the first frames were filtered with ``stage_noise_um`` and
    ``stage_tilt_noise_rad``, before any showed them) and the
    forward pass's own decisions (started, updated, only predicted): each step's (x, P) and the Q it was predicted with.
    """
    rerun = Tracker(tracker.config, driven=True, keep_history=False, jitter_var_um2=tracker.jitter_var_um2,
                    tilt_var_rad2=tracker.tilt_var_rad2)
    xs, ps, qs = [], [], []
    for h, status in zip(part, statuses):
        rerun._stage = h[4]
        if rerun._filter is None:
            rerun._start(*h[3])
        else:
            rerun._predict(None)
            if status == "ok":  # the stage layout is linear: its Jacobian at the prediction is the update's
                rerun._update(*h[3], rerun.layout.measure(rerun._filter.x, rerun._stage))
        xs.append(rerun._filter.x.copy())
        ps.append(rerun._filter.P.copy())
        qs.append(rerun._filter.Q.copy())
    return np.array(xs), np.array(ps), np.array(qs)


def _rts(xs: np.ndarray, ps: np.ndarray, f: np.ndarray, qs: np.ndarray, bus: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    r"""The Rauch-Tung-Striebel backward pass with inputs: ``bus[k]`` and ``qs[k]`` are the input's effect and the
    process noise of the prediction of step k.

    :math:`C_k = P_k F^T (F P_k F^T + Q_{k+1})^{-1}`,
    :math:`x^s_k = x_k + C_k (x^s_{k+1} - F x_k - B u_{k+1})`,
    :math:`P^s_k = P_k + C_k (P^s_{k+1} - F P_k F^T - Q_{k+1}) C_k^T`
    (filterpy's ``rts_smoother`` is the case ``B u = 0``).
    """
    xs, ps = xs.copy(), ps.copy()
    for k in range(len(xs) - 2, -1, -1):
        p_pred = f @ ps[k] @ f.T + qs[k + 1]
        c = np.linalg.solve(p_pred.T, (ps[k] @ f.T).T).T
        xs[k] = xs[k] + c @ (xs[k + 1] - f @ xs[k] - bus[k + 1])
        ps[k] = ps[k] + c @ (ps[k + 1] - p_pred) @ c.T
    return xs, ps


def _nis_of(layout: _Layout, estimate: tuple[np.ndarray, np.ndarray], z: np.ndarray, r: np.ndarray) -> float:
    """The squared Mahalanobis distance of the measurement (z, R) from an estimate (x, P)."""
    hx, h = layout.measure(estimate[0])
    y = z - hx
    return float(y @ _solve(layout.project(h, estimate[1]) + r, y))


def _fuse(forward: tuple[np.ndarray, np.ndarray], backward: tuple[np.ndarray, np.ndarray] | None,
          gate: float) -> tuple[np.ndarray, np.ndarray]:
    r"""The two-filter smoother's estimate: the forward posterior and the backward prior, two independent estimates of one state.

    :math:`x = x_f + K (x_b - x_f)`, :math:`P = P_f - K P_f`,
    :math:`K = P_f (P_f + P_b)^{-1}` (Fraser and Potter's information sum,
    written so that only :math:`P_f + P_b` is solved, in the scale of its own
    diagonal: the states span µm/s² to 1e-5 rad, fifteen orders of magnitude).
    Fused only where the two agree, :math:`(x_b - x_f)^T (P_f + P_b)^{-1}
    (x_b - x_f) \le` ``gate`` (over the whole state); otherwise the forward
    estimate stands.  The measurement's own gate (:meth:`Tracker.backward_priors`)
    sees only the pose: a backward prior run into the start of a fast move
    predicts a stop there, with rates the pose does not show, and pulled the
    fused pose 10 measurement sigmas off.
    """
    if backward is None:
        return forward
    (xf, pf), (xb, pb) = forward, backward
    total = pf + pb
    scale = 1.0 / np.sqrt(np.diag(total))
    inverse = scale[:, None] * np.linalg.solve(scale[:, None] * total * scale[None, :], np.diag(scale))  # (P_f + P_b)^-1
    difference = xb - xf
    if float(difference @ inverse @ difference) > gate:
        return forward
    gain = pf @ inverse
    p = pf - gain @ pf
    return xf + gain @ (xb - xf), 0.5 * (p + p.T)


def smooth(tracker: Tracker) -> list[TrackEstimate]:
    """The smoothed estimate of every entry of ``tracker``'s history (see the module docstring).

    The stretches from one start or restart of the track to the next are
    smoothed separately (a restart breaks the model); steps without a
    measurement are smoothed through.  Each estimate keeps the filter's status
    of its step.
    """
    out: list[TrackEstimate] = []
    hist = tracker.history
    bounds = [*tracker.starts, len(hist)]
    for lo, hi in zip(bounds[:-1], bounds[1:]):
        part = hist[lo:hi]
        if not tracker.imm:
            if tracker.layout.jitter is not None:
                xs, ps, qs = _refiltered(tracker, part, tracker.statuses[lo:hi])
            else:
                xs, ps, qs = np.array([h[0] for h in part]), np.array([h[1] for h in part]), np.array([h[5] for h in part])
            xs, ps = _rts(xs, ps, tracker.models[0][0], qs, np.array([h[2] for h in part]))
        else:
            backward = tracker.backward_priors([h[3] for h in part])
            gate = _chi2(tracker.config.gate_probability, tracker._dim)
            fused = [_fuse((h[0], h[1]), b, gate) for h, b in zip(part, backward)]
            xs, ps = np.array([f[0] for f in fused]), np.array([f[1] for f in fused])
        out += [_estimate_of(tracker.layout, x, p, status, float("nan"), 0, h[4]) for x, p, status, h in zip(xs, ps, tracker.statuses[lo:hi], part)]
    return out


def _with_axis(position: TrackEstimate | None, axis: TrackEstimate | None) -> TrackEstimate | None:
    """``position``'s estimate with the axis (and its rate and covariance block) of ``axis``."""
    if position is None or axis is None:
        return position
    cov = position.cov.copy()
    cov[3:, 3:], cov[:3, 3:], cov[3:, :3] = axis.cov[3:, 3:], 0.0, 0.0
    return dataclasses.replace(position, axis=axis.axis, axis_rate_per_s=axis.axis_rate_per_s, cov=cov)


def _pose_of(est: TrackEstimate, diameter_um: float | None, status: str) -> ObjectPose:
    """The pose message of an estimate (end centre, axis, their covariance, the rates): the filter's own float arrays, a
    diameter and a status from a message (:meth:`~pipeline.messages.Record.own`)."""
    return ObjectPose.own(est.end_center_um, est.axis, diameter_um, status, est.cov.ravel(),
                          velocity_um_s=est.velocity_um_s, axis_rate_per_s=est.axis_rate_per_s)


class TrackStage:
    """The tracking stage: one :class:`~pipeline.track.Tracker` per part, ``/pose/raw`` -> ``/pose/filtered``.

    b's filter is driven when ``driven`` says by what: ``command`` takes the
    velocity and tilt rates the plant accepted at the previous step (the
    ``commanded`` state of the previous step's ``/stage``,
    :attr:`pipeline.loop.Step.previous`); ``stage_position`` takes the
    recorded stage position (a ``/stage`` message with status ``recorded``
    in the step itself), ``stage_pose`` its position and tilts (a message
    without tilts counts as none).  a's filter is the fixed model with ``a_fixed``,
    the IMM without.  Parameters: the fields of :class:`TrackParams`.

    A filtered pose keeps its value while the filter only predicts; its
    status says why (``predicted``, ``rejected``, ``lost``, ...).  With
    ``keep_history`` (an offline run) the stage remembers every step, and
    :meth:`smoothed` gives their smoothed poses at the end.
    """

    def __init__(self, **params):
        p = TrackParams(**params)
        config = TrackConfig(**{f.name: getattr(p, f.name) for f in dataclasses.fields(TrackConfig)})
        keep_history = p.keep_history
        self.config = config
        self.keep_history = keep_history
        self.trackers = {"a": Tracker(config, fixed=config.a_fixed, keep_history=keep_history),
                         "b": Tracker(config, driven=True, keep_history=keep_history)}
        # the recorded stage positions give b's end centre only: its axis comes from the images alone (the IMM)
        self._axis_b = Tracker(config, keep_history=keep_history) if config.driven == "stage_position" else None
        self._steps: list[tuple[int, int, dict]] = []  # (t_ns, frame, {name: (history entry or None, diameter)})
        self._cov: dict[str, tuple[tuple, np.ndarray]] = {}  # each part's last measurement covariance and its R

    def _covariance(self, name: str, cov: tuple) -> np.ndarray:
        """R (6 x 6, a new array: the filter adds the axis floor to it) of part ``name``'s covariance.

        Each part's array of its last covariance is kept: a source whose covariance does not change (the
        geometry-only poses') gives the same tuple at every step.
        """
        last = self._cov.get(name)
        if last is None or cov is not last[0]:
            last = self._cov[name] = (cov, np.array(cov).reshape(6, 6))
        return last[1].copy()

    def _input_b(self, step) -> np.ndarray | None:
        """b's input over the interval that ends at this step (None: no input known)."""
        if self.config.driven == "command":
            # the plant's accepted (velocity, tilt rates) at the previous step, for the interval since
            stage = (step.previous or {}).get("/stage")
            if stage is None or stage.status == "recorded":
                return None
            c = stage.commanded
            return np.array(c.velocity_um_s + (c.tilt_rate_rad_s or (0.0, 0.0)))  # a message's tuples of floats
        if self.config.driven in ("stage_position", "stage_pose"):
            stage = step.messages.get("/stage")
            if stage is None or stage.status != "recorded":
                return None
            if self.config.driven == "stage_position":
                return np.array(stage.actual.position_um)  # a message's tuple of floats
            return None if stage.actual.tilt_rad is None else np.array(stage.actual.position_um + stage.actual.tilt_rad)
        return None

    def __call__(self, step) -> PosesMessage | None:
        raw = step.messages.get("/pose/raw")
        if raw is None:
            return None
        out = {}
        entries = {}
        inputs = {"a": None, "b": self._input_b(step)}
        for name, tracker in self.trackers.items():
            meas = raw.objects[name]
            # a message holds finite floats only (checked when it was built): the filters take them without a check
            if meas.end_center_um is not None and meas.cov is not None:
                given = (np.array(meas.end_center_um + meas.axis), self._covariance(name, meas.cov))
            else:
                given = (None, None)
            axis_est = axis_index = None
            if name == "b" and self._axis_b is not None:
                axis_est = self._axis_b._advance(*(None if g is None else g.copy() for g in given), None)  # its own R
            est = tracker._advance(*given, inputs[name])
            if name == "b" and self._axis_b is not None:
                axis_index = len(self._axis_b.history) - 1 if axis_est is not None else None
                est = _with_axis(est, axis_est)
            entries[name] = (len(tracker.history) - 1 if est is not None else None, meas.diameter_um, axis_index)
            if est is None:
                out[name] = ObjectPose(None, None, meas.diameter_um, meas.status if meas.status != "ok" else "no_track")
            else:
                status = est.status if meas.status == "ok" or est.status != "predicted" else meas.status
                out[name] = _pose_of(est, meas.diameter_um, status)
        if self.keep_history:
            self._steps.append((step.t_ns, step.frame, entries))
        return PosesMessage.own(raw.t_ns, raw.frame, out)  # the raw poses' time and frame (Python's ints), both parts in order

    def smoothed(self) -> list[PosesMessage]:
        """The smoothed poses of every step the stage saw (``keep_history`` only).

        A smoothed pose's ``diameter_um`` is the median of the object's
        measured diameters over the run (the diameter does not change); its
        status is the filter's at that step; steps before an object's first
        measurement have no values (status ``no_track``).
        """
        if not self.keep_history:
            raise ValueError("smoothed: the stage was built without keep_history")
        smoothed = {name: smooth(tracker) for name, tracker in self.trackers.items()}
        axes_b = smooth(self._axis_b) if self._axis_b is not None else None
        diameters = {}
        for name in self.trackers:
            values = [d for _, _, e in self._steps if (d := e[name][1]) is not None]
            diameters[name] = float(np.median(values)) if values else None
        out = []
        for t_ns, frame, entries in self._steps:
            objects = {}
            for name, (index, _, axis_index) in entries.items():
                if index is None:
                    objects[name] = ObjectPose(None, None, diameters[name], "no_track")
                    continue
                est = smoothed[name][index]
                if name == "b" and axes_b is not None:
                    est = _with_axis(est, axes_b[axis_index] if axis_index is not None else None)
                objects[name] = _pose_of(est, diameters[name], est.status)
            out.append(PosesMessage(t_ns, frame, objects))
        return out
