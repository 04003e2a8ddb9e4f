r"""First detection: both objects in a full frame, without a prediction.

The frame is reduced (area averaging, OpenCV) and thresholded
half-way between its dark and bright levels (the 2nd and 98th percentiles):
the parts, the gripper and the platform are opaque and far darker than the
back-lit field, which vignetting dims by tens of percent at most, and
semi-transparent dust specks are small.  A polished part shows a bright
specular stripe along its body, which can split its dark silhouette in two
bands whose edges would pair into narrower bodies: bright gaps narrower
than ``stripe_px`` across a row are filled in the dark mask (a closing with
a horizontal segment; the parts stand within 60 degrees of the vertical, and
the gap between a and b above each other is left open).  The outlines of the dark regions
(:func:`cv2.findContours`) are approximated by polygons
(:func:`cv2.approxPolyDP`); their long sides are straight edges.  Two
parallel edges facing each other across a dark band are a candidate body,
whose width must match the object's diameter when it is known
(``meta.json``).

Which end is the end disk follows the rig (DESIGN.md): object **a** stands
on the platform, so its end disk is its upper end and its body runs down;
object **b** hangs from the gripper, its end disk is its lower end.  The
camera's Jacobian gives the image direction of world up (``J e_z``).  For
each candidate and role, the mid-line is followed from the end of the pair
of edges (the further of the two: the other part may hide the end of one)
towards the end disk until the silhouette ends; a cap must come within a
half-width of the edges' end (a pair of gripper fingers, whose mid-line runs
on into b, is not an end).  Candidates more than 60 degrees
from the image's vertical are not parts.  Of the candidates for a role, the
one whose width is closest to the expected one wins, then the longest; a
candidate used for b is not used for a.

The result is a coarse outline per object (its tip, axis and width, a flat
cap): the measurement (:mod:`pipeline.extract._measure`) then searches
around it with a wide radius.  When a and b overlap in a view the regions
merge and the view's detection may not find both (touching parts that line
up in a view make one dark band with no end in sight): :func:`pair_views`
then places a part found in the other view on one of this view's bands
(:class:`ViewFinds` keeps them all); once tracking, mutual blocking is
handled with the prediction.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from calibration import reconstruct_direction
from pipeline.extract._geometry import ViewOutline, cap_matrix, flat_outline
from pipeline.reconstruct import across_scale, end_from_point_and_line

__all__ = ["Band", "DetectParams", "Segment", "ViewFinds", "detect_view", "find_view", "image_levels", "pair_views"]


@dataclass(frozen=True)
class DetectParams:
    """Parameters of the first detection.

    Attributes
    ----------
    max_scale : int
        Largest reduction factor of the frame; the factor used keeps at least
        512 px across the shorter side (4: 2448x2048 becomes 612x512; a
        640x512 crop is not reduced).
    min_edge_px : float
        Shortest straight edge kept (full-resolution px), and at most a tenth
        of the image's shorter side.
    max_angle_deg : float
        Largest angle between the two edges of a body.
    width_tolerance : float
        Relative tolerance on a body's width when the diameter is known.
    max_tilt_deg : float
        Largest angle of a part's axis from the image's vertical (world z).
    stripe_px : float
        Bright gaps across a row narrower than this (full-resolution px) are
        filled in the dark mask (specular stripes along the parts).
    """

    max_scale: int = 4
    min_edge_px: float = 160.0
    max_angle_deg: float = 3.0
    width_tolerance: float = 0.15
    max_tilt_deg: float = 60.0
    stripe_px: float = 32.0


@dataclass(frozen=True)
class Segment:
    """A straight edge of a dark region (reduced-image px): end points, unit direction, unit normal into the dark side."""

    p0: np.ndarray
    p1: np.ndarray
    direction: np.ndarray
    dark_normal: np.ndarray

    @property
    def mid(self) -> np.ndarray:
        return 0.5 * (self.p0 + self.p1)


def image_levels(small: np.ndarray) -> tuple[float, float]:
    """Dark and bright levels of a (reduced) frame: its 2nd and 98th percentiles."""
    lo, hi = np.percentile(small[::2, ::2], (2.0, 98.0))
    return float(lo), float(hi)


def _segments(mask: np.ndarray, min_len: float) -> list[Segment]:
    contours, _ = cv2.findContours(mask, cv2.RETR_LIST, cv2.CHAIN_APPROX_NONE)
    h, w = mask.shape
    out = []
    for c in contours:
        if len(c) < 2 * min_len:
            continue
        poly = cv2.approxPolyDP(c, 1.5, True)[:, 0, :].astype(np.float64)
        k = len(poly)
        for i in range(k):
            p0, p1 = poly[i], poly[(i + 1) % k]
            d = p1 - p0
            length = float(np.hypot(*d))
            if length < min_len:
                continue
            d /= length
            nrm = np.array([-d[1], d[0]])
            m = 0.5 * (p0 + p1)
            probe = [np.round(m + s * 3.0 * nrm).astype(int) for s in (1.0, -1.0)]
            vals = []
            for q in probe:
                inside = 0 <= q[0] < w and 0 <= q[1] < h
                vals.append(bool(mask[q[1], q[0]]) if inside else None)
            if vals[0] is True and vals[1] is False:
                out.append(Segment(p0, p1, d, nrm))
            elif vals[0] is False and vals[1] is True:
                out.append(Segment(p0, p1, d, -nrm))
    return out


@dataclass(frozen=True)
class _Body:
    point: np.ndarray  # a point of the mid-line (reduced px)
    direction: np.ndarray  # unit, either sense
    width: float  # reduced px
    lam0: float  # extent of both edges together along direction, from point (the other part may hide one edge's end)
    lam1: float


def _bodies(segments: list[Segment], width_range: tuple[float, float], max_angle_deg: float, min_len: float) -> list[_Body]:
    cos_max = math.cos(math.radians(max_angle_deg))
    bodies = []
    for i, s in enumerate(segments):
        for r in segments[i + 1 :]:
            if abs(s.direction @ r.direction) < cos_max:
                continue
            d = s.direction if s.direction @ r.direction > 0 else -s.direction
            sep = float((r.mid - s.mid) @ s.dark_normal)
            if not (sep > 0 and float((s.mid - r.mid) @ r.dark_normal) > 0):
                continue
            if not width_range[0] <= sep <= width_range[1]:
                continue
            point = 0.5 * (s.mid + r.mid)
            ls = sorted(((s.p0 - point) @ d, (s.p1 - point) @ d))
            lr = sorted(((r.p0 - point) @ d, (r.p1 - point) @ d))
            if min(ls[1], lr[1]) - max(ls[0], lr[0]) < min_len:  # the two edges must face each other along min_len
                continue
            bodies.append(_Body(point, d, sep, min(ls[0], lr[0]), max(ls[1], lr[1])))
    return bodies


def _tip(mask: np.ndarray, body: _Body, t: np.ndarray, reach: float) -> float | None:
    """Along-axis coordinate (from ``body.point``, along ``t``) where the silhouette ends within ``reach`` past the edges."""
    h, w = mask.shape
    start = body.lam0 if t @ body.direction > 0 else -body.lam1  # the edges' end on the -t side
    misses = 0
    for k in range(int(reach) + 3):
        lam = start - k
        q = body.point + lam * t
        u, v = int(round(q[0])), int(round(q[1]))
        if not (0 <= u < w and 0 <= v < h):
            return None
        misses = misses + 1 if not mask[v, u] else 0
        if misses == 2:
            return lam + 1.5
    return None


@dataclass(frozen=True)
class Band:
    """A dark band between two facing straight edges (full-resolution px): a candidate body, its ends not needed.

    Attributes
    ----------
    point_px : ndarray, shape (2,)
        A point of its mid-line.
    direction : ndarray, shape (2,)
        Unit, either sense.
    half_width_px : float
    lam0_px, lam1_px : float
        The extent of its edges along ``direction`` from ``point_px``.
    """

    point_px: np.ndarray
    direction: np.ndarray
    half_width_px: float
    lam0_px: float
    lam1_px: float


@dataclass(frozen=True, eq=False)
class ViewFinds:
    """A first detection in one view: the objects found (their tips seen) and every dark band.

    Attributes
    ----------
    outlines : dict
        ``{"a": ViewOutline or None, "b": ...}``, as :func:`detect_view`.
    bands : tuple of Band
        All candidate bodies, whether or not an end of theirs shows (in a view
        where a and b line up, their silhouettes merge into one band whose
        ends are out of the image).
    """

    outlines: dict
    bands: tuple


def detect_view(image: np.ndarray, camera, diameters_um: dict, params: DetectParams) -> dict[str, ViewOutline | None]:
    """Coarse outlines of a and b in one full frame (see the module docstring).

    Parameters
    ----------
    image : ndarray (H, W)
    camera : calibration.Camera
    diameters_um : dict
        ``{"a": D or None, "b": D or None}``, the known diameters.
    params : DetectParams

    Returns
    -------
    dict
        ``{"a": ViewOutline or None, "b": ...}``, full-resolution px.
    """
    return find_view(image, camera, diameters_um, params).outlines


def find_view(image: np.ndarray, camera, diameters_um: dict, params: DetectParams) -> ViewFinds:
    """:func:`detect_view`'s outlines and every dark band of the frame (:class:`ViewFinds`)."""
    h, w = image.shape
    f = max(1, min(params.max_scale, min(w, h) // 512))
    small = cv2.resize(image, (w // f, h // f), interpolation=cv2.INTER_AREA) if f > 1 else image
    lo, hi = image_levels(small)
    mask = (small < 0.5 * (lo + hi)).astype(np.uint8)
    mask = cv2.morphologyEx(mask, cv2.MORPH_CLOSE, np.ones((1, 2 * int(math.ceil(0.5 * params.stripe_px / f)) + 1), np.uint8))
    min_len = min(params.min_edge_px, 0.1 * min(w, h)) / f
    segments = _segments(mask, min_len)
    up = camera.jacobian_px_per_um @ np.array([0.0, 0.0, 1.0])
    up /= np.linalg.norm(up)
    scale_px = float(np.linalg.svd(camera.jacobian_px_per_um, compute_uv=False).mean())
    known = [d * scale_px / f for d in diameters_um.values() if d]
    if known:
        width_range = (min(known) * (1 - params.width_tolerance), max(known) * (1 + params.width_tolerance))
    else:
        width_range = (0.02 * h / f, 0.5 * w / f)
    bodies = _bodies(segments, width_range, params.max_angle_deg, min_len)
    cos_tilt = math.cos(math.radians(params.max_tilt_deg))
    found: dict[str, ViewOutline | None] = {}
    used: set[int] = set()
    for name, body_up in (("b", True), ("a", False)):
        expected = diameters_um.get(name)
        expected_px = expected * scale_px / f if expected else None
        best, best_key = None, None
        for k, body in enumerate(bodies):
            if k in used:
                continue
            t = body.direction if (body.direction @ up > 0) == body_up else -body.direction
            if abs(float(t @ up)) < cos_tilt:
                continue
            tip = _tip(mask, body, t, 0.5 * body.width + 4)
            if tip is None:
                continue
            if expected_px is not None and abs(body.width - expected_px) > params.width_tolerance * expected_px:
                continue
            key = (abs(body.width - expected_px) if expected_px else 0.0, -(body.lam1 - body.lam0))
            if best_key is None or key < best_key:
                best, best_key = (k, body, t, tip), key
        if best is None:
            found[name] = None
            continue
        k, body, t, tip = best
        used.add(k)
        end_small = body.point + tip * t
        end = end_small * f + 0.5 * (f - 1)
        found[name] = flat_outline(end, t, 0.5 * body.width * f)
    bands = tuple(Band(b.point * f + 0.5 * (f - 1), b.direction, 0.5 * b.width * f, b.lam0 * f, b.lam1 * f) for b in bodies)
    return ViewFinds(found, bands)


def pair_views(calibration, finds: dict, diameters_um: dict, params: DetectParams) -> dict[str, dict[str, ViewOutline | None]]:
    r"""The first detection over both views: an object found in one view is placed in the other from its bands.

    Where a and b touch they may line up in one view (the two silhouettes
    merge into one dark band, their ends hidden in it or out of the image):
    that view's :func:`detect_view` finds neither.  For an object found in
    view ``s`` (its tip :math:`q_s`, direction :math:`t_s`) and not in view
    ``o``, each band of ``o`` is a candidate axis line, with its direction
    :math:`t_o` oriented by the rig's up and down as in :func:`detect_view`:

    * the 3-D axis :math:`d` from :math:`t_s, t_o`
      (:func:`calibration.reconstruct_direction`);
    * the diameter :math:`D`: the known one, else view ``s``'s width over
      :func:`pipeline.reconstruct.across_scale`; the band's half-width must
      be :math:`\tfrac{D}{2}` ``across_scale`` of view ``o`` within
      ``width_tolerance``, and ``d`` within ``max_tilt_deg`` of the vertical;
    * the end centre from :math:`q_s` moved in by the cap's depth
      :math:`\sqrt{t_s^T M_s t_s}` (:func:`pipeline.extract.cap_matrix`) and
      the band's mid-line (:func:`pipeline.reconstruct.end_from_point_and_line`);
      its image in ``o`` must lie within the band's edges (hidden in the
      band, which is why ``o`` found no tip).

    The band whose width fits best wins; the object's outline in ``o`` is a
    detection's (a flat cap, its tip the cap's depth before the end centre's
    image), so that it is measured as one.

    Parameters
    ----------
    calibration : calibration.Calibration
    finds : dict
        Camera name ("i", "j") -> :class:`ViewFinds` of that view, or None (no image of the calibration's size).
    diameters_um : dict
        ``{"a": D or None, "b": D or None}``, the known diameters.
    params : DetectParams

    Returns
    -------
    dict
        Camera name -> ``{"a": ViewOutline or None, "b": ...}`` (empty for a view without finds).
    """
    out = {cam: dict(f.outlines) if f is not None else {} for cam, f in finds.items()}
    if any(f is None for f in finds.values()):
        return out
    cos_tilt = math.cos(math.radians(params.max_tilt_deg))
    for seen, blind in (("i", "j"), ("j", "i")):
        cam_s, cam_o = calibration.cameras[seen], calibration.cameras[blind]
        up = cam_o.jacobian_px_per_um @ np.array([0.0, 0.0, 1.0])
        up /= np.linalg.norm(up)
        for name, guess in finds[seen].outlines.items():
            if guess is None or finds[blind].outlines.get(name) is not None:
                continue
            best, best_err = None, None
            for band in finds[blind].bands:
                t_o = band.direction if (band.direction @ up > 0) == (name == "b") else -band.direction
                try:
                    axis = reconstruct_direction(calibration, *((guess.t, t_o) if seen == "i" else (t_o, guess.t)))
                except ValueError:
                    continue
                if abs(axis[2]) < cos_tilt:
                    continue
                diameter = diameters_um.get(name) or 2.0 * guess.half_width_px / across_scale(cam_s, axis, guess.t)
                half_width = 0.5 * diameter * across_scale(cam_o, axis, t_o)
                err = abs(band.half_width_px - half_width) / half_width
                if err > params.width_tolerance or (best_err is not None and err >= best_err):
                    continue
                m_s, m_o = cap_matrix(cam_s, axis, diameter), cap_matrix(cam_o, axis, diameter)
                end_s = guess.end_px + math.sqrt(max(float(guess.t @ m_s @ guess.t), 0.0)) * guess.t
                solved = end_from_point_and_line(calibration, seen, end_s, np.eye(2), t_o, band.point_px, 1.0)
                if solved is None:
                    continue
                end_o = cam_o.origin_px + cam_o.jacobian_px_per_um @ solved[0]
                lam = float((end_o - band.point_px) @ band.direction)
                if not band.lam0_px <= lam <= band.lam1_px:
                    continue
                tip = end_o - math.sqrt(max(float(t_o @ m_o @ t_o), 0.0)) * t_o
                best, best_err = flat_outline(tip, t_o, half_width), err
            out[blind][name] = best
    return out
