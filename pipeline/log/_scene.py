r"""The drawn topics: image overlays and the 3-D scene, built from the pipeline's messages.

``/cam_i/annotations``, ``/cam_j/annotations`` (``foxglove.ImageAnnotations``)
are drawn from the view's :class:`~pipeline.messages.FeaturesMessage`: per
object the two fitted edges, the axis (the mean of the two edges) and the end
point, with the object's name and status.

``/scene`` (``foxglove.SceneUpdate``) shows, in frame ``world`` (the stage
frame, z up, as in Foxglove):

* both cylinders as ``CylinderPrimitive``: the primitive's local z runs
  along ``axis`` from the end disk into the body.  Our cylinders are
  semi-infinite; each is drawn :data:`DRAWN_LENGTH_DIAMETERS` diameters long;
* the contact point (``contact_point_um`` is relative to a's end centre) as a
  red sphere of a tenth of a's diameter;
* the commands ``u_a`` (green) and ``u_d`` (red) of ``/control`` as arrows from
  b's end centre, :data:`ARROW_SECONDS` seconds of motion long.

Scene units are millimetres written as Foxglove's metres
(:data:`SCENE_UNITS_PER_UM`), so that parts of a few mm fill the 3-D panel's
default view; every entity says so in its metadata (``units: mm``).

``/tf`` (``foxglove.FrameTransforms``), written once at the start of a log,
declares the frames: ``world`` and, from the calibration, each camera's frame
``cam_i`` / ``cam_j`` (the ``frame_id`` of its images), so the 3-D panel knows
frame ``world`` before the first scene arrives (:func:`frame_transforms`).

Every stamp in these messages is the message's MCAP log time (the log's time
base plus the step's ``t_ns``, :class:`pipeline.log.RunWriter`), so that the
viewer matches them with the images and the transforms.
"""

from __future__ import annotations

import functools
import math

import numpy as np
from foxglove.messages import (
    ArrowPrimitive,
    CircleAnnotation,
    Color,
    CylinderPrimitive,
    Duration,
    FrameTransform,
    FrameTransforms,
    ImageAnnotations,
    KeyValuePair,
    Point2,
    PointsAnnotation,
    PointsAnnotationType,
    Pose,
    Quaternion,
    SceneEntity,
    SceneEntityDeletion,
    SceneEntityDeletionType,
    SceneUpdate,
    SpherePrimitive,
    TextAnnotation,
    Timestamp,
    Vector3,
)

from pipeline.messages import OBJECTS, CollisionMessage, ControlMessage, FeaturesMessage, PosesMessage

__all__ = [
    "ARROW_SECONDS",
    "DRAWN_LENGTH_DIAMETERS",
    "SCENE_UNITS_PER_UM",
    "frame_transforms",
    "image_annotations",
    "quaternion_from_to",
    "scene_update",
    "timestamp",
]

#: Visible length of a drawn (semi-infinite) cylinder, in its diameters.
DRAWN_LENGTH_DIAMETERS = 3.0
#: An arrow shows the motion its command would make in this many seconds.
ARROW_SECONDS = 1.0
#: Scene length per µm: 1e-3, i.e. millimetres drawn as Foxglove's metres.
SCENE_UNITS_PER_UM = 1e-3

_RGB = {"a": (0.25, 0.45, 0.85), "b": (0.95, 0.6, 0.15)}
_COLORS = {name: Color(r=r, g=g, b=b, a=0.6) for name, (r, g, b) in _RGB.items()}  # see-through: contact inside
_SOLID = {name: Color(r=r, g=g, b=b, a=1.0) for name, (r, g, b) in _RGB.items()}
_CONTACT = Color(r=0.9, g=0.1, b=0.1, a=1.0)
_U_A = Color(r=0.1, g=0.75, b=0.2, a=1.0)
_U_D = Color(r=0.9, g=0.1, b=0.1, a=1.0)
_UNITS = [KeyValuePair(key="units", value="mm")]
_CLEAR = Color(r=0.0, g=0.0, b=0.0, a=0.0)
_FOREVER = Duration(sec=0, nsec=0)  # a scene entity's lifetime: until replaced (each step replaces the scene)


def timestamp(t_ns: int) -> Timestamp:
    """Foxglove ``Timestamp`` of an integer-nanosecond time."""
    sec, nsec = divmod(int(t_ns), 1_000_000_000)
    return Timestamp(sec, nsec)


