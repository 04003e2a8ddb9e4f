"""The servo loop on a synthetic motion stage: source, the tracking and control stages, the plant, and its measures.

``microservo servo`` runs :func:`run_servo`: each step the source reads the
synthetic stage's true pose of b, logs it on ``/truth`` and either renders
both cameras' images (the full loop: extract, reconstruct, track, collision,
control, plant) or, with ``geometry_only``, draws noisy raw poses straight
from the truth (track, collision, control, plant).  The controller acts on the
pipeline's estimates only.  Everything goes through the one loop of
:mod:`pipeline.loop` into one :class:`pipeline.log.RunWriter`.

The measures the servo is judged by (:class:`ServoSummary`) come from the
ground truth: each step's true poses are run through the exact detector with
the parts' real diameters (no protective enlargement).
"""

from __future__ import annotations

import dataclasses
import math
import operator
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from pipeline._params import as_section
from pipeline.collision import CollisionReport, detect
from pipeline.control import MODES, ControlConfig
from pipeline.loop import PLANT, Step, build_stages, effective_config, pose_cylinder, run
from pipeline.messages import OBJECTS, ObjectPose, PosesMessage
from pipeline.motion_stage import (
    PLANTS,
    MotionStageStep,
    SimulatedClock,
    StageDriver,
    StageLimits,
    StagePose,
    SyntheticStage,
    tilt_from_axis,
)
from pipeline.track import TrackConfig

if TYPE_CHECKING:
    from synth_images import Part

__all__ = [
    "ServoScenario",
    "ServoSummary",
    "TruthMonitor",
    "geometry_source",
    "rendered_source",
    "source_steps",
    "load_servo_scenario",
    "run_servo",
    "servo_config",
]


@dataclass(frozen=True)
class ServoScenario:
    """What a servo run needs (``data/scenarios/*.toml``, :func:`load_servo_scenario`).

    Attributes
    ----------
    a, b : synth_images.Part
        The render scenario's parts: a fixed on the platform; b's entry is its start pose on the stage.
    desired_end_center_um, desired_axis : ndarray, shape (3,)
        b's goal.
    dt_s, duration_s : float
        Sample time and length of the run (s).
    control : ControlConfig
    track : TrackConfig
    limits : StageLimits
    stage_plant : str
        How the synthetic stage reads the command (:data:`pipeline.motion_stage.PLANTS`).
    stage_lag_s : float
        The stage's time constant (s); :func:`servo_config` hands it to the
        track (b's prediction) and the control (the safety filter) stages too.
    stage_disturbance_um_s : float
    inflate_diameter_a_um : float
        Protective enlargement of a in the detector (the paper's 1.5 mm for 985 µm parts).
    pose_noise_um, axis_noise : float
        Standard deviations of the raw poses drawn in geometry-only mode.
    dropouts_s : tuple of (float, float)
        Time windows without any measurement of b (the cameras lose it).
    image_every : int
        Images are logged every this many steps (all other stage outputs every step).
    seed : int
    """

    a: Part
    b: Part
    desired_end_center_um: np.ndarray
    desired_axis: np.ndarray
    dt_s: float = 0.02
    duration_s: float = 60.0
    control: ControlConfig = field(default_factory=ControlConfig)
    track: TrackConfig = field(default_factory=TrackConfig)
    limits: StageLimits = field(default_factory=StageLimits)
    stage_plant: str = "velocity"
    stage_lag_s: float = 0.02
    stage_disturbance_um_s: float = 0.0
    inflate_diameter_a_um: float = 0.0
    pose_noise_um: float = 0.3
    axis_noise: float = 1e-4
    dropouts_s: tuple = ()
    image_every: int = 25
    seed: int = 0

    @property
    def steps(self) -> int:
        return int(round(self.duration_s / self.dt_s))


