"""Extraction on harsher images: bit depths, specular stripes, noise estimates, and the accuracy targets through ``process``."""

import csv
import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from calibration import calibration_to_dict
from pipeline.extract import _kernels as K
from pipeline.extract import extract_view, image_status, level_noise
from pipeline.log import open_run
from pipeline.loop import Step, build_stages, effective_config
from synth_images import Optics, Sensor, Specular, load_scenario, write_recording

from .scenes import DIAMETER_UM, FULL_WELL_E, RIG, render, scene

ROOT = Path(__file__).resolve().parents[3]


def _twelve_bit(s):
    """The scene with a 12-bit sensor of the same electrons (the same noise relative to the signal)."""
    return dataclasses.replace(s, sensor=dataclasses.replace(s.sensor, bit_depth=12))


def test_level_noise_is_the_rendered_noise_at_both_levels_and_scales_with_the_image():
    read_e = 40.0
    s16 = Sensor(bit_depth=16, full_well_e=FULL_WELL_E, read_noise_e=read_e, black_level=0.02)
    s = dataclasses.replace(scene(), sensor=s16)
    img = render(s).image_i
    gain = 65535 / FULL_WELL_E
    dark, bright = level_noise(img)
    # inside the parts: read noise only; the background: read plus shot noise at 0.78 of full scale (vignetting ~0.9-1)
    assert dark == pytest.approx(gain * read_e, rel=0.05)  # ~30k samples of the dark level: the MAD's error is ~1 %
    shot = gain * (0.8 - 0.02) * 65535
    assert math.sqrt((gain * read_e) ** 2 + 0.85 * shot) < bright < math.sqrt((gain * read_e) ** 2 + shot)
    twelve = render(_twelve_bit(s)).image_i
    d12, b12 = level_noise(twelve)
    assert level_noise(twelve * np.uint16(16)) == pytest.approx((16 * d12, 16 * b12), rel=1e-6)  # linear in the image


def _features(image, camera, prior):
    return extract_view(image, camera, prior, diameters_um={"a": DIAMETER_UM, "b": DIAMETER_UM})


def _priors(pair):
    from pipeline.collision import Cylinder

    return {name: Cylinder(getattr(pair.scene, name).end_center_um, getattr(pair.scene, name).axis, DIAMETER_UM) for name in ("a", "b")}


def test_a_12_bit_image_gives_the_features_of_the_same_image_scaled_to_16_bits():
    s = scene(b_axis=(0.1, -0.05, 1.0), blur_px=1.2)
    pair = render(_twelve_bit(s))
    for cam in ("i", "j"):
        img12 = pair.image(cam)
        assert img12.dtype == np.uint16 and img12.max() <= 4095
        scaled = img12 * np.uint16(16)  # 0..65520: the same picture in the container's range
        # tracking: every threshold is relative to the image's contrast or its measured noise, so the same lines pass
        # and the same fits come out (scaling by 16 is exact in floating point)
        f12, f16 = _features(img12, RIG.cameras[cam], _priors(pair)), _features(scaled, RIG.cameras[cam], _priors(pair))
        for name in ("a", "b"):
            a, b = f12[name], f16[name]
            assert a.status == b.status == "ok"
            assert np.allclose(a.end_point_px, b.end_point_px, atol=1e-9, rtol=0)
            assert a.phi_rad == pytest.approx(b.phi_rad, abs=1e-12) and a.diameter_px == pytest.approx(b.diameter_px, abs=1e-9)
        # a first detection: its reduced frame rounds the 12-bit image's averages to whole grey levels (the scaled one's
        # are exact), which can move the coarse outline and so the scanned lines by one: the same features within noise
        f12, f16 = _features(img12, RIG.cameras[cam], None), _features(scaled, RIG.cameras[cam], None)
        for name in ("a", "b"):
            a, b = f12[name], f16[name]
            assert a.status == b.status == "ok"
            assert abs(a.diameter_px - b.diameter_px) < 0.3 * a.diameter_std_px
            assert abs(a.phi_rad - b.phi_rad) < 0.3 * a.phi_std_rad
            d = np.asarray(a.end_point_px) - np.asarray(b.end_point_px)
            assert float(d @ np.linalg.solve(np.asarray(a.end_cov_px).reshape(2, 2), d)) < 0.3**2


def test_8_12_and_16_bit_renders_of_one_scene_agree_within_noise():
    s = scene(b_axis=(0.1, -0.05, 1.0), blur_px=1.2)
    feats = {}
    for bits in (8, 12, 16):
        pair = render(dataclasses.replace(s, sensor=dataclasses.replace(s.sensor, bit_depth=bits)), seed=bits)
        feats[bits] = {cam: _features(pair.image(cam), RIG.cameras[cam], _priors(pair)) for cam in ("i", "j")}
    for cam in ("i", "j"):
        for name in ("a", "b"):
            f8, f12, f16 = (feats[bits][cam][name] for bits in (8, 12, 16))
            for f in (f12, f16):
                # independent noise of the same relative size (and 8-bit quantisation): within 5 combined standard deviations
                std = math.hypot(f.diameter_std_px, f8.diameter_std_px)
                assert abs(f.diameter_px - f8.diameter_px) < 5 * std
                cov = np.asarray(f.end_cov_px).reshape(2, 2) + np.asarray(f8.end_cov_px).reshape(2, 2)
                d = np.asarray(f.end_point_px) - np.asarray(f8.end_point_px)
                assert float(d @ np.linalg.solve(cov, d)) < 5**2


