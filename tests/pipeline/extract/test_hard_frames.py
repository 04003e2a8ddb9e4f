"""Hard frames: mutual blocking, a part leaving the view, strong defocus, wrong-sized and blank images."""

import numpy as np

from pipeline.extract import STATUSES
from pipeline.loop import run as run_loop
from pipeline.reconstruct import reconstruct_object

from .scenes import RIG, render, scene, tilted
from .test_extract import END_TOL, PHI_TOL, assert_matches_truth, extract_stage, step_of, vision_stages

POSITION_TOL_UM = 1.5  # 3x the raw target: what a frame with mutual blocking may be off without being marked


def run(scenes):
    """``[(scene, pair, {camera: features})]`` of a sequence through the vision stages, as the loop runs them."""
    pairs, out = [], []

    def steps():
        for k, s in enumerate(scenes):
            pairs.append(render(s, seed=k))
            yield step_of(pairs[-1], k)

    def sink(step):
        out.append((scenes[step.frame], pairs[step.frame], {cam: step.messages[f"/cam_{cam}/features"] for cam in ("i", "j")}))

    run_loop(steps(), vision_stages(), sink)
    return out


def test_mutual_blocking_is_measured_from_what_is_visible_and_marked():
    # b 1500 um behind a for camera i, its end 900 um below a's, sliding across a: they overlap in camera i only
    scenes = [scene(b_end=(x, 1500.0, -1500.0), b_axis=tilted(2.0, 60.0, up=True), a_axis=tilted(3.0, 200.0, up=False))
              for x in np.arange(-1600.0, -100.0, 100.0)]
    overlapping = 0
    for s, pair, features in run(scenes):
        for name in ("a", "b"):
            other = "b" if name == "a" else "a"
            truth_i = pair.views["i"][name]
            blocked = other in truth_i.blocked_by or other in truth_i.end_blocked_by
            f = features["i"].objects[name]
            if not blocked:
                assert_matches_truth(features["i"], pair, "i", name)
                continue
            overlapping += 1
            assert f.status == "partly_blocked"  # marked, measured from the visible limbs and cap
            assert abs(f.phi_rad - truth_i.phi_rad) < PHI_TOL
            if f.end_point_px is not None:
                assert np.linalg.norm(np.asarray(f.end_point_px) - truth_i.end_point_px) < 2 * END_TOL
            assert_matches_truth(features["j"], pair, "j", name)  # camera j sees them apart
            pose = reconstruct_object(RIG, features["i"].objects[name], features["j"].objects[name])
            part = getattr(s, name)
            assert pose.status == "partly_blocked"
            assert np.linalg.norm(np.asarray(pose.end_center_um) - part.end_center_um) < POSITION_TOL_UM
    assert overlapping >= 10  # the sequence does reach the overlap


def test_a_part_leaving_the_view_gets_a_status_and_is_never_silently_wrong():
    # b moves out of camera i's view to the right (its end's u grows by 1/3.45 px per um of x)
    scenes = [scene(b_end=(x, 0.0, 400.0)) for x in (3300.0, 3600.0, 3900.0, 4200.0, 4500.0, 4800.0, 5100.0)]
    seen = []
    for _, pair, features in run(scenes):
        assert_matches_truth(features["i"], pair, "i", "a")  # a is unaffected
        assert_matches_truth(features["j"], pair, "j", "b")  # camera j still sees b
        f, truth = features["i"].objects["b"], pair.views["i"]["b"]
        seen.append(f.status)
        if f.status == "ok":
            assert np.linalg.norm(np.asarray(f.end_point_px) - truth.end_point_px) < END_TOL
        if f.end_point_px is not None:
            assert truth.end_in_view and np.linalg.norm(np.asarray(f.end_point_px) - truth.end_point_px) < END_TOL
    assert seen[0] == "ok" and seen[-1] == "out_of_view"
    assert {"partly_out_of_view", "one_limb"} & set(seen)  # on the way out, one limb leaves first


def test_strong_defocus_and_noise_still_measure():
    s = scene(b_end=(200.0, 0.0, 500.0), b_axis=tilted(10.0, 30.0, up=True), blur_px=4.0, noise_dn=3.0)
    (_, pair, features), = run([s])
    for cam in ("i", "j"):
        for name in ("a", "b"):
            assert_matches_truth(features[cam], pair, cam, name, end_tol=3 * END_TOL)  # 4 px of blur: wider windows, more scatter


def test_wrong_size_and_blank_images_get_their_status():
    good = render(scene(), seed=0)
    cases = {
        "wrong_size": good.image_i[:-8, :],
        "all_white": np.full_like(good.image_i, 251),
        "all_black": np.full_like(good.image_i, 4),
    }
    ext = extract_stage()
    ext(step_of(good, 0))  # tracking both parts
    for k, (status, image) in enumerate(cases.items(), start=1):
        step = step_of(good, k)
        step = step.with_message("/cam_i/image", image)
        fi, fj = ext(step)
        assert {f.status for f in fi.objects.values()} == {status}
        assert all(f.phi_rad is None and f.end_point_px is None for f in fi.objects.values())
        assert {f.status for f in fj.objects.values()} == {"ok"}  # the other camera's frame is unaffected
    assert set(cases) <= set(STATUSES)