def quaternion_from_to(src, dst) -> tuple[float, float, float, float]:
    r"""Unit quaternion ``(x, y, z, w)`` of the shortest rotation taking direction ``src`` onto ``dst``.

    With unit :math:`s, d`: :math:`q \propto (s \times d,\ 1 + s \cdot d)`; when
    :math:`d = -s` the rotation is a half turn about an axis perpendicular to :math:`s`.
    (Plain floats: the scene is drawn at every step.)
    """
    sx, sy, sz = map(float, src)
    dx, dy, dz = map(float, dst)
    ns = math.sqrt(sx * sx + sy * sy + sz * sz)
    nd = math.sqrt(dx * dx + dy * dy + dz * dz)
    sx, sy, sz, dx, dy, dz = sx / ns, sy / ns, sz / ns, dx / nd, dy / nd, dz / nd
    w = 1.0 + sx * dx + sy * dy + sz * dz
    if w < 1e-12:  # antiparallel within rounding: half turn about a perpendicular axis
        hx, hy, hz = (1.0, 0.0, 0.0) if abs(sx) < 0.9 else (0.0, 1.0, 0.0)
        x, y, z, w = sy * hz - sz * hy, sz * hx - sx * hz, sx * hy - sy * hx, 0.0
    else:
        x, y, z = sy * dz - sz * dy, sz * dx - sx * dz, sx * dy - sy * dx
    n = math.sqrt(x * x + y * y + z * z + w * w)
    return x / n, y / n, z / n, w / n


def _vec3(p_um) -> Vector3:
    k = SCENE_UNITS_PER_UM
    x, y, z = p_um.tolist() if isinstance(p_um, np.ndarray) else p_um
    return Vector3(x=x * k, y=y * k, z=z * k)


def _pose(position: Vector3, local_axis, direction) -> Pose:
    """Pose at ``position`` (scene units: :func:`_vec3` of µm) whose local ``local_axis`` points along ``direction``."""
    x, y, z, w = quaternion_from_to(local_axis, direction)
    return Pose(position=position, orientation=Quaternion(x=x, y=y, z=z, w=w))


@functools.lru_cache(maxsize=8)
def _cylinder_size(diameter_um: float) -> Vector3:
    """The drawn size of a cylinder of a diameter (built once: a part's diameter does not change; shared, as the colours are)."""
    length_um = DRAWN_LENGTH_DIAMETERS * diameter_um
    return Vector3(x=diameter_um * SCENE_UNITS_PER_UM, y=diameter_um * SCENE_UNITS_PER_UM, z=length_um * SCENE_UNITS_PER_UM)


def scene_update(
    poses: PosesMessage | None, collision: CollisionMessage | None, control: ControlMessage | None, t_ns: int
) -> SceneUpdate:
    """The 3-D scene of one step: replaces everything drawn before (a deletion of all entities first).

    Parameters
    ----------
    poses : PosesMessage or None
        The poses to draw (objects whose status is not ``ok`` are not drawn).
    collision : CollisionMessage or None
        Its contact point is drawn relative to ``poses``' a.
    control : ControlMessage or None
        Its ``u_a`` and ``u_d`` are drawn from b's end centre.
    t_ns : int
        Log time of the step (ns), the entities' stamp.
    """
    stamp = timestamp(t_ns)
    entities = []
    ok = {name: p for name, p in (poses.objects.items() if poses else ()) if p.status == "ok"}
    for name, p in ok.items():
        length_um = DRAWN_LENGTH_DIAMETERS * p.diameter_um
        half_um = 0.5 * length_um
        centre_um = [c + half_um * d for c, d in zip(p.end_center_um, p.axis)]
        cylinder = CylinderPrimitive(pose=_pose(_vec3(centre_um), (0, 0, 1), p.axis), size=_cylinder_size(p.diameter_um), bottom_scale=1.0,
                                     top_scale=1.0, color=_COLORS[name])
        entities.append(
            SceneEntity(timestamp=stamp, frame_id="world", lifetime=_FOREVER, frame_locked=False, id=name, metadata=_UNITS, cylinders=[cylinder])
        )
    if collision is not None and collision.contact_point_um is not None and "a" in ok:
        point_um = [c + x for c, x in zip(ok["a"].end_center_um, collision.contact_point_um)]
        d = 0.1 * ok["a"].diameter_um * SCENE_UNITS_PER_UM
        sphere = SpherePrimitive(pose=_pose(_vec3(point_um), (0, 0, 1), (0, 0, 1)), size=Vector3(x=d, y=d, z=d), color=_CONTACT)
        entities.append(
            SceneEntity(timestamp=stamp, frame_id="world", lifetime=_FOREVER, frame_locked=False, id="contact", metadata=_UNITS, spheres=[sphere])
        )
    if control is not None:
        arrows = []
        at = _vec3(control.state.end_center_um)  # both arrows start at b's end centre
        for u, color in ((control.u_a, _U_A), (control.u_d, _U_D)):
            u_arr = np.array(u)
            length_um = ARROW_SECONDS * math.sqrt(u_arr.dot(u_arr))  # np.linalg.norm's dot, without its dispatch
            if length_um > 0:
                scale = length_um * SCENE_UNITS_PER_UM
                arrows.append(
                    ArrowPrimitive(
                        pose=_pose(at, (1, 0, 0), u),
                        shaft_length=0.8 * scale,
                        shaft_diameter=0.05 * scale,
                        head_length=0.2 * scale,
                        head_diameter=0.12 * scale,
                        color=color,
                    )
                )
        if arrows:
            entities.append(
                SceneEntity(timestamp=stamp, frame_id="world", lifetime=_FOREVER, frame_locked=False, id="commands", metadata=_UNITS, arrows=arrows)
            )
    return SceneUpdate(deletions=[SceneEntityDeletion(timestamp=stamp, type=SceneEntityDeletionType.All)], entities=entities)