def test_blank_12_bit_frames_are_judged_on_their_own_range():
    w, h = RIG.i.image_size_px
    for scale in (1, 16):  # 12 bits as stored, and scaled to 16
        white = np.full((h, w), int(0.8 * 4095) * scale, np.uint16)
        black = np.full((h, w), int(0.02 * 4095) * scale, np.uint16)
        assert image_status(white, RIG.i) == "all_white" and image_status(black, RIG.i) == "all_black"


def _detect_once(s, known_um):
    """One frame through the extract and reconstruct stages from scratch (a first detection), diameters known or not."""
    pair = render(s)
    cal = calibration_to_dict(RIG)
    d = {"diameter_a_um": known_um, "diameter_b_um": known_um}
    cfg = effective_config({"extract": {"calibration": cal, **d}, "reconstruct": {"calibration": cal, **d}})
    step = Step(0, 0, {"/cam_i/image": pair.image_i, "/cam_j/image": pair.image_j})
    for st, fn in [(st, fn) for st, fn in build_stages(cfg) if st.name in ("extract", "reconstruct")]:
        step = step.with_outputs(st, fn(step))
    return step, pair


@pytest.mark.parametrize("offset, brightness", [(0.3, 1.4), (0.6, 1.0), (0.8, 1.0), (0.8, 1.4), (-0.8, 1.0)])
def test_a_bright_specular_stripe_is_not_taken_for_a_limb(offset, brightness):
    """A stripe brighter than the first detection's threshold splits the silhouettes; the detection still finds the parts.

    Before the stripes were filled in the detection's mask (and the rough levels of a scan line were taken from its
    ends, on the stripe), these frames gave a half-width body (unknown diameters) or lost a limb: poses 13-90 um off.
    """
    s = scene(b_axis=(0.05, -0.03, 1.0))
    s = dataclasses.replace(s, optics=dataclasses.replace(s.optics, specular=Specular(brightness, offset, 2.5)))
    for known in (DIAMETER_UM, 0.0):
        step, pair = _detect_once(s, known)
        for name in ("a", "b"):
            pose = step.messages["/pose/raw"].objects[name]
            assert pose.status == "ok", (known, name, pose.status)
            # the first frame's target: as a tracked frame (0.15 um RMS, 0.5 um worst)
            assert np.linalg.norm(np.asarray(pose.end_center_um) - getattr(pair.scene, name).end_center_um) < 0.3
            assert abs(pose.diameter_um - DIAMETER_UM) < 0.3


def test_a_stripe_reaching_a_limbs_levels_loses_that_limb_instead_of_biasing_it():
    """A stripe 0.1 half-widths (14 px) inside a limb: its tail lies in the dark levels of b's defocused (2 px) edge.

    The levels' spread stays far below the contrast (it passed the old check: 2-3 um off with status ok), but their
    trend is 20 times the dark level's noise: the lines are not used, and the view says one_limb.
    """
    s = scene(b_end=(0.0, 1100.0, 400.0), blur_px=0.9)  # b 1100 um behind camera i's focal plane
    s = dataclasses.replace(s, optics=Optics(sigma0_px=0.9, defocus_px_per_um=0.0015, background=0.8, vignetting=0.9,
                                             specular=Specular(0.6, 0.9, 2.5)))
    pair = render(s)
    feats = _features(pair.image_i, RIG.i, _priors(pair))
    for name in ("a", "b"):
        f = feats[name]
        truth = pair.views["i"][name]
        if f.status == "ok":  # measured with both limbs: then right
            assert abs(f.diameter_px - truth.diameter_px) < 0.05
            assert np.linalg.norm(np.asarray(f.end_point_px) - truth.end_point_px) < 0.05
        else:
            assert f.status == "one_limb"
    assert feats["b"].status == "one_limb"


