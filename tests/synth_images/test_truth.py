"""Ground truth of visibility: what is hidden, by whom, and what leaves the view."""

import numpy as np
import pytest

from synth_images import Dust, Gripper, Illumination, Optics, Part, Platform, Scene, Sensor, Specular, render_pair
from synth_images._geometry import line_inside_interval, outline

from .scenes import FAR, coverage, exact_scene, ideal_calibration


def _inside(o, p):
    iv = line_inside_interval(o, p, [1.0, 0.0])
    return iv is not None and iv[0] < 0 < iv[1]


def test_hidden_limb_segments_are_inside_the_other_silhouette():
    a = Part([-30.0, 0.0, -20.0], [0.05, 0.02, -1.0], 300.0, 250.0)
    b = Part([40.0, 900.0, -150.0], [0.1, -0.05, 1.0], 250.0, 250.0)
    pair = render_pair(exact_scene(a, b), 0)
    ob = outline(ideal_calibration().i, b)
    va = pair.views["i"]["a"]
    assert va.blocked_by == ("b",) and pair.views["i"]["b"].blocked_by == ("a",)
    assert 0 < va.visible_fraction < 1
    assert pair.views["j"]["a"].blocked_by == ()  # camera j sees them apart
    cov = coverage(pair.image_i)
    dark_checked = 0
    for limb in va.limbs:
        for s in np.linspace(2, limb.length_px - 2, 200):
            p = limb.point_px + s * limb.direction_px
            if not (3 <= p[0] < 236 and 3 <= p[1] < 196):
                continue
            visible = any(lo < s < hi for lo, hi in limb.visible_px)
            assert visible != _inside(ob, p)
            # in the image a hidden edge leaves no trace: the pixel beyond it is dark when it lies in b
            q = np.round(p + 2.5 * limb.normal_px)
            if not visible and all(_inside(ob, q + [dx, dy]) for dx in (-0.5, 0.5) for dy in (-0.5, 0.5)):
                assert cov[int(q[1]), int(q[0])] > 1 - 1e-4
                dark_checked += 1
    assert dark_checked > 10


def test_out_of_view_and_end_flags():
    a = Part([0.0, 0.0, -60.0], [0.0, 0.0, -1.0], 300.0, 2000.0)
    v = render_pair(exact_scene(a), 0).views
    assert v["i"]["a"].in_view and v["i"]["a"].end_in_view and v["i"]["a"].visible_fraction == 1.0
    assert not v["i"]["b"].in_view and not v["i"]["b"].end_in_view  # FAR is 50 mm up
    # b's end hidden inside a's silhouette in camera i (b behind a), its body sticking out above
    b = Part([0.0, 2000.0, -100.0], [0.0, 0.0, 1.0], 200.0, 2000.0)
    v = render_pair(exact_scene(a, b), 0).views
    assert v["i"]["b"].end_blocked_by == ("a",) and v["j"]["b"].end_blocked_by == ()


def test_gripper_and_platform_hide_parts_and_render_dark():
    cal = ideal_calibration()
    a = Part([0.0, 0.0, -100.0], [0.0, 0.0, -1.0], 300.0, 150.0)  # stands on the platform inside the view
    b = Part([0.0, 0.0, 80.0], [0.0, 0.0, 1.0], 300.0, 3000.0)
    scene = Scene(
        cal, a, b, Optics(sigma0_px=0.0, defocus_px_per_um=0.0, vignetting=1.0),
        Sensor(bit_depth=16, full_well_e=np.inf, read_noise_e=0.0, black_level=0.0),
        Gripper(grip_um=150.0, finger_diameter_um=200.0, closing_azimuth_deg=45.0), Platform(),
    )
    pair = render_pair(scene, 0)
    assert pair.views["i"]["a"].blocked_by == ()  # a ends where the platform begins: nothing of it is hidden
    # the fingers close at 45 degrees: both cameras see them overlap b's limbs
    assert pair.views["i"]["b"].blocked_by == ("gripper_1", "gripper_2") == pair.views["j"]["b"].blocked_by
    cov = coverage(pair.image_i)
    assert cov[-3:, :].min() > 0.999  # the platform fills the bottom rows
    row = cal.i.origin_px[1] - 300.0 / 3.45  # z = 300 um, above the fingers' tips at z = 230 um
    finger_u = cal.i.origin_px[0] + 250.0 * np.sqrt(0.5) / 3.45 + 100.0 * np.sqrt(0.5) / 3.45  # beside b, on a finger
    assert cov[int(row), int(finger_u)] > 0.999
    assert cov[int(cal.i.origin_px[1] - 200.0 / 3.45), int(finger_u)] < 1e-4  # z = 200 um: below the tips, bright


def test_dust_is_static_and_semi_transparent():
    optics = Optics(sigma0_px=0.0, defocus_px_per_um=0.0, vignetting=1.0, dust=Dust(count=20, radius_px=(3, 6), opacity=(0.3, 0.5), seed=1))
    a = Part([0.0, 0.0, -60000.0], [0.0, 0.0, -1.0], 100.0, 100.0)
    scene = Scene(ideal_calibration(), a, FAR, optics, Sensor(bit_depth=16, full_well_e=np.inf, read_noise_e=0.0, black_level=0.0))
    c1 = coverage(render_pair(scene, 1).image_i)
    c2 = coverage(render_pair(scene, 2).image_i)
    assert np.array_equal(c1, c2)  # fixed on the sensor, frame after frame
    # opacities 0.3..0.5: never black; where two specks overlap their transmissions multiply (<= 0.75)
    assert 0.3 < c1.max() <= 0.75 + 1e-4
    assert (c1 > 0.05).sum() > 20 * np.pi * 9 * 0.5  # 20 specks of radius >= 3 px


@pytest.mark.parametrize(
    "make, key",
    [
        (lambda: Part([0, 0], [0, 0, 1], 1.0, 1.0), "end_center_um"),
        (lambda: Part([0, 0, 0], [0, 0, 0], 1.0, 1.0), "axis"),
        (lambda: Part([0, 0, 0], [0, 0, 1], -1.0, 1.0), "diameter_um"),
        (lambda: Optics(background=1.5), "background"),
        (lambda: Optics(vignetting=0.0), "vignetting"),
        (lambda: Sensor(bit_depth=10), "bit_depth"),
        (lambda: Sensor(exposure_s=-1.0), "exposure_s"),
        (lambda: Specular(offset=0.99), "offset"),
        (lambda: Illumination(gradient=(0.5, 0.6)), "gradient"),
        (lambda: Illumination(flicker_hz=-1.0), "flicker_hz"),
        (lambda: Scene(ideal_calibration(), FAR, FAR, lamp=(1.0, 0.0)), "lamp"),
        (lambda: Scene(ideal_calibration(), FAR, FAR, b_exposure=("b",)), "b_exposure"),
        (lambda: Sensor(full_well_e=0.0), "full_well_e"),
        (lambda: Dust(opacity=(0.5, 0.2)), "opacity"),
        (lambda: Gripper(grip_um=-1.0), "grip_um"),
        (lambda: Scene(ideal_calibration(), FAR, "b"), "b"),
    ],
)
def test_bad_scene_fields_name_the_field(make, key):
    with pytest.raises(ValueError, match=key):
        make()
