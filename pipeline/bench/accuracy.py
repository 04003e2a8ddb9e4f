"""``microservo bench accuracy``: the vision pipeline's errors against the renderer's exact ground truth.

Seeded sequences are rendered with :func:`synth_images.render_pair` at 1x
(3.45 µm/px), 2448x2048 px, on a slightly rotated, skewed and coupled rig,
with the gripper and the platform in the picture:

* each sequence draws a blur sigma in [1, 2] px (in focus everywhere:
  ``defocus_px_per_um = 0``), a noise sigma in [2, 3] grey levels at the
  background (read noise set so that read plus shot noise give it), and for
  each part a tilt in [0, 15] degrees from the vertical in a random azimuth;
* **moving** sequences: a stands still, b is carried by a synthetic stage
  (20 ms lag, :class:`pipeline.motion_stage.SyntheticStage`) commanded along a
  path from a random start to a random goal above a: a minimum-jerk move
  (the stage's usual motion: 100-400 µm in 1.5 s), a constant-velocity one,
  or none (b standing still), its axis turning by up to 1 degree; the stage's
  accepted commands and its positions (to 1 nm) are kept;
* **blocking** sequences: b, 1500 µm behind a for camera i, slides across it
  with its end below a's, so that their silhouettes overlap in camera i.

The frames run through the loop's ``extract``, ``reconstruct`` and ``track``
stages, and the track's smoother, with ONE setting of the track
(:class:`pipeline.track.TrackConfig`'s defaults) four ways: from the images
alone (the IMM), with the stage's commands known (as in ``servo``), with
its positions recorded (as in ``process`` with stage columns: b's axis from
the images alone, held to their targets) and with its positions and tilts
recorded (stage and tilt columns).  Printed with
their targets: the raw (per-frame) RMS errors of the end centre, the axis
direction and the diameter over the moving sequences (and by tilt); the
filtered and smoothed errors of a standing part, a steady move and an
accelerating one as fractions of the raw error, beside the best fractions the
sequence allows (an oracle that knows the true trajectory class: the
stage's response to a held, constant or minimum-jerk command, fitted to the
same raw poses by least squares, causally for the filter, over the whole
sequence for the smoother), and the mean signed error along the motion (no
lag); the frames with mutual blocking (truth: the other part hides some of a
part's limbs or its end in a view) on their own, including how many are
worse than 3x the targets without a status saying so (must be none).

``--servo-log RUN.mcap`` judges the same ratios against the truth of a run's
log instead (``microservo servo`` writes one, ``process`` of a recording with
``truth.csv`` too): the filtered poses as the run logged them, smoothed
afterwards by the same track over the log, each part under the label of
what its filter knew.
"""

from __future__ import annotations

import dataclasses
import math
import os
from dataclasses import dataclass, field

import numpy as np

HELP = "accuracy of extraction, reconstruction, filtering and smoothing on rendered sequences with exact ground truth (or a servo run: --servo-log)"

TARGET_POSITION_UM = 0.5
TARGET_AXIS_DEG = 0.05
TARGET_DIAMETER_UM = 0.5
#: Issue 12's targets as fractions of the raw error: (filtered, smoothed) per motion, from the images alone and with
#: the stage known (commands or recorded positions and tilts); the mean signed error along the motion (µm, filtered).
TARGETS_IMAGES = {"standing": (0.6, 0.4), "steady": (0.6, 0.4), "accelerating": (1.0, 0.6)}
TARGETS_STAGE = {"standing": (0.6, 0.4), "steady": (0.6, 0.4), "accelerating": (0.6, 0.4)}
TARGET_LAG_UM = 0.1
#: The motions of the moving sequences, in turn.
MOTIONS = ("accelerating", "steady", "standing")
#: The bench stage: the loop's default lag; it reports its position to 1 nm.
STAGE_LAG_S = 0.02
STAGE_RESOLUTION_UM = 0.001
BLOCKING_FACTOR = 3.0
FRAME_RATE_HZ = 50.0
DIAMETER_UM = 985.0


def add_arguments(parser) -> None:
    parser.add_argument("--sequences", type=int, default=9,
                        help="moving sequences (default 9: minimum-jerk, constant-velocity and standing b in turn)")
    parser.add_argument("--blocking", type=int, default=2, help="blocking sequences (default 2)")
    parser.add_argument("--frames", type=int, default=75, help="frames per sequence (default 75, 1.5 s at 50 Hz)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the sequences (default 0)")
    parser.add_argument("--servo-log", metavar="RUN.mcap", default=None,
                        help="judge the filter and smoother against the truth of this log (servo, or process with truth) instead")
    add_harsh_arguments(parser)


@dataclass(frozen=True)
class Sequence:
    """One rendered sequence's drawn conditions and its scenes.

    ``stage`` holds, for a moving sequence, per frame the stage's accepted
    command and its recorded position (:class:`pipeline.messages.StageMessage`),
    and the trajectory class of b (:func:`_stage_path`'s responses) for the oracle.
    """

    kind: str
    blur_px: float
    noise_dn: float
    tilt_deg: dict
    scenes: list
    stage: list = field(default_factory=list)
    response: np.ndarray | None = None


def _tilted(theta_deg: float, psi: float, up: bool) -> np.ndarray:
    th = math.radians(theta_deg)
    d = np.array([math.sin(th) * math.cos(psi), math.sin(th) * math.sin(psi), math.cos(th)])
    return d if up else -d


