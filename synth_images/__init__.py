"""The two-microscope renderer: back-lit silhouettes of cylindrical parts with exact ground truth.

:func:`render_pair` turns a :class:`Scene` (parts a and b, the calibration,
optics, sensor, optional gripper and platform) and a random generator into a
:class:`RenderedPair`: two grey images and, per view and part, the exact
limb lines, end point, axis angle, diameter and visibility.
:func:`load_scenario` reads a scenario (TOML) and :func:`write_recording`
renders it into a recording folder.  See
:mod:`synth_images._kernels` for the coverage model and
:mod:`synth_images._noise` for the noise scheme and the caches.
"""

from pathlib import Path

from microservo._numba_cache import drop_stale_cache

drop_stale_cache(Path(__file__).parent)

from synth_images._recording import write_recording  # noqa: E402  (after the cache check)
from synth_images._render import CAMERAS, LimbTruth, ObjectTruth, RenderedPair, render_pair  # noqa: E402
from synth_images._scenario import (  # noqa: E402
    EXPOSURE_STEP_PX,
    Output,
    RunSpec,
    Scenario,
    ScenarioTable,
    Trajectory,
    Waypoint,
    exposure_poses,
    load_scenario,
    minimum_jerk,
)
from synth_images._scene import Dust, Gripper, Illumination, Optics, Part, Platform, Scene, Sensor, Specular  # noqa: E402

__all__ = [
    "CAMERAS",
    "Part",
    "Dust",
    "Illumination",
    "Specular",
    "Optics",
    "Sensor",
    "Gripper",
    "Platform",
    "Scene",
    "RenderedPair",
    "ObjectTruth",
    "LimbTruth",
    "render_pair",
    "Scenario",
    "RunSpec",
    "Trajectory",
    "Waypoint",
    "Output",
    "ScenarioTable",
    "load_scenario",
    "exposure_poses",
    "EXPOSURE_STEP_PX",
    "minimum_jerk",
    "write_recording",
]