def geometry_source(scenario: ServoScenario, stage: StageDriver, clock: SimulatedClock | None = None) -> Iterator[Step]:
    """Steps of a geometry-only run: ``/truth`` and raw poses drawn around it.

    The raw pose of each part is its true pose plus seeded Gaussian noise
    (``pose_noise_um`` on each coordinate of the end centre, ``axis_noise`` on
    each component of the axis, renormalised); b has no measurement during
    the scenario's dropouts.  The stage is read afresh at every step, so the
    plant's command of step k shows in step k + 1; ``clock`` (a
    synthetic stage's) is set to each step's time first.
    """
    rng = np.random.default_rng(scenario.seed)
    noise = [scenario.pose_noise_um] * 3 + [scenario.axis_noise] * 3
    cov = tuple(np.diag(np.square(noise)).ravel().tolist())
    scales = {n: np.tile(noise, n) for n in range(len(OBJECTS) + 1)}
    for truth in _truths(scenario, stage, clock):
        k, t_ns, t_s = truth.frame, truth.t_ns, truth.frame * scenario.dt_s
        lost_b = any(t0 <= t_s < t1 for t0, t1 in scenario.dropouts_s)
        measured = [name for name in truth.objects if not (name == "b" and lost_b)]
        # one draw for the step: the same numbers as normal(0, noise, 3) for each end centre, then its axis, object by object
        draws = iter((0.0 + scales[len(measured)] * rng.standard_normal(6 * len(measured))).tolist())
        raw = {}
        for name, pose in truth.objects.items():
            if name not in measured:
                raw[name] = ObjectPose(None, None, pose.diameter_um, "missing")
                continue
            # (map stops at the 3 coordinates without taking a fourth draw)
            center = tuple(map(operator.add, pose.end_center_um, draws))
            axis = np.array(list(map(operator.add, pose.axis, draws)))
            norm = math.sqrt(axis.dot(axis))  # np.linalg.norm's
            raw[name] = ObjectPose.own(center, axis / norm, pose.diameter_um, "ok", cov)
        # the source's own floats and ints (Record.own: without the checks), both parts in order
        yield Step(k, t_ns, {"/truth": truth, "/pose/raw": PosesMessage.own(t_ns, k, raw)})


def _truths(scenario: ServoScenario, stage: StageDriver, clock: SimulatedClock | None) -> Iterator[PosesMessage]:
    """Each step's ``/truth``: a where the scenario fixes it, b where the stage holds it (read when the step is drawn).

    A synthetic stage gives its true pose; any other driver its reading, the best truth there is.
    """
    a = ObjectPose(scenario.a.end_center_um, scenario.a.axis, scenario.a.diameter_um, "ok")
    for k in range(scenario.steps):
        if clock is not None:
            clock.t_s = k * scenario.dt_s
        pose = stage.true_pose() if isinstance(stage, SyntheticStage) else stage.read_state().pose
        # the stage's float arrays (a StagePose's), the part's diameter (a float), the step's ints: Record.own
        b = ObjectPose.own(pose.position_um, pose.axis, scenario.b.diameter_um, "ok")
        yield PosesMessage.own(int(round(k * scenario.dt_s * 1e9)), k, {"a": a, "b": b})


@dataclass
class ServoSummary:
    """The run's measures, from the ground truth.

    Attributes
    ----------
    steps : int
    final_position_error_um, final_angle_error_deg : float
        b's distance from the goal at the end.
    converged_at_s : float or None
        First time after which b stays within 1 µm and 0.01 degrees of the goal.
    contact_events : int
        Runs of consecutive steps in true contact.
    contact_steps : int
    longest_contact_steps : int
    max_penetration_um : float
        Largest true penetration depth (0 without contact).
    min_clearance_um : float
        Smallest true clearance (minus the deepest penetration when the parts touched; inf without ``/truth``).
    hold_steps, saturated_steps : int
        Steps the stage held still (lost measurements) / a command was clipped or replaced.
    dt_s : float
        Sample time (s).
    wall_s : float
        Wall time of the whole run (s), from before the log is created to after it is closed.
    first_step_s : float
        Wall time from the same start until the first step was logged (s): the first detection over
        both full frames and the compiled kernels' loading happen in it.
    """

    steps: int = 0
    final_position_error_um: float = math.nan
    final_angle_error_deg: float = math.nan
    converged_at_s: float | None = None
    contact_events: int = 0
    contact_steps: int = 0
    longest_contact_steps: int = 0
    max_penetration_um: float = 0.0
    min_clearance_um: float = math.inf
    hold_steps: int = 0
    saturated_steps: int = 0
    dt_s: float = 0.02
    wall_s: float = 0.0
    first_step_s: float = 0.0

    def real_time_factor(self) -> float:
        """Simulated time over wall time."""
        return self.steps * self.dt_s / self.wall_s if self.wall_s > 0 else math.inf

    def lines(self) -> list[str]:
        conv = f"{self.converged_at_s:.2f} s" if self.converged_at_s is not None else "not within 1 µm / 0.01°"
        return [
            f"final error         {self.final_position_error_um:.3f} µm, {self.final_angle_error_deg:.5f}°",
            f"converged           {conv}",
            f"contact events      {self.contact_events} ({self.contact_steps} steps in contact, longest {self.longest_contact_steps})",
            f"max penetration     {self.max_penetration_um:.2f} µm",
            f"stage               {self.hold_steps} steps held (lost measurements), {self.saturated_steps} commands clipped",
            f"wall time           {self.wall_s:.2f} s for {self.steps} steps ({self.steps / max(self.wall_s, 1e-9):.0f} steps/s, "
            f"{self.real_time_factor():.2f}x real time)",
        ]