def _stage_path(start, goal, tilt0, tilt1, frames: int, motion: str):
    """b on the bench stage commanded along a path: per frame its true pose, the stage message, and the response shape.

    The command is the path's velocity (and tilt rates) at each frame, held
    until the next; the stage follows it through its lag.  The response
    ``r_k`` (0 to about 1) is the stage's own response to the unit move with
    the same timing: b is at ``start + r_k (goal - start)`` (tilts likewise),
    the trajectory class the oracle fits.
    """
    from pipeline.messages import StageMessage, StageState
    from pipeline.motion_stage import SimulatedClock, StageLimits, StagePose, SyntheticStage
    from synth_images import minimum_jerk

    dt = 1.0 / FRAME_RATE_HZ
    duration = (frames - 1) * dt
    shape = {"accelerating": lambda t: float(minimum_jerk(t / duration)), "steady": lambda t: t / duration, "standing": lambda t: 0.0}[motion]
    limits = StageLimits(resolution_um=STAGE_RESOLUTION_UM, resolution_rad=1e-9)
    clock = SimulatedClock()
    stage = SyntheticStage(StagePose(start, tilt0), limits, lag_s=STAGE_LAG_S, plant="force", clock=clock)
    unit_clock = SimulatedClock()
    unit = SyntheticStage(StagePose(np.zeros(3), np.zeros(2)), limits, lag_s=STAGE_LAG_S, plant="force", clock=unit_clock)
    poses, messages, response = [], [], []
    for k in range(frames):
        clock.t_s = unit_clock.t_s = k * dt
        true = stage.true_pose()
        poses.append(true)
        response.append(unit.true_pose().position_um[0])
        rate = (shape((k + 1) * dt) - shape(k * dt)) / dt if k < frames - 1 else 0.0
        accepted = stage.command(rate * (goal - start), rate * (tilt1 - tilt0))
        unit.command((rate, 0.0, 0.0), (0.0, 0.0))
        reading = stage.read_state()
        t_ns = int(round(k * 1e9 / FRAME_RATE_HZ))
        commanded = StageState(accepted.pose.position_um, accepted.velocity[:3], accepted.pose.tilt_rad, accepted.velocity[3:])
        recorded = StageState(reading.pose.position_um, (0.0, 0.0, 0.0), reading.pose.tilt_rad)
        messages.append((StageMessage(t_ns, k, "ok", commanded, commanded), StageMessage(t_ns, k, "recorded", recorded, recorded)))
    return poses, messages, np.array(response)


def _sequence(kind: str, seed: int, frames: int, motion: str) -> Sequence:
    from calibration import RigErrors, rig_calibration
    from pipeline.motion_stage import tilt_from_axis
    from synth_images import Gripper, Optics, Part, Platform, Scene, Sensor, minimum_jerk

    rng = np.random.default_rng(seed)
    cal = rig_calibration(1.0, errors=RigErrors(rotation_deg=0.3, skew=0.002, aspect=0.002, cross_coupling=0.003), seed=int(seed))
    blur = float(rng.uniform(1.0, 2.0))
    noise = float(rng.uniform(2.0, 3.0))
    full_well = 20000.0
    gain = 255.0 / full_well
    signal = (0.8 - 0.02) * 255.0
    read_e = math.sqrt(max(noise**2 - gain * signal, 0.0)) / gain
    tilt = {"a": float(rng.uniform(0.0, 15.0)), "b": float(rng.uniform(0.0, 15.0))}
    axis_a = _tilted(tilt["a"], rng.uniform(0, 2 * math.pi), up=False)
    axis_b0 = _tilted(tilt["b"], rng.uniform(0, 2 * math.pi), up=True)
    turn = _tilted(1.0, rng.uniform(0, 2 * math.pi), up=True)  # b's axis turns by up to 1 degree over the move
    optics = Optics(sigma0_px=blur, defocus_px_per_um=0.0, background=0.8, vignetting=0.9)
    sensor = Sensor(bit_depth=8, full_well_e=full_well, read_noise_e=read_e, black_level=0.02)
    gripper = Gripper(grip_um=2600.0, finger_diameter_um=700.0, finger_length_um=6000.0, closing_azimuth_deg=float(rng.uniform(0, 180)))
    if kind == "moving":
        a_end = np.array([rng.uniform(-300, 300), rng.uniform(-300, 300), -600.0])
        goal = np.array([rng.uniform(-400, 400), rng.uniform(-400, 400), rng.uniform(300, 600)])
        step = rng.normal(size=3)
        start = goal + rng.uniform(100.0, 400.0) * step / np.linalg.norm(step)
    else:  # b 1500 um behind a for camera i (+y), its end 900 um below a's: sliding across a in camera i's view
        a_end = np.array([0.0, 0.0, -600.0])
        side = rng.choice([-1.0, 1.0])
        start = np.array([-side * 1300.0, 1500.0, -1500.0])
        goal = np.array([side * 1300.0, 1500.0, -1500.0])
    a = Part(a_end, axis_a, DIAMETER_UM, 2700.0)
    scenes = []
    if kind == "moving":
        axis_b1 = axis_b0 + (turn - np.array([0, 0, 1.0]))
        tilt0, tilt1 = tilt_from_axis(axis_b0), tilt_from_axis(axis_b1 / np.linalg.norm(axis_b1))
        poses, stage, response = _stage_path(start, goal, tilt0, tilt1, frames, motion)
        for pose in poses:
            b = Part(pose.position_um, pose.axis, DIAMETER_UM, 8000.0)
            scenes.append(Scene(cal, a, b, optics, sensor, gripper, Platform()))
        return Sequence(f"moving ({motion})", blur, noise, tilt, scenes, stage, response)
    for k in range(frames):
        tau = k / max(frames - 1, 1)
        s = float(minimum_jerk(tau))
        axis_b = axis_b0 + s * (turn - np.array([0, 0, 1.0]))
        b = Part(start + s * (goal - start), axis_b / np.linalg.norm(axis_b), DIAMETER_UM, 8000.0)
        scenes.append(Scene(cal, a, b, optics, sensor, gripper, Platform()))
    return Sequence(kind, blur, noise, tilt, scenes)


