"""``render_pair``: a scene to two back-lit microscope images and their exact ground truth."""

from __future__ import annotations

import functools
import math
import threading
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

import numpy as np

from synth_images import _kernels as K
from synth_images._geometry import Outline, clip_line, disk_outline, line_inside_interval, outline, pack
from synth_images._noise import NOISE_SCALE, draw_noise_offsets, noise_field, vignetting_profiles
from synth_images._scene import Dust, Part, Scene, Specular

__all__ = ["LimbTruth", "ObjectTruth", "RenderedPair", "render_pair", "CAMERAS"]

#: The two views, in image order.
CAMERAS = ("i", "j")
_TABLES = K.psi_tables()


@dataclass(frozen=True, eq=False)
class LimbTruth:
    """One straight silhouette edge (limb) of a part in one view, exactly.

    Attributes
    ----------
    point_px : ndarray (2,)
        Where the limb leaves the end ellipse (the tangent point).
    direction_px : ndarray (2,)
        Unit vector along the projected axis, into the body.
    normal_px : ndarray (2,)
        Unit outward normal (away from the part).
    coeffs : ndarray (3,)
        ``(a, b, c)`` with ``a u + b v + c = 0`` on the limb, ``(a, b)`` the
        outward normal, so ``a u + b v + c`` is the signed distance (px,
        positive outside).
    length_px : float
        Length of the limb segment (to the far end of the part).
    visible_px : tuple of (float, float)
        Parameter intervals ``s`` (px from ``point_px`` along
        ``direction_px``) where the edge is inside the image and not hidden
        by another dark body.
    """

    point_px: np.ndarray
    direction_px: np.ndarray
    normal_px: np.ndarray
    coeffs: np.ndarray
    length_px: float
    visible_px: tuple[tuple[float, float], ...]


@dataclass(frozen=True, eq=False)
class ObjectTruth:
    """Exact image quantities of one part in one view.

    Attributes
    ----------
    end_point_px : ndarray (2,)
        Image of the end-disk centre.
    axis_px : ndarray (2,)
        Unit image direction of the axis (into the body); zeros when the
        axis is seen end-on.
    phi_rad : float
        Image angle of the axis, ``atan2(axis_u, -axis_v)``: measured from
        image-up towards +u, so that for the ideal rig ``tan phi_i = d_x /
        d_z`` and ``tan phi_j = d_y / d_z`` (DESIGN.md's Table I convention).
    diameter_px : float
        Distance between the two limb lines.
    end_ellipse_px : ndarray (2, 2)
        ``M``: the image of the end disk is ``(q - end)^T M^-1 (q - end) <= 1``.
    limbs : tuple of two LimbTruth, or None
        The left-hand (``+n``) and right-hand (``-n``) limbs with respect to
        ``axis_px``; None when the axis is seen end-on.
    sigma_px : float
        Blur at the end point.
    in_view : bool
        Whether any of the silhouette lies in the image.
    end_in_view : bool
        Whether the end point lies in the image.
    end_blocked_by : tuple of str
        Dark bodies whose silhouette covers the end point.
    blocked_by : tuple of str
        Dark bodies that hide some of the limbs inside the image.
    visible_fraction : float
        Visible share of the limbs' in-image length (1.0 when nothing of them
        is in the image but nothing is hidden either).
    """

    end_point_px: np.ndarray
    axis_px: np.ndarray
    phi_rad: float
    diameter_px: float
    end_ellipse_px: np.ndarray
    limbs: tuple[LimbTruth, LimbTruth] | None
    sigma_px: float
    in_view: bool
    end_in_view: bool
    end_blocked_by: tuple[str, ...]
    blocked_by: tuple[str, ...]
    visible_fraction: float


