"""Rendered coverage against the analytic silhouette and a brute-force reference."""

import math
from pathlib import Path

import numpy as np
import pytest
from scipy import ndimage

from synth_images import Part, load_scenario, render_pair
from synth_images import _kernels as K
from synth_images import _render as R
from synth_images._geometry import outline

from .scenes import H, W, coverage, exact_scene, ideal_calibration

DATA = Path(__file__).resolve().parents[2] / "data" / "scenarios"
AXES = {
    "standing": [0.05, 0.02, -1.0],  # thin end ellipse (b ~ 1.3 px)
    "tilted": [0.3, 0.4, -1.0],
    "towards camera i": [0.02, 0.9, -0.3],  # nearly round end ellipse
    "oblique": [0.7, 0.1, -0.7],
}


def _part(axis):
    return Part([-60.0, 0.0, -60.0], axis, 400.0, 200.0)  # fully inside the 240 x 200 px view


def _inside(o, x, y):
    """Exact membership of points in a silhouette (end ellipses or the parallelogram between them)."""
    px, py = x - o.end_px[0], y - o.end_px[1]
    lam, mu = px * o.t[0] + py * o.t[1], px * o.n[0] + py * o.n[1]
    beta = mu / o.half_width_px
    alpha = lam - beta * (o.tangent_px @ o.t)
    ins = (np.abs(beta) <= 1) & (alpha >= 0) & (alpha <= o.length_px)
    m_inv = np.linalg.inv(o.shape_matrix)
    for c in (o.end_px, o.end_px + o.delta_px):
        dx, dy = x - c[0], y - c[1]
        ins |= m_inv[0, 0] * dx * dx + 2 * m_inv[0, 1] * dx * dy + m_inv[1, 1] * dy * dy <= 1
    return ins


def _supersampled(o, rows, cols, n, sigma=0.0):
    """Reference coverage of a pixel block: n x n point samples per pixel, optionally Gaussian-blurred."""
    pad = int(math.ceil(5 * sigma)) + 1 if sigma > 0 else 0
    r = np.arange(rows.start - pad, rows.stop + pad)
    c = np.arange(cols.start - pad, cols.stop + pad)
    sub = (np.arange(n) + 0.5) / n - 0.5
    y = (r[:, None] + sub[None, :]).ravel()
    x = (c[:, None] + sub[None, :]).ravel()
    ind = _inside(o, *np.meshgrid(x, y)).astype(np.float64)
    if sigma > 0:
        ind = ndimage.gaussian_filter(ind, sigma * n, mode="constant", truncate=5)
    cov = ind.reshape(len(r), n, len(c), n).mean(axis=(1, 3))
    return cov[pad : pad + len(rows), pad : pad + len(cols)] if pad else cov


@pytest.mark.parametrize("name", list(AXES))
def test_rendered_area_equals_the_analytic_silhouette_area(name):
    part = _part(AXES[name])
    img = render_pair(exact_scene(part), 0).image_i
    o = outline(ideal_calibration().i, part)
    # the silhouette is the end ellipse swept along the projected axis: pi a b + |delta| * 2 w
    area = math.pi * abs(np.linalg.det(o.ellipse_px)) + o.length_px * 2 * o.half_width_px
    # measured <= 5e-5 relative: the limbs are exact, the 16-bit quantisation adds 1/52428 per
    # edge pixel, and the pixels at the two tips of a thin end ellipse (where the outline turns
    # by 90 degrees within 0.1 px) are approximated, by up to 0.2 px^2 each
    assert coverage(img).sum() == pytest.approx(area, rel=1e-4)


@pytest.mark.parametrize("name", ["standing", "oblique"])
def test_per_pixel_coverage_matches_a_supersampled_reference(name):
    part = _part(AXES[name])
    o = outline(ideal_calibration().i, part)
    cov = coverage(render_pair(exact_scene(part), 0).image_i)
    n = 48
    # a block across a limb, away from the end arcs
    mid = o.end_px + 0.5 * o.delta_px + o.tangent_px
    rows, cols = slice(int(mid[1]) - 3, int(mid[1]) + 3), slice(int(mid[0]) - 5, int(mid[0]) + 6)
    ref = _supersampled(o, range(rows.start, rows.stop), range(cols.start, cols.stop), n)
    # point sampling n x n resolves coverage to about 1/n along a straight edge
    assert np.abs(cov[rows, cols] - ref).max() < 1.0 / n
    # a block over the end disk's arc, including the tip where it meets a limb
    tip = o.end_px + o.tangent_px
    rows, cols = slice(int(tip[1]) - 6, int(tip[1]) + 6), slice(int(tip[0]) - 6, int(o.end_px[0]) + 6)
    ref = _supersampled(o, range(rows.start, rows.stop), range(cols.start, cols.stop), n)
    # the arcs use the local tangent with a curvature term: within 1/n along the arc, but the
    # tip of a thin end ellipse is a sharp corner which that model rounds: up to 0.2 there
    block = np.abs(cov[rows, cols] - ref)
    assert block.max() < 0.25
    assert np.sort(block.ravel())[-3] < 2.0 / n  # all but the two worst (tip) pixels


@pytest.mark.parametrize("sigma", [0.7, 2.0])
def test_blurred_limbs_match_a_convolved_reference(sigma):
    part = _part(AXES["oblique"])
    o = outline(ideal_calibration().i, part)
    cov = coverage(render_pair(exact_scene(part, sigma_px=sigma), 0).image_i)
    mid = o.end_px + 0.5 * o.delta_px - o.tangent_px
    rows = range(int(mid[1]) - 2, int(mid[1]) + 2)
    cols = range(int(mid[0]) - 10, int(mid[0]) + 11)
    ref = _supersampled(o, rows, cols, 32, sigma)
    # exact formula vs 32 x 32 point samples blurred at the sub-pixel scale: the reference's
    # staircase edge (1/32 px steps) leaves errors of a few 1e-3 after the blur
    assert np.abs(cov[rows.start : rows.stop, cols.start : cols.stop] - ref).max() < 5e-3