def _errors(pose, part) -> tuple[float, float, float] | None:
    if pose.end_center_um is None:
        return None
    e = float(np.linalg.norm(np.asarray(pose.end_center_um) - part.end_center_um))
    ang = math.degrees(math.acos(min(1.0, abs(float(np.dot(pose.axis, part.axis))))))
    dd = abs(pose.diameter_um - part.diameter_um) if pose.diameter_um is not None else math.nan
    return e, ang, dd


def _measure(seq: Sequence, seed: int):
    """The raw poses of every frame (the vision stages: extract predicts from the track) and which parts had mutual blocking."""
    from calibration import calibration_to_dict
    from pipeline.loop import Step, build_stages, effective_config
    from pipeline.loop import run as run_loop
    from synth_images import render_pair

    cal = calibration_to_dict(seq.scenes[0].calibration)
    known = {"diameter_a_um": DIAMETER_UM, "diameter_b_um": DIAMETER_UM}
    cfg = effective_config({"extract": {"calibration": cal, **known}, "reconstruct": {"calibration": cal, **known},
                            "track": {"dt_s": 1.0 / FRAME_RATE_HZ}})
    stages = build_stages(cfg, stop="track")
    blocked: list[dict] = []
    raw = []

    def source():
        for k, scene in enumerate(seq.scenes):
            pair = render_pair(scene, np.random.default_rng([seed, k]))
            views = pair.views
            blocked.append({name: any(other in views[c][name].blocked_by or other in views[c][name].end_blocked_by
                                      for c in ("i", "j")) for name, other in (("a", "b"), ("b", "a"))})
            t_ns = int(round(k * 1e9 / FRAME_RATE_HZ))
            yield Step(k, t_ns, {"/cam_i/image": pair.image_i, "/cam_j/image": pair.image_j})

    run_loop(source(), stages, lambda step: raw.append(step.messages["/pose/raw"]))
    return raw, blocked


#: The ways the bench runs the track: what drives b's filter, and the /stage message it is given per frame.
FILTERS = {"images alone": ("none", None), "commands known": ("command", 0), "stage positions recorded": ("stage_position", 1),
           "stage poses recorded": ("stage_pose", 1)}
#: Each way's targets of its (position, axis) rows (and a servo run's fixed model's): the stage's recorded positions
#: know b's end centre, not its axis (which comes from the images alone there)
TARGETS = {"images alone": (TARGETS_IMAGES, TARGETS_IMAGES), "commands known": (TARGETS_STAGE, TARGETS_STAGE),
           "stage positions recorded": (TARGETS_STAGE, TARGETS_IMAGES), "stage poses recorded": (TARGETS_STAGE, TARGETS_STAGE),
           "fixed model": (TARGETS_STAGE, TARGETS_STAGE)}


def _track(raw: list, driven: str, stage: list | None = None, which: int | None = None):
    """The online filter's and the smoother's poses of a sequence of raw poses (the track's defaults, ``driven``).

    ``stage[k][which]`` is frame k's ``/stage``: the command the stage
    accepted at k (step k + 1's previous-step ``/stage``, as the loop hands it) or the position
    it recorded at k (in the step).
    """
    from pipeline.loop import Step, effective_config, stage_params
    from pipeline.loop import stage as registry_stage
    from pipeline.track import TrackStage

    track_config = {"dt_s": 1.0 / FRAME_RATE_HZ, "keep_history": True, "driven": driven, "stage_lag_s": STAGE_LAG_S}
    track = TrackStage(**stage_params(effective_config({"track": track_config}), registry_stage("track")))
    filtered = []
    for k, m in enumerate(raw):
        previous = {"/stage": stage[k - 1][which]} if driven == "command" and k > 0 else {}
        step = Step(m.frame, m.t_ns, {"/pose/raw": m}, previous)
        if driven in ("stage_position", "stage_pose"):
            step = step.with_message("/stage", stage[k][which])
        filtered.append(track(step))
    return filtered, track.smoothed()


def _oracle(seq: Sequence, raw: list, name: str) -> list[tuple] | None:
    """Per frame (causal end centre, causal axis, smoothed end centre, smoothed axis) of the oracle, or None.

    The oracle knows the trajectory class: a stands still; b is at
    ``start + r_k (goal - start)`` with its tilts ``theta0 + r_k (theta1 - theta0)``
    (:func:`_stage_path`'s response ``r``, exact for the bench stage).  It
    fits the unknowns to the raw poses by least squares: over frames 0..k for
    the causal (filter) estimate, over all for the smoothed one.  The tilts
    are fitted in tilt space, where the class is linear.
    """
    from pipeline.motion_stage import axis_from_tilt, tilt_from_axis

    if seq.response is None and name == "b":
        return None
    n = len(raw)
    still = name == "a" or seq.kind == "moving (standing)"
    regress = np.ones((n, 1)) if still else np.column_stack([np.ones(n), seq.response])
    have = [k for k in range(n) if raw[k].objects[name].end_center_um is not None]
    if not have:
        return None
    centers = {k: np.asarray(raw[k].objects[name].end_center_um, float) for k in have}
    axes = {k: np.asarray(raw[k].objects[name].axis, float) for k in have}
    flip = -1.0 if name == "a" else 1.0  # a's axis points down: its tilts are those of -axis
    tilts = {k: tilt_from_axis(flip * axes[k] / np.linalg.norm(axes[k])) for k in have}

    def fit(upto: int) -> tuple[np.ndarray, np.ndarray]:
        use = [k for k in have if k <= upto]
        if len(use) < regress.shape[1]:
            return centers.get(upto), axes.get(upto)
        a = regress[use]
        cp = np.linalg.lstsq(a, np.array([centers[k] for k in use]), rcond=None)[0]
        ct = np.linalg.lstsq(a, np.array([tilts[k] for k in use]), rcond=None)[0]
        return regress[upto] @ cp, flip * axis_from_tilt(regress[upto] @ ct)

    a = regress[have]
    cp = np.linalg.lstsq(a, np.array([centers[k] for k in have]), rcond=None)[0]
    ct = np.linalg.lstsq(a, np.array([tilts[k] for k in have]), rcond=None)[0]
    full = [(regress[k] @ cp, flip * axis_from_tilt(regress[k] @ ct)) for k in range(n)]
    return [(*fit(k), *full[k]) for k in range(n)]