@dataclass(frozen=True, eq=False)
class RenderedPair:
    """Two images and the exact ground truth behind them.

    Attributes
    ----------
    image_i, image_j : ndarray (H, W), uint8 or uint16
    scene : Scene
        The scene rendered (poses: ``scene.a``, ``scene.b``).
    views : dict
        ``views[camera][object]`` is the :class:`ObjectTruth` of part
        ``"a"`` or ``"b"`` in camera ``"i"`` or ``"j"``; computed from the
        silhouettes on first access (about 1 ms per view), so a loop that
        only needs the images does not pay for it.
    """

    image_i: np.ndarray
    image_j: np.ndarray
    scene: Scene
    outlines: dict[str, dict[str, Outline]] = field(repr=False)

    @functools.cached_property
    def views(self) -> dict[str, dict[str, ObjectTruth]]:
        return {
            camera: {name: _object_truth(self.scene, camera, name, self.outlines[camera]) for name in ("a", "b")}
            for camera in CAMERAS
        }

    def image(self, camera: str) -> np.ndarray:
        """The image of camera ``"i"`` or ``"j"``."""
        return {"i": self.image_i, "j": self.image_j}[camera]


@functools.lru_cache(maxsize=16)
def _dust_shapes(dust: Dust | None, camera: str, size: tuple[int, int]) -> np.ndarray:
    """Kernel parameters of one camera's dust specks (fixed on the sensor: a pure function of the key)."""
    if dust is None or dust.count == 0:
        return np.zeros((0, K.NPARAM))
    w, h = size
    rng = np.random.default_rng([dust.seed, CAMERAS.index(camera)])
    centers = rng.uniform([-0.5, -0.5], [w - 0.5, h - 0.5], (dust.count, 2))
    radii = rng.uniform(*dust.radius_px, dust.count)
    opac = rng.uniform(*dust.opacity, dust.count)
    rows = []
    for c, r, o in zip(centers, radii, opac):
        p = pack(
            disk_outline(c, r), opacity=o, sigma0_px=dust.sigma_px, defocus_px_per_um=0.0, depth0_um=0.0, depth_per_px_um=0.0, image_size_px=size
        )
        if p is not None:
            rows.append(p)
    out = np.array(rows).reshape(len(rows), K.NPARAM)
    out.flags.writeable = False
    return out


#: The outlines and kernel parameters of the bodies of the last frames, by the values they are a function of: a body
#: that stands still (the platform, a) is not outlined and packed again (0.1 ms each).
_RECENT_SHAPES: dict[tuple[bytes, tuple[int, int]], tuple] = {}
_RECENT_SHAPES_MAX = 32  # the bodies of both views of the last frames


def _body_shape(cam, optics, focus, body: Part):
    """The outline of one dark body and its kernel parameters (None when it misses the image)."""
    values = (cam.jacobian_px_per_um.ravel(), cam.origin_px, [optics.sigma0_px, optics.defocus_px_per_um], focus,
              body.end_center_um, body.axis, [body.diameter_um, body.length_um])
    key = (np.concatenate(values, dtype=np.float64).tobytes(), cam.image_size_px)
    with _RECENT_LOCK:
        found = _RECENT_SHAPES.pop(key, None)
    if found is None:
        found = _outline_and_pack(cam, optics, focus, body)
    with _RECENT_LOCK:
        _RECENT_SHAPES[key] = found  # (last: the oldest goes first)
        while len(_RECENT_SHAPES) > _RECENT_SHAPES_MAX:
            del _RECENT_SHAPES[next(iter(_RECENT_SHAPES))]
    return found


def _outline_and_pack(cam, optics, focus, body: Part):
    """:func:`_body_shape` computed (the parameters read-only: a body seen again shares them)."""
    o = outline(cam, body)
    along = float(cam.viewing_direction @ body.axis) * body.length_um / o.length_px if o.length_px > 0 else 0.0
    p = pack(
        o,
        opacity=1.0,
        sigma0_px=optics.sigma0_px,
        defocus_px_per_um=optics.defocus_px_per_um,
        depth0_um=float(cam.viewing_direction @ (body.end_center_um - focus)),
        depth_per_px_um=along,
        image_size_px=cam.image_size_px,
    )
    if p is not None:
        p.flags.writeable = False
    return o, p


