"""``microservo bench detach``: why detach control chattered, and which reading of the paper gives its result.

Each candidate reading of the paper's section III runs the geometry-only
servo loop on paper-sim (the paper's simulation, section IV-A) with the
same scenario otherwise: the tracker, the detector and the controller of
``microservo servo``, judged from the ground truth.  The peer is the paper
itself: seven collisions, two of them at 2.2 s and 7.8 s.  Printed per
candidate: contact events (count and start times), steps in contact, the
longest contact, the deepest penetration, the convergence time and the final
error; ``--out DIR`` also draws each candidate's top view (the paper's Fig.
10) and one figure with all of them.

Candidates:

* the velocity-commanded stage paper-sim used before (20 ms lag, 5 mm/s and
  10 deg/s limits), and the same stage with the paper's warning about
  damping taken as a 0.3 s lag;
* the paper's plant, u as the force on a viscously damped carriage
  (``plant = "force"``: nothing clips it), for time constants from 20 ms to
  the critically damped 0.84 s;
* a mass driven by u whose only damping is the PD's k_pd (the issue's
  "k_pd as damping"), m = 1 s;
* the state error of eps_d ||dx_d|| in mm with the command in µm/s
  (eps_d = 0.01: the same within 0.5 %, the tilts' part of the norm aside);
* the detach force held until the clearance exceeds 500 µm, rather than
  dropped the step after contact.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np

from pipeline import SCENARIOS_DIR

HELP = "the detach-control study: each reading of the paper's plant and detach force on paper-sim, contacts against the paper's"

#: The paper's own figures for its simulation (section IV-A).
PAPER_CONTACTS = 7
PAPER_TIMES_S = (2.2, 7.8)
#: The largest time constant for which the PD attraction does not overshoot: (1 + k_pd)^2 / (4 k_pp).
CRITICAL_LAG_S = (1.0 + 0.002) ** 2 / (4 * 0.3)


def add_arguments(parser) -> None:
    parser.add_argument("--scenario", default=str(SCENARIOS_DIR / "paper-sim.toml"), help="servo scenario (default: paper-sim)")
    parser.add_argument("--duration", type=float, default=None, help="seconds per run (default: the scenario's)")
    parser.add_argument("--out", metavar="DIR", default=None, help="write the top views (PNG) here")


class _Mass:
    """A stage driver for the study: a mass driven by the force u with no damping of its own, ``m v' = u``.

    Follows a :class:`~pipeline.motion_stage.SimulatedClock` like the
    synthetic stage; no limits, no lag beyond its inertia.
    """

    def __init__(self, pose, mass_s: float, clock):
        from pipeline.motion_stage import StageReading

        self._reading = StageReading
        self.mass_s = mass_s
        self.clock = clock
        self._x = pose.vector
        self._v = np.zeros(5)
        self._u = np.zeros(5)
        self._t = clock()

    def _follow(self):
        dt = self.clock() - self._t
        if dt > 0:
            acc = self._u / self.mass_s
            self._x = self._x + self._v * dt + 0.5 * acc * dt * dt
            self._v = self._v + acc * dt
            self._t = self.clock()

    def read_state(self):
        from pipeline.motion_stage import StagePose

        self._follow()
        return self._reading(StagePose.from_vector(self._x), self._v.copy(), "ok")

    def command(self, velocity_um_s, tilt_rate_rad_s):
        self._follow()
        self._u = np.concatenate([np.asarray(velocity_um_s, float), np.asarray(tilt_rate_rad_s, float)])
        return dataclasses.replace(self.read_state(), velocity=self._u.copy())

    def stop(self):
        self._follow()
        self._u = np.zeros(5)


class _HeldDetach:
    """The control stage with the detach command held, in its last direction, until the clearance exceeds a margin."""

    def __init__(self, control, margin_um: float):
        self.control = control
        self.margin_um = margin_um
        self._held = None

    def __call__(self, step):
        msg = self.control(step)
        collision = step.messages.get("/collision")
        if msg is None or collision is None or collision.status != "ok":
            return msg
        if msg.detach_active:
            self._held = np.asarray(msg.u_d) / np.linalg.norm(msg.u_d)
            return msg
        if self._held is not None and collision.clearance_um < self.margin_um:
            err = np.concatenate([np.asarray(msg.error.end_center_um), [0.0, 0.0]])
            u_d = self.control.config.eps_d * np.linalg.norm(err) * self._held
            return dataclasses.replace(msg, u_d=tuple(u_d), u=tuple(np.asarray(msg.u_a) + u_d), detach_active=True)
        self._held = None
        return msg


def candidates(scenario) -> list[tuple[str, str, dict]]:
    """``[(slug, label, changes)]``: the readings the study runs (see the module docstring)."""
    limits = dataclasses.replace(scenario.limits, max_speed_um_s=5000.0, max_tilt_rate_rad_s=math.radians(10.0))
    velocity = {"stage_plant": "velocity", "stage_lag_s": 0.02, "limits": limits}
    out = [
        ("velocity-20ms", "velocity stage, 20 ms, 5 mm/s (before)", velocity),
        ("velocity-300ms", "velocity stage, 0.3 s, 5 mm/s", {**velocity, "stage_lag_s": 0.3}),
    ]
    for lag in (0.02, 0.1, 0.2, 0.25, 0.3, 0.35, 0.5, CRITICAL_LAG_S):
        label = f"force, {lag:.2f} s{' (chosen)' if lag == 0.3 else ''}"
        out.append((f"force-{round(lag * 1000)}ms", label, {"stage_plant": "force", "stage_lag_s": lag}))
    out += [
        ("mass", "mass, k_pd the only damping, m = 1 s", {"mass_s": 1.0}),
        ("error-in-mm", "error in mm (eps_d 0.01), velocity stage", {**velocity, "eps_d": 0.01}),
        ("held-500um", "detach held to 500 um, velocity stage", {**velocity, "held_um": 500.0}),
    ]
    return out


def study_run(scenario, changes: dict):
    """One candidate: the geometry-only loop without a log; returns its summary, contact start times and top-view series."""
    from pipeline.loop import PLANT, build_stages, run
    from pipeline.motion_stage import MotionStageStep, SimulatedClock, StagePose, SyntheticStage, tilt_from_axis
    from pipeline.report import RunSeries
    from pipeline.servo import TruthMonitor, geometry_source, servo_config

    changes = dict(changes)
    mass_s, held_um, eps_d = changes.pop("mass_s", None), changes.pop("held_um", None), changes.pop("eps_d", None)
    sc = dataclasses.replace(scenario, **changes)
    if eps_d is not None:
        sc = dataclasses.replace(sc, control=dataclasses.replace(sc.control, eps_d=eps_d))
    if mass_s is not None:  # the driven tracker's lag model does not fit a mass: b from images alone
        sc = dataclasses.replace(sc, track=dataclasses.replace(sc.track, driven="none"))
    clock = SimulatedClock()
    pose = StagePose(sc.b.end_center_um, tilt_from_axis(sc.b.axis))
    stage: _Mass | SyntheticStage
    if mass_s is not None:
        stage = _Mass(pose, mass_s, clock)
    else:
        stage = SyntheticStage(pose, sc.limits, lag_s=sc.stage_lag_s, plant=sc.stage_plant, seed=sc.seed + 1, clock=clock)
    stages = build_stages(servo_config(sc), start="track")
    if held_um is not None:
        stages = [(s, _HeldDetach(fn, held_um) if s.name == "control" else fn) for s, fn in stages]
    stages.append((PLANT, MotionStageStep(stage)))
    monitor = TruthMonitor(sc.desired_end_center_um, sc.desired_axis, sc.dt_s)
    rows = []

    def sink(step):
        report = monitor(step)
        b = step.messages["/truth"].objects["b"]
        rows.append((step.t_ns * 1e-9, b.end_center_um, b.axis, report.contact, report.clearance_um))

    run(geometry_source(sc, stage, clock), stages, sink)
    t = np.array([r[0] for r in rows])
    hit = np.array([r[3] for r in rows])
    starts = [float(t[k]) for k in range(len(t)) if hit[k] and (k == 0 or not hit[k - 1])]
    nan = np.full((len(t), 3), math.nan)
    series = RunSeries(
        t_s=t, b_true_um=np.array([r[1] for r in rows]), b_axis_true=np.array([r[2] for r in rows]),
        a_center_um=np.asarray(sc.a.end_center_um, float), a_axis=np.asarray(sc.a.axis, float),
        a_diameter_um=sc.a.diameter_um, b_diameter_um=sc.b.diameter_um, clearance_est_um=np.full(len(t), math.nan),
        clearance_true_um=np.array([r[4] for r in rows]), contact_true=hit, contact_point_um=nan, u_a=nan, u_d=nan,
        detach_active=np.zeros(len(t), bool), desired_um=np.asarray(sc.desired_end_center_um, float),
        desired_axis=np.asarray(sc.desired_axis, float), summary=monitor.summary,
    )
    return monitor.summary, starts, series


def run(args) -> int:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from tqdm import tqdm

    from pipeline.bench._timing import print_table
    from pipeline.report import draw_trajectory
    from pipeline.servo import load_servo_scenario

    scenario, _ = load_servo_scenario(args.scenario)
    if args.duration is not None:
        if not args.duration > 0:
            raise ValueError(f"--duration: expected seconds > 0, got {args.duration}")
        scenario = dataclasses.replace(scenario, duration_s=args.duration)
    plan = candidates(scenario)
    results = []
    for slug, label, changes in tqdm(plan, desc="bench detach", unit="reading"):
        results.append((slug, label, *study_run(scenario, changes)))
    rows = []
    for _, label, s, starts, _ in results:
        times = ", ".join(f"{t:.2f}" for t in starts[:8]) + (" ..." if len(starts) > 8 else "")
        near = " ".join(f"{min((abs(t - p) for t in starts), default=math.inf):.2f}" for p in PAPER_TIMES_S)
        conv = f"{s.converged_at_s:.1f}" if s.converged_at_s is not None else "no"
        rows.append([label, s.contact_events, times, near, s.contact_steps, s.longest_contact_steps, s.max_penetration_um, conv,
                     f"{s.final_position_error_um:.3f} um, {s.final_angle_error_deg:.4f} deg"])
    print_table(
        f"detach control on {Path(args.scenario).stem}, geometry-only, {scenario.duration_s:g} s "
        f"(peer: the paper, {PAPER_CONTACTS} contacts, two at {PAPER_TIMES_S[0]} s and {PAPER_TIMES_S[1]} s)",
        ["reading", "contacts", "starts (s)", "off 2.2/7.8 s", "steps", "longest", "deepest um", "converged s", "final error"],
        rows,
    )
    if args.out:
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        cols = 4
        fig, axes = plt.subplots(math.ceil(len(results) / cols), cols, figsize=(4.2 * cols, 4.2 * math.ceil(len(results) / cols)))
        for ax, (slug, label, s, _, series) in zip(axes.ravel(), results):
            draw_trajectory(ax, series, title=f"{label}\n{s.contact_events} contacts")
            ax.legend().remove()
            single, one = plt.subplots(figsize=(6, 6))
            draw_trajectory(one, series, title=f"{label}: {s.contact_events} contacts")
            single.tight_layout()
            single.savefig(out / f"detach-{slug}.png", dpi=80)
            plt.close(single)
        for ax in axes.ravel()[len(results) :]:
            ax.axis("off")
        fig.tight_layout()
        fig.savefig(out / "detach-study.png", dpi=60)
        plt.close(fig)
        print(f"wrote {len(results) + 1} top views (the paper's Fig. 10) to {out}")
    return 0
