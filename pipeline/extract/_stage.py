"""The extract stage: both cameras' images -> both cameras' features, tracking each object from frame to frame.

Per step (:class:`ExtractStage`):

1. **Prediction.**  Each object's pose is predicted from the stage's own last
   two reconstructions (constant velocity of the end centre and the axis, to
   the step's time, at most two of their intervals ahead).  Without one (the first frames, or after
   ``lost_after_frames`` frames in a row without a pose) the object is found
   by a first detection over both full frames (:func:`pipeline.extract.detect_views`:
   an object found in one view is placed in the other, where touching parts may line up into one dark band).
2. **Limbs** in both views near the predicted (or detected) outlines
   (:func:`pipeline.extract.measure_view`); another object's predicted
   silhouette is avoided, which assigns edges when the two overlap in a view.
   A part lost near its prediction is re-acquired by a first detection at
   once; an end cap not found near its predicted place is searched for
   again, three times the first detection's radius along the axis either way.
3. **Tilt.**  The object's 3-D axis from both views' image axes of this frame
   (:func:`pipeline.reconstruct.axis_from_angles`) and its diameter from the
   limbs' distances give each view's end ellipse; when a view has no axis the
   prediction's axis (or, lacking one, a flat cap) is used.
4. **End points** from the caps with those ellipses
   (:func:`pipeline.extract.finish_view`).
5. The stage reconstructs the poses itself
   (:func:`pipeline.reconstruct.reconstruct_object`, as the reconstruct stage
   will) to predict the next step.

The state flows inside the stage: it needs no output of a later stage, and
the loop stays as it is.
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np

from calibration import reconstruct_direction, reconstruct_point
from pipeline.extract._find import DetectParams
from pipeline.extract._geometry import cap_matrix
from pipeline.extract._measure import MeasureParams
from pipeline.collision import Cylinder
from pipeline.log._images import pixels_of
from pipeline.extract._view import ExtractParams, ViewMeasurement, detect_views, finish_view, measure_view, unavailable_features
from pipeline.messages import OBJECTS, FeaturesMessage
from pipeline.reconstruct import MEASURED, calibration_param, diameter_from_views, reconstruct_object

__all__ = ["ExtractStage"]

_CAMERAS = ("i", "j")
_MAX_RESIDUAL_PX = 1.0  # views disagreeing by more are not used to predict (as the reconstruct stage's default)
_MAX_EXTRAPOLATION = 2.0  # a prediction goes at most two of its intervals past the last pose (speeds change over gaps)


class ExtractStage:
    """The extract stage: ``/cam_i/image``, ``/cam_j/image`` -> ``/cam_i/features``, ``/cam_j/features``.

    Parameters
    ----------
    calibration : dict
        calibration.json's content (carried by the run configuration); read on
        the first step.  Without one (``{}``, the default) the stage writes
        nothing: a run that only logs images (or a geometry-only servo run)
        does not extract.
    diameter_a_um, diameter_b_um : float
        Known diameters (``meta.json``), 0 when unknown: they check the first
        detection's widths and stand in when no view measures one.
    search_px, detect_search_px : float
        Search radius around a predicted outline and around a first detection (px).
    blur_px : float
        Edge blur assumed before one is measured (px).
    lost_after_frames : int
        Frames in a row without a pose after which an object is detected afresh.
    limb_length_diameters, cap_fraction, margin_px : float
        As :class:`pipeline.extract.MeasureParams`.
    """

    def __init__(
        self,
        *,
        calibration: dict,
        diameter_a_um: float,
        diameter_b_um: float,
        search_px: float,
        detect_search_px: float,
        blur_px: float,
        lost_after_frames: int,
        limb_length_diameters: float,
        cap_fraction: float,
        margin_px: float,
    ):
        self._doc = calibration
        self._calibration = None
        self._known = {"a": diameter_a_um or None, "b": diameter_b_um or None}
        measure = MeasureParams(search_px=search_px, limb_length_diameters=limb_length_diameters, cap_fraction=cap_fraction,
                                margin_px=margin_px)  # fmt: skip
        self.params = ExtractParams(measure=measure, detect=DetectParams(), detect_search_px=detect_search_px, blur_px=blur_px)
        self.lost_after_frames = int(lost_after_frames)
        self._history: dict[str, deque] = {name: deque(maxlen=2) for name in OBJECTS}
        self._misses = dict.fromkeys(OBJECTS, 0)
        self._blur: dict[str, dict[str, float]] = {cam: {} for cam in _CAMERAS}  # camera -> object -> last measured blur (px)

    @property
    def calibration(self):
        if self._calibration is None:
            self._calibration = calibration_param(self._doc, "extract")
        return self._calibration

    def prior(self, name: str, t_ns: int) -> Cylinder | None:
        """The predicted pose of object ``name`` at ``t_ns`` (None: detect it)."""
        hist = self._history[name]
        if not hist:
            return None
        t1, c1, d1, diameter = hist[-1]
        t0, c0, d0, _ = hist[0]
        if len(hist) == 1 or t1 <= t0:
            return Cylinder(c1, d1, diameter)
        k = min((t_ns - t1) / (t1 - t0), _MAX_EXTRAPOLATION)
        axis = d1 + k * (d1 - d0)
        return Cylinder(c1 + k * (c1 - c0), axis / np.linalg.norm(axis), diameter)

    def _remember(self, name, t_ns, fi, fj, axis, diameter) -> None:
        """Keep this step's pose of ``name`` for the next prediction (or count a miss).

        ``axis`` and ``diameter`` are this frame's, from both views' limbs (None where not measured).
        """
        cal = self.calibration
        center = None
        if axis is not None and fi.end_point_px is not None and fj.end_point_px is not None:
            rec = reconstruct_point(cal, fi.end_point_px, fj.end_point_px)
            if rec.residual_px <= _MAX_RESIDUAL_PX:
                center = rec.point_um
            diameter = diameter or self._known[name]
        else:
            pose = reconstruct_object(cal, fi, fj, diameter_um=self._known[name])
            if pose.status in MEASURED:
                center, axis, diameter = np.array(pose.end_center_um), np.array(pose.axis), pose.diameter_um
        if center is not None and diameter:
            self._history[name].append((t_ns, center, axis, diameter))
            self._misses[name] = 0
            return
        self._misses[name] += 1
        if self._misses[name] >= self.lost_after_frames:
            self._history[name].clear()

    def __call__(self, step) -> tuple[FeaturesMessage, FeaturesMessage] | None:
        if not self._doc:
            return None
        cal = self.calibration
        priors = {name: self.prior(name, step.t_ns) for name in OBJECTS}
        images = {cam: pixels_of(step.messages.get(f"/cam_{cam}/image")) for cam in _CAMERAS}
        found = detect_views(images, cal, diameters_um=self._known, params=self.params) if None in priors.values() else {}
        measured: dict[str, dict[str, ViewMeasurement] | None] = dict.fromkeys(_CAMERAS)
        for cam, image in images.items():
            if image is not None:
                measured[cam] = measure_view(image, cal.cameras[cam], priors, diameters_um=self._known, params=self.params,
                                             blur_px=self._blur[cam], found=found.get(cam))  # fmt: skip
        caps: dict[str, dict] = {cam: {} for cam in _CAMERAS}
        limbs_3d: dict[str, tuple] = {}  # this frame's (axis, diameter) of each object from both views' limbs
        for name in OBJECTS:
            limbs = {cam: measured[cam][name].limbs for cam in _CAMERAS if measured[cam] is not None}
            for cam, limb in limbs.items():
                if limb is not None and math.isfinite(limb.blur_px):
                    self._blur[cam][name] = limb.blur_px
            axis = diameter = None
            if all(limbs.get(cam) is not None for cam in _CAMERAS):
                try:
                    axis = reconstruct_direction(cal, limbs["i"].t, limbs["j"].t)
                except ValueError:
                    axis = None
                if axis is not None:
                    views = {cam: (lb.phi_rad, 2.0 * lb.half_width_px, None if lb.half_width_std_px is None else 2.0 * lb.half_width_std_px)
                             for cam, lb in limbs.items()}  # fmt: skip
                    est = diameter_from_views(cal, axis, views)
                    diameter = est[0] if est is not None else None
            limbs_3d[name] = (axis, diameter)
            prior = priors[name]
            if axis is None and prior is not None:
                axis = prior.axis
            if diameter is None:
                diameter = prior.diameter_um if prior is not None else self._known[name]
            if axis is not None and diameter:
                for cam in _CAMERAS:
                    caps[cam][name] = cap_matrix(cal.cameras[cam], axis, diameter)
        features = {}
        for cam in _CAMERAS:
            if measured[cam] is None:
                features[cam] = unavailable_features("missing_frame")
                continue
            features[cam] = finish_view(images[cam], cal.cameras[cam], measured[cam], caps[cam], params=self.params,
                                        blur_px=self._blur[cam])  # fmt: skip
        for name in OBJECTS:
            self._remember(name, step.t_ns, features["i"][name], features["j"][name], *limbs_3d[name])
        return tuple(FeaturesMessage(step.t_ns, step.frame, features[cam]) for cam in _CAMERAS)