def _view_shapes(scene: Scene, camera: str):
    """Outlines of the dark bodies (by name) and the kernel's parameter blocks of the view: the bodies, the dust."""
    cam = scene.calibration.cameras[camera]
    optics = scene.optics
    focus = optics.focus_um(camera)
    outlines = {}
    rows = []
    for name, body in scene.dark_bodies(camera).items():
        outlines[name], p = _body_shape(cam, optics, focus, body)
        if p is not None:
            rows.append(p)
    shapes = np.array(rows, dtype=np.float64).reshape(len(rows), K.NPARAM)
    return outlines, shapes, _dust_shapes(optics.dust, camera, cam.image_size_px)


@dataclass(eq=False)
class _Layers:
    """Shapes the kernels replay (:func:`K.layer_spans`) and whether their factors have been recorded."""

    arrays: tuple
    recorded: bool = False


_NO_LAYERS = _Layers(
    (np.zeros((0, K.NPARAM)), np.zeros((0, 4), np.int64), np.zeros((0, 5), np.int64), np.zeros(0), np.zeros(0, np.float32)),
    recorded=True,
)


@functools.lru_cache(maxsize=16)
def _layers(key: bytes, size: tuple[int, int], before: tuple[int, ...]) -> _Layers:
    """The :class:`_Layers` of the shapes whose parameters are the bytes ``key``, shape ``k`` drawn before the live
    shape ``before[k]`` (a pure function of the key once recorded: the first render that uses it records it)."""
    if not key:
        return _NO_LAYERS
    w, h = size
    arrays = K.layer_spans(np.frombuffer(key).reshape(-1, K.NPARAM).copy(), w, h)
    arrays[1][:, 3] = before
    return _Layers(arrays)


#: The bodies drawn in the last frames (keys of their parameters and image size): a body seen again is replayed.
_RECENT_HEADS: dict[tuple[bytes, tuple[int, int]], None] = {}
_RECENT_LOCK = threading.Lock()
_RECENT_MAX = 32  # the bodies of both views of the last frames


def _split_head(shapes: np.ndarray, size: tuple[int, int]):
    """``(head, live)``: the bodies the last frames drew too, as :func:`_layers` in their places among the others, and
    the others.

    Replayed, a body's recorded factors draw it bit for bit as drawing it
    would, run by run, where no pixel of the run is black yet (the kernel
    draws the other runs); a part that moves from frame to frame is never
    seen twice and costs nothing to look for.
    """
    keys = [(row.tobytes(), size) for row in shapes]
    with _RECENT_LOCK:
        still = np.array([key in _RECENT_HEADS for key in keys], dtype=bool)
        for key in keys:
            _RECENT_HEADS.pop(key, None)
            _RECENT_HEADS[key] = None
        while len(_RECENT_HEADS) > _RECENT_MAX:
            del _RECENT_HEADS[next(iter(_RECENT_HEADS))]
    if not still.any():
        return _NO_LAYERS, shapes
    before = tuple(int(n) for n in np.cumsum(~still)[still])
    return _layers(shapes[still].tobytes(), size, before), shapes[~still]


#: The metal bodies, which show a specular stripe (the platform, a plate seen edge-on, does not).
_METAL = ("gripper_1", "gripper_2", "a", "b")