def _rows(seq: Sequence, raw: list, blocked: list) -> list[dict]:
    moving = bool(seq.stage)
    tracked = {label: _track(raw, driven, seq.stage, which) for label, (driven, which) in FILTERS.items()
               if moving or driven == "none"}
    oracles = {name: _oracle(seq, raw, name) for name in ("a", "b")} if moving else {}
    rows = []
    for k, scene in enumerate(seq.scenes):
        for name in ("a", "b"):
            part = getattr(scene, name)
            pose = raw[k].objects[name]
            row = {"frame": k, "object": name, "status": pose.status, "blocked": blocked[k][name], "tilt": seq.tilt_deg[name],
                   "raw": _errors(pose, part), "motion": "standing" if name == "a" else seq.kind[8:-1] if moving else ""}
            if moving and k > 0 and name == "b" and row["motion"] != "standing":
                row["direction"] = np.subtract(seq.scenes[-1].b.end_center_um, seq.scenes[0].b.end_center_um)
                row["direction"] = row["direction"] / np.linalg.norm(row["direction"])
            for label, (filtered, smoothed) in tracked.items():
                if name == "a" and label != "images alone":
                    continue  # the stage carries b only
                row[("filtered", label)] = _errors(filtered[k].objects[name], part)
                row[("smoothed", label)] = _errors(smoothed[k].objects[name], part)
                if "direction" in row and filtered[k].objects[name].end_center_um is not None:
                    row[("signed", label)] = float(np.subtract(filtered[k].objects[name].end_center_um, part.end_center_um) @ row["direction"])
            oracle = oracles.get(name)
            if oracle is not None and oracle[k][0] is not None:
                c, d, cs, ds = oracle[k]
                row[("filtered", "oracle")] = _errors_of(c, d, part)
                row[("smoothed", "oracle")] = _errors_of(cs, ds, part)
            rows.append(row)
    return rows


def _errors_of(center, axis, part) -> tuple[float, float, float]:
    e = float(np.linalg.norm(np.asarray(center) - part.end_center_um))
    return e, math.degrees(math.acos(min(1.0, abs(float(np.dot(axis, part.axis)) / np.linalg.norm(axis))))), math.nan


def _rms(values) -> float:
    v = np.asarray([x for x in values if x is not None and math.isfinite(x)], dtype=float)
    return float(np.sqrt(np.mean(v * v))) if v.size else math.nan


def _verdict(value: float, target: float) -> str:
    if not math.isfinite(value):
        return "no data"
    return "met" if value <= target else "NOT MET"


