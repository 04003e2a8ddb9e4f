"""What the renderer draws: parts, optics, sensor, optional gripper and platform.

All records are frozen dataclasses validated on construction (a bad field
raises ``ValueError`` naming it).  Lengths are µm in the world (stage) frame,
image quantities are px, intensities are fractions of the sensor's full
scale.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from calibration import Calibration
from microservo._validation import check_finite_scalar, check_positive, check_unit_vector, check_vector, readonly

__all__ = ["Part", "Dust", "Illumination", "Specular", "Optics", "Sensor", "Gripper", "Platform", "Scene"]


def _range(value, name: str, lo: float, hi: float, *, lo_open: bool = False) -> float:
    x = check_finite_scalar(value, name)
    if (x <= lo if lo_open else x < lo) or x > hi:
        raise ValueError(f"{name}: expected a number in {'(' if lo_open else '['}{lo}, {hi}], got {x}")
    return x


def _sized(value, name: str, size: int) -> tuple:
    try:
        items = tuple(value)
    except TypeError:
        items = ()
    if len(items) != size:
        raise ValueError(f"{name}: expected {size} numbers, got {value!r}")
    return items


def _pair(value, name: str, lo: float, hi: float) -> tuple[float, float]:
    try:
        a, b = value
    except (TypeError, ValueError):
        raise ValueError(f"{name}: expected [min, max], got {value!r}") from None
    a, b = _range(a, f"{name}[0]", lo, hi), _range(b, f"{name}[1]", lo, hi)
    if b < a:
        raise ValueError(f"{name}: expected min <= max, got [{a}, {b}]")
    return a, b


@dataclass(frozen=True, eq=False)
class Part:
    """A finite solid cylinder (DESIGN.md's convention plus a length).

    Parameters
    ----------
    end_center_um : array_like, shape (3,)
        Centre of the end disk facing the other part (µm, world).
    axis : array_like, shape (3,)
        Unit direction from that disk into the body (normalised here).
    diameter_um : float
        > 0.
    length_um : float
        Length of the body from the end disk (> 0); make it long enough to
        leave the field of view, as the detector assumes.
    """

    end_center_um: np.ndarray
    axis: np.ndarray
    diameter_um: float
    length_um: float

    def __post_init__(self):
        object.__setattr__(self, "end_center_um", readonly(check_vector(self.end_center_um, "end_center_um")))
        object.__setattr__(self, "axis", readonly(check_unit_vector(self.axis, "axis")))
        object.__setattr__(self, "diameter_um", check_positive(self.diameter_um, "diameter_um"))
        object.__setattr__(self, "length_um", check_positive(self.length_um, "length_um"))


@dataclass(frozen=True)
class Dust:
    """Dust specks on a camera's sensor window: fixed in the image, semi-transparent.

    Specks are drawn once per camera from ``seed`` (so they stay put from
    frame to frame), uniformly over the image.

    Parameters
    ----------
    count : int
        Specks per camera (>= 0).
    radius_px : (float, float)
        Range of radii (px).
    opacity : (float, float)
        Range of opacities in (0, 1].
    sigma_px : float
        Blur of the specks (>= 0; they sit off the focal plane of the sensor).
    seed : int
    """

    count: int = 8
    radius_px: tuple[float, float] = (2.0, 8.0)
    opacity: tuple[float, float] = (0.1, 0.4)
    sigma_px: float = 1.5
    seed: int = 0

    def __post_init__(self):
        if not (isinstance(self.count, int) and not isinstance(self.count, bool) and self.count >= 0):
            raise ValueError(f"count: expected an integer >= 0, got {self.count!r}")
        object.__setattr__(self, "radius_px", _pair(self.radius_px, "radius_px", 0.1, 1e4))
        object.__setattr__(self, "opacity", _pair(self.opacity, "opacity", 1e-6, 1.0))
        object.__setattr__(self, "sigma_px", _range(self.sigma_px, "sigma_px", 0.0, 100.0))
        if not isinstance(self.seed, int) or isinstance(self.seed, bool):
            raise ValueError(f"seed: expected an integer, got {self.seed!r}")


@dataclass(frozen=True)
class Illumination:
    """An uneven back light that flickers slowly: a smooth field over the image and a per-frame brightness.

    The field is the low-order polynomial

    .. math::

        F(X, Y) = 1 + g_X X + g_Y Y + c_{XX} X^2 + c_{XY} X Y + c_{YY} Y^2

    of the image coordinates scaled to [-1, 1] from the centre
    (``X = (u - u_c) / u_c``, ``u_c = (W - 1) / 2``; ``Y`` likewise): a tilted
    plane (a lamp off the optical axis) and a bowl or a saddle.  It
    multiplies the vignetting, in both cameras alike.  Each camera's lamp
    brightness is ``1 + flicker sin(2 pi flicker_hz t + phase)`` at the
    frame's time ``t`` (mid-exposure), the phases drawn from ``seed``
    (:meth:`lamp`): the scenario sets it per frame in :attr:`Scene.lamp`.

    Parameters
    ----------
    gradient : (float, float)
        ``(g_X, g_Y)``: the relative change of brightness from the centre to
        the right and to the bottom edge.
    curvature : (float, float, float)
        ``(c_XX, c_XY, c_YY)``.
    flicker : float
        Relative amplitude of the lamp's brightness, in [0, 0.5].
    flicker_hz : float
        Its frequency (>= 0; slower than the frame rate for a slow drift).
    seed : int

    The five field coefficients' absolute values must sum to less than 1, so
    that ``F > 0`` over the whole image.
    """

    gradient: tuple[float, float] = (0.0, 0.0)
    curvature: tuple[float, float, float] = (0.0, 0.0, 0.0)
    flicker: float = 0.0
    flicker_hz: float = 0.0
    seed: int = 0

    def __post_init__(self):
        g = tuple(check_finite_scalar(x, f"gradient[{k}]") for k, x in enumerate(_sized(self.gradient, "gradient", 2)))
        c = tuple(check_finite_scalar(x, f"curvature[{k}]") for k, x in enumerate(_sized(self.curvature, "curvature", 3)))
        if sum(abs(x) for x in g + c) >= 1.0:
            raise ValueError(f"gradient, curvature: expected absolute values summing to less than 1 (a field > 0), got {list(g)}, {list(c)}")
        object.__setattr__(self, "gradient", g)
        object.__setattr__(self, "curvature", c)
        object.__setattr__(self, "flicker", _range(self.flicker, "flicker", 0.0, 0.5))
        object.__setattr__(self, "flicker_hz", _range(self.flicker_hz, "flicker_hz", 0.0, 1e6))
        if not isinstance(self.seed, int) or isinstance(self.seed, bool):
            raise ValueError(f"seed: expected an integer, got {self.seed!r}")

    @property
    def coefficients(self) -> np.ndarray:
        """``[1, g_X, g_Y, c_XX, c_XY, c_YY]``, shape (6,)."""
        return np.array([1.0, *self.gradient, *self.curvature])

    def lamp(self, camera: str, t_s: float) -> float:
        """Brightness of camera ``"i"``'s or ``"j"``'s lamp at time ``t_s`` (1 without flicker)."""
        if self.flicker == 0.0:
            return 1.0
        phase = np.random.default_rng([self.seed, ("i", "j").index(camera)]).uniform(0.0, 2.0 * math.pi)
        return 1.0 + self.flicker * math.sin(2.0 * math.pi * self.flicker_hz * t_s + phase)


@dataclass(frozen=True)
class Specular:
    """A bright stripe along each metal body (the parts and the gripper's fingers), as a polished cylinder shows.

    A polished cylinder lit from the side mirrors the light source along one
    line of its surface, parallel to its axis.  The line is drawn at the
    azimuth ``theta`` around the axis (from the direction facing the camera,
    towards image +u) whose image lies ``offset = sin(theta)`` half-widths
    from the axis, inside the silhouette; it runs from the end disk's rim
    along the whole body.  Its radiance across the line is a Gaussian of
    standard deviation ``width_px`` and peak ``brightness``, both in focus,
    blurred with the body (the variances add, the peak falls so that the
    light stays the same) and integrated over the pixels (``+ 1/12`` px²);
    the field and the lamp (:class:`Illumination`) light it as they light
    the background.  Bodies in front hide it.

    Parameters
    ----------
    brightness : float
        Peak radiance in focus, as a fraction of the back light at the image
        centre, in (0, 2].
    offset : float
        ``sin(theta)``, in [-0.95, 0.95]: the stripe's distance from the axis
        in half-widths, positive towards image +u.
    width_px : float
        Standard deviation across the stripe in focus (px), in [0.1, 50].
    """

    brightness: float = 0.6
    offset: float = 0.5
    width_px: float = 2.0

    def __post_init__(self):
        object.__setattr__(self, "brightness", _range(self.brightness, "brightness", 0.0, 2.0, lo_open=True))
        object.__setattr__(self, "offset", _range(self.offset, "offset", -0.95, 0.95))
        object.__setattr__(self, "width_px", _range(self.width_px, "width_px", 0.1, 50.0))


@dataclass(frozen=True, eq=False)
class Optics:
    """Illumination and optics of the two microscopes.

    Parameters
    ----------
    focus_i_um, focus_j_um : array_like, shape (3,)
        A world point on the focal plane of camera i and of camera j (µm).
        The focal plane is perpendicular to the camera's viewing direction.
    sigma0_px : float
        Standard deviation of the in-focus point-spread function (px, >= 0).
    defocus_px_per_um : float
        Growth of the blur with distance ``z`` from the focal plane:
        ``sigma = hypot(sigma0_px, defocus_px_per_um * z)`` (a geometric blur
        disk of diameter ``2 NA z`` has a standard deviation of about
        ``NA z / 2``: 0.0043 px/µm for NA 0.03 at 3.45 µm/px).
    background : float
        Brightness of the back-lit field at the image centre, as a fraction
        of full scale, in (0, 1].
    vignetting : float
        Brightness at the image corners relative to the centre, in (0, 1];
        1 is none.  The fall-off is Gaussian in the distance from the centre
        (separable, ``V(u, v) = V(u) V(v)``).
    dust : Dust or None
    illumination : Illumination or None
        An uneven, flickering back light (None: even but for the vignetting).
    specular : Specular or None
        A bright stripe along each metal body (None: none).
    """

    focus_i_um: np.ndarray = field(default_factory=lambda: np.zeros(3))
    focus_j_um: np.ndarray = field(default_factory=lambda: np.zeros(3))
    sigma0_px: float = 0.7
    defocus_px_per_um: float = 0.0043
    background: float = 0.8
    vignetting: float = 0.9
    dust: Dust | None = None
    illumination: Illumination | None = None
    specular: Specular | None = None

    def __post_init__(self):
        object.__setattr__(self, "focus_i_um", readonly(check_vector(self.focus_i_um, "focus_i_um")))
        object.__setattr__(self, "focus_j_um", readonly(check_vector(self.focus_j_um, "focus_j_um")))
        object.__setattr__(self, "sigma0_px", _range(self.sigma0_px, "sigma0_px", 0.0, 100.0))
        object.__setattr__(self, "defocus_px_per_um", _range(self.defocus_px_per_um, "defocus_px_per_um", 0.0, 1.0))
        object.__setattr__(self, "background", _range(self.background, "background", 0.0, 1.0, lo_open=True))
        object.__setattr__(self, "vignetting", _range(self.vignetting, "vignetting", 0.0, 1.0, lo_open=True))
        for name, kind in (("dust", Dust), ("illumination", Illumination), ("specular", Specular)):
            value = getattr(self, name)
            if value is not None and not isinstance(value, kind):
                raise ValueError(f"{name}: expected a {kind.__name__} or None, got {type(value).__name__}")

    def focus_um(self, camera: str) -> np.ndarray:
        """The focal-plane point of camera ``"i"`` or ``"j"``."""
        return {"i": self.focus_i_um, "j": self.focus_j_um}[camera]


@dataclass(frozen=True)
class Sensor:
    """The cameras' sensors (both alike).

    Parameters
    ----------
    bit_depth : int
        8, 12 or 16: uint8 images, or uint16 ones holding 0..4095 (a 12-bit
        camera's output as its software stores it) or 0..65535.
    full_well_e : float
        Electrons at full scale (> 0).  The gain is
        ``g = (2**bit_depth - 1) / full_well_e`` DN per electron; a signal of
        ``S`` DN above black has the noise variance
        ``(g read_noise_e)^2 + g S`` DN^2 (read noise plus shot noise, the
        Gaussian approximation of Poisson statistics).  ``math.inf`` makes
        the gain 0: a noise-free image.
    read_noise_e : float
        Read noise (electrons rms, >= 0).
    black_level : float
        Output of an unlit pixel, fraction of full scale in [0, 0.5).
    exposure_s : float
        Exposure time (s, >= 0).  The image integrates the scene over it:
        the scenario samples b's motion across the exposure
        (:attr:`Scene.b_exposure`) and stamps the frame, and the truth, at
        its middle.  0 is an instantaneous exposure.
    """

    bit_depth: int = 8
    full_well_e: float = 10000.0
    read_noise_e: float = 10.0
    black_level: float = 0.02
    exposure_s: float = 0.0

    def __post_init__(self):
        if self.bit_depth not in (8, 12, 16) or isinstance(self.bit_depth, bool):
            raise ValueError(f"bit_depth: expected 8, 12 or 16, got {self.bit_depth!r}")
        fw = float(self.full_well_e) if isinstance(self.full_well_e, (int, float)) else float("nan")
        if not fw > 0:
            raise ValueError(f"full_well_e: expected a number > 0 (inf for no shot noise), got {self.full_well_e!r}")
        object.__setattr__(self, "full_well_e", fw)
        object.__setattr__(self, "read_noise_e", _range(self.read_noise_e, "read_noise_e", 0.0, 1e6))
        x = check_finite_scalar(self.black_level, "black_level")
        if not 0 <= x < 0.5:
            raise ValueError(f"black_level: expected a number in [0, 0.5), got {x}")
        object.__setattr__(self, "black_level", x)
        object.__setattr__(self, "exposure_s", _range(self.exposure_s, "exposure_s", 0.0, 1e3))

    @property
    def dtype(self) -> type:
        """The images' pixel type: uint8 for 8 bits, uint16 otherwise."""
        return np.uint8 if self.bit_depth == 8 else np.uint16

    @property
    def max_dn(self) -> int:
        """Largest code, ``2**bit_depth - 1``."""
        return (1 << self.bit_depth) - 1

    @property
    def gain_dn_per_e(self) -> float:
        """DN per electron (0 without shot noise)."""
        return 0.0 if math.isinf(self.full_well_e) else self.max_dn / self.full_well_e


@dataclass(frozen=True)
class Gripper:
    """The upper gripper holding b: two cylindrical fingers clamping it from both sides.

    The fingers run parallel to b's axis, start ``grip_um`` from b's end disk
    and extend ``finger_length_um`` along b's body; they touch b from the two
    sides along the closing direction, the horizontal direction at azimuth
    ``closing_azimuth_deg`` from world +x (made perpendicular to b's axis).

    Parameters
    ----------
    grip_um : float
        Distance from b's end disk to the fingers' tips (> 0).
    finger_diameter_um : float
    finger_length_um : float
    closing_azimuth_deg : float
    """

    grip_um: float = 2500.0
    finger_diameter_um: float = 800.0
    finger_length_um: float = 6000.0
    closing_azimuth_deg: float = 45.0

    def __post_init__(self):
        for name in ("grip_um", "finger_diameter_um", "finger_length_um"):
            object.__setattr__(self, name, check_positive(getattr(self, name), name))
        object.__setattr__(self, "closing_azimuth_deg", check_finite_scalar(self.closing_azimuth_deg, "closing_azimuth_deg"))

    def fingers(self, b: Part) -> tuple[Part, Part]:
        """The two finger cylinders for part ``b``."""
        az = math.radians(self.closing_azimuth_deg)
        c = np.array([math.cos(az), math.sin(az), 0.0])
        c = c - (c @ b.axis) * b.axis
        if not np.linalg.norm(c) > 1e-9:  # b's axis horizontal along the closing direction
            c = np.array([b.axis[1], -b.axis[0], 0.0])  # b.axis x z
        c /= np.linalg.norm(c)
        offset = 0.5 * (b.diameter_um + self.finger_diameter_um)
        tip = b.end_center_um + self.grip_um * b.axis
        return tuple(
            Part(tip + sign * offset * c, b.axis, self.finger_diameter_um, self.finger_length_um) for sign in (1.0, -1.0)
        )


@dataclass(frozen=True)
class Platform:
    """The lower platform a stands on, seen from the side: a dark band with a straight top edge.

    A plate seen edge-on through a side-view microscope is a band whose top
    edge is straight and at one depth.  Each camera draws it as a wide
    cylinder lying horizontally across its view (axis horizontal and
    perpendicular to the camera's viewing direction) whose top line runs
    under a's far end (``end_center_um + length_um * axis`` of a): the band
    is ``thickness_um`` high and ``width_um`` wide, its top edge a straight
    limb at the depth of a's far end.

    Parameters
    ----------
    width_um : float
        Extent across the view (make it wider than the view).
    thickness_um : float
        Height of the band.
    """

    width_um: float = 40000.0
    thickness_um: float = 3000.0

    def __post_init__(self):
        for name in ("width_um", "thickness_um"):
            object.__setattr__(self, name, check_positive(getattr(self, name), name))

    def body(self, a: Part, viewing_direction) -> Part:
        """The platform as a camera with this viewing direction draws it, below part ``a``."""
        axis = np.array([viewing_direction[1], -viewing_direction[0], 0.0])  # viewing direction x z
        axis /= np.linalg.norm(axis)
        center = a.end_center_um + a.length_um * a.axis - [0.0, 0.0, 0.5 * self.thickness_um]
        return Part(center - 0.5 * self.width_um * axis, axis, self.thickness_um, self.width_um)


@dataclass(frozen=True, eq=False)
class Scene:
    """Everything one frame pair shows.

    Parameters
    ----------
    calibration : Calibration
        The two cameras (and their image sizes).
    a, b : Part
        Object a on the lower platform, object b in the upper gripper.
    optics : Optics
    sensor : Sensor
    gripper : Gripper or None
    platform : Platform or None
    lamp : (float, float)
        This frame's brightness of camera i's and camera j's back light
        (> 0; 1 is the nominal one): the flicker of
        :class:`Illumination`.
    b_exposure : tuple of Part
        b's poses at equally spaced instants across the exposure (the middle
        of each of as many equal slices), which the image averages: the
        motion blur.  Empty (the default) is an instantaneous exposure at
        ``b``, which is the truth (the pose at mid-exposure) either way.
    """

    calibration: Calibration
    a: Part
    b: Part
    optics: Optics = field(default_factory=Optics)
    sensor: Sensor = field(default_factory=Sensor)
    gripper: Gripper | None = None
    platform: Platform | None = None
    lamp: tuple[float, float] = (1.0, 1.0)
    b_exposure: tuple[Part, ...] = ()

    def __post_init__(self):
        checks = (
            ("calibration", Calibration, False),
            ("a", Part, False),
            ("b", Part, False),
            ("optics", Optics, False),
            ("sensor", Sensor, False),
            ("gripper", Gripper, True),
            ("platform", Platform, True),
        )
        for name, kind, optional in checks:
            v = getattr(self, name)
            if not (isinstance(v, kind) or (optional and v is None)):
                raise ValueError(f"{name}: expected a {kind.__name__}{' or None' if optional else ''}, got {type(v).__name__}")
        lamp = tuple(_range(x, f"lamp[{k}]", 0.0, 1e3, lo_open=True) for k, x in enumerate(_sized(self.lamp, "lamp", 2)))
        object.__setattr__(self, "lamp", lamp)
        poses = tuple(self.b_exposure)
        if not all(isinstance(p, Part) for p in poses):
            raise ValueError(f"b_exposure: expected a tuple of Part, got {self.b_exposure!r}")
        object.__setattr__(self, "b_exposure", poses)

    @property
    def harsh(self) -> bool:
        """Whether the frame needs more than the plain back-lit render (an uneven or flickering light, stripes, motion blur)."""
        o = self.optics
        return o.illumination is not None or o.specular is not None or self.lamp != (1.0, 1.0) or len(self.b_exposure) > 1

    def dark_bodies(self, camera: str, b: Part | None = None) -> dict[str, Part]:
        """Every opaque body camera ``"i"`` or ``"j"`` draws, by name (with ``b`` in place of :attr:`b` when given).

        In drawing order: ``platform``, ``gripper_1``, ``gripper_2`` (the
        large occluders first, so that the renderer skips what they cover),
        then ``a`` and ``b``.
        """
        b = self.b if b is None else b
        bodies = {}
        if self.platform is not None:
            bodies["platform"] = self.platform.body(self.a, self.calibration.cameras[camera].viewing_direction)
        if self.gripper is not None:
            bodies["gripper_1"], bodies["gripper_2"] = self.gripper.fingers(b)
        bodies["a"], bodies["b"] = self.a, b
        return bodies