class TruthMonitor:
    """Accumulates :class:`ServoSummary` from each step's ``/truth``, ``/control`` and ``/stage``."""

    def __init__(self, desired_end_center_um, desired_axis, dt_s: float):
        self.desired_c = np.asarray(desired_end_center_um, float)
        self.desired_d = np.asarray(desired_axis, float) / np.linalg.norm(desired_axis)
        self.summary = ServoSummary(dt_s=dt_s)
        self._run = 0

    def __call__(self, step: Step) -> CollisionReport | None:
        """Count the step; return the detector's report on its true poses (None without ``/truth``)."""
        s = self.summary
        report = None
        truth = step.messages.get("/truth")
        if truth is not None:
            a, b = truth.objects["a"], truth.objects["b"]
            report = detect(pose_cylinder(a.end_center_um, a.axis, a.diameter_um), pose_cylinder(b.end_center_um, b.axis, b.diameter_um))
            s.min_clearance_um = min(s.min_clearance_um, report.clearance_um)
            if report.contact:
                s.contact_steps += 1
                s.max_penetration_um = max(s.max_penetration_um, -report.clearance_um)
                if self._run == 0:
                    s.contact_events += 1
                self._run += 1
                s.longest_contact_steps = max(s.longest_contact_steps, self._run)
            else:
                self._run = 0
            offset = np.asarray(b.end_center_um) - self.desired_c
            err = math.sqrt(offset.dot(offset))  # np.linalg.norm's
            ang = math.degrees(math.acos(max(-1.0, min(1.0, float(np.asarray(b.axis) @ self.desired_d)))))
            s.final_position_error_um, s.final_angle_error_deg = err, ang
            if err <= 1.0 and ang <= 0.01:
                if s.converged_at_s is None:
                    s.converged_at_s = step.t_ns * 1e-9
            else:
                s.converged_at_s = None
        control = step.messages.get("/control")
        if control is not None and control.mode == "hold":
            s.hold_steps += 1
        stage = step.messages.get("/stage")
        if stage is not None and stage.status in ("saturated", "invalid_command"):
            s.saturated_steps += 1
        s.steps += 1
        return report


def servo_config(scenario: ServoScenario, calibration: dict | None = None) -> dict:
    """The run configuration the stages take their parameters from (and the log records).

    Sections ``source`` and ``plant`` record what the source (the noise of
    the geometry-only poses, the dropouts) and the plant (the motion stage's
    model and limits) were given.  ``calibration`` (calibration.json's content) is what the vision stages
    measure with; without it (geometry-only) they have nothing to do.
    """
    vision = {}
    if calibration is not None:
        parts = {"calibration": calibration, "diameter_a_um": scenario.a.diameter_um, "diameter_b_um": scenario.b.diameter_um}
        vision = {"extract": dict(parts), "reconstruct": dict(parts)}
    return effective_config(
        {
            # what the source and the plant were given (they are not re-run: a re-run keeps /truth, the raw poses, /stage)
            "source": {"dt_s": scenario.dt_s, "pose_noise_um": scenario.pose_noise_um, "axis_noise": scenario.axis_noise,
                       "dropouts_s": [list(d) for d in scenario.dropouts_s], "image_every": scenario.image_every, "seed": scenario.seed},
            "plant": {"plant": scenario.stage_plant, "lag_s": scenario.stage_lag_s, "disturbance_um_s": scenario.stage_disturbance_um_s,
                      **as_section(scenario.limits)},
            **vision,
            "track": {**as_section(scenario.track), "stage_lag_s": scenario.stage_lag_s},
            "collision": {"inflate_diameter_a_um": scenario.inflate_diameter_a_um},
            "control": {
                **as_section(scenario.control),
                "stage_lag_s": scenario.stage_lag_s,
                "desired_end_center_um": np.asarray(scenario.desired_end_center_um, float).tolist(),
                "desired_axis": np.asarray(scenario.desired_axis, float).tolist(),
            },
        }
    )