def _stripe(cam, optics, focus, body: Part, spec: Specular) -> np.ndarray:
    """Kernel parameters of one body's specular stripe (``S_PEAK`` 0 when it is not seen).

    The stripe is the surface line ``C + r rho + s d`` at the azimuth
    ``rho = cos(theta) u + sin(theta) m`` around the axis ``d``, with ``u``
    the unit direction towards the camera perpendicular to ``d`` and ``m =
    d x u`` (turned towards image +u): its image lies ``sin(theta) w`` from
    the axis line, ``w`` the half-width (the limbs are the lines at ``+-m``).
    """
    row = np.zeros(K.NSTRIPE)
    jac = cam.jacobian_px_per_um
    w_dir = cam.viewing_direction
    d = body.axis
    u = -w_dir - float(-w_dir @ d) * d
    jd = jac @ d
    size = float(np.hypot(*jd))
    if not (np.linalg.norm(u) > 1e-9 and size > 1e-9):
        return row  # the axis seen end-on: no stripe along it
    u /= np.linalg.norm(u)
    m = np.cross(d, u)
    jm = jac @ m
    if jm[0] < 0 or (jm[0] == 0 and jm[1] > 0):
        m = -m
    theta = math.asin(spec.offset)
    start = body.end_center_um + 0.5 * body.diameter_um * (math.cos(theta) * u + math.sin(theta) * m)
    q0 = cam.origin_px + jac @ start
    t = jd / size
    length = size * body.length_um
    along = float(w_dir @ d) / size
    dep0 = float(w_dir @ (start - focus))
    sig = max(math.hypot(optics.sigma0_px, optics.defocus_px_per_um * (dep0 + along * s)) for s in (0.0, length))
    band = 4.0 * math.sqrt(spec.width_px**2 + sig**2 + 1.0 / 12.0) + 1.0
    n = np.array([-t[1], t[0]])
    ys = [q0[1] + lam * t[1] + mu * n[1] for lam in (-band, length + band) for mu in (-band, band)]
    h = cam.image_size_px[1]
    row0, row1 = max(math.floor(min(ys)), 0), min(math.ceil(max(ys)), h - 1)
    if row1 < row0:
        return row
    row[K.S_Q0X], row[K.S_Q0Y] = q0
    row[K.S_TX], row[K.S_TY] = t
    row[K.S_LEN] = length
    row[K.S_PEAK] = spec.brightness
    row[K.S_WIDTH] = spec.width_px
    row[K.S_SIG0], row[K.S_KDEF], row[K.S_DEP0], row[K.S_DDEP] = optics.sigma0_px, optics.defocus_px_per_um, dep0, along
    row[K.S_BAND] = band
    row[K.S_ROW0], row[K.S_ROW1] = row0, row1
    return row


def _in_front(cam, p: Part, q: Part) -> bool:
    """Whether body ``p`` is nearer to the camera than ``q`` where their images come closest.

    Both axes are sampled; at the pair of samples whose images are nearest,
    the depths along the viewing direction decide (for parallel bodies, such
    as b and a gripper finger, any pair across them gives the same answer).
    """
    s = np.linspace(0.0, 1.0, 65)[:, None]
    pp = p.end_center_um + s * p.length_um * p.axis
    qq = q.end_center_um + s * q.length_um * q.axis
    jac = cam.jacobian_px_per_um
    gap = np.linalg.norm((pp @ jac.T)[:, None, :] - (qq @ jac.T)[None, :, :], axis=2)
    i, j = np.unravel_index(int(np.argmin(gap)), gap.shape)
    w_dir = cam.viewing_direction
    return float(w_dir @ pp[i]) < float(w_dir @ qq[j])


def _back_to_front(cam, bodies: dict[str, Part]) -> list[str]:
    """The bodies' names ordered from the farthest to the nearest (pairwise, where their images meet)."""
    order: list[str] = []
    for name in bodies:
        k = len(order)
        while k > 0 and _in_front(cam, bodies[order[k - 1]], bodies[name]):
            k -= 1
        order.insert(k, name)
    return order


_NO_SHAPE = np.zeros(K.NPARAM)
_NO_SHAPE[K.ROW0], _NO_SHAPE[K.ROW1] = 1.0, 0.0  # touches no row


def _harsh_view_shapes(scene: Scene, camera: str):
    """Outlines (at mid-exposure), the bodies' shapes (N, K, NPARAM) and stripes (N, K, NSTRIPE) back to front, the dust."""
    cam = scene.calibration.cameras[camera]
    optics = scene.optics
    focus = optics.focus_um(camera)
    mid = scene.dark_bodies(camera)
    outlines = {name: outline(cam, body) for name, body in mid.items()}
    order = _back_to_front(cam, mid)
    dust = _dust_shapes(optics.dust, camera, cam.image_size_px)
    shapes, stripes = [], []
    for pose in scene.b_exposure or (scene.b,):
        bodies = scene.dark_bodies(camera, b=pose)
        rows, lines = [], []
        for name in order:
            p = _body_shape(cam, optics, focus, bodies[name])[1]
            rows.append(_NO_SHAPE if p is None else p)
            spec = optics.specular
            lines.append(
                _stripe(cam, optics, focus, bodies[name], spec) if spec is not None and name in _METAL and p is not None else np.zeros(K.NSTRIPE)
            )
        shapes.append(np.array(rows).reshape(len(rows), K.NPARAM))
        stripes.append(np.array(lines).reshape(len(lines), K.NSTRIPE))
    return outlines, np.ascontiguousarray(shapes), np.ascontiguousarray(stripes), dust


