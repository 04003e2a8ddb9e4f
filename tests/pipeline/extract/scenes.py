"""Rendered scenes for the extraction tests: the rig at 1x, 2448x2048 px, with the gripper, the platform and noise."""

import math

import numpy as np

from calibration import RigErrors, rig_calibration
from synth_images import Gripper, Optics, Part, Platform, Scene, Sensor, render_pair

#: The scenarios' rig: 1x (3.45 um/px), slightly rotated, skewed, cross-coupled.
RIG = rig_calibration(1.0, errors=RigErrors(rotation_deg=0.3, skew=0.002, aspect=0.002, cross_coupling=0.003), seed=7)
DIAMETER_UM = 985.0
FULL_WELL_E = 20000.0


def tilted(theta_deg: float, psi_deg: float, up: bool) -> np.ndarray:
    """A unit axis theta from the vertical at azimuth psi, pointing up (b) or down (a)."""
    th, ps = math.radians(theta_deg), math.radians(psi_deg)
    d = np.array([math.sin(th) * math.cos(ps), math.sin(th) * math.sin(ps), math.cos(th)])
    return d if up else -d


def sensor(noise_dn: float) -> Sensor:
    """An 8-bit sensor whose noise at the background (0.8 of full scale) is ``noise_dn`` grey levels (read + shot)."""
    gain = 255.0 / FULL_WELL_E
    shot = gain * (0.8 - 0.02) * 255.0
    return Sensor(bit_depth=8, full_well_e=FULL_WELL_E, read_noise_e=math.sqrt(max(noise_dn**2 - shot, 0.0)) / gain, black_level=0.02)


def scene(*, a_end=(0.0, 0.0, -600.0), a_axis=(0.0, 0.0, -1.0), b_end=(0.0, 0.0, 400.0), b_axis=(0.0, 0.0, 1.0),
          blur_px=1.5, noise_dn=2.5, calibration=RIG, gripper=True, platform=True, dust=None) -> Scene:
    """Parts a (on the platform) and b (in the gripper), both 985 um, in focus with blur ``blur_px``."""
    a = Part(a_end, a_axis, DIAMETER_UM, 2700.0)
    b = Part(b_end, b_axis, DIAMETER_UM, 8000.0)
    optics = Optics(sigma0_px=blur_px, defocus_px_per_um=0.0, background=0.8, vignetting=0.9, dust=dust)
    grip = Gripper(grip_um=2600.0, finger_diameter_um=700.0, finger_length_um=6000.0, closing_azimuth_deg=45.0) if gripper else None
    return Scene(calibration, a, b, optics, sensor(noise_dn), grip, Platform() if platform else None)


def render(s: Scene, seed: int = 0):
    return render_pair(s, np.random.default_rng(seed))
