"""Sub-pixel edges along scan lines (the area estimate) and the robust fits, on rendered and hand-made profiles."""

import math

import numpy as np
import pytest

from pipeline.extract import _kernels as K
from pipeline.extract import fit_line, fit_location, level_noise, window_for_blur
from synth_images import Optics, Part, Scene, Sensor, render_pair

from .scenes import RIG

LEVELS = 4
EXACT_SENSOR = Sensor(bit_depth=16, full_well_e=math.inf, read_noise_e=0.0, black_level=0.0)  # coverage read back exactly


def scan(img, rows, centers, sign, radius=6.0, window=6, segments=None, noise=(0.0, 0.0)):
    n = len(rows)
    out = [np.empty(n), np.empty(n), np.empty(n), np.empty(n, dtype=np.int64)]
    seg_lo, seg_hi = (np.full(n, -np.inf), np.full(n, np.inf)) if segments is None else map(np.asarray, zip(*segments))
    K.scan_edges(img, np.asarray(rows, np.int64), np.asarray(centers, float), seg_lo, seg_hi, sign, radius, window, LEVELS, 0.25,
                 0.8, *noise, *out)
    return out  # pos, contrast, blur, flag


def limb_rows(pair, cam, name, side):
    v = pair.views[cam][name]
    limb = v.limbs[side]
    a, b, c = limb.coeffs  # a u + b v + c = 0 on the limb, (a, b) the outward normal
    rows = np.arange(int(v.end_point_px[1]) + 100, int(v.end_point_px[1]) + 600)  # past the cap at 30 degrees
    return rows, -(b * rows + c) / a, (1 if a > 0 else -1)  # dark at lower u when the outward normal points to +u


@pytest.mark.parametrize("sigma_px", [0.6, 1.5, 2.5])
@pytest.mark.parametrize("tilt_deg", [0.0, 7.0, 30.0])
def test_area_estimate_is_exact_for_a_blurred_straight_edge(sigma_px, tilt_deg):
    th = math.radians(tilt_deg)
    a = Part([0.0, 0.0, 1000.0], [math.sin(th), 0.0, -math.cos(th)], 985.0, 6000.0)  # tilted in camera i's image plane
    b = Part([0.0, 0.0, 90000.0], [0, 0, 1], 100.0, 100.0)  # far outside the view
    optics = Optics(sigma0_px=sigma_px, defocus_px_per_um=0.0, vignetting=1.0, background=0.8)
    pair = render_pair(Scene(RIG, a, b, optics, EXACT_SENSOR), 0)
    for side in (0, 1):
        rows, truth, sign = limb_rows(pair, "i", "a", side)
        window = window_for_blur(sigma_px / math.cos(th))  # the blur seen along a row
        pos, _, blur, flag = scan(pair.image_i, rows, truth + 2.7, sign, window=window)  # searched 2.7 px off the truth
        assert (flag == K.OK).all()
        # the renderer's straight edges are exact to 1e-4 px and the window's lost tails, 2 * 0.5 * Phi(-3.5) = 2e-4 px
        assert np.abs(pos - truth).max() < 1e-3
        # the slope at the crossing gives the blur along the row (pixel integration adds 1/12 px^2 of variance; the
        # secant between the two pixels around the crossing understates the slope of a sharp edge by up to ~15 %)
        assert np.median(blur) == pytest.approx(math.hypot(sigma_px, math.sqrt(1 / 12)) / math.cos(th), rel=0.2)


def test_scatter_follows_the_noise_formula():
    noise_dn = 524.0  # 1 % of the contrast, read noise (a large full well: no shot noise to speak of)
    full_well = 1e8  # shot noise variance 34 DN^2 against 524^2 of read noise: negligible
    # a black level of 5 % keeps the dark side's noise from being clipped at 0 (which would bias its mean)
    s16 = Sensor(bit_depth=16, full_well_e=full_well, read_noise_e=noise_dn * full_well / 65535, black_level=0.05)
    a = Part([0.0, 0.0, 1000.0], [0.05, 0.0, -1.0], 985.0, 6000.0)
    b = Part([0.0, 0.0, 90000.0], [0, 0, 1], 100.0, 100.0)
    optics = Optics(sigma0_px=1.0, defocus_px_per_um=0.0, vignetting=1.0, background=0.8)
    errors = []
    for seed in range(4):
        pair = render_pair(Scene(RIG, a, b, optics, s16), seed)
        rows, truth, sign = limb_rows(pair, "i", "a", 0)
        pos, con, _, flag = scan(pair.image_i, rows, truth, sign, window=6, noise=level_noise(pair.image_i))
        errors.append((pos - truth)[flag == K.OK])
    e = np.concatenate(errors)
    contrast = (0.8 - 0.05) * 65535
    w = 6
    # window pixels, plus both levels' means over LEVELS pixels weighted by (w + 1/2) each (the module's derivation)
    predicted = noise_dn / contrast * math.sqrt(2 * w + 1 + 2 * (w + 0.5) ** 2 / LEVELS)
    assert len(e) > 1500
    assert abs(e.mean()) < 4 * predicted / math.sqrt(len(e))  # unbiased
    assert e.std() == pytest.approx(predicted, rel=0.1)  # 2000 samples: the std's sampling error is 1.6 %


