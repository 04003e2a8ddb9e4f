"""Extraction in one view: image checks, guesses (prediction or first detection), limbs, end points, statuses.

:func:`extract_view` is the pure per-view function: image, camera and the
predicted poses of a and b (or none) in, each object's
:class:`~pipeline.messages.ObjectFeatures` out.  It is the composition of
:func:`measure_view` (the limbs) and :func:`finish_view` (the end points,
which need each object's end ellipse and so its 3-D tilt); the extract stage
calls the two halves itself, so that the tilt comes from both views' limbs of
the same frame.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from pipeline.collision import Cylinder
from pipeline.extract._find import DetectParams, detect_view, find_view, pair_views
from pipeline.extract._geometry import ViewOutline, cap_matrix, flat_outline, view_outline
from pipeline.extract._measure import (
    Cap,
    Limb,
    Limbs,
    MeasureParams,
    level_noise,
    measure_cap,
    measure_limbs,
    scan_to_image,
    window_for_blur,
)
from pipeline.messages import OBJECTS, Edge, ObjectFeatures

__all__ = [
    "STATUSES",
    "ExtractParams",
    "ViewMeasurement",
    "image_status",
    "detect_views",
    "measure_view",
    "finish_view",
    "extract_view",
    "unavailable_features",
]

#: Every status word of an object in one view, and what it means.
STATUSES: dict[str, str] = {
    "ok": "both limbs and the end cap measured",
    "partly_blocked": "measured, but the other object hides part of it (left out); end_point_px null when its end is hidden",
    "partly_out_of_view": "measured, but part of it is outside the image; end_point_px null when its end is outside",
    "one_limb": "one limb and the end measured, the other limb not found (the axis uses the predicted width)",
    "end_not_found": "the limbs were measured but not the end cap",
    "blocked": "hidden by the other object: too little visible to measure",
    "out_of_view": "not in the image (as predicted, or its limbs fall outside)",
    "not_found": "the first detection found no such object in the image",
    "no_edges": "no limb passed the checks near the prediction",
    "missing_frame": "the frame's image file is missing",
    "corrupt_frame": "the frame's image cannot be decoded",
    "wrong_size": "the image's size differs from the calibration's",
    "all_white": "the image has no contrast and is bright (overexposed, lamp fault)",
    "all_black": "the image has no contrast and is dark (no light, shutter)",
}


@dataclass(frozen=True)
class ExtractParams:
    """Parameters of the extraction in one view.

    Attributes
    ----------
    measure : MeasureParams
        Of the limb and cap measurements; ``measure.search_px`` is the search
        radius around a prediction of the track.
    detect : DetectParams
        Of the first detection.
    detect_search_px : float
        Search radius around a first detection's coarse outline (px).
    blur_px : float
        Edge blur assumed until one is measured (sets the area window).
    min_contrast_fraction : float
        An image whose 0.5th to 99.5th percentile spread is below this fraction
        of its 99.5th percentile has no contrast (all white or all black).
    """

    measure: MeasureParams = field(default_factory=MeasureParams)
    detect: DetectParams = field(default_factory=DetectParams)
    detect_search_px: float = 16.0
    blur_px: float = 2.0
    min_contrast_fraction: float = 0.2


@dataclass(frozen=True, eq=False)
class ViewMeasurement:
    """One object in one view after the limbs: a provisional status, the guess used and the axis line.

    Attributes
    ----------
    status : str
        ``ok`` while measurable, otherwise the final status (:data:`STATUSES`).
    guess : ViewOutline or None
        The predicted (or detected) outline searched around.
    limbs : Limbs or None
    detected : bool
        The guess came from a first detection (its end point is the silhouette's tip).
    others : list of ViewOutline
        The other objects' guesses (avoided when scanning).
    noise : (float, float)
        The image's noise at its dark and bright levels (:func:`pipeline.extract.level_noise`).
    """

    status: str
    guess: ViewOutline | None = None
    limbs: Limbs | None = None
    detected: bool = False
    others: list = field(default_factory=list)
    noise: tuple[float, float] = (0.0, 0.0)


#: The ranges of cameras that write 16-bit files: 12, 14 and 16 bits (from 0, as their software stores them).
_FULL_SCALES_16 = (4095.0, 16383.0, 65535.0)


def _full_scale(image: np.ndarray, hi: float) -> float:
    """The image's actual range: 255 for 8-bit, else the least of 4095, 16383 and 65535 its values fit."""
    if image.dtype == np.uint8:
        return 255.0
    return next((fs for fs in _FULL_SCALES_16 if hi <= fs), _FULL_SCALES_16[-1])


def image_status(image, camera, params: ExtractParams = ExtractParams()) -> str:
    """``ok``, ``wrong_size``, ``all_white`` or ``all_black`` for one image (judged on every 8th pixel).

    The extraction checks the contrast only before a first detection and when
    nothing was found near the predictions (a blank frame then has no edges).

    An image without contrast is ``all_white`` when its level is above half
    its actual range (255 for 8-bit; for 16-bit containers the least of
    4095, 16383 and 65535 its values fit: a 12-bit camera writes 0..4095),
    ``all_black`` otherwise.
    """
    w, h = camera.image_size_px
    if image.ndim != 2 or image.shape != (h, w):
        return "wrong_size"
    sample = image[::8, ::8]
    lo, hi = np.percentile(sample, (0.5, 99.5))
    if hi - lo >= params.min_contrast_fraction * max(hi, 1.0):
        return "ok"
    return "all_white" if np.median(sample) > 0.5 * _full_scale(image, hi) else "all_black"


def _in_image(outline: ViewOutline, size, reach: float) -> bool:
    """Whether the outline's end region (within ``reach`` px of the end point, along the body) meets the image."""
    w, h = size
    pts = [outline.end_px + s * outline.t + m * outline.n for s in (-reach, reach) for m in (-outline.half_width_px, outline.half_width_px)]
    pts = np.array(pts)
    return bool(pts[:, 0].max() >= 0 and pts[:, 0].min() <= w - 1 and pts[:, 1].max() >= 0 and pts[:, 1].min() <= h - 1)


def measure_view(
    image,
    camera,
    priors: Mapping[str, Cylinder | None] | None,
    *,
    diameters_um: Mapping[str, float | None] | None = None,
    params: ExtractParams = ExtractParams(),
    blur_px: Mapping[str, float] | None = None,
    found: Mapping[str, ViewOutline | None] | None = None,
) -> dict[str, ViewMeasurement]:
    """The limbs of a and b in one view.

    Parameters
    ----------
    image : ndarray (H, W), uint8 or uint16
    camera : calibration.Camera
    priors : mapping, optional
        Object name -> predicted pose (a :class:`pipeline.collision.Cylinder`:
        end centre, axis, diameter), or None (that object is then found by a
        first detection over the full frame).
    diameters_um : mapping, optional
        Known diameters (for the first detection's width check).
    params : ExtractParams
    blur_px : mapping, optional
        Edge blur of each object measured before (sets the area window).
    found : mapping, optional
        This view's first detection over both views (:func:`detect_views`),
        used for the objects without a prior; without it the view's own
        (:func:`pipeline.extract.detect_view`) is run.
    """
    priors = priors or {}
    diameters_um = diameters_um or {}
    blur_px = blur_px or {}
    w, h = camera.image_size_px
    if image.ndim != 2 or image.shape != (h, w):
        return {name: ViewMeasurement("wrong_size") for name in OBJECTS}
    guesses: dict[str, ViewOutline | None] = {}
    statuses: dict[str, str] = {}
    detected = {name: priors.get(name) is None for name in OBJECTS}
    if any(detected.values()):
        status = image_status(image, camera, params)
        if status != "ok":
            return {name: ViewMeasurement(status) for name in OBJECTS}
        if found is None:
            found = detect_view(image, camera, {k: diameters_um.get(k) for k in OBJECTS}, params.detect)
    for name in OBJECTS:
        prior = priors.get(name)
        if prior is None:
            guesses[name] = found.get(name)
            statuses[name] = "ok" if guesses[name] is not None else "not_found"
            continue
        outline = view_outline(camera, prior.end_center_um, prior.axis, prior.diameter_um)
        if outline is None:
            guesses[name], statuses[name] = None, "not_found"
        elif not _in_image(outline, camera.image_size_px, 4.0 * outline.half_width_px):
            guesses[name], statuses[name] = outline, "out_of_view"
        else:
            guesses[name], statuses[name] = outline, "ok"
    noise = level_noise(image)
    out = {}
    for name in OBJECTS:
        guess = guesses[name]
        others = [g for k, g in guesses.items() if k != name and g is not None]
        if statuses[name] != "ok":
            out[name] = ViewMeasurement(statuses[name], guess, others=others)
            continue
        window = window_for_blur(blur_px.get(name, params.blur_px))
        if detected[name]:
            m = _detected(image, guess, others, params, window, noise)
        else:
            m = _measure_one(image, guess, others, params, window, params.measure.search_px, False, noise)
            if m.status == "no_edges":  # lost near the prediction: re-acquire by a first detection
                if found is None:
                    found = detect_view(image, camera, {k: diameters_um.get(k) for k in OBJECTS}, params.detect)
                if found.get(name) is not None:
                    retry = _detected(image, found[name], others, params, window, noise)
                    m = retry if retry.limbs is not None else m
        out[name] = m
    if all(m.limbs is None for m in out.values()):  # nothing found near the predictions: maybe the image is blank
        status = image_status(image, camera, params)
        if status != "ok":
            return {name: ViewMeasurement(status) for name in OBJECTS}
    return out


def detect_views(images: Mapping, calibration, *, diameters_um: Mapping[str, float | None] | None = None,
                 params: ExtractParams = ExtractParams()) -> dict[str, dict[str, ViewOutline | None]]:
    """The first detection of a and b over both views (:func:`pipeline.extract.pair_views`).

    Parameters
    ----------
    images : mapping
        Camera name ("i", "j") -> image (ndarray (H, W)) or None; an image
        that is not the calibration's size gives no finds (a blank one finds
        nothing, and :func:`measure_view` gives its status).
    calibration : calibration.Calibration
    diameters_um : mapping, optional
        Known diameters.
    params : ExtractParams

    Returns
    -------
    dict
        Camera name -> ``{"a": ViewOutline or None, "b": ...}``, for :func:`measure_view`'s ``found``
        (empty for an image of the wrong size).
    """
    known = {k: (diameters_um or {}).get(k) for k in OBJECTS}
    finds = {}
    for cam, image in images.items():
        camera = calibration.cameras[cam]
        usable = image is not None and image.shape == tuple(camera.image_size_px)[::-1]
        finds[cam] = find_view(image, camera, known, params.detect) if usable else None
    return pair_views(calibration, finds, known, params.detect)


def _measure_one(image, guess: ViewOutline, others: list, params: ExtractParams, window: int, radius: float, detected: bool,
                 noise) -> ViewMeasurement:
    """One object's limbs near ``guess``, with the status of a failure (blocked, out of view, no edges)."""
    limbs, records = measure_limbs(image, guess, others, params.measure, window=window, radius=radius, noise=noise)
    if limbs is not None:
        return ViewMeasurement("ok", guess, limbs, detected, others, noise)
    planned = sum(r.planned for r in records) or 1
    if sum(r.blocked for r in records) >= 0.5 * planned:
        why = "blocked"
    elif sum(r.outside for r in records) >= 0.5 * planned:
        why = "out_of_view"
    else:
        why = "no_edges"
    return ViewMeasurement(why, guess, None, detected, others, noise)


def _detected(image, guess: ViewOutline, others: list, params: ExtractParams, window: int, noise) -> ViewMeasurement:
    """An object's limbs near a first detection's coarse outline: searched wide, then again as when tracking.

    The wide search (``detect_search_px``, the window of the assumed blur)
    finds the limbs; the second search, within ``search_px`` of them and with
    the window of the blur they show, measures them as a tracked frame would:
    a window wider than the edges need would reach further into the part (to a
    specular stripe) and into the background (to dust).
    """
    m = _measure_one(image, guess, others, params, window, params.detect_search_px, True, noise)
    if m.limbs is None or not math.isfinite(m.limbs.blur_px):
        return m
    lb = m.limbs
    end = lb.point_px + float((guess.end_px - lb.point_px) @ lb.t) * lb.t  # the detection's tip, on the measured axis
    refined = _measure_one(image, flat_outline(end, lb.t, lb.half_width_px), others, params, window_for_blur(lb.blur_px),
                           params.measure.search_px, True, noise)
    return refined if refined.limbs is not None else m


def _edge(limb: Limb, limbs: Limbs, start_offset: float | None) -> Edge:
    """The fitted limb as a segment from the end disk (at ``start_offset`` along the axis, or its first point) into the body."""
    f = limb.fit
    ends = [scan_to_image(y, float(f.at(y)), limbs.rows) for y in (f.y_min, f.y_max)]
    lam = [float((p - limbs.point_px) @ limbs.t) for p in ends]
    near, far = (ends[0], ends[1]) if lam[0] < lam[1] else (ends[1], ends[0])
    if start_offset is not None:
        d = limb.direction_px
        near = limb.point_px + (start_offset - float((limb.point_px - limbs.point_px) @ limbs.t)) / float(d @ limbs.t) * d
    return Edge(tuple(near), tuple(far), limb.rms_px)


def finish_view(
    image,
    camera,
    measured: Mapping[str, ViewMeasurement],
    caps_px: Mapping[str, np.ndarray | None],
    *,
    params: ExtractParams = ExtractParams(),
    blur_px: Mapping[str, float] | None = None,
) -> dict[str, ObjectFeatures]:
    """The end points and final features of a and b in one view.

    Parameters
    ----------
    image : ndarray (H, W)
    camera : calibration.Camera
    measured : mapping
        :func:`measure_view`'s result.
    caps_px : mapping
        Object name -> its end ellipse ``M`` in this view (from the 3-D axis and
        diameter, :func:`pipeline.extract.cap_matrix`), or None for a flat
        cap (tilt unknown).
    params : ExtractParams
    blur_px : mapping, optional
    """
    blur_px = blur_px or {}
    out = {}
    for name in OBJECTS:
        m = measured[name]
        if m.limbs is None:
            out[name] = ObjectFeatures(m.status, (), None, None, None)
            continue
        limbs = m.limbs
        cap_px = caps_px.get(name)
        if cap_px is None:
            cap_px = m.guess.cap_px
        scaled = np.asarray(cap_px) * (limbs.half_width_px**2 / float(limbs.n @ cap_px @ limbs.n))
        offset = float((m.guess.end_px - limbs.point_px) @ limbs.t)
        if m.detected:  # the detection's end is the silhouette's tip: the end point lies the cap's depth further in
            offset += math.sqrt(max(float(limbs.t @ scaled @ limbs.t), 0.0))
        radius = params.detect_search_px if m.detected else params.measure.search_px
        window = window_for_blur(blur_px.get(name, limbs.blur_px))
        cap = measure_cap(image, limbs, cap_px, offset, m.others, params.measure, window=window, radius=radius, noise=m.noise)
        if cap.end_px is None and cap.blocked == 0 and cap.outside == 0:
            # the end is not where it was predicted (the part moved unexpectedly): search wider along the axis
            wide = min(3.0 * params.detect_search_px, limbs.half_width_px)
            cap = measure_cap(image, limbs, cap_px, offset, m.others, params.measure, window=window, radius=wide, noise=m.noise)
        out[name] = _features(limbs, cap)
    return out


def _features(limbs: Limbs, cap: Cap) -> ObjectFeatures:
    fitted = limbs.fitted
    blocked = limbs.blocked_fraction > 0 or cap.blocked > 0
    outside_end = cap.outside > 0
    if cap.end_px is None:
        if cap.blocked >= 0.5 * max(cap.planned, 1):
            status = "partly_blocked"
        elif cap.outside >= 0.5 * max(cap.planned, 1) or cap.planned == 0:
            status = "partly_out_of_view"
        else:
            status = "end_not_found"
    elif len(fitted) == 1:
        missing = [r for r in limbs.limbs if r.fit is None][0]
        if missing.blocked >= 0.5 * max(missing.planned, 1):
            status = "partly_blocked"
        elif missing.outside >= 0.5 * max(missing.planned, 1):
            status = "partly_out_of_view"
        else:
            status = "one_limb"
    elif blocked:
        status = "partly_blocked"
    elif outside_end:
        status = "partly_out_of_view"
    else:
        status = "ok"
    start = cap.offset_px if cap.end_px is not None else None
    edges = tuple(_edge(limb, limbs, start) for limb in fitted)
    two = len(fitted) == 2
    return ObjectFeatures(
        status=status,
        edges=edges,
        phi_rad=limbs.phi_rad,
        end_point_px=None if cap.end_px is None else cap.end_px,
        diameter_px=2.0 * limbs.half_width_px if two else None,
        end_cov_px=None if cap.cov_px is None else cap.cov_px.ravel(),
        phi_std_rad=limbs.phi_std_rad,
        diameter_std_px=2.0 * limbs.half_width_std_px if two else None,
        axis_point_px=limbs.point_px,
        axis_offset_std_px=limbs.lateral_std_px,
        cap_points=cap.count if cap.end_px is not None else 0,
    )


def extract_view(
    image,
    camera,
    priors: Mapping[str, Cylinder | None] | None = None,
    *,
    diameters_um: Mapping[str, float | None] | None = None,
    params: ExtractParams = ExtractParams(),
) -> dict[str, ObjectFeatures]:
    """Features of a and b in one view (the pure per-view extraction).

    With a prior, an object is searched near its predicted outline and its
    end point is placed with the prior's tilt; without one, it is found by
    a first detection and its end cap is taken as flat (the tilt needs the
    other view: the extract stage supplies it).

    Parameters
    ----------
    image : ndarray (H, W), uint8 or uint16
    camera : calibration.Camera
    priors : mapping, optional
        Object name -> predicted pose (a :class:`pipeline.collision.Cylinder`) or None.
    diameters_um : mapping, optional
        Known diameters (first detection).
    params : ExtractParams

    Returns
    -------
    dict
        ``{"a": ObjectFeatures, "b": ObjectFeatures}``.
    """
    priors = priors or {}
    measured = measure_view(image, camera, priors, diameters_um=diameters_um, params=params)
    caps = {name: (cap_matrix(camera, p.axis, p.diameter_um) if (p := priors.get(name)) is not None else None) for name in OBJECTS}
    return finish_view(image, camera, measured, caps, params=params)


def unavailable_features(status: str) -> dict[str, ObjectFeatures]:
    """Both objects' features for a view whose image cannot be used (``missing_frame``, ``corrupt_frame``, ...)."""
    if status not in STATUSES:
        raise ValueError(f"status: expected one of {', '.join(STATUSES)}, got {status!r}")
    return {name: ObjectFeatures(status, (), None, None, None) for name in OBJECTS}