def test_the_trend_test_rejects_a_stripe_tail_that_the_spread_test_lets_through():
    u = np.arange(80.0)
    step = 20.0 + 180.0 * (u >= 40)  # dark to bright at u = 39.5
    tail = 12.0 * np.exp(-0.5 * ((u - 27.0) / 2.5) ** 2)  # a stripe's tail (its centre 12.5 px inside): 2 % of the contrast at 9 px
    img = np.stack([step, step + tail * (u < 40)])
    out = [np.empty(2), np.empty(2), np.empty(2), np.empty(2, dtype=np.int64)]
    K.scan_edges(img, np.array([0, 1]), np.array([39.5, 39.5]), np.full(2, -np.inf), np.full(2, np.inf), 1, 4.0, 5, 4, 0.25, 0.8, 0.3, 2.0, *out)
    pos, _, _, flag = out
    assert flag[0] == K.OK and pos[0] == pytest.approx(39.5, abs=1e-12)
    assert flag[1] == K.NOT_FLAT  # the level pixels 6-9 px inside rise by 2 grey levels against a noise of 0.3 (0.36: the floor)
    assert flag[1] != K.NOT_FLAT or (tail[31:35].max() - tail[31:35].min()) < 0.25 * 180  # which the spread test lets through
    # with a noise ten times larger the same tail cannot be told from it and the line is kept
    K.scan_edges(img, np.array([0, 1]), np.array([39.5, 39.5]), np.full(2, -np.inf), np.full(2, np.inf), 1, 4.0, 5, 4, 0.25, 0.8, 3.0, 3.0, *out)
    assert (out[3] == K.OK).all()


# --- the targets through ``process`` ------------------------------------------------------------------------------------

TARGET_POSITION_RMS_UM = 0.15
TARGET_WORST_UM = 0.5
TARGET_AXIS_RMS_DEG = 0.005
TARGET_DIAMETER_RMS_UM = 0.1


def _harsh_recording(tmp_path, frames: int, output: str = ""):
    """data/scenarios/harsh.toml (2448x2048, 1x, every harshness, 2-3 px of blur) cut to ``frames`` frames, rendered."""
    text = (ROOT / "data" / "scenarios" / "harsh.toml").read_text()
    text = text.replace("duration_s = 2.0", f"duration_s = {frames / 50.0}")
    if output:
        text = text.replace("bit_depth = 12", "bit_depth = 8") + output
    path = tmp_path / "harsh.toml"
    path.write_text(text)
    return write_recording(load_scenario(path), tmp_path / "rec", progress=False)


def _process_errors(run_cli, rec, tmp_path, label):
    code, out, err = run_cli("process", rec, "--out", tmp_path / f"{label}.mcap", "--quiet")
    assert code == 0, err
    truth = {}
    with open(rec / "truth.csv", newline="") as f:
        for r in csv.DictReader(f):
            truth[(int(r["t_ns"]), r["object"])] = r
    pos, ang, dia = [], [], []
    for m in open_run(tmp_path / f"{label}.mcap").messages(["/pose/raw"]):
        for name, pose in m.message.objects.items():
            t = truth[(m.message.t_ns, name)]
            assert pose.status == "ok", (m.message.frame, name, pose.status)
            c = np.array([float(t[k]) for k in ("x_um", "y_um", "z_um")])
            d = np.array([float(t[k]) for k in ("axis_x", "axis_y", "axis_z")])
            pos.append(float(np.linalg.norm(np.asarray(pose.end_center_um) - c)))
            ang.append(math.degrees(math.acos(min(1.0, abs(float(np.dot(pose.axis, d)) / np.linalg.norm(d))))))
            dia.append(pose.diameter_um - float(t["diameter_um"]))
    return np.array(pos), np.array(ang), np.array(dia)


def _assert_targets(pos, ang, dia):
    rms = lambda v: float(np.sqrt(np.mean(np.square(v))))  # noqa: E731
    assert rms(pos) <= TARGET_POSITION_RMS_UM and pos.max() <= TARGET_WORST_UM
    assert rms(ang) <= TARGET_AXIS_RMS_DEG and rms(dia) <= TARGET_DIAMETER_RMS_UM


def _given_and_measured(run_cli, rec, tmp_path):
    """``process`` with the diameters of meta.json, then without meta.json (diameters unknown: measured)."""
    _assert_targets(*_process_errors(run_cli, rec, tmp_path, "given"))
    (rec / "meta.json").unlink()
    _assert_targets(*_process_errors(run_cli, rec, tmp_path, "measured"))


def test_process_meets_the_targets_on_a_harsh_sequence(run_cli, tmp_path):
    """Six frames of harsh.toml (uneven flickering light, stripes, dust, 2-3 px of motion blur, 12-bit PNG): a first
    detection, then tracking (50 frames are the slow test below; writing 16-bit PNGs takes most of the time)."""
    _given_and_measured(run_cli, _harsh_recording(tmp_path, 6), tmp_path)


@pytest.mark.slow
def test_process_meets_the_targets_on_half_the_harsh_sequence(run_cli, tmp_path):
    """The first 50 frames of harsh.toml (b moves to right over a), every frame within 0.5 um (all 100: bench/docs)."""
    _given_and_measured(run_cli, _harsh_recording(tmp_path, 50), tmp_path)


@pytest.mark.slow
def test_process_meets_the_targets_on_a_harsh_jpeg_sequence(run_cli, tmp_path):
    """harsh.toml's conditions with an 8-bit sensor written as JPEG (quality 85), 40 frames."""
    rec = _harsh_recording(tmp_path, 40, '\n[output]\nformat = "jpeg"\njpeg_quality = 85\n')
    assert (rec / "cam_i" / "000000.jpg").is_file()
    _given_and_measured(run_cli, rec, tmp_path)
