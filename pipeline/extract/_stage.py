"""The extract stage: both cameras' images -> both cameras' features, each object predicted by the track.

Per step (:class:`ExtractStage`):

1. **Prediction.**  Each object's pose at the step's time is the previous
   step's filtered pose (``/pose/filtered``, the track's) moved on by its
   velocity and axis rate.  Without one (the first frame, a part the track
   does not hold, or has ``lost``) the object is found by a first detection
   over both full frames (:func:`pipeline.extract.detect_views`: an object
   found in one view is placed in the other, where touching parts may line
   up into one dark band).
2. **Limbs** in both views near the predicted (or detected) outlines
   (:func:`pipeline.extract.measure_view`); another object's predicted
   silhouette is avoided, which assigns edges when the two overlap in a view.
   A part lost near its prediction is re-acquired by a first detection at
   once; an end cap not found near its predicted place is searched for
   again, three times the first detection's radius along the axis either way.
   The area window follows the edge blur measured before: the previous
   step's features carry it (``blur_px``).
3. **Tilt.**  The object's 3-D axis from both views' image axes of this frame
   (:func:`pipeline.reconstruct.axis_from_angles`) and its diameter from the
   limbs' distances give each view's end ellipse; when a view has no axis the
   prediction's axis (or, lacking one, a flat cap) is used.
4. **End points** from the caps with those ellipses
   (:func:`pipeline.extract.finish_view`).

Everything the stage takes from before comes from the previous step's
messages (:data:`pipeline.loop.STAGES` declares them), so a re-run from a
log reproduces each frame whose images the log holds.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np

from calibration import reconstruct_direction
from pipeline._params import from_section
from pipeline.collision import Cylinder
from pipeline.extract._geometry import cap_matrix
from pipeline.extract._view import ExtractParams, ViewMeasurement, detect_views, finish_view, measure_view, unavailable_features
from pipeline.log._images import pixels_of
from pipeline.messages import OBJECTS, FeaturesMessage, ObjectPose
from pipeline.reconstruct import calibration_param, diameter_from_views

__all__ = ["ExtractStageParams", "ExtractStage", "predicted_pose"]

_CAMERAS = ("i", "j")


@dataclass(frozen=True)
class ExtractStageParams(ExtractParams):
    """The extract stage's parameters: :class:`ExtractParams` plus the rig's calibration and the parts' diameters.

    Attributes
    ----------
    calibration : dict
        calibration.json's content (carried by the run configuration); read on
        the first step.  Without one (``{}``, the default) the stage writes
        nothing: a run that only logs images (or a geometry-only servo run)
        does not extract.
    diameter_a_um, diameter_b_um : float
        Known diameters (``meta.json``), 0 when unknown: they check the first
        detection's widths and stand in when no view measures one.
    """

    calibration: dict = field(default_factory=dict)
    diameter_a_um: float = 0.0
    diameter_b_um: float = 0.0


def predicted_pose(pose: ObjectPose | None, dt_s: float, known_diameter_um: float | None) -> Cylinder | None:
    """A filtered pose moved on by ``dt_s``: end centre ``c + v dt``, axis ``(d + r dt) / |d + r dt|`` (``r`` its rate).

    None (detect the object afresh) without a pose, without values, without
    any diameter, or when the track has ``lost`` the object.  A pose without
    rates (not the filter's) stays where it is.
    """
    if pose is None or pose.end_center_um is None or pose.axis is None or pose.status == "lost":
        return None
    diameter = pose.diameter_um or known_diameter_um
    if not diameter:
        return None
    center = np.asarray(pose.end_center_um, float)
    axis = np.asarray(pose.axis, float)
    if pose.velocity_um_s is not None:
        center = center + dt_s * np.asarray(pose.velocity_um_s, float)
    if pose.axis_rate_per_s is not None:
        axis = axis + dt_s * np.asarray(pose.axis_rate_per_s, float)
    return Cylinder(center, axis / np.linalg.norm(axis), diameter)


class ExtractStage:
    """The extract stage: ``/cam_i/image``, ``/cam_j/image`` -> ``/cam_i/features``, ``/cam_j/features``.

    Reads the previous step's ``/pose/filtered`` (the prediction) and
    features (the blur measured before).  Parameters: the fields of
    :class:`ExtractStageParams` (its sub-tables ``measure`` and ``detect`` as dicts).
    """

    def __init__(self, **params):
        config = from_section(ExtractStageParams, params)
        self._doc = config.calibration
        self._calibration = None
        self._known = {"a": config.diameter_a_um or None, "b": config.diameter_b_um or None}
        self.params = ExtractParams(**{f.name: getattr(config, f.name) for f in dataclasses.fields(ExtractParams)})

    @property
    def calibration(self):
        if self._calibration is None:
            self._calibration = calibration_param(self._doc, "extract")
        return self._calibration

    def _priors(self, step) -> dict[str, Cylinder | None]:
        """Each object's predicted pose at the step's time, from the previous step's ``/pose/filtered``."""
        poses = (step.previous or {}).get("/pose/filtered")
        if poses is None:
            return dict.fromkeys(OBJECTS)
        dt_s = (step.t_ns - poses.t_ns) * 1e-9
        return {name: predicted_pose(poses.objects[name], dt_s, self._known[name]) for name in OBJECTS}

    @staticmethod
    def _blur_before(step) -> dict[str, dict[str, float]]:
        """Camera -> object -> the edge blur carried by the previous step's features (px)."""
        out: dict[str, dict[str, float]] = {}
        for cam in _CAMERAS:
            features = (step.previous or {}).get(f"/cam_{cam}/features")
            objects = features.objects if features is not None else {}
            out[cam] = {name: f.blur_px for name, f in objects.items() if f.blur_px is not None}
        return out

    def __call__(self, step) -> tuple[FeaturesMessage, FeaturesMessage] | None:
        if not self._doc:
            return None
        cal = self.calibration
        priors = self._priors(step)
        blur_before = self._blur_before(step)
        blur = {cam: dict(blur_before[cam]) for cam in _CAMERAS}
        images = {cam: pixels_of(step.messages.get(f"/cam_{cam}/image")) for cam in _CAMERAS}
        found = detect_views(images, cal, diameters_um=self._known, params=self.params) if None in priors.values() else {}
        measured: dict[str, dict[str, ViewMeasurement] | None] = dict.fromkeys(_CAMERAS)
        for cam, image in images.items():
            if image is not None:
                measured[cam] = measure_view(image, cal.cameras[cam], priors, diameters_um=self._known, params=self.params,
                                             blur_px=blur_before[cam], found=found.get(cam))
        caps: dict[str, dict] = {cam: {} for cam in _CAMERAS}
        for name in OBJECTS:
            limbs = {cam: measured[cam][name].limbs for cam in _CAMERAS if measured[cam] is not None}
            for cam, limb in limbs.items():
                if limb is not None and math.isfinite(limb.blur_px):
                    blur[cam][name] = limb.blur_px
            axis = diameter = None
            if all(limbs.get(cam) is not None for cam in _CAMERAS):
                try:
                    axis = reconstruct_direction(cal, limbs["i"].t, limbs["j"].t)
                except ValueError:
                    axis = None
                if axis is not None:
                    views = {cam: (lb.phi_rad, 2.0 * lb.half_width_px, None if lb.half_width_std_px is None else 2.0 * lb.half_width_std_px)
                             for cam, lb in limbs.items()}
                    est = diameter_from_views(cal, axis, views)
                    diameter = est[0] if est is not None else None
            prior = priors[name]
            if axis is None and prior is not None:
                axis = prior.axis
            if diameter is None:
                diameter = prior.diameter_um if prior is not None else self._known[name]
            if axis is not None and diameter:
                for cam in _CAMERAS:
                    caps[cam][name] = cap_matrix(cal.cameras[cam], axis, diameter)
        messages = []
        for cam in _CAMERAS:
            if measured[cam] is None:
                features = unavailable_features("missing_frame")
            else:
                features = finish_view(images[cam], cal.cameras[cam], measured[cam], caps[cam], params=self.params,
                                       blur_px=blur[cam])
            # the blur goes on with the features, for the next step's area window
            carried = {name: dataclasses.replace(f, blur_px=blur[cam].get(name)) for name, f in features.items()}
            messages.append(FeaturesMessage(step.t_ns, step.frame, carried))
        return tuple(messages)