def rendered_source(scenario: ServoScenario, render, stage: StageDriver, clock: SimulatedClock | None = None) -> Iterator[Step]:
    """Steps of the full loop: ``/truth`` and both cameras' images, rendered at the stage's pose.

    ``render`` is the :class:`synth_images.Scenario` that holds the
    calibration, optics, sensor, gripper and platform; b's pose comes from
    the stage at every step (the plant's command of step k shows in
    step k + 1; ``clock`` as in :func:`geometry_source`).  Noise is seeded per frame.
    """
    from synth_images import Part, Scene, render_pair

    for truth in _truths(scenario, stage, clock):
        pose_b = truth.objects["b"]
        b = Part(np.asarray(pose_b.end_center_um), np.asarray(pose_b.axis), render.b.diameter_um, render.b.length_um)
        scene = Scene(render.calibration, render.a, b, render.optics, render.sensor, render.gripper, render.platform)
        pair = render_pair(scene, render.frame_rng(truth.frame, "noise"))
        yield Step(truth.frame, truth.t_ns, {"/truth": truth, "/cam_i/image": pair.image_i, "/cam_j/image": pair.image_j})


def source_steps(scenario: ServoScenario, frames, stage: StageDriver, clock: SimulatedClock | None = None) -> Iterator[Step]:
    """Steps of the full loop on a frame source's images (a camera, a recording) instead of renders.

    ``frames`` is a :class:`pipeline.sources.FrameSource`; its k-th usable
    frame pair is step k's images (at the scenario's step times: the stage's
    clock), ``/truth`` is the stage's pose as in :func:`rendered_source` (``clock`` as in
    :func:`geometry_source`).  A
    frame whose images cannot be used gives features with its status (the
    filter predicts across it); one without a time or a partner is passed
    over.  The run ends with the scenario or with the source.
    """
    from pipeline.extract import unavailable_features
    from pipeline.messages import FeaturesMessage
    from pipeline.sources import FEATURE_STATUSES

    usable = (f for f in frames.frames() if f.status == "ok" or f.status in FEATURE_STATUSES)
    for truth, frame in zip(_truths(scenario, stage, clock), usable):
        k, t_ns = truth.frame, truth.t_ns
        if frame.status == "ok":
            yield Step(k, t_ns, {"/truth": truth, "/cam_i/image": frame.image_i, "/cam_j/image": frame.image_j})
        else:
            features = unavailable_features(FEATURE_STATUSES[frame.status])
            yield Step(k, t_ns, {"/truth": truth, **{f"/cam_{cam}/features": FeaturesMessage(t_ns, k, features) for cam in ("i", "j")}})


def run_servo(
    scenario: ServoScenario,
    out,
    *,
    render=None,
    frames=None,
    config_extra: dict | None = None,
    calibration: dict | None = None,
    attachments: dict | None = None,
    overwrite: bool = False,
    progress: bool = True,
    timings: dict | None = None,
    driver: StageDriver | None = None,
) -> ServoSummary:
    """Run the servo loop and log every stage to ``out``.

    With ``render`` (a :class:`synth_images.Scenario`) the loop renders and
    measures both views (extract, reconstruct, track, detect, control,
    stage); with ``frames`` (a :class:`pipeline.sources.FrameSource`) it
    measures the source's images instead (:func:`source_steps`); without
    either, the geometry-only loop draws noisy raw poses from the truth.  Images are logged every ``scenario.image_every`` steps, every
    other stage output at every step.  ``timings`` collects the seconds per
    part of the loop (:func:`pipeline.loop.run`).  ``driver`` replaces the
    scenario's synthetic stage with any :class:`~pipeline.motion_stage.StageDriver`
    (its own clock: the loop runs as fast as it can).  Returns the
    ground-truth :class:`ServoSummary`; Ctrl-C (or SIGTERM) stops the stage,
    closes the log and re-raises.
    """
    from tqdm import tqdm

    from pipeline.log import DEFAULT_COMPRESSION_LEVEL, IMAGE_TOPICS, RunWriter

    clock = None
    stage = driver
    if stage is None:
        clock = SimulatedClock()
        stage = SyntheticStage(
            StagePose(scenario.b.end_center_um, tilt_from_axis(scenario.b.axis)),
            scenario.limits,
            lag_s=scenario.stage_lag_s,
            plant=scenario.stage_plant,
            disturbance_um_s=scenario.stage_disturbance_um_s,
            seed=scenario.seed + 1,
            clock=clock,
        )
    if render is not None and calibration is None:
        from calibration import calibration_to_dict

        calibration = calibration_to_dict(render.calibration)
    vision = render is not None or frames is not None
    config = servo_config(scenario, calibration if vision else None) | (config_extra or {})
    stages = build_stages(config, start=None if vision else "track")
    stages.append((PLANT, MotionStageStep(stage)))
    if frames is not None:
        source = source_steps(scenario, frames, stage, clock)
    else:
        source = rendered_source(scenario, render, stage, clock) if render is not None else geometry_source(scenario, stage, clock)
    monitor = TruthMonitor(scenario.desired_end_center_um, scenario.desired_axis, scenario.dt_s)
    bar = tqdm(total=scenario.steps, unit="step", disable=not progress, desc="servo")
    t0 = time.perf_counter()
    try:
        # without images, chunks go uncompressed: a zstd chunk per step would cost 80 µs of the step
        level = DEFAULT_COMPRESSION_LEVEL if vision else 0
        with RunWriter(
            out, config=config, calibration=calibration, attachments=attachments or {}, overwrite=overwrite, compression_level=level
        ) as writer:

            def sink(step: Step) -> None:
                monitor(step)
                if step.frame % scenario.image_every and not step.messages.keys().isdisjoint(IMAGE_TOPICS):
                    step = step.without(IMAGE_TOPICS)
                writer.write_step(step)
                if monitor.summary.steps == 1:
                    monitor.summary.first_step_s = time.perf_counter() - t0
                bar.update()

            try:
                run(source, stages, sink, timings)
            finally:
                stage.stop()
    finally:
        bar.close()
        monitor.summary.wall_s = time.perf_counter() - t0
    return monitor.summary


