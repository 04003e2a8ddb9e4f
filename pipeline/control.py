r"""PD attraction plus the paper's detach force, and a clearance-keeping safety filter.

The state of b is the stage's 5-vector :math:`x = (x, y, z, \theta_x, \theta_y)`
(µm, rad; :mod:`pipeline.motion_stage`), and the command :math:`u` is the
stage velocity (µm/s, rad/s).  Section III of the paper:

.. math::

    u = u_a + u_d, \qquad u_a = -k_{pp} \Delta x_d - k_{pd} \dot x
    \qquad (38)

with :math:`\Delta x_d = x - x_d` and the detach force (35)

.. math::

    u_d = \begin{cases}
    0 & \Delta > 0 \\
    \varepsilon_d \|\Delta x_d\| \dfrac{d^a \times x_c \times d^a}{\|d^a \times x_c \times d^a\|}
        & x_c \cdot d^a > 0 \ \text{(a's shell)} \\
    -\varepsilon_d \|\Delta x_d\| d^a & \|x_c\| < D^a/2 \ \text{(a's disk)} \\
    \varepsilon_d \|\Delta x_d\| \vec c & \text{otherwise (a's rim), (36)-(37)}
    \end{cases}

acting on the three translations.  :math:`\|\Delta x_d\|` is the norm of the
whole 5-vector (µm and rad, as the paper writes it; the µm dominate).

Modes: ``detach`` (the paper), ``naive`` (the PD alone) and ``avoid``, which
goes beyond the paper with a control-barrier-function safety filter on the
measured clearance :math:`h = \text{clearance} - m`: the command is the one
nearest the PD command (in the translations) that keeps
:math:`\dot h \ge -\alpha h` (through the stage's lag: over its time
constant, :func:`_barrier`), where :math:`\dot h = g \cdot u` with
:math:`g = (n, R_\theta^T((q - C_0^b) \times n))` from the detector's normal
:math:`n` and b's witness point :math:`q`.  Where the PD command points
straight into a, a sideways component (towards the goal's side, else up
along :math:`-d^a`) lets b slide around a instead of stopping.  If contact
happens anyway the detach force applies.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np

from microservo._validation import check_nonnegative, check_positive, check_vector
from pipeline.messages import BodyState, ControlMessage
from pipeline.motion_stage import axis_and_jacobian, axis_from_tilt, first_order_lag, tilt_from_axis, tilt_rate_to_omega

__all__ = [
    "MODES",
    "HOLD_REASONS",
    "ControlConfig",
    "ControlParams",
    "ControlCommand",
    "ControlStage",
    "control_step",
    "detach_direction",
    "hold_reason",
]

MODES = ("detach", "naive", "avoid")


@dataclass(frozen=True)
class ControlConfig:
    """Controller parameters.

    Attributes
    ----------
    mode : str
        ``detach``, ``naive`` or ``avoid``.
    k_pp, k_pd : ndarray, shape (5,)
        Diagonals of the paper's 5x5 proportional and derivative gains (1/s, 1).
    eps_d : float
        Detach scaling ε_d (1/s).
    avoid_margin_um : float
        m: clearance the safety filter keeps on top of the detector's (µm).
    avoid_rate_per_s : float
        α of the barrier condition (1/s); α times the sample time must stay below 1.
    stage_lag_s : float
        Time constant of the stage's response to a command (s): the safety
        filter plans through it (:func:`pipeline.motion_stage.first_order_lag`).
    """

    mode: str = "detach"
    k_pp: np.ndarray = field(default_factory=lambda: np.full(5, 0.3))
    k_pd: np.ndarray = field(default_factory=lambda: np.full(5, 0.002))
    eps_d: float = 10.0
    avoid_margin_um: float = 30.0
    avoid_rate_per_s: float = 5.0
    stage_lag_s: float = 0.02

    def __post_init__(self):
        if self.mode not in MODES:
            raise ValueError(f"mode: expected one of {', '.join(MODES)}, got {self.mode!r}")
        for name in ("k_pp", "k_pd"):
            gains = check_vector(getattr(self, name), name, 5)
            if np.any(gains < 0):
                raise ValueError(f"{name}: expected gains >= 0, got {gains.tolist()}")
            object.__setattr__(self, name, gains)
        check_nonnegative(self.eps_d, "eps_d")
        check_nonnegative(self.avoid_margin_um, "avoid_margin_um")
        check_positive(self.avoid_rate_per_s, "avoid_rate_per_s")
        check_nonnegative(self.stage_lag_s, "stage_lag_s")


@dataclass(frozen=True)
class ControlParams(ControlConfig):
    """The control stage's parameters: :class:`ControlConfig` plus b's goal.

    Attributes
    ----------
    desired_end_center_um : tuple of float, shape (3,)
        b's goal end centre (µm).
    desired_axis : tuple of float, shape (3,)
        b's goal axis (pointing up: within the stage's tilt range).
    """

    desired_end_center_um: tuple = (0.0, 0.0, 0.0)
    desired_axis: tuple = (0.0, 0.0, 1.0)


@dataclass(frozen=True)
class ControlCommand:
    """The controller's output at one step (5-vectors: µm/s for x, y, z, rad/s for the tilts).

    Attributes
    ----------
    mode : str
        The configured mode.
    state, desired, error : ndarray, shape (5,)
        x, x_d and x - x_d.
    u_a, u_d, u : ndarray, shape (5,)
        Attraction (after the safety filter in ``avoid`` mode), detach, and their sum.
    detach_active : bool
        The detach force is non-zero.
    barrier_active : bool
        The safety filter changed the command.
    """

    mode: str
    state: np.ndarray
    desired: np.ndarray
    error: np.ndarray
    u_a: np.ndarray
    u_d: np.ndarray
    u: np.ndarray
    detach_active: bool
    barrier_active: bool


def detach_direction(contact_point_um, axis_a, diameter_a_um: float, axis_b) -> np.ndarray:
    """Unit direction of the detach force for a contact at ``contact_point_um`` (relative to a's end centre).

    Fig. 6 and eqs. (35)-(37): normal to a's shell when the point lies below
    a's end disk, ``-d^a`` on the disk, and on the rim the projection of
    ``d^b`` onto the plane of ``x_c`` and ``d^a`` when it points away from a,
    else the perpendicular to it in that plane.
    """
    xc = check_vector(contact_point_um, "contact_point_um")
    da = check_vector(axis_a, "axis_a")
    db = check_vector(axis_b, "axis_b")
    ra = 0.5 * check_positive(diameter_a_um, "diameter_a_um")
    depth = xc @ da
    radial = xc - depth * da
    # a point on the rim sits at depth 0 and radius r_a; tolerances of 1e-9 of the radius absorb rounding
    if depth > 1e-9 * ra and np.linalg.norm(radial) > 0:
        return radial / np.linalg.norm(radial)  # (35), shell: d^a x x_c x d^a
    if np.linalg.norm(radial) < ra * (1 - 1e-9):
        return -da  # (35), disk
    m = np.cross(xc, da)  # normal of the plane of x_c and d^a
    mm = m @ m
    c_db = db - (db @ m) / mm * m  # (36)
    if np.linalg.norm(c_db) == 0:
        return radial / np.linalg.norm(radial)
    c_db /= np.linalg.norm(c_db)
    c = c_db if c_db @ xc > 0 else np.cross(m, c_db)  # (37)
    return c / np.linalg.norm(c)


def control_step(
    state,
    velocity,
    desired,
    report,
    *,
    axis_a,
    diameter_a_um: float,
    config: ControlConfig,
) -> ControlCommand:
    """One step of the controller.

    Parameters
    ----------
    state, velocity : array_like, shape (5,)
        b's estimated state x and its rate (from the tracker).
    desired : array_like, shape (5,)
        x_d.
    report : CollisionReport or None
        The detector's report on the estimates (None when it could not run);
        its contact point is relative to a's end centre.
    axis_a : array_like, shape (3,)
        a's estimated axis.
    diameter_a_um : float
        a's diameter as the detector used it (inflated for protection).
    config : ControlConfig

    Returns
    -------
    ControlCommand
    """
    return _command(check_vector(state, "state", 5), check_vector(velocity, "velocity", 5), check_vector(desired, "desired", 5),
                    report, axis_a, diameter_a_um, config)


def _command(x: np.ndarray, v: np.ndarray, xd: np.ndarray, report, axis_a, diameter_a_um: float,
             config: ControlConfig) -> ControlCommand:
    """:func:`control_step` of float 5-vectors the caller built itself (the control stage's: finite by construction)."""
    err = x - xd
    zero = np.zeros(5)
    u_a = -config.k_pp * err - config.k_pd * v
    barrier = False
    if config.mode == "avoid" and report is not None and not report.contact:
        u_a, barrier = _barrier(u_a, x, v, xd, report, check_vector(axis_a, "axis_a"), config)
    u_d = zero
    if config.mode != "naive" and report is not None and report.contact:
        direction = detach_direction(report.contact_point_um, axis_a, diameter_a_um, axis_from_tilt(x[3:]))
        u_d = np.concatenate([config.eps_d * np.linalg.norm(err) * direction, [0.0, 0.0]])
    return ControlCommand(config.mode, x, xd, err, u_a, u_d, u_a + u_d, bool((u_d != 0).any()), barrier)


def _barrier(u_nom, x, velocity, xd, report, axis_a, config):
    """The safety filter: the translation nearest ``u_nom`` whose normal part meets the barrier condition.

    Without a lag, ``g . u >= -alpha h``.  Through the stage's lag (time
    constant tau) the command moves b only as the velocity follows it: over
    the horizon tau, b moves by ``f_pv v + b_p u`` (:func:`first_order_lag`),
    and that must not use up more than ``(1 - exp(-alpha tau)) h`` of the
    clearance.  For a small lag and a steady velocity both are the same condition.
    """
    n = report.normal
    g_rot = np.cross(report.witness_b_um - x[:3], n)
    # tilt rates move b's witness point too: their part of dh/dt is fixed by u_nom's tilts
    omega = tilt_rate_to_omega(x[3:], u_nom[3:])
    h = report.clearance_um - config.avoid_margin_um
    alpha, tau = config.avoid_rate_per_s, config.stage_lag_s
    if tau > 0:
        f_pv, _, b_p, _ = first_order_lag(tau, tau)
        need = (-(1.0 - np.exp(-alpha * tau)) * h - f_pv * (velocity[:3] @ n) - tau * (omega @ g_rot)) / b_p
    else:
        need = -alpha * h - omega @ g_rot
    v = u_nom[:3]
    if v @ n >= need:
        return u_nom, False
    # slide: keep the part of the command along the surface; if it points straight
    # into a, add a sideways part towards the goal's side (else up, along -d^a)
    tangential = v - (v @ n) * n
    if np.linalg.norm(tangential) < 0.1 * np.linalg.norm(v):
        side = (xd[:3] - x[:3]) - ((xd[:3] - x[:3]) @ n) * n
        if np.linalg.norm(side) < 1e-9 * (1 + np.linalg.norm(xd[:3] - x[:3])):
            side = -axis_a - (-axis_a @ n) * n
        if np.linalg.norm(side) > 0:
            tangential = tangential + 0.5 * np.linalg.norm(v) * side / np.linalg.norm(side)
    v_new = tangential + need * n
    return np.concatenate([v_new, u_nom[3:]]), True


#: Why the control stage holds the stage still (mode ``hold``), as ``/control``'s ``hold_reason``.
HOLD_REASONS = {
    "no_estimate_a": "a has no filtered pose yet",
    "no_estimate_b": "b has no filtered pose yet",
    "lost_a": "a's filter has had no accepted measurement for hold_after_lost_steps steps",
    "lost_b": "b's filter has had no accepted measurement for hold_after_lost_steps steps",
    "axis_down_b": "b's estimated axis points down (z <= 0): no tilt of the stage gives it",
    "no_diameter_a": "a's diameter is unknown (neither the detector nor a's pose gives it)",
}


def hold_reason(a, b, diameter_a_um) -> str | None:
    """Why the stage must hold for these filtered poses of a and b, or None.

    The rule is about lost measurements: a pose that is measured, even with
    one view's end hidden (status ``partly_blocked``, ``partly_out_of_view``),
    or only predicted for fewer than the filter's ``max_coast_steps`` steps,
    is acted on; a contact then leads to detach.  The reasons are
    :data:`HOLD_REASONS`' keys.
    """
    for name, pose in (("a", a), ("b", b)):
        if pose.end_center_um is None or pose.axis is None:
            return f"no_estimate_{name}"
    for name, pose in (("a", a), ("b", b)):
        if pose.status == "lost":
            return f"lost_{name}"
    if not b.axis[2] > 0:
        return "axis_down_b"
    if diameter_a_um is None or not diameter_a_um > 0:
        return "no_diameter_a"
    return None


class ControlStage:
    """The control stage: :func:`control_step` on ``/pose/filtered`` and ``/collision``, as ``/control``.

    Parameters: the fields of :class:`ControlParams` (:class:`ControlConfig`
    plus b's goal).  The stage holds still
    (mode ``hold``, with ``hold_reason``) when :func:`hold_reason` gives one:
    lost measurements, no estimate yet, or an estimate the stage cannot act
    on (b's axis pointing down, a's diameter unknown).
    """

    def __init__(self, **params):
        p = ControlParams(**params)
        self.config = ControlConfig(**{f.name: getattr(p, f.name) for f in dataclasses.fields(ControlConfig)})
        self.desired = np.concatenate([check_vector(p.desired_end_center_um, "desired_end_center_um"), tilt_from_axis(p.desired_axis)])
        self._desired_body = _body(self.desired)

    def __call__(self, step) -> ControlMessage | None:
        poses = step.messages.get("/pose/filtered")
        if poses is None:
            return None
        a, b = poses.objects["a"], poses.objects["b"]
        collision = step.messages.get("/collision")
        # control_step reads the report in contact, or apart for the safety filter (mode avoid) only
        needed = collision is not None and collision.status == "ok" and (collision.contact or self.config.mode == "avoid")
        report = collision.to_report() if needed else None
        diameter_a = collision.diameter_a_um if collision is not None and collision.diameter_a_um else a.diameter_um
        reason = hold_reason(a, b, diameter_a)
        if reason is not None:
            zero = np.zeros(5)
            state = BodyState(b.end_center_um, b.axis) if b.end_center_um is not None and b.axis is not None else self._desired_body
            return ControlMessage(
                step.t_ns,
                step.frame,
                "hold",
                state,
                self._desired_body,
                BodyState(np.subtract(state.end_center_um, self._desired_body.end_center_um), np.subtract(state.axis, self._desired_body.axis)),
                zero[:3],
                zero[:3],
                zero[:3],
                False,
                u_tilt_rad_s=zero[3:],
                barrier_active=False,
                hold_reason=reason,
            )
        tilt = tilt_from_axis(b.axis)
        x = np.concatenate([b.end_center_um, tilt])
        # the state's axis (its tilts': _body's) and the tilts' Jacobian from one set of sines and cosines, unchecked: the
        # tilts are tilt_from_axis's own finite floats
        axis, jacobian = axis_and_jacobian(*tilt.tolist())
        # a pose without rates (not from the tracker) counts as at rest
        velocity = np.zeros(3) if b.velocity_um_s is None else np.asarray(b.velocity_um_s)
        axis_rate = np.zeros(3) if b.axis_rate_per_s is None else np.asarray(b.axis_rate_per_s)
        v = np.concatenate([velocity, _tilt_rate(jacobian, axis_rate)])
        cmd = _command(x, v, self.desired, report, a.axis, diameter_a, self.config)
        if not np.isfinite(cmd.u).all():
            # a non-finite command (from non-finite estimates) never reaches the stage
            zero = np.zeros(5)
            cmd = dataclasses.replace(cmd, mode="invalid_command", u_a=zero, u_d=zero, u=zero, detach_active=False)
        state = BodyState.own(cmd.state[:3], axis)  # _body(cmd.state): cmd.state is x
        # the controller's own float arrays, the poses' time and frame (Python's ints): built without the checks
        return ControlMessage.own(
            poses.t_ns,
            poses.frame,
            cmd.mode,
            state,
            self._desired_body,
            BodyState.own(cmd.error[:3], np.subtract(state.axis, self._desired_body.axis)),
            cmd.u_a[:3],
            cmd.u_d[:3],
            cmd.u[:3],
            cmd.detach_active,
            u_tilt_rad_s=cmd.u[3:],
            barrier_active=cmd.barrier_active,
        )


def _tilt_rate(j: np.ndarray, axis_rate: np.ndarray) -> np.ndarray:
    """Tilt rates whose axis velocity best matches ``axis_rate`` (least squares over its 3 components), ``j`` the tilts'
    :func:`~pipeline.motion_stage.axis_jacobian`.

    Its columns are orthogonal, so the least-squares solution is one projection per column.
    """
    return (j.T @ axis_rate) / np.maximum((j * j).sum(axis=0), 1e-300)


def _body(x: np.ndarray) -> BodyState:
    return BodyState.own(x[:3], axis_from_tilt(x[3:]))