def image_annotations(features: FeaturesMessage, log_time_ns: int) -> ImageAnnotations:
    """The overlay of one view: per object the fitted edges, the axis, the end point, name and status.

    Stamped ``log_time_ns``, the log time of the step (and of the image it is drawn on).
    """
    stamp = timestamp(log_time_ns)
    points, circles, texts = [], [], []
    for name in OBJECTS:
        f = features.objects[name]
        solid = _SOLID[name]
        if f.edges:
            ends = [Point2(x=u, y=v) for e in f.edges for (u, v) in (e.p0_px, e.p1_px)]
            points.append(
                PointsAnnotation(
                    timestamp=stamp, type=PointsAnnotationType.LineList, points=ends, outline_color=solid, thickness=3.0, fill_color=_CLEAR
                )
            )
        if len(f.edges) == 2:
            (a0, a1), (b0, b1) = ((e.p0_px, e.p1_px) for e in f.edges)
            axis = [Point2(x=(a0[0] + b0[0]) / 2, y=(a0[1] + b0[1]) / 2), Point2(x=(a1[0] + b1[0]) / 2, y=(a1[1] + b1[1]) / 2)]
            points.append(
                PointsAnnotation(
                    timestamp=stamp, type=PointsAnnotationType.LineList, points=axis, outline_color=solid, thickness=1.5, fill_color=_CLEAR
                )
            )
        label_at = Point2(x=10.0, y=30.0 + 40.0 * OBJECTS.index(name))
        if f.end_point_px is not None:
            u, v = f.end_point_px
            circles.append(
                CircleAnnotation(timestamp=stamp, position=Point2(x=u, y=v), diameter=20.0, thickness=3.0, outline_color=solid, fill_color=_CLEAR)
            )
            label_at = Point2(x=u + 15.0, y=v - 15.0)
        texts.append(
            TextAnnotation(timestamp=stamp, position=label_at, text=f"{name}: {f.status}", font_size=28.0, text_color=solid, background_color=_CLEAR)
        )
    return ImageAnnotations(circles=circles, points=points, texts=texts)


def frame_transforms(calibration, log_time_ns: int) -> FrameTransforms | None:
    """The frames of a log: ``world`` -> ``cam_<name>`` for each camera of the calibration, or None without one.

    A telecentric camera (DESIGN.md: ``q_px = origin_px + J @ p_um``) has
    directions but no centre.  Its frame follows the optical convention of
    Foxglove's camera frames: x the world direction that moves the image
    along u alone (``pinv(J) @ (1, 0)``), y the direction that moves it along
    v, made orthogonal to x (``J``'s rows need not be orthogonal), z = x × y
    the viewing direction (``J``'s null space); its origin is the world point
    in the plane through the world origin normal to z that images at the
    image centre, ``pinv(J) @ (centre_px - origin_px)`` (the minimum-norm
    solution lies in ``J``'s row space, that plane).  Cameras whose entry is
    not a 2x3 Jacobian of rank 2 with an origin are left out.

    Parameters
    ----------
    calibration : Mapping or None
        calibration.json's content (``cameras.<name>.jacobian_px_per_um``,
        ``origin_px`` and, for the centre, ``image_size_px``).
    log_time_ns : int
        The stamp (the log's first log time).
    """
    from scipy.spatial.transform import Rotation

    if not calibration:
        return None
    stamp = timestamp(log_time_ns)
    transforms = []
    for name, camera in sorted((calibration.get("cameras") or {}).items()):
        try:
            jacobian = np.asarray(camera["jacobian_px_per_um"], float)
            origin_px = np.asarray(camera["origin_px"], float)
            size = np.asarray(camera.get("image_size_px", 2 * (origin_px + 0.5)), float)
        except (KeyError, TypeError, ValueError):
            continue
        if jacobian.shape != (2, 3) or origin_px.shape != (2,) or size.shape != (2,) or not np.all(np.isfinite(jacobian)):
            continue
        if np.linalg.matrix_rank(jacobian) < 2:
            continue
        inverse = np.linalg.pinv(jacobian)  # (3, 2): image displacements -> world ones in J's row space
        x = inverse[:, 0] / np.linalg.norm(inverse[:, 0])
        y = inverse[:, 1] - (inverse[:, 1] @ x) * x
        y /= np.linalg.norm(y)
        z = np.cross(x, y)
        centre_um = inverse @ ((size - 1.0) / 2.0 - origin_px)  # pixel centres at integers
        qx, qy, qz, qw = Rotation.from_matrix(np.column_stack([x, y, z])).as_quat().tolist()
        transforms.append(
            FrameTransform(
                timestamp=stamp,
                parent_frame_id="world",
                child_frame_id=f"cam_{name}",
                translation=_vec3(centre_um),
                rotation=Quaternion(x=qx, y=qy, z=qz, w=qw),
            )
        )
    return FrameTransforms(transforms=transforms) if transforms else None