def run(args) -> int:
    from tqdm import tqdm

    from pipeline.bench._timing import print_table
    from pipeline.reconstruct import MEASURED

    if args.servo_log is not None:
        return _judge_servo_log(args.servo_log)
    if args.sequences < 0:
        raise ValueError(f"--sequences: expected a count >= 0, got {args.sequences}")
    if args.frames < 3:
        raise ValueError(f"--frames: expected at least 3 frames per sequence, got {args.frames}")
    plan = [("moving", MOTIONS[k % len(MOTIONS)]) for k in range(args.sequences)]
    plan += [("blocking", "accelerating")] * args.blocking
    rows, described = [], []
    for k, (kind, motion) in enumerate(tqdm(plan, desc="bench accuracy", unit="sequence")):
        seed = args.seed * 1000 + k
        seq = _sequence(kind, seed, args.frames, motion)
        described.append((k, seq))
        raw, blocked = _measure(seq, seed)
        for r in _rows(seq, raw, blocked):
            r["sequence"], r["kind"] = k, seq.kind
            rows.append(r)

    print(f"{len(plan)} sequences of {args.frames} frames (2448x2048 px, 1x = 3.45 um/px, 50 Hz), seed {args.seed}; "
          f"load average {os.getloadavg()[0]:.1f}")
    for k, seq in described:
        print(f"  sequence {k}: {seq.kind:28s} blur {seq.blur_px:.2f} px, noise {seq.noise_dn:.2f} grey levels, "
              f"tilt a {seq.tilt_deg['a']:.1f} deg, b {seq.tilt_deg['b']:.1f} deg")
    clean = [r for r in rows if not r["blocked"]]
    moving = [r for r in clean if r["kind"].startswith("moving")]
    measured = [r for r in moving if r["status"] in MEASURED and r["raw"] is not None]
    missing = len(moving) - len(measured)
    pos = _rms(r["raw"][0] for r in measured)
    ang = _rms(r["raw"][1] for r in measured)
    dia = _rms(r["raw"][2] for r in measured)
    table = [
        ["end centre position, RMS (um)", pos, TARGET_POSITION_UM, _verdict(pos, TARGET_POSITION_UM)],
        ["axis direction, RMS (deg)", ang, TARGET_AXIS_DEG, _verdict(ang, TARGET_AXIS_DEG)],
        ["diameter, RMS (um)", dia, TARGET_DIAMETER_UM, _verdict(dia, TARGET_DIAMETER_UM)],
    ]
    print_table(f"raw (per-frame) errors, moving sequences without blocking: {len(measured)} object-frames measured, "
                f"{missing} without a pose", ["figure", "ours", "target", ""], table)
    by_tilt = []
    for lo, hi in ((0, 5), (5, 10), (10, 15.01)):
        sel = [r for r in measured if lo <= r["tilt"] < hi]
        by_tilt.append([f"tilt {lo:g}-{min(hi, 15):g} deg ({len(sel)} object-frames)", _rms(r["raw"][0] for r in sel),
                        _rms(r["raw"][1] for r in sel), _rms(r["raw"][2] for r in sel)])
    print_table("raw errors by tilt (the end point is placed with the tilt: the error must not grow with it)",
                ["tilt", "position um", "axis deg", "diameter um"], by_tilt)
    _print_ratios(
        "filtered and smoothed errors / raw error, moving sequences without blocking (ONE track setting: its defaults); "
        "oracle: the best the sequence allows",
        measured,
    )
    blocked = [r for r in rows if r["blocked"]]
    targets = (TARGET_POSITION_UM, TARGET_AXIS_DEG, TARGET_DIAMETER_UM)
    with_pose = [r for r in blocked if r["status"] in MEASURED and r["raw"] is not None]
    worse = [r for r in with_pose if any(e > BLOCKING_FACTOR * t for e, t in zip(r["raw"], targets))]
    silent = [r for r in worse if r["status"] == "ok"]
    statuses = {}
    for r in blocked:
        statuses[r["status"]] = statuses.get(r["status"], 0) + 1
    table = [
        ["object-frames with mutual blocking", len(blocked), "", ""],
        ["  statuses", ", ".join(f"{k} {v}" for k, v in sorted(statuses.items())), "", ""],
        ["  end centre position, RMS (um)", _rms(r["raw"][0] for r in with_pose), BLOCKING_FACTOR * TARGET_POSITION_UM, ""],
        ["  axis direction, RMS (deg)", _rms(r["raw"][1] for r in with_pose), BLOCKING_FACTOR * TARGET_AXIS_DEG, ""],
        ["  diameter, RMS (um)", _rms(r["raw"][2] for r in with_pose), BLOCKING_FACTOR * TARGET_DIAMETER_UM, ""],
        ["  worse than 3x a target (all marked)", len(worse), "", ""],
        ["  worse than 3x a target with status ok", len(silent), 0, "met" if not silent else "NOT MET"],
    ]
    print_table("frames with mutual blocking (truth: the other part hides some of a part in a view)",
                ["figure", "ours", "target", ""], table)
    print_harsh(args)
    return 0


def _ratio_rows(rows: list, label: str, motions=MOTIONS) -> list[list]:
    """One table row per (motion, position/axis): raw RMS, filtered and smoothed ratios with targets (:data:`TARGETS`)
    and the oracle's."""
    out = []
    for motion in motions:
        sel = [r for r in rows if r["motion"] == motion and r.get(("filtered", label)) and r.get(("smoothed", label))]
        if not sel:
            continue
        for idx, what in ((0, "position"), (1, "axis")):
            raw = _rms(r["raw"][idx] for r in sel)
            f = _rms(r[("filtered", label)][idx] for r in sel) / raw
            sm = _rms(r[("smoothed", label)][idx] for r in sel) / raw
            oracle = [r for r in sel if r.get(("filtered", "oracle"))]
            of = _rms(r[("filtered", "oracle")][idx] for r in oracle) / _rms(r["raw"][idx] for r in oracle) if oracle else math.nan
            osm = _rms(r[("smoothed", "oracle")][idx] for r in oracle) / _rms(r["raw"][idx] for r in oracle) if oracle else math.nan
            signed = [r[("signed", label)] for r in sel if ("signed", label) in r] if idx == 0 else []
            lag = float(np.mean(signed)) if signed else math.nan
            tf, ts = TARGETS[label][idx][motion]
            out.append([f"{label}: {motion}, {what}", raw, f, tf, _verdict(f, tf), of, sm, ts, _verdict(sm, ts), osm,
                        lag, TARGET_LAG_UM if signed else "", _verdict(abs(lag), TARGET_LAG_UM) if signed else ""])
    return out


_RATIO_HEADER = ["figure", "raw RMS", "filtered", "target", "", "oracle", "smoothed", "target", "", "oracle", "lag um", "target", ""]


def _print_ratios(title: str, rows: list) -> None:
    from pipeline.bench._timing import print_table

    table = []
    for label in FILTERS:
        table += _ratio_rows(rows, label)
    print_table(title, _RATIO_HEADER, table)
    print("  (raw RMS in um and deg; lag: the mean signed error of the filter along the motion, um; the stage rows are b's)")


