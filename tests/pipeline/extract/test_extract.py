"""Render, then extract: the features of both parts in both views against the renderer's exact ground truth."""

import math

import numpy as np
import pytest

from calibration import calibration_to_dict
from pipeline.collision import Cylinder
from pipeline.extract import extract_view
from pipeline.loop import Step, build_stages, effective_config, stage, stage_params
from synth_images import Dust

from .scenes import DIAMETER_UM, RIG, render, scene, tilted

# Tolerances, from the noise (2.5 grey levels against a contrast of ~195: ~0.05 px of scatter per scan line, window of
# up to 7 px) and the fits' sizes (>= 300 scan lines over >= 600 px per limb, ~180 cap points):
PHI_TOL = 2e-4  # rad: the angle's scatter is ~2e-5 rad; 10x
DIAMETER_TOL = 0.05  # px: the width's scatter is ~0.005 px; 10x
END_TOL = 0.1  # px: the end point's scatter is ~0.005 px, the renderer's cap approximation ~0.01 px; 10x


def extract_stage(calibration=RIG):
    spec = stage("extract")
    config = effective_config({"extract": {"calibration": calibration_to_dict(calibration),
                                           "diameter_a_um": DIAMETER_UM, "diameter_b_um": DIAMETER_UM}})
    return spec.factory(**stage_params(config, spec))


def vision_stages(calibration=RIG):
    """The extract stage and the stages it predicts from (reconstruct, track: the previous step's filtered poses)."""
    cal, known = calibration_to_dict(calibration), {"diameter_a_um": DIAMETER_UM, "diameter_b_um": DIAMETER_UM}
    return build_stages(effective_config({"extract": {"calibration": cal, **known}, "reconstruct": {"calibration": cal, **known}}),
                        stop="track")


def step_of(pair, k):
    return Step(k, k * 20_000_000, {"/cam_i/image": pair.image_i, "/cam_j/image": pair.image_j})


def assert_matches_truth(features, pair, cam, name, end_tol=END_TOL):
    f, truth = features.objects[name], pair.views[cam][name]
    assert f.status == "ok", (cam, name, f.status)
    assert abs(f.phi_rad - truth.phi_rad) < PHI_TOL
    assert abs(f.diameter_px - truth.diameter_px) < DIAMETER_TOL
    assert np.linalg.norm(np.asarray(f.end_point_px) - truth.end_point_px) < end_tol
    assert len(f.edges) == 2 and all(e.residual_px < 0.2 for e in f.edges)  # scatter of ~0.05 px per point


@pytest.mark.parametrize("tilt_deg, azimuth_deg", [(0.0, 0.0), (5.0, 120.0), (10.0, 200.0), (15.0, 300.0), (15.0, 45.0)])
def test_first_detection_then_tracking_match_the_truth_at_any_tilt(tilt_deg, azimuth_deg):
    ext = extract_stage()
    for k, dz in enumerate((0.0, -12.0)):  # frame 0 is a first detection, frame 1 tracks b moving by 12 um
        s = scene(a_axis=tilted(tilt_deg, azimuth_deg + 90, up=False), b_end=(100.0, -150.0, 400.0 + dz),
                  b_axis=tilted(tilt_deg, azimuth_deg, up=True), blur_px=1.0 + 0.25 * k, noise_dn=2.5)
        pair = render(s, seed=k)
        fi, fj = ext(step_of(pair, k))
        for cam, features in (("i", fi), ("j", fj)):
            for name in ("a", "b"):
                assert_matches_truth(features, pair, cam, name)


def test_the_tilt_moves_the_end_point_and_a_flat_cap_would_miss_it():
    s = scene(b_axis=tilted(15.0, 90.0, up=True))  # b tilted towards camera i: its cap is half an ellipse in view i
    pair = render(s, seed=3)
    truth = pair.views["i"]["b"]
    depth = math.sqrt(truth.axis_px @ truth.end_ellipse_px @ truth.axis_px)  # how far the silhouette's tip lies from it
    assert depth > 30.0
    prior = {"a": Cylinder(s.a.end_center_um, s.a.axis, DIAMETER_UM), "b": Cylinder(s.b.end_center_um + 5.0, s.b.axis, DIAMETER_UM)}
    tilted_fit = extract_view(pair.image_i, RIG.i, prior)["b"]
    flat_fit = extract_view(pair.image_i, RIG.i, None, diameters_um={"a": DIAMETER_UM, "b": DIAMETER_UM})["b"]
    assert np.linalg.norm(np.asarray(tilted_fit.end_point_px) - truth.end_point_px) < END_TOL
    # a flat cap fitted to the half-ellipse lands near its apex (the silhouette's tip): many pixels off
    assert np.linalg.norm(np.asarray(flat_fit.end_point_px) - truth.end_point_px) > 0.5 * depth


def test_first_detection_with_gripper_platform_dust_defocus_and_noise():
    dust = Dust(count=40, radius_px=(2.0, 10.0), opacity=(0.1, 0.5), sigma_px=2.0, seed=5)
    s = scene(b_end=(-400.0, 300.0, 600.0), b_axis=tilted(4.0, 10.0, up=True), blur_px=2.0, noise_dn=3.0, dust=dust)
    pair = render(s, seed=4)
    fi, fj = extract_stage()(step_of(pair, 0))
    for cam, features in (("i", fi), ("j", fj)):
        for name in ("a", "b"):
            assert_matches_truth(features, pair, cam, name)


def test_extract_view_with_the_true_pose_as_prior_is_the_stage():
    s = scene(b_axis=tilted(8.0, 250.0, up=True))
    pair = render(s, seed=5)
    prior = {name: Cylinder(p.end_center_um, p.axis, p.diameter_um) for name, p in (("a", s.a), ("b", s.b))}
    for cam in ("i", "j"):
        features = extract_view(pair.image(cam), RIG.cameras[cam], prior)
        for name in ("a", "b"):
            f, truth = features[name], pair.views[cam][name]
            assert f.status == "ok"
            assert abs(f.phi_rad - truth.phi_rad) < PHI_TOL
            assert np.linalg.norm(np.asarray(f.end_point_px) - truth.end_point_px) < END_TOL
            # the fits' uncertainties come with the features (thousandths of a px and 1e-5 rad at this noise)
            cov = np.reshape(f.end_cov_px, (2, 2))
            assert f.cap_points > 100 and 0 < f.phi_std_rad < 1e-4 and 0 < np.trace(cov) < 1e-3
