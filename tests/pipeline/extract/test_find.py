"""First detection over both views: touching parts whose silhouettes merge into one dark band in one view."""

import dataclasses

import numpy as np

from pipeline.extract import DetectParams, detect_view, find_view, pair_views
from pipeline.reconstruct import reconstruct_object

from .scenes import DIAMETER_UM, RIG, render, scene, tilted
from .test_extract import END_TOL, PHI_TOL, assert_matches_truth
from .test_hard_frames import run

KNOWN = {"a": DIAMETER_UM, "b": DIAMETER_UM}
POSITION_TOL_UM = 1.5  # as test_hard_frames: what a frame with mutual blocking may be off without being marked
AXIS_TOL = 5e-4  # rad of the 3-D axis: 2.5x the per-view angle tolerance (the axis is two views' angles)
PLACE_TOL_PX = 8.0  # a first detection's coarse outline: the reduced frame's 4 px pixels, 2 px of polygon fit


def lined_up(y_um=0.0):
    """hard-contact-dropout's start: b 25 degrees tilted in x-z, 23 um deep in a; in camera j (which sees y, z) one bar."""
    return scene(a_end=(0.0, 0.0, 0.0), b_end=(-1150.0, y_um, -300.0), b_axis=tilted(25.0, 0.0, up=True))


def test_touching_parts_lined_up_in_one_view_are_found_from_the_other_and_tracked_apart():
    # b leaves a sideways in y from rest, 5 um/frame² up to 60 um/frame (3 mm/s, the stage's top speed), until its end shows in j;
    # measured as the loop measures (extract predicting from the track's filtered poses)
    scenes = [lined_up(y) for y in np.cumsum(np.minimum(5.0 * np.maximum(np.arange(18) - 1, 0), 60.0))]
    for k, (s, pair, features) in enumerate(run(scenes)):
        if k == 0:  # the problem: camera j's own detection finds neither part in the one dark bar
            assert detect_view(pair.image_j, RIG.cameras["j"], KNOWN, DetectParams()) == {"a": None, "b": None}
        fi, fj = features["i"], features["j"]
        for name in ("a", "b"):
            part, other = getattr(s, name), "b" if name == "a" else "a"
            truth_j = pair.views["j"][name]
            f = fj.objects[name]
            if other in truth_j.end_blocked_by:  # the end (partly) hides in the other part's silhouette in camera j
                assert f.status == "partly_blocked", (k, name, f.status)
                assert abs(f.phi_rad - truth_j.phi_rad) < PHI_TOL
                if k == 0:
                    assert f.end_point_px is None  # the first frame's ends are deep inside the bar
                if f.end_point_px is not None:  # measured from the cap's visible part
                    assert np.linalg.norm(np.asarray(f.end_point_px) - truth_j.end_point_px) < 2 * END_TOL
            elif not truth_j.blocked_by:
                assert_matches_truth(fj, pair, "j", name)
            pose = reconstruct_object(RIG, fi.objects[name], f, diameter_um=DIAMETER_UM)
            assert pose.status in ("ok", "partly_blocked"), (k, name, pose.status)
            assert np.linalg.norm(np.asarray(pose.end_center_um) - part.end_center_um) < POSITION_TOL_UM, (k, name)
            assert np.linalg.norm(np.asarray(pose.axis) - part.axis) < AXIS_TOL
            if f.end_point_px is None:  # the end centre along camera j's unseen line comes from camera i: its covariance says so
                sd = np.sqrt(np.diag(np.reshape(pose.cov, (6, 6))[:3, :3]))
                assert np.all(np.abs(np.asarray(pose.end_center_um) - part.end_center_um) < 6 * sd + 0.05), (k, name)  # 0.05 um: the renderer's cap


def test_pair_views_places_each_part_where_its_end_projects_and_checks_the_band():
    pair = render(lined_up(), seed=0)
    finds = {cam: find_view(img, RIG.cameras[cam], KNOWN, DetectParams()) for cam, img in (("i", pair.image_i), ("j", pair.image_j))}
    assert finds["i"].outlines["a"] is not None and finds["i"].outlines["b"] is not None
    placed = pair_views(RIG, finds, KNOWN, DetectParams())
    for name in ("a", "b"):
        truth = pair.views["j"][name]
        outline = placed["j"][name]
        # a detection's outline: its tip the cap's depth (of the true end ellipse) before the end centre
        depth = np.sqrt(float(outline.t @ truth.end_ellipse_px @ outline.t))
        assert np.linalg.norm(outline.end_px + depth * outline.t - truth.end_point_px) < PLACE_TOL_PX, name
        assert abs(2 * outline.half_width_px - truth.diameter_px) < PLACE_TOL_PX
    # a band too wide for the part, or one whose edges stop short of the end, is no place for it
    wide = dataclasses.replace(finds["j"], bands=tuple(dataclasses.replace(b, half_width_px=1.3 * b.half_width_px) for b in finds["j"].bands))
    assert pair_views(RIG, {"i": finds["i"], "j": wide}, KNOWN, DetectParams())["j"] == {"a": None, "b": None}
    short = dataclasses.replace(finds["j"], bands=tuple(dataclasses.replace(b, lam0_px=b.lam1_px - 10.0) for b in finds["j"].bands))
    assert pair_views(RIG, {"i": finds["i"], "j": short}, KNOWN, DetectParams())["j"] == {"a": None, "b": None}
    # a view without finds (no usable image) places nothing
    assert pair_views(RIG, {"i": finds["i"], "j": None}, KNOWN, DetectParams())["j"] == {}