def _judge_servo_log(path) -> int:
    """The filter's and the smoother's ratios against a servo run's truth, b by the kind of motion at each step.

    The filtered poses are the run's own (``/pose/filtered``, what the
    controller acted on); the smoothed ones come from the run's track stage
    re-run over its ``/pose/raw`` and ``/stage`` with ``keep_history``.  A
    step's motion is b's true one: standing (below 1 µm/s), accelerating
    (above 2000 µm/s², from the second difference of the truth, a detach
    push) or steady.  Each part is judged as its filter knew it: a fixed to
    the platform (``track.a_fixed``: its commands are known, all zero) or
    from the images alone, b by the run's ``track.driven`` (the commands,
    the recorded stage positions (and tilts), or the images alone) and that row's targets.
    """
    from pipeline.log import open_run
    from pipeline.loop import stage as registry_stage
    from pipeline.loop import stage_params
    from pipeline.track import TrackStage

    run = open_run(path)
    params = stage_params(run.config, registry_stage("track"))
    track = TrackStage(**{**params, "keep_history": True})
    steps = list(run.steps(["/truth", "/pose/raw", "/pose/filtered"] + (["/stage"] if "/stage" in run.topics else [])))
    for before, step in zip([None, *steps], steps):
        previous = {"/stage": before.messages["/stage"]} if before is not None and "/stage" in before.messages else {}
        track(dataclasses.replace(step.without(["/pose/filtered"]), previous=previous))
    smoothed = track.smoothed()
    dt = params["dt_s"]
    a_fixed = params["a_fixed"]
    b_label = next(label for label, (driven, _) in FILTERS.items() if driven == params["driven"])
    labels = {"a": "fixed model" if a_fixed else "images alone", "b": b_label}
    truth = np.array([st.messages["/truth"].objects["b"].end_center_um for st in steps])
    speed = np.linalg.norm(np.gradient(truth, dt, axis=0), axis=1)
    accel = np.linalg.norm(np.gradient(np.gradient(truth, dt, axis=0), dt, axis=0), axis=1)
    rows = []
    for k, (step, sm) in enumerate(zip(steps, smoothed)):
        for name in ("a", "b"):
            t = step.messages["/truth"].objects[name]
            part = _TruePart(np.asarray(t.end_center_um, float), np.asarray(t.axis, float), t.diameter_um)
            motion = "standing" if name == "a" or speed[k] < 1.0 else "accelerating" if accel[k] > 2000.0 else "steady"
            raw, filtered = step.messages["/pose/raw"].objects[name], step.messages["/pose/filtered"].objects[name]
            label = labels[name]
            row = {"motion": motion, "raw": _errors(raw, part), ("filtered", label): _errors(filtered, part),
                   ("smoothed", label): _errors(sm.objects[name], part)}
            if name == "b" and motion != "standing" and filtered.end_center_um is not None:
                direction = np.gradient(truth, dt, axis=0)[k] / speed[k]
                row[("signed", label)] = float(np.subtract(filtered.end_center_um, part.end_center_um) @ direction)
            if row["raw"] is not None:
                row["name"], row["k"], row["part"] = name, k, part
                row["measured"] = (np.asarray(raw.end_center_um, float), np.asarray(raw.axis, float))
                rows.append(row)
    _offset_oracle(rows)
    from pipeline.bench._timing import print_table

    a_rows = [r for r in rows if r["name"] == "a"]
    b_rows = [r for r in rows if r["name"] == "b"]
    a_table = _ratio_rows(a_rows, labels["a"], ("standing",))
    b_table = _ratio_rows(b_rows, b_label)
    for row in a_table:
        row[0] = row[0].replace(f"{labels['a']}: standing", f"a (standing, {labels['a']})")
    for row in b_table:
        row[0] = row[0].replace(f"{b_label}:", f"b ({b_label}):")
    table = a_table + b_table
    counts = {m: sum(1 for r in b_rows if r["motion"] == m) for m in MOTIONS}
    print_table(f"{path}: filtered (the loop's) and smoothed errors / raw error against the run's truth; b's steps: "
                + ", ".join(f"{m} {n}" for m, n in counts.items()), _RATIO_HEADER, table)
    for row in table:
        for kind, target, oracle in (("filtered", row[3], row[5]), ("smoothed", row[7], row[9])):
            if oracle > target:
                print(f"  {row[0]}, {kind}: the raw poses' mean error leaves the oracle at {oracle:.3g} > {target}: no estimator "
                      "from these poses reaches the target (their bias, e.g. an 8-bit sensor's quantisation: docs/servo-dynamics.md)")
    return 0


def _offset_oracle(rows: list) -> None:
    """The oracle of a servo run: it knows each part's true trajectory up to one constant offset (a stands still; b
    moves as the run moved it), so its best estimate from the raw poses is the truth plus their mean error: the
    running mean for the filter, the mean over the stretch for the smoother (position and axis).  What is left is the
    measurements' bias, which no estimator of them removes."""
    stretches: dict = {}
    for r in rows:
        runs = stretches.setdefault(r["name"], [[]])
        if runs[-1] and runs[-1][-1]["k"] != r["k"] - 1:
            runs.append([])
        runs[-1].append(r)
    for runs in stretches.values():
        for run in runs:
            true_c = np.array([r["part"].end_center_um for r in run])
            true_d = np.array([r["part"].axis for r in run])
            axes = np.array([r["measured"][1] / np.linalg.norm(r["measured"][1]) for r in run])
            axes *= np.sign(np.sum(axes * true_d, axis=1))[:, None]  # the axis's sign is not measured
            errors = np.hstack([np.array([r["measured"][0] for r in run]) - true_c, axes - true_d])
            causal = np.cumsum(errors, axis=0) / np.arange(1, len(run) + 1)[:, None]
            mean = errors.mean(axis=0)
            for i, r in enumerate(run):
                r[("filtered", "oracle")] = _errors_of(true_c[i] + causal[i, :3], true_d[i] + causal[i, 3:], r["part"])
                r[("smoothed", "oracle")] = _errors_of(true_c[i] + mean[:3], true_d[i] + mean[3:], r["part"])