def test_lines_with_another_edge_low_contrast_or_outside_are_flagged():
    img = np.full((6, 80), 200.0)
    img[:, :40] = 20.0  # a clean dark-to-bright step at u = 39.5
    img[1, 47:49] = 20.0  # row 1: a dark blob just past the window, among the bright level's pixels
    img[2, :] = 200.0  # row 2: no edge at all
    img[3, 43] = 90.0  # row 3: a dust speck right next to the edge, in the window
    free = (-np.inf, np.inf)
    pos, con, _, flag = scan(img, [0, 1, 2, 3, 4, 5], [39.0] * 5 + [75.0], 1, radius=4.0, window=5,
                             segments=[free, free, free, free, (np.inf, np.inf), free])
    assert flag[0] == K.OK and pos[0] == pytest.approx(39.5, abs=1e-12) and con[0] == pytest.approx(180.0)
    assert flag[1] == K.NOT_FLAT
    assert flag[2] == K.LOW_CONTRAST
    assert flag[3] == K.OK and pos[3] == pytest.approx(39.5 + 110 / 180, abs=1e-12)  # a speck in the window moves the estimate
    assert flag[4] == K.SKIPPED
    assert flag[5] == K.OUTSIDE
    pos, _, _, flag = scan(img[::-1, ::-1].copy(), [5], [40.0], -1, radius=4.0, window=5)  # falling: bright to dark
    assert flag[0] == K.OK and pos[0] == pytest.approx(79 - 39.5, abs=1e-12)


def test_line_fit_rejects_outliers_and_reports_its_uncertainty():
    rng = np.random.default_rng(3)
    y = np.arange(600.0)
    x = 100.0 + 0.02 * y + rng.normal(0.0, 0.05, y.size)
    bad = rng.choice(y.size, 180, replace=False)  # 30 % outliers of 1 to 20 px
    x[bad] += rng.uniform(1.0, 20.0, bad.size) * rng.choice([-1, 1], bad.size)
    fit = fit_line(y, x, min_points=20)
    assert not fit.inliers[bad].any() and fit.inliers.sum() >= 0.99 * (y.size - bad.size)
    # within 4 of its own standard deviations of the truth (420 points of scatter 0.05 px)
    assert abs(fit.at(fit.y0) - (100.0 + 0.02 * fit.y0)) < 4 * math.sqrt(fit.var_a)
    assert abs(fit.b - 0.02) < 4 * math.sqrt(fit.var_b)
    assert fit.rms_px == pytest.approx(0.05, rel=0.1)
    assert fit_line(y[:5], x[:5], min_points=8) is None


def test_location_fit_is_the_weighted_mean_of_the_inliers():
    rng = np.random.default_rng(4)
    var = rng.uniform(0.5, 2.0, 300) * 0.01
    v = 7.0 + rng.normal(0.0, np.sqrt(var))
    v[:30] += 5.0  # outliers
    loc = fit_location(v, var)
    w = 1 / var[30:]
    assert not loc.inliers[:30].any()
    assert loc.value == pytest.approx(float((w * v[30:]).sum() / w.sum()), abs=1e-3 * loc.std)
    assert abs(loc.value - 7.0) < 4 * loc.std and loc.std == pytest.approx(1 / math.sqrt(w.sum()), rel=0.2)


def test_a_line_is_read_only_within_its_free_segment():
    # another part's dark end past the edge (b lowered onto a), its pixels among the bright level's group (rows 0, 1)
    # or clear of it (row 2); the free segment keeps every read on this side of it
    img = np.full((5, 80), 200.0)
    img[:, :40] = 20.0  # the edge at u = 39.5
    img[:2, 48:] = 20.0  # rows 0, 1: the other part from u = 47.5, inside the level group k0 + 6 .. k0 + 9
    img[2:, 53:] = 20.0  # rows 2-4: from u = 52.5
    free = (-np.inf, np.inf)
    pos, _, _, flag = scan(img, [0, 1, 2, 3, 4], [39.0] * 5, 1, radius=4.0, window=5,
                           segments=[free, (-np.inf, 47.0), (-np.inf, 52.0), (41.0, np.inf), (30.0, 47.0)])
    assert flag[0] == K.NOT_FLAT  # read whole, the other part's pixels spoil the bright level
    assert flag[1] != K.OK  # cut before it, no room for the window and a level group past the edge
    assert flag[2] == K.OK and pos[2] == pytest.approx(39.5, abs=1e-12)
    assert flag[3] == K.SKIPPED  # starts past the predicted edge: no room on the dark side
    assert flag[4] == K.SKIPPED  # too short for a window and two level groups