def test_overlapping_silhouettes_render_their_union():
    a = Part([-30.0, 0.0, -20.0], [0.05, 0.02, -1.0], 300.0, 250.0)
    b = Part([40.0, 900.0, -150.0], [0.1, -0.05, 1.0], 250.0, 250.0)  # behind a for camera i, overlapping it
    cov = coverage(render_pair(exact_scene(a, b), 0).image_i)
    cal = ideal_calibration()
    oa, ob = outline(cal.i, a), outline(cal.i, b)
    n = 8
    sub = (np.arange(n) + 0.5) / n - 0.5
    y, x = np.mgrid[0:H, 0:W].astype(np.float64)
    union = np.zeros((H, W))
    both = np.zeros((H, W))
    for dy in sub:
        for dx in sub:
            ia, ib = _inside(oa, x + dx, y + dy), _inside(ob, x + dx, y + dy)
            union += ia | ib
            both += ia & ib
    union /= n * n
    assert both.sum() / (n * n) > 500  # the two silhouettes really overlap (in px^2)
    # transmissions multiply: the overlap is as dark as either part, no darker, no brighter;
    # 8 x 8 point samples bound the reference's area to about perimeter / (2 n) = 0.3 %
    assert cov.sum() == pytest.approx(union.sum(), rel=3e-3)
    inner = both == n * n
    assert np.all(cov[inner] > 1 - 1e-4)  # fully dark where both cover (16-bit quantisation)


def _dense_arc_distance(sh, p1, p2):
    """Distance from (p1, p2) (principal frame) to the outer arc of the end ellipse of kernel shape ``sh`` by dense
    sampling of the arc's angle, refined by golden-section search about the best sample."""
    a, b = sh[K.AX], sh[K.BX]
    th_first = math.atan2(sh[K.SAMP + 1], sh[K.SAMP])
    th = th_first + np.linspace(0.0, math.pi, 200001)
    d2 = (p1 - a * np.cos(th)) ** 2 + (p2 - b * np.sin(th)) ** 2
    i = int(np.argmin(d2))
    lo, hi = th[max(i - 1, 0)], th[min(i + 1, len(th) - 1)]

    def dist2(t):
        return (p1 - a * math.cos(t)) ** 2 + (p2 - b * math.sin(t)) ** 2

    for _ in range(100):
        m1, m2 = hi - 0.618033988749895 * (hi - lo), lo + 0.618033988749895 * (hi - lo)
        lo, hi = (lo, m2) if dist2(m1) < dist2(m2) else (m1, hi)
    return math.sqrt(dist2(0.5 * (lo + hi)))


def _thin_end_shapes():
    """Kernel shapes with thin end ellipses: paper-sim's a seen edge-on (b = 0.6 px of a = 290), noisy-defocus's
    gripper finger in camera j (b = 0.11 px of a = 102)."""
    sim = load_scenario(DATA / "paper-sim.toml")
    noisy = load_scenario(DATA / "noisy-defocus.toml")
    return [R._view_shapes(sim.scene(1500)[0], "i")[1][0], R._view_shapes(noisy.scene(60)[0], "j")[1][1]]


def test_the_nearest_arc_point_is_found_near_the_tips_of_thin_ellipses():
    # near a tip of a thin ellipse the distance along the arc can have its minimum at the end sample and the nearest
    # point between that sample and the next one (paper-sim's a: 2.25 px found where it is 0.48)
    checked = 0
    for sh in _thin_end_shapes():
        a, b = sh[K.AX], sh[K.BX]
        assert b < 1.0
        for tip in (-1.0, 1.0):
            for p1 in tip * (a + np.arange(-8.0, 3.0, 0.25)):
                for p2 in np.arange(-3.0, 3.01, 0.25):
                    d = K._arc_nearest(sh, 1.0, p1, p2, a, b)[0]
                    # the Newton steps stop at a step below 1e-6 rad: the distance, stationary there, is off by ~1e-12
                    assert d == pytest.approx(_dense_arc_distance(sh, p1, p2), abs=1e-9), (a, b, p1, p2)
                    checked += 1
    assert checked > 2000


def test_a_row_of_arc_pixels_is_drawn_with_the_coverage_of_each_pixel_on_its_own():
    # each pixel's nearest arc point starts from the previous pixel's: it must be the one a fresh search finds
    w = 2448
    compared = 0
    for sh in _thin_end_shapes():
        lt = abs(sh[K.LT])
        for r in range(max(int(sh[K.ROW0]), 0), min(int(sh[K.ROW1]), 2047) + 1):
            trow = np.ones(w, np.float32)
            K._draw_shape(trow, sh, r, w, R._TABLES, np.zeros(6), np.zeros(0))
            for x in np.nonzero(trow != 1.0)[0]:
                lam = (x - sh[K.P0X]) * sh[K.TX] + (r - sh[K.P0Y]) * sh[K.TY]
                if lam > lt + sh[K.BAND]:
                    continue  # the limbs' run: no arc
                alone = 1.0 - sh[K.OPA] * K.coverage_at(sh, float(x), float(r), R._TABLES, np.zeros(6))
                # the row stores float32: the two may round a coverage equal to ~1e-12 to neighbouring floats
                assert trow[x] == pytest.approx(alone, abs=1.2e-7), (r, x)
                compared += 1
    assert compared > 5000