@dataclass(frozen=True)
class _TruePart:
    """A part's true pose as :func:`_errors` reads it."""

    end_center_um: np.ndarray
    axis: np.ndarray
    diameter_um: float


# --- harsher images (issue 9): each harshness alone and all combined, with given and with measured diameters ---------

HARSH_TARGET_POSITION_UM = 0.15
HARSH_TARGET_WORST_UM = 0.5
HARSH_TARGET_AXIS_DEG = 0.005
HARSH_TARGET_DIAMETER_UM = 0.1
#: The exposure of the motion-blurred sequences and b's blur over it in the image (px, the more moving camera).
HARSH_EXPOSURE_S = 0.006
HARSH_BLUR_PX = (2.5, 3.0)
HARSH_JPEG_QUALITY = 85
#: Each harsh row's conditions: what is switched on (the same drawn scenes otherwise).
HARSH = {
    "none (the same moves, clean)": (),
    "uneven, flickering light": ("light",),
    "specular stripes": ("stripes",),
    "dust on the optics": ("dust",),
    "motion blur 2-3 px": ("blur",),
    "12-bit in 16-bit PNG": ("12-bit",),
    f"JPEG, quality {HARSH_JPEG_QUALITY}": ("jpeg",),
    "all combined, 12-bit PNG": ("light", "stripes", "dust", "blur", "12-bit"),
    "all combined, JPEG": ("light", "stripes", "dust", "blur", "jpeg"),
}


def add_harsh_arguments(parser) -> None:
    parser.add_argument("--harsh", type=int, default=2, metavar="N",
                        help="sequences per harsh-image row (default 2; 0 leaves the harsh rows out)")


def _harsh_draw(seed: int, frames: int) -> dict:
    """One harsh sequence's drawn conditions (shared by every harshness, so that the rows differ only in it)."""
    from calibration import RigErrors, rig_calibration
    from synth_images import Dust, Illumination, Specular

    rng = np.random.default_rng([seed, 9])
    cal = rig_calibration(1.0, errors=RigErrors(rotation_deg=0.3, skew=0.002, aspect=0.002, cross_coupling=0.003), seed=int(seed))
    psi = math.radians(rng.uniform(40.0, 50.0) + 90.0 * rng.integers(4))  # across both views: 2-3 px of blur in each
    heading = np.array([math.cos(psi), math.sin(psi), rng.uniform(-0.1, 0.1)])
    image_speed = max(float(np.hypot(*(cam.jacobian_px_per_um @ heading))) for cam in cal.cameras.values())
    speed = rng.uniform(*HARSH_BLUR_PX) / (HARSH_EXPOSURE_S * image_speed)  # um/s
    a_end = np.array([rng.uniform(-300, 300), rng.uniform(-300, 300), -600.0])
    mid = np.array([a_end[0] + rng.uniform(-200, 200), a_end[1] + rng.uniform(-200, 200), rng.uniform(300.0, 600.0)])
    duration = (frames - 1) / FRAME_RATE_HZ
    return {
        "calibration": cal,
        "blur_px": float(rng.uniform(1.0, 2.0)),
        "noise_dn": float(rng.uniform(2.0, 3.0)),
        "axis_a": _tilted(rng.uniform(0.0, 15.0), rng.uniform(0, 2 * math.pi), up=False),
        "axis_b": _tilted(rng.uniform(0.0, 15.0), rng.uniform(0, 2 * math.pi), up=True),
        "azimuth_deg": float(rng.uniform(0, 180)),
        "a_end": a_end,
        "b_start": mid - 0.5 * duration * speed * heading,
        "b_velocity": speed * heading,
        "light": Illumination(tuple(rng.uniform(-0.15, 0.15, 2)), tuple(rng.uniform(-0.08, 0.08, 3)), 0.06,
                              float(rng.uniform(0.3, 1.5)), int(seed)),
        # a side light's stripe anywhere from a third to four fifths of the way to a limb, up to saturating
        "stripes": Specular(float(rng.uniform(0.8, 1.5)), float(rng.choice([-1, 1]) * rng.uniform(0.3, 0.8)), float(rng.uniform(2.0, 3.0))),
        "dust": Dust(400, (1.0, 3.0), (0.5, 0.95), 0.6, int(seed)),
    }


def _harsh_scenes(draw: dict, frames: int, switches: tuple[str, ...]) -> list:
    """The frames' scenes of one drawn sequence with the given harshnesses switched on."""
    from synth_images import Gripper, Optics, Part, Platform, Scene, Sensor, exposure_poses

    bits = 12 if "12-bit" in switches else 8
    full_well = 20000.0
    gain = 255.0 / full_well  # the noise is set for 8 bits; a 12-bit sensor of the same electrons has the same relative noise
    read_e = math.sqrt(max(draw["noise_dn"] ** 2 - gain * (0.8 - 0.02) * 255.0, 0.0)) / gain
    optics = Optics(sigma0_px=draw["blur_px"], defocus_px_per_um=0.0, background=0.8, vignetting=0.9,
                    dust=draw["dust"] if "dust" in switches else None,
                    illumination=draw["light"] if "light" in switches else None,
                    specular=draw["stripes"] if "stripes" in switches else None)
    exposure = HARSH_EXPOSURE_S if "blur" in switches else 0.0
    sensor = Sensor(bit_depth=bits, full_well_e=full_well, read_noise_e=read_e, black_level=0.02, exposure_s=exposure)
    gripper = Gripper(grip_um=2600.0, finger_diameter_um=700.0, finger_length_um=6000.0, closing_azimuth_deg=draw["azimuth_deg"])
    cal = draw["calibration"]
    a = Part(draw["a_end"], draw["axis_a"], DIAMETER_UM, 2700.0)

    def b_at(t_s):
        return Part(draw["b_start"] + t_s * draw["b_velocity"], draw["axis_b"], DIAMETER_UM, 8000.0)

    scenes = []
    for k in range(frames):
        t_s = k / FRAME_RATE_HZ
        light = optics.illumination
        lamp = (light.lamp("i", t_s), light.lamp("j", t_s)) if light is not None else (1.0, 1.0)
        scenes.append(Scene(cal, a, b_at(t_s), optics, sensor, gripper, Platform(), lamp, exposure_poses(b_at, t_s, exposure, cal)))
    return scenes