#: The keys of a servo scenario's ``[servo]`` and ``[stage]`` tables (the motion stage's), which this reader takes.
SERVO_KEYS = ("mode", "desired_end_center_um", "desired_axis", "k_pp", "k_pd", "eps_d", "inflate_diameter_a_um", "avoid_margin_um",
              "avoid_rate_per_s", "pose_noise_um", "axis_noise", "image_every", "hold_after_lost_steps", "dropouts_s")
STAGE_KEYS = ("plant", "lag_s", "max_speed_um_s", "max_tilt_rate_deg_s", "travel_um", "tilt_range_deg", "resolution_um",
              "resolution_deg", "disturbance_um_s")


def load_servo_scenario(path, table: dict | None = None) -> tuple[ServoScenario, object]:
    """Read a servo scenario: the render scenario's tables plus ``[servo]`` and ``[stage]``.

    ``table`` is the file's parsed content to read instead of the file
    (:func:`synth_images.load_scenario`).

    Returns the :class:`ServoScenario` and the :class:`synth_images.Scenario`
    (calibration, optics, sensor, gripper and platform for the rendered loop).
    ``[objects.b]`` is b's start pose; the sample time is ``1 / frame_rate_hz``.
    Every field is checked; a missing or wrong one raises
    :class:`~microservo.errors.ScenarioError` naming the file and the field.
    """
    from microservo.errors import ScenarioError
    from synth_images import ScenarioTable, load_scenario

    render = load_scenario(path, table)
    source = str(render.path)
    if "servo" not in render.tables:
        raise ScenarioError(f"{source}: missing table [servo] (a servo scenario needs b's goal and the controller)")
    sv = ScenarioTable(render.tables["servo"].data, "servo", source, SERVO_KEYS)
    st = ScenarioTable(render.tables["stage"].data if "stage" in render.tables else {}, "stage", source, STAGE_KEYS)
    control_defaults, stage_defaults, track_defaults = ControlConfig(), StageLimits(), TrackConfig()
    lag_s = st.number("lag_s", lo=0.0, hi=10.0, default=ServoScenario.stage_lag_s, required=False)
    try:
        control = ControlConfig(
            mode=sv.string("mode", choices=MODES, default=control_defaults.mode, required=False),
            k_pp=sv.vector("k_pp", 5, default=control_defaults.k_pp, required=False),
            k_pd=sv.vector("k_pd", 5, default=control_defaults.k_pd, required=False),
            eps_d=sv.number("eps_d", lo=0.0, default=control_defaults.eps_d, required=False),
            avoid_margin_um=sv.number("avoid_margin_um", lo=0.0, default=control_defaults.avoid_margin_um, required=False),
            avoid_rate_per_s=sv.number("avoid_rate_per_s", lo=0.0, lo_open=True, hi=render.run.frame_rate_hz,  # alpha dt <= 1
                                       default=control_defaults.avoid_rate_per_s, required=False),
        )
        travel = st.raw("travel_um", "an array of 3 [min, max] pairs (µm)", default=stage_defaults.travel_um.tolist(), required=False)
        limits = StageLimits(
            max_speed_um_s=st.number("max_speed_um_s", lo=0.0, lo_open=True, default=stage_defaults.max_speed_um_s, required=False),
            max_tilt_rate_rad_s=math.radians(st.number("max_tilt_rate_deg_s", lo=0.0, lo_open=True,
                                                       default=math.degrees(stage_defaults.max_tilt_rate_rad_s), required=False)),
            travel_um=np.asarray(travel, float),
            tilt_range_rad=np.radians(st.vector("tilt_range_deg", 2, default=np.degrees(stage_defaults.tilt_range_rad), required=False)),
            resolution_um=st.number("resolution_um", lo=0.0, lo_open=True, default=stage_defaults.resolution_um, required=False),
            resolution_rad=math.radians(st.number("resolution_deg", lo=0.0, lo_open=True,
                                                  default=math.degrees(stage_defaults.resolution_rad), required=False)),
        )
    except ScenarioError:
        raise  # names the file and the field already
    except ValueError as exc:
        raise ScenarioError(f"{source}: {exc}") from None
    plant = st.string("plant", choices=PLANTS, default=ServoScenario.stage_plant, required=False)
    clipped = [key for key in ("max_speed_um_s", "max_tilt_rate_deg_s") if st.has(key)]
    if plant == "force" and clipped:
        raise ScenarioError(f"{source}: stage.{clipped[0]}: a force-driven plant (stage.plant = 'force') has no speed limit; "
                            "use plant = 'velocity' for a stage whose speed limits clip the command")
    disturbance = st.number("disturbance_um_s", lo=0.0, default=ServoScenario.stage_disturbance_um_s, required=False)
    dropouts = sv.raw("dropouts_s", "an array of [start, end] times (s)", default=[], required=False)
    if not isinstance(dropouts, list) or any(
        not isinstance(d, list) or len(d) != 2 or not all(isinstance(x, (int, float)) for x in d) or not d[0] < d[1] for d in dropouts
    ):
        raise sv.error("servo.dropouts_s", "an array of [start, end] pairs with start < end (s)", dropouts)
    dt_s = 1.0 / render.run.frame_rate_hz
    hold_steps = sv.integer("hold_after_lost_steps", lo=1, hi=100_000, default=track_defaults.max_coast_steps, required=False)
    desired_end_center_um = sv.vector("desired_end_center_um")
    desired_axis = sv.vector("desired_axis", nonzero=True)
    scenario = ServoScenario(
        a=render.a,
        b=render.b,
        desired_end_center_um=desired_end_center_um,
        desired_axis=desired_axis / np.linalg.norm(desired_axis),
        dt_s=dt_s,
        duration_s=render.run.duration_s,
        control=control,
        # b's filter knows every command and the stage's lag: its prediction follows the pushes; what the
        # commands do not explain is the stage's velocity disturbance (white, per step: an acceleration of it / dt).
        # a stands on the platform, which the servo never moves: its filter is the fixed model
        track=dataclasses.replace(
            track_defaults, dt_s=dt_s, max_coast_steps=hold_steps, driven="command", a_fixed=True,
            driven_accel_um_s2=max(track_defaults.driven_accel_um_s2, disturbance / dt_s),
        ),
        limits=limits,
        stage_plant=plant,
        stage_lag_s=lag_s,
        stage_disturbance_um_s=disturbance,
        inflate_diameter_a_um=sv.number("inflate_diameter_a_um", lo=0.0, default=ServoScenario.inflate_diameter_a_um, required=False),
        pose_noise_um=sv.number("pose_noise_um", lo=0.0, default=ServoScenario.pose_noise_um, required=False),
        axis_noise=sv.number("axis_noise", lo=0.0, default=ServoScenario.axis_noise, required=False),
        dropouts_s=tuple((float(t0), float(t1)) for t0, t1 in dropouts),
        image_every=sv.integer("image_every", lo=1, hi=100_000, default=ServoScenario.image_every, required=False),
        seed=render.run.seed,
    )
    if scenario.b.axis[2] <= 0 or scenario.desired_axis[2] <= 0:
        raise ScenarioError(f"{source}: objects.b.axis and servo.desired_axis: expected axes pointing up (z > 0), the stage's tilt range")
    return scenario, render