def render_pair(scene: Scene, rng) -> RenderedPair:
    """Render both views of ``scene``.

    Parameters
    ----------
    scene : Scene
    rng : numpy.random.Generator or int
        Source of the frame's noise (an int seeds a new generator).  Equal
        scenes and equal generator states give identical images.

    Returns
    -------
    RenderedPair
        With motion blur (``scene.b_exposure``), the truth is that of
        ``scene.b``, the pose at mid-exposure.
    """
    if not isinstance(scene, Scene):
        raise ValueError(f"scene: expected a Scene, got {type(scene).__name__}")
    if not isinstance(rng, np.random.Generator):
        if not isinstance(rng, (int, np.integer)) or isinstance(rng, bool):
            raise ValueError(f"rng: expected a numpy Generator or an integer seed, got {rng!r}")
        rng = np.random.default_rng(int(rng))
    sensor = scene.sensor
    max_dn = sensor.max_dn
    black = sensor.black_level * max_dn
    s0 = (scene.optics.background - sensor.black_level) * max_dn
    gain = sensor.gain_dn_per_e
    read_var = (sensor.read_noise_e * gain) ** 2
    illumination = scene.optics.illumination
    field = illumination.coefficients if illumination is not None else np.array([1.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    jobs = []
    futures = []
    layers = []
    for camera in CAMERAS:
        cam = scene.calibration.cameras[camera]
        w, h = cam.image_size_px
        src_rows, col_offs, flips = draw_noise_offsets(rng, h)
        vu, vv = vignetting_profiles(w, h, scene.optics.vignetting)
        out = np.empty((h, w), dtype=sensor.dtype)
        noise = (noise_field(w, h, camera), src_rows, col_offs, flips, vu, vv)
        if scene.harsh:
            outlines, shapes, stripes, dust = _harsh_view_shapes(scene, camera)
            lamp = scene.lamp[CAMERAS.index(camera)]
            kernel = K.render_view_harsh
            args = (
                out,
                shapes,
                stripes,
                dust,
                field,
                _TABLES,
                *noise,
                black,
                s0 * lamp,
                read_var * NOISE_SCALE**2,
                gain * NOISE_SCALE**2,
                float(max_dn),
            )
        else:
            outlines, shapes, dust = _view_shapes(scene, camera)
            head, shapes = _split_head(shapes, cam.image_size_px)
            tail = _layers(dust.tobytes(), cam.image_size_px, (0,) * len(dust))
            layers += [head, tail]
            kernel = K.render_view
            record = np.array([not head.recorded, not tail.recorded])
            args = (out, head.arrays, shapes, tail.arrays, record, _TABLES, *noise, black, s0, read_var * NOISE_SCALE**2,
                    gain * NOISE_SCALE**2, float(max_dn))
        jobs.append((camera, outlines, kernel, args))
        # the kernels release the GIL: a worker thread renders the even rows of both views while this one renders the
        # odd rows (each row is drawn from a row of ones, whatever rows were drawn before it)
        futures.append(_pool().submit(kernel, *args, 0, 2))
    for _, _, kernel, args in jobs:
        kernel(*args, 1, 2)
    for future in futures:
        future.result()
    for layer in layers:
        layer.recorded = True
    return RenderedPair(jobs[0][3][0], jobs[1][3][0], scene, {camera: outlines for camera, outlines, _, _ in jobs})


@functools.lru_cache(maxsize=1)
def _pool() -> ThreadPoolExecutor:
    """The one worker thread that renders the even rows (created on first use)."""
    return ThreadPoolExecutor(max_workers=1, thread_name_prefix="synth_images")


def _inside_image(q, size) -> bool:
    w, h = size
    return bool(-0.5 <= q[0] <= w - 0.5 and -0.5 <= q[1] <= h - 0.5)


def _point_inside(o: Outline, q) -> bool:
    iv = line_inside_interval(o, q, o.t)
    return iv is not None and iv[0] <= 0.0 <= iv[1]


def _subtract(intervals, cut):
    lo, hi = cut
    out = []
    for a, b in intervals:
        if hi <= a or lo >= b:
            out.append((a, b))
            continue
        if a < lo:
            out.append((a, lo))
        if hi < b:
            out.append((hi, b))
    return out


def _object_truth(scene: Scene, camera: str, name: str, outlines: dict[str, Outline]) -> ObjectTruth:
    cam = scene.calibration.cameras[camera]
    size = cam.image_size_px
    part = getattr(scene, name)
    o = outlines[name]
    others = {k: v for k, v in outlines.items() if k != name}
    end = o.end_px
    w_dir = cam.viewing_direction
    depth = float(w_dir @ (part.end_center_um - scene.optics.focus_um(camera)))
    sigma = math.hypot(scene.optics.sigma0_px, scene.optics.defocus_px_per_um * depth)
    end_blocked = tuple(k for k, v in others.items() if _point_inside(v, end))

    limbs = None
    blocked = set()
    seen_len = visible_len = 0.0
    in_view = _silhouette_in_image(o, size)
    if o.length_px > 0:
        limbs = []
        for sign in (1.0, -1.0):
            start = end + sign * o.tangent_px
            normal = sign * o.n
            box = _clip_to_image(start, o.t, o.length_px, size)
            visible = [box] if box is not None else []
            for k, v in others.items():
                iv = line_inside_interval(v, start, o.t)
                if iv is None:
                    continue
                before = sum(b - a for a, b in visible)
                visible = _subtract(visible, iv)
                if sum(b - a for a, b in visible) < before - 1e-9:
                    blocked.add(k)
            seen_len += (box[1] - box[0]) if box is not None else 0.0
            visible_len += sum(b - a for a, b in visible)
            coeffs = np.array([normal[0], normal[1], -float(normal @ start)])
            limbs.append(LimbTruth(start, o.t.copy(), normal, coeffs, o.length_px, tuple(visible)))
        limbs = tuple(limbs)
        axis_px = o.t.copy()
    else:
        axis_px = np.zeros(2)
    phi = math.atan2(axis_px[0], -axis_px[1]) if o.length_px > 0 else 0.0
    return ObjectTruth(
        end_point_px=end.copy(),
        axis_px=axis_px,
        phi_rad=phi,
        diameter_px=2.0 * o.half_width_px,
        end_ellipse_px=o.shape_matrix,
        limbs=limbs,
        sigma_px=sigma,
        in_view=in_view,
        end_in_view=_inside_image(end, size),
        end_blocked_by=end_blocked,
        blocked_by=tuple(sorted(blocked)),
        visible_fraction=visible_len / seen_len if seen_len > 0 else 1.0,
    )


def _clip_to_image(p, t, length, size):
    """Parameter range of p + s t, s in [0, length], inside the image; None when it is empty or a point."""
    w, h = size
    iv = clip_line(p, t, 0.0, length, ((-0.5, w - 0.5), (-0.5, h - 0.5)))
    return iv if iv is not None and iv[0] < iv[1] else None


def _silhouette_in_image(o: Outline, size) -> bool:
    """Whether the silhouette meets the image (its bounding box test is exact enough for a flag)."""
    w, h = size
    m = o.shape_matrix
    ext = np.sqrt(np.diag(m))  # half extents of the end ellipse along u and v
    pts = np.stack([o.end_px, o.end_px + o.delta_px])
    lo, hi = pts.min(axis=0) - ext, pts.max(axis=0) + ext
    return bool(hi[0] >= -0.5 and lo[0] <= w - 0.5 and hi[1] >= -0.5 and lo[1] <= h - 0.5)
