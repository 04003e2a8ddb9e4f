"""Scenario files (TOML): what a synthetic recording shows, frame by frame.

A scenario has one table per concern, each read into one frozen dataclass:

========================  ===============================================
``[scenario]``            :class:`RunSpec`: name, seed, frame rate, duration, image size
``[calibration]``         :class:`~calibration.Calibration`: a ``file`` or a magnification and rig errors
``[objects.a]``, ``.b``   :class:`~synth_images.Part` (b's is its pose at t = 0)
``[trajectory]``          :class:`Trajectory`: b's waypoints, motion, jitter
``[optics]``              :class:`~synth_images.Optics` (``[optics.dust]``, ``[optics.illumination]``,
                          ``[optics.specular]`` optional)
``[sensor]``              :class:`~synth_images.Sensor`: bit depth, noise, exposure time
``[output]``              :class:`Output`: the image files' format (PNG or JPEG), optional
``[gripper]``             :class:`~synth_images.Gripper`, optional
``[platform]``            :class:`~synth_images.Platform`, optional
========================  ===============================================

Every field is checked: a missing required field, an unknown field, a value
of the wrong type or out of range raises :class:`microservo.errors.ScenarioError`
naming the file, the field (``trajectory.waypoints[2].t_s``) and what was
expected.  Later issues add tables (e.g. the servo controller) the same way:
a dataclass and a reader function registered in :data:`SECTIONS`.
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from calibration import Calibration, RigErrors, load_calibration, rig_calibration
from microservo._validation import parse_text_file
from microservo.errors import ScenarioError
from microservo_data import scenario_path
from synth_images._scene import Dust, Gripper, Illumination, Optics, Part, Platform, Scene, Sensor, Specular

__all__ = ["RunSpec", "Waypoint", "Trajectory", "Output", "Scenario", "load_scenario", "minimum_jerk", "exposure_poses", "EXPOSURE_STEP_PX"]

#: Largest motion (px) of b's outline between two instants of the exposure that a motion-blurred frame averages.
#: Averaging the middles of the exposure's slices (the midpoint rule) leaves out each slice's own blur along the motion,
#: a variance of ``delta^2 / 12`` (0.02 px^2 at 0.5 px, against ``sigma^2 + 1/12`` >= 0.4 px^2 of blur and pixel at
#: ``sigma`` >= 0.6 px): the profile across a moving edge differs from the continuous exposure's by that much blur, its
#: centre not at all.
EXPOSURE_STEP_PX = 0.5


@dataclass(frozen=True)
class RunSpec:
    """The ``[scenario]`` table.

    Attributes
    ----------
    name, description : str
    seed : int
        Seeds the per-frame noise and jitter generators.
    frame_rate_hz : float
    duration_s : float
        The recording has ``max(1, round(duration_s * frame_rate_hz))``
        frames at ``t = k / frame_rate_hz``.
    image_size_px : (int, int)
        ``(W, H)`` of both cameras (also the calibration's, when built from
        a magnification).
    """

    name: str
    description: str
    seed: int
    frame_rate_hz: float
    duration_s: float
    image_size_px: tuple[int, int]

    @property
    def n_frames(self) -> int:
        return max(1, int(round(self.duration_s * self.frame_rate_hz)))

    def frame_times_ns(self) -> np.ndarray:
        """Integer nanosecond timestamps of the frames, shape (n_frames,)."""
        return np.round(np.arange(self.n_frames) * (1e9 / self.frame_rate_hz)).astype(np.int64)


@dataclass(frozen=True, eq=False)
class Waypoint:
    """A pose of b (end centre, unit axis) reached at ``t_s``."""

    t_s: float
    end_center_um: np.ndarray
    axis: np.ndarray


def minimum_jerk(tau):
    """The minimum-jerk time scaling ``10 tau^3 - 15 tau^4 + 6 tau^5`` on [0, 1] (clipped outside).

    Zero velocity and acceleration at both ends (Flash and Hogan, 1985).
    """
    tau = np.clip(tau, 0.0, 1.0)
    return tau**3 * (10.0 - 15.0 * tau + 6.0 * tau**2)


def _slerp(d0: np.ndarray, d1: np.ndarray, s: float) -> np.ndarray:
    cos = float(np.clip(d0 @ d1, -1.0, 1.0))
    ang = math.acos(cos)
    if ang < 1e-12:
        return d0.copy()
    if math.pi - ang < 1e-9:
        raise ValueError("waypoint axes are opposite: the rotation between them is not determined")
    return (math.sin((1 - s) * ang) * d0 + math.sin(s * ang) * d1) / math.sin(ang)


@dataclass(frozen=True, eq=False)
class Trajectory:
    """The ``[trajectory]`` table: how b moves.

    Attributes
    ----------
    waypoints : tuple of Waypoint
        The first is b's pose from ``[objects.b]`` at t = 0; the others come
        from ``[[trajectory.waypoints]]`` with increasing ``t_s``.
    motion : str
        ``"minimum-jerk"``: from each waypoint to the next along a straight
        line with the minimum-jerk time scaling (the axis turns by slerp
        with the same scaling), at rest at every waypoint; ``"linear"``: the
        same at constant speed (a stage moving steadily: a steady motion
        blur); ``"step"``: jump to each waypoint at its time and hold (a stage
        stepping between camera triggers).  b holds the last waypoint's pose
        afterwards.
    jitter_um : float
        Standard deviation of a seeded Gaussian error added to each frame's
        position, per axis (µm); the stage columns keep the commanded pose.
    jitter_deg : float
        Standard deviation of a seeded tilt of each frame's axis (degrees).
    record_stage : bool
        Write the commanded end centre of b as ``stage_x_um, stage_y_um,
        stage_z_um`` in ``frames.csv`` (a calibration sequence), and the
        commanded axis's tilts as ``stage_tilt_x_rad, stage_tilt_y_rad``
        (:func:`microservo.recording_format.tilts_of_axis`) when every waypoint's
        axis points up.
    """

    waypoints: tuple[Waypoint, ...]
    motion: str
    jitter_um: float
    jitter_deg: float
    record_stage: bool

    def pose_at(self, t_s: float) -> tuple[np.ndarray, np.ndarray]:
        """Commanded ``(end_center_um, axis)`` of b at time ``t_s``."""
        wps = self.waypoints
        k = int(np.searchsorted([w.t_s for w in wps], t_s, side="right")) - 1
        if k < 0:
            k = 0
        if k >= len(wps) - 1:
            return wps[-1].end_center_um.copy(), wps[-1].axis.copy()
        w0, w1 = wps[k], wps[k + 1]
        if self.motion == "step":
            return w0.end_center_um.copy(), w0.axis.copy()
        tau = (t_s - w0.t_s) / (w1.t_s - w0.t_s)
        s = tau if self.motion == "linear" else float(minimum_jerk(tau))
        return w0.end_center_um + s * (w1.end_center_um - w0.end_center_um), _slerp(w0.axis, w1.axis, s)


@dataclass(frozen=True)
class Output:
    """The ``[output]`` table: how the recording stores its images.

    Attributes
    ----------
    format : str
        ``"png"`` (lossless, 8 or 16 bits: a 12-bit sensor's values 0..4095
        in 16) or ``"jpeg"`` (8-bit sensors only).
    jpeg_quality : int
        JPEG quality, 1..100 (OpenCV's ``IMWRITE_JPEG_QUALITY``).
    """

    format: str = "png"
    jpeg_quality: int = 90

    @property
    def extension(self) -> str:
        return {"png": ".png", "jpeg": ".jpg"}[self.format]


@dataclass(frozen=True, eq=False)
class Scenario:
    """A validated scenario file.

    Attributes
    ----------
    path : Path
    run : RunSpec
    calibration : Calibration
        Loaded from the ``[calibration]`` file or built from its
        magnification and rig errors.
    a, b : Part
        ``b`` is b's part at t = 0 (its pose then follows ``trajectory``).
    trajectory : Trajectory
    optics : Optics
    sensor : Sensor
    gripper : Gripper or None
    platform : Platform or None
    output : Output
    tables : dict of str to ScenarioTable
        The tables whose keys this reader checks but whose values other readers
        take (``servo``, ``stage``: :func:`pipeline.servo.load_servo_scenario`;
        ``source``: ``microservo servo``'s frame source), those present in the file.
    """

    path: Path
    run: RunSpec
    calibration: Calibration
    a: Part
    b: Part
    trajectory: Trajectory
    optics: Optics
    sensor: Sensor
    gripper: Gripper | None
    platform: Platform | None
    output: Output
    tables: dict[str, ScenarioTable]

    def frame_rng(self, index: int, stream: str) -> np.random.Generator:
        """The generator of one frame's ``"noise"`` or ``"jitter"`` (frames render in any order alike)."""
        return np.random.default_rng([self.run.seed, {"noise": 1, "jitter": 2}[stream], index])

    def commanded(self, index: int) -> tuple[np.ndarray, np.ndarray]:
        """b's commanded ``(end_center_um, axis)`` at frame ``index`` (the stage's reading: no jitter)."""
        return self.trajectory.pose_at(index / self.run.frame_rate_hz)

    def scene(self, index: int) -> tuple[Scene, np.ndarray]:
        """The scene of frame ``index`` and b's commanded end centre (the stage reading), µm.

        The frame's time ``t = index / frame_rate_hz`` is the middle of its
        exposure: b's pose there is the scene's ``b`` (the truth), and with
        an exposure time (``sensor.exposure_s``) ``b_exposure`` samples b's
        motion over ``[t - T/2, t + T/2]`` at the middles of ``N`` equal
        slices, ``N`` the least that keeps b's outline within
        :data:`EXPOSURE_STEP_PX` from one instant to the next.  A frame's
        jitter holds over its whole exposure, and a ``"step"`` trajectory
        holds still during exposures (the stage steps between frames).  The
        lamps' brightness follows the illumination's flicker at ``t``.
        """
        t_s = index / self.run.frame_rate_hz
        center, axis = self.commanded(index)
        offset, tilt = np.zeros(3), np.zeros(3)
        jit = self.trajectory
        if jit.jitter_um > 0 or jit.jitter_deg > 0:
            rng = self.frame_rng(index, "jitter")
            offset = rng.normal(0.0, jit.jitter_um, 3)
            tilt = rng.normal(0.0, math.radians(jit.jitter_deg), 3)

        def part_at(c, d):
            return Part(c + offset, d + tilt - (tilt @ d) * d, self.b.diameter_um, self.b.length_um)

        b = part_at(center, axis)
        exposure: tuple[Part, ...] = ()
        if self.trajectory.motion != "step":
            exposure = exposure_poses(lambda t: part_at(*self.trajectory.pose_at(t)), t_s, self.sensor.exposure_s, self.calibration)
        ill = self.optics.illumination
        lamp = (ill.lamp("i", t_s), ill.lamp("j", t_s)) if ill is not None else (1.0, 1.0)
        scene = Scene(self.calibration, self.a, b, self.optics, self.sensor, self.gripper, self.platform, lamp, exposure)
        return scene, center


def exposure_poses(b_at: Callable[[float], Part], t_s: float, exposure_s: float, calibration: Calibration) -> tuple[Part, ...]:
    """b's poses across an exposure of ``exposure_s`` centred on ``t_s``, for :attr:`Scene.b_exposure`.

    The poses are taken at the middles of ``N`` equal slices of
    ``[t_s - T/2, t_s + T/2]``, ``N`` the least that keeps b's end point and
    far end within :data:`EXPOSURE_STEP_PX` from one to the next in both
    cameras (judged from the exposure's two ends).  Empty when b moves less
    than that (an instantaneous exposure renders the same).

    Parameters
    ----------
    b_at : callable
        ``b_at(t_s) -> Part``, b's pose at a time.
    t_s, exposure_s : float
    calibration : Calibration
    """
    half = 0.5 * exposure_s
    if not half > 0:
        return ()
    ends = [b_at(t_s - half), b_at(t_s + half)]
    move = max(
        float(np.hypot(*(cam.jacobian_px_per_um @ (q1 - q0))))
        for cam in calibration.cameras.values()
        for q0, q1 in ((ends[0].end_center_um + s * ends[0].length_um * ends[0].axis,
                        ends[1].end_center_um + s * ends[1].length_um * ends[1].axis) for s in (0.0, 1.0))
    )
    n = math.ceil(move / EXPOSURE_STEP_PX)
    if n <= 1:
        return ()
    return tuple(b_at(float(t)) for t in t_s + half * (2.0 * (np.arange(n) + 0.5) / n - 1.0))


# --- reading -----------------------------------------------------------------


class ScenarioTable:
    """A TOML table with its dotted key path, for precise error messages."""

    def __init__(self, data, key: str, source: str, allowed: tuple[str, ...]):
        self.source = source
        self.key = key
        if not isinstance(data, dict):
            raise self.error(key, "a table", data)
        unknown = sorted(set(data) - set(allowed))
        if unknown:
            where = f"[{key}]" if key else "the top level"
            raise ScenarioError(f"{source}: unknown key {self._join(unknown[0])!r} in {where}; expected one of {', '.join(allowed)}")
        self.data = data

    def _join(self, name: str) -> str:
        return f"{self.key}.{name}" if self.key else name

    def error(self, key: str, expected: str, got) -> ScenarioError:
        return ScenarioError(f"{self.source}: {key}: expected {expected}, got {got!r}")

    def has(self, name: str) -> bool:
        return name in self.data

    def raw(self, name: str, expected: str, default=None, required: bool = True):
        """The value of ``name``; ``default`` when it is absent and not required."""
        if name not in self.data:
            if required:
                raise ScenarioError(f"{self.source}: missing key {self._join(name)!r} (expected {expected})")
            return default
        return self.data[name]

    def absent(self, name: str, required: bool) -> bool:
        return name not in self.data and not required

    def number(self, name, *, lo=-math.inf, hi=math.inf, default=None, required=True, lo_open=False, allow_inf=False):
        rng = f"a number in {'(' if lo_open else '['}{lo:g}, {hi:g}]"
        if self.absent(name, required):
            return default
        v = self.raw(name, rng)
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise self.error(self._join(name), rng, v)
        v = float(v)
        if math.isnan(v) or (math.isinf(v) and not allow_inf) or v < lo or v > hi or (lo_open and v == lo):
            raise self.error(self._join(name), rng, v)
        return v

    def integer(self, name, *, lo=-(2**63), hi=2**63 - 1, default=None, required=True):
        if self.absent(name, required):
            return default
        v = self.raw(name, f"an integer in [{lo}, {hi}]")
        if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
            raise self.error(self._join(name), f"an integer in [{lo}, {hi}]", v)
        return v

    def string(self, name, *, choices=None, default=None, required=True):
        expected = "one of " + ", ".join(repr(c) for c in choices) if choices else "a string"
        if self.absent(name, required):
            return default
        v = self.raw(name, expected)
        if not isinstance(v, str) or (choices and v not in choices):
            raise self.error(self._join(name), expected, v)
        return v

    def boolean(self, name, *, default=None, required=True):
        if self.absent(name, required):
            return default
        v = self.raw(name, "true or false")
        if not isinstance(v, bool):
            raise self.error(self._join(name), "true or false", v)
        return v

    def vector(self, name, size=3, *, default=None, required=True, nonzero=False):
        expected = f"an array of {size} numbers" + (" (not all zero)" if nonzero else "")
        if self.absent(name, required):
            return default
        v = self.raw(name, expected)
        if (
            not isinstance(v, list)
            or len(v) != size
            or any(isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x) for x in v)
            or (nonzero and not any(v))
        ):
            raise self.error(self._join(name), expected, v)
        return np.array(v, dtype=np.float64)

    def sub(self, name, allowed, *, required=True):
        if name not in self.data:
            if required:
                raise ScenarioError(f"{self.source}: missing table [{self._join(name)}]")
            return None
        return ScenarioTable(self.data[name], self._join(name), self.source, allowed)

    def build(self, kind, **fields):
        """Construct a record, turning its own ValueError into one naming this table."""
        try:
            return kind(**fields)
        except ValueError as exc:
            raise ScenarioError(f"{self.source}: {self.key}.{exc}") from None


def _run(t: ScenarioTable) -> RunSpec:
    size = t.raw("image_size_px", "[W, H] integers >= 16", default=[2448, 2048], required=False)
    if not (isinstance(size, list) and len(size) == 2 and all(isinstance(x, int) and not isinstance(x, bool) and 16 <= x <= 65536 for x in size)):
        raise t.error("scenario.image_size_px", "[W, H] integers in [16, 65536]", size)
    return RunSpec(
        name=t.string("name"),
        description=t.string("description", default="", required=False),
        seed=t.integer("seed", lo=0),
        frame_rate_hz=t.number("frame_rate_hz", lo=0.0, hi=1e5, lo_open=True),
        duration_s=t.number("duration_s", lo=0.0, hi=1e6, lo_open=True),
        image_size_px=(size[0], size[1]),
    )


def _calibration(t: ScenarioTable, base: Path, image_size_px: tuple[int, int]) -> Calibration:
    """The cameras: ``file`` (relative to the scenario's folder) loaded, or the rig of a magnification with errors."""
    if t.has("file"):
        for other in ("magnification", "pixel_pitch_um", "rotation_deg", "skew", "aspect", "cross_coupling", "seed"):
            if t.has(other):
                raise ScenarioError(f"{t.source}: calibration: give either 'file' or the rig ('{other}'), not both")
        return load_calibration(base / t.string("file"))
    errors = t.build(
        RigErrors,
        rotation_deg=t.number("rotation_deg", lo=0.0, hi=10.0, default=0.0, required=False),
        skew=t.number("skew", lo=0.0, hi=0.1, default=0.0, required=False),
        aspect=t.number("aspect", lo=0.0, hi=0.1, default=0.0, required=False),
        cross_coupling=t.number("cross_coupling", lo=0.0, hi=0.1, default=0.0, required=False),
    )
    return rig_calibration(
        t.number("magnification", lo=0.0, hi=1000.0, lo_open=True),
        pixel_pitch_um=t.number("pixel_pitch_um", lo=0.0, hi=100.0, lo_open=True, default=3.45, required=False),
        image_size_px=image_size_px,
        errors=errors,
        seed=t.integer("seed", lo=0, default=0, required=False),
    )


_PART_KEYS = ("end_center_um", "axis", "diameter_um", "length_um")


def _part(t: ScenarioTable) -> Part:
    return t.build(
        Part,
        end_center_um=t.vector("end_center_um"),
        axis=t.vector("axis", nonzero=True),
        diameter_um=t.number("diameter_um", lo=0.0, hi=1e6, lo_open=True),
        length_um=t.number("length_um", lo=0.0, hi=1e6, lo_open=True),
    )


def _trajectory(t: ScenarioTable | None, b: Part) -> Trajectory:
    start = Waypoint(0.0, np.array(b.end_center_um), np.array(b.axis))
    if t is None:
        return Trajectory((start,), "minimum-jerk", 0.0, 0.0, False)
    raw = t.raw("waypoints", "an array of tables [[trajectory.waypoints]]", default=[], required=False)
    if not isinstance(raw, list):
        raise t.error("trajectory.waypoints", "an array of tables [[trajectory.waypoints]]", raw)
    wps = [start]
    for k, item in enumerate(raw):
        w = ScenarioTable(item, f"trajectory.waypoints[{k}]", t.source, ("t_s", "end_center_um", "axis"))
        t_s = w.number("t_s", lo=0.0, hi=1e6)
        if not t_s > wps[-1].t_s:
            raise w.error(f"trajectory.waypoints[{k}].t_s", f"a time after {wps[-1].t_s:g} s (the previous waypoint)", t_s)
        axis = w.vector("axis", nonzero=True, default=None, required=False)
        axis = wps[-1].axis if axis is None else axis / np.linalg.norm(axis)
        if float(axis @ wps[-1].axis) < -1 + 1e-9:
            raise w.error(f"trajectory.waypoints[{k}].axis", "an axis not opposite to the previous one", axis.tolist())
        wps.append(Waypoint(t_s, w.vector("end_center_um"), axis))
    return Trajectory(
        waypoints=tuple(wps),
        motion=t.string("motion", choices=("minimum-jerk", "linear", "step"), default="minimum-jerk", required=False),
        jitter_um=t.number("jitter_um", lo=0.0, hi=1e4, default=0.0, required=False),
        jitter_deg=t.number("jitter_deg", lo=0.0, hi=10.0, default=0.0, required=False),
        record_stage=t.boolean("record_stage", default=False, required=False),
    )


def _illumination(t: ScenarioTable | None) -> Illumination | None:
    if t is None:
        return None
    d = Illumination()
    return t.build(
        Illumination,
        gradient=tuple(t.vector("gradient", 2, default=np.array(d.gradient), required=False)),
        curvature=tuple(t.vector("curvature", 3, default=np.array(d.curvature), required=False)),
        flicker=t.number("flicker", lo=0.0, hi=0.5, default=d.flicker, required=False),
        flicker_hz=t.number("flicker_hz", lo=0.0, hi=1e6, default=d.flicker_hz, required=False),
        seed=t.integer("seed", lo=0, default=d.seed, required=False),
    )


def _specular(t: ScenarioTable | None) -> Specular | None:
    if t is None:
        return None
    d = Specular()
    return t.build(
        Specular,
        brightness=t.number("brightness", lo=0.0, hi=2.0, lo_open=True, default=d.brightness, required=False),
        offset=t.number("offset", lo=-0.95, hi=0.95, default=d.offset, required=False),
        width_px=t.number("width_px", lo=0.1, hi=50.0, default=d.width_px, required=False),
    )


def _optics(t: ScenarioTable) -> Optics:
    d = Optics()
    dust = t.sub("dust", ("count", "radius_px", "opacity", "sigma_px", "seed"), required=False)
    if dust is not None:
        dd = Dust()
        dust = dust.build(
            Dust,
            count=dust.integer("count", lo=0, hi=10000, default=dd.count, required=False),
            radius_px=tuple(dust.vector("radius_px", 2, default=np.array(dd.radius_px), required=False)),
            opacity=tuple(dust.vector("opacity", 2, default=np.array(dd.opacity), required=False)),
            sigma_px=dust.number("sigma_px", lo=0.0, hi=100.0, default=dd.sigma_px, required=False),
            seed=dust.integer("seed", lo=0, default=dd.seed, required=False),
        )
    return t.build(
        Optics,
        focus_i_um=t.vector("focus_i_um", default=np.array(d.focus_i_um), required=False),
        focus_j_um=t.vector("focus_j_um", default=np.array(d.focus_j_um), required=False),
        sigma0_px=t.number("sigma0_px", lo=0.0, hi=100.0, default=d.sigma0_px, required=False),
        defocus_px_per_um=t.number("defocus_px_per_um", lo=0.0, hi=1.0, default=d.defocus_px_per_um, required=False),
        background=t.number("background", lo=0.0, hi=1.0, lo_open=True, default=d.background, required=False),
        vignetting=t.number("vignetting", lo=0.0, hi=1.0, lo_open=True, default=d.vignetting, required=False),
        dust=dust,
        illumination=_illumination(t.sub("illumination", ("gradient", "curvature", "flicker", "flicker_hz", "seed"), required=False)),
        specular=_specular(t.sub("specular", ("brightness", "offset", "width_px"), required=False)),
    )


def _sensor(t: ScenarioTable | None, run: RunSpec) -> Sensor:
    d = Sensor()
    if t is None:
        return d
    bits = t.integer("bit_depth", lo=8, hi=16, default=d.bit_depth, required=False)
    if bits not in (8, 12, 16):
        raise t.error("sensor.bit_depth", "8, 12 or 16", bits)
    interval = 1.0 / run.frame_rate_hz
    return t.build(
        Sensor,
        bit_depth=bits,
        full_well_e=t.number("full_well_e", lo=0.0, hi=math.inf, lo_open=True, allow_inf=True, default=d.full_well_e, required=False),
        read_noise_e=t.number("read_noise_e", lo=0.0, hi=1e6, default=d.read_noise_e, required=False),
        black_level=t.number("black_level", lo=0.0, hi=0.49, default=d.black_level, required=False),
        exposure_s=t.number("exposure_s", lo=0.0, hi=interval, default=d.exposure_s, required=False),  # at most the frame interval
    )


def _output(t: ScenarioTable | None, sensor: Sensor) -> Output:
    d = Output()
    if t is None:
        return d
    fmt = t.string("format", choices=("png", "jpeg"), default=d.format, required=False)
    if fmt == "jpeg" and sensor.bit_depth != 8:
        raise t.error("output.format", f"'png' for a {sensor.bit_depth}-bit sensor (JPEG holds 8 bits)", fmt)
    return Output(fmt, t.integer("jpeg_quality", lo=1, hi=100, default=d.jpeg_quality, required=False))


def _optional(t: ScenarioTable | None, kind, keys):
    if t is None:
        return None
    d = kind()
    return t.build(kind, **{k: t.number(k, default=getattr(d, k), required=False) for k in keys})


#: Top-level tables and their keys; a later issue adds its own here.
SECTIONS = {
    "scenario": ("name", "description", "seed", "frame_rate_hz", "duration_s", "image_size_px"),
    "calibration": ("file", "magnification", "pixel_pitch_um", "rotation_deg", "skew", "aspect", "cross_coupling", "seed"),
    "objects": ("a", "b"),
    "trajectory": ("waypoints", "motion", "jitter_um", "jitter_deg", "record_stage"),
    "optics": ("focus_i_um", "focus_j_um", "sigma0_px", "defocus_px_per_um", "background", "vignetting", "dust",
               "illumination", "specular"),
    "sensor": ("bit_depth", "full_well_e", "read_noise_e", "black_level", "exposure_s"),
    "output": ("format", "jpeg_quality"),
    "gripper": ("grip_um", "finger_diameter_um", "finger_length_um", "closing_azimuth_deg"),
    "platform": ("width_um", "thickness_um"),
    # read by other readers, which check their keys (see _OTHER_READERS); a render of such a file ignores them
    "servo": (),
    "stage": (),
    "source": (),
}
#: The sections whose values other readers take (and whose keys they check: ``servo`` and ``stage``
#: :func:`pipeline.servo.load_servo_scenario`, ``source`` ``microservo servo``), handed on in :attr:`Scenario.tables`.
_OTHER_READERS = ("servo", "stage", "source")


def load_scenario(path, table: dict | None = None) -> Scenario:
    """Read and validate a scenario file (a path, or the name of a shipped scenario: ``paper-sim``).

    ``table``, when given, is the file's content already parsed (``tomllib``'s
    dict, perhaps changed: ``microservo sweep --vary``), read instead of the
    file; ``path`` still names the source and the folder of a calibration file.

    Raises
    ------
    ScenarioError
        For invalid TOML or any invalid field (naming file, field, expected
        type or range and the value found).
    OSError
        If the file (or the calibration file it names) cannot be read.
    """
    path = scenario_path(path)
    source = str(path)
    try:
        doc = parse_text_file(path, tomllib.loads, "TOML", "a scenario", ScenarioError) if table is None else table
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{source}: not valid TOML: {exc}") from None
    top = ScenarioTable(doc, "", source, tuple(SECTIONS))
    run = _run(top.sub("scenario", SECTIONS["scenario"]))
    calibration = _calibration(top.sub("calibration", SECTIONS["calibration"]), path.parent, run.image_size_px)
    for name, cam in calibration.cameras.items():
        if cam.image_size_px != run.image_size_px:
            raise ScenarioError(
                f"{source}: scenario.image_size_px: expected the calibration's image size of camera {name} "
                f"{list(cam.image_size_px)}, got {list(run.image_size_px)}"
            )
    objects = top.sub("objects", SECTIONS["objects"])
    a = _part(objects.sub("a", _PART_KEYS))
    b = _part(objects.sub("b", _PART_KEYS))
    trajectory = _trajectory(top.sub("trajectory", SECTIONS["trajectory"], required=False), b)
    optics = _optics(top.sub("optics", SECTIONS["optics"], required=False) or ScenarioTable({}, "optics", source, ()))
    sensor = _sensor(top.sub("sensor", SECTIONS["sensor"], required=False), run)
    output = _output(top.sub("output", SECTIONS["output"], required=False), sensor)
    gripper = _optional(top.sub("gripper", SECTIONS["gripper"], required=False), Gripper, SECTIONS["gripper"])
    platform = _optional(top.sub("platform", SECTIONS["platform"], required=False), Platform, SECTIONS["platform"])
    tables = {name: top.sub(name, tuple(top.data[name]) if isinstance(top.data[name], dict) else ())
              for name in _OTHER_READERS if top.has(name)}
    return Scenario(path, run, calibration, a, b, trajectory, optics, sensor, gripper, platform, output, tables)