def _harsh_measure(scenes: list, seed: int, jpeg: bool) -> dict[str, list]:
    """Raw poses of every frame with the diameters given (985 um) and measured (configured 0: unknown)."""
    import cv2

    from calibration import calibration_to_dict
    from pipeline.loop import Step, build_stages, effective_config, previous_topics
    from synth_images import render_pair

    cal = calibration_to_dict(scenes[0].calibration)
    pipelines = {}
    for label, d in (("given", DIAMETER_UM), ("measured", 0.0)):
        known = {"diameter_a_um": d, "diameter_b_um": d}
        cfg = effective_config({"extract": {"calibration": cal, **known}, "reconstruct": {"calibration": cal, **known},
                                "track": {"dt_s": 1.0 / FRAME_RATE_HZ}})
        pipelines[label] = build_stages(cfg, stop="track")
    raw: dict[str, list] = {label: [] for label in pipelines}
    previous: dict[str, dict] = {label: {} for label in pipelines}  # each pipeline's previous step, as the loop hands it on
    for k, scene in enumerate(scenes):
        pair = render_pair(scene, np.random.default_rng([seed, k]))
        images = [pair.image_i, pair.image_j]
        if jpeg:
            params = [cv2.IMWRITE_JPEG_QUALITY, HARSH_JPEG_QUALITY]
            images = [cv2.imdecode(cv2.imencode(".jpg", im, params)[1], cv2.IMREAD_UNCHANGED) for im in images]
        for label, stages in pipelines.items():
            step = Step(k, int(round(k * 1e9 / FRAME_RATE_HZ)), {"/cam_i/image": images[0], "/cam_j/image": images[1]}, previous[label])
            for s, fn in stages:
                step = step.with_outputs(s, fn(step))
            raw[label].append(step.messages["/pose/raw"])
            previous[label] = {t: step.messages[t] for t in previous_topics(s for s, _ in stages) if t in step.messages}
    return raw


def harsh_rows(sequences: int, frames: int, seed: int) -> list[list]:
    """Render and measure the harsh sequences; one table row per harshness and diameters (given, measured)."""
    from tqdm import tqdm

    from pipeline.reconstruct import MEASURED

    draws = [_harsh_draw(seed * 1000 + 500 + k, frames) for k in range(sequences)]
    rows = []
    for name, switches in tqdm(HARSH.items(), desc="bench accuracy, harsh images", unit="row"):
        errors: dict[str, list] = {"given": [], "measured": []}
        for k, draw in enumerate(draws):
            scenes = _harsh_scenes(draw, frames, switches)
            for label, poses in _harsh_measure(scenes, seed * 1000 + 500 + k, "jpeg" in switches).items():
                for f, (msg, scene) in enumerate(zip(poses, scenes)):
                    for obj in ("a", "b"):
                        pose = msg.objects[obj]
                        e = _errors(pose, getattr(scene, obj)) if pose.status in MEASURED else None
                        errors[label].append((k, f, obj, e))
        for label, errs in errors.items():
            good = [(k, f, obj, e) for k, f, obj, e in errs if e is not None]
            pos = _rms(e[0] for *_, e in good)
            ang = _rms(e[1] for *_, e in good)
            dia = _rms(e[2] for *_, e in good)
            worst = max(good, key=lambda g: g[3][0], default=None)
            worst_um = worst[3][0] if worst else math.nan
            met = (pos <= HARSH_TARGET_POSITION_UM and worst_um <= HARSH_TARGET_WORST_UM and ang <= HARSH_TARGET_AXIS_DEG
                   and dia <= HARSH_TARGET_DIAMETER_UM and len(good) == len(errs))
            where = f" ({worst[2]}, seq {worst[0]} frame {worst[1]})" if worst else ""
            rows.append([name, label, len(errs), len(errs) - len(good), pos, f"{worst_um:.3g}{where}", ang, dia,
                         "met" if met else "NOT MET"])
    return rows


def print_harsh(args) -> None:
    """``bench accuracy``'s harsh-image rows (``--harsh N`` sequences per row)."""
    from pipeline.bench._timing import print_table

    if args.harsh <= 0:
        return
    rows = harsh_rows(args.harsh, args.frames, args.seed)
    print_table(
        f"harsher images: {args.harsh} sequences of {args.frames} frames per row (b moving steadily over a, 2-3 px of motion "
        f"blur in {HARSH_EXPOSURE_S * 1e3:g} ms where blurred), both parts; diameters given (985 um) or measured (configured "
        f"0); targets: position RMS <= {HARSH_TARGET_POSITION_UM:g} um, every frame <= {HARSH_TARGET_WORST_UM:g} um, "
        f"axis RMS <= {HARSH_TARGET_AXIS_DEG:g} deg, diameter RMS <= {HARSH_TARGET_DIAMETER_UM:g} um, a pose in every frame",
        ["harshness", "diameters", "object-frames", "no pose", "position RMS um", "worst frame um", "axis RMS deg",
         "diameter RMS um", "targets"],
        rows,
    )
