r"""Compiled kernel of the extractor: sub-pixel positions of a silhouette edge along scan lines.

Each scan line is one image row (or, with the image transposed, one column)
that crosses the edge once near a predicted position ``c``.  Along it the
back-lit picture goes from one level to the other: from the silhouette's dark
level to the background's bright level, or back.

Per scan line the kernel

1. takes rough levels ``L``, ``R`` from the two halves of the segment
   ``[c - radius - window - levels, c + radius + window + levels]`` (cut to
   the part of the line clear of other objects) on either side of ``c``:
   the darkest mean of ``levels`` consecutive pixels in the dark half and
   the brightest in the bright half (a bright stripe
   inside the body, a dust speck on the background or the far end of
   another edge in the segment moves neither),
   and finds the crossing of ``(L + R) / 2`` with the expected polarity that
   is nearest to ``c`` (linear interpolation between the two pixels around
   it): ``x0``;
2. re-takes the levels from ``levels`` pixels just outside the window
   ``k0 +- window`` around ``k0 = round(x0)`` and checks them: the expected
   sign of the contrast, each group's spread at most ``max_spread`` times the
   contrast (another edge, dust), and no trend in either group: the mean of
   its far half may differ from that of its near half by at most
   :data:`TREND_SIGMAS` standard deviations of the image's noise at that
   level (the tail of a specular stripe, or of another edge, reaching the
   levels would bias them by far less than ``max_spread`` and all lines
   alike);
3. returns the **area estimate** of the edge position,

   .. math::

       x_e = k_0 + w + \tfrac12 - \sum_{k = k_0 - w}^{k_0 + w} \frac{I_k - L}{R - L},

   the position at which an ideal step between the two levels would enclose
   the same area.  For a straight edge blurred by any symmetric
   point-spread function and integrated over the pixels, the profile along
   the scan is antisymmetric about the edge, so this is exact as long as the
   window holds the blur's tails (``window`` of 4 sigma or more): there is
   no pixel locking, unlike the interpolated 50 % crossing or a parabola
   through the gradient peak (whose errors depend on the sub-pixel phase).
   Noise of ``sigma_n`` grey levels adds
   ``sigma_n sqrt(2 w + 1 + 2 (w + 1/2)^2 / levels) / |R - L|`` px of scatter
   per scan line (the window's pixels, and both levels' means, each weighing
   ``w + 1/2``), which the line fits average away; it is unbiased.

It also returns the contrast ``R - L`` and the edge's blur seen along the
scan, ``|R - L| / (sqrt(2 pi) I'(x0))`` (the standard deviation of a
Gaussian-blurred step with the slope found at the crossing).
"""

from __future__ import annotations

import math

import numba
import numpy as np

__all__ = [
    "OK",
    "OUTSIDE",
    "NO_CROSSING",
    "LOW_CONTRAST",
    "NOT_FLAT",
    "NOT_A_STEP",
    "SKIPPED",
    "TREND_SIGMAS",
    "NOISE_FLOOR",
    "scan_edges",
    "noise_samples",
    "fit_line_kernel",
    "fit_location_kernel",
]

#: Flags of a scan line.
OK, OUTSIDE, NO_CROSSING, LOW_CONTRAST, NOT_FLAT, NOT_A_STEP, SKIPPED = 0, 1, 2, 3, 4, 5, 6

_INV_SQRT_2PI = 1.0 / math.sqrt(2.0 * math.pi)
#: A level group's trend (far half minus near half) beyond this many of its standard deviations is not flat
#: (a false rejection per 16000 lines of pure noise).
TREND_SIGMAS = 4.0
#: The least noise assumed, as a fraction of the contrast: the quantisation of an 8-bit image (1/sqrt(12) grey
#: levels of ~200) and the tails of a noise-free render's edges beyond the window.
NOISE_FLOOR = 0.002


@numba.njit(cache=True, nogil=True)
def scan_edges(
    img, lines, centers, seg_lo, seg_hi, sign, radius, window, levels, max_spread, relative_contrast, noise_dark, noise_bright, pos,
    contrast, blur, flag
):
    """Sub-pixel edge positions along rows of ``img`` (see the module docstring).

    After all lines are scanned, lines whose contrast is below
    ``relative_contrast`` times the median contrast of the accepted ones are
    flagged :data:`LOW_CONTRAST` too (the background darkening towards
    another edge: the gripper, the platform).

    Parameters
    ----------
    img : 2-D array (uint8, uint16 or float)
        Scan lines are its rows (pass ``image.T`` to scan columns).
    lines : int64 array (N,)
        Row of each scan line.
    centers : float64 array (N,)
        Predicted edge position on each line (column, px).
    seg_lo, seg_hi : float64 arrays (N,)
        The part of each line the scan may read (columns, px; -inf and inf
        for the whole line): the segment clear of other objects.  The
        crossing is searched only where the window and a level group fit
        inside it on both sides; a line with no such place (``seg_lo >=
        seg_hi``, or too short) is flagged :data:`SKIPPED`.
    sign : int
        +1 when the level rises across the edge with the column index (dark
        at lower columns), -1 when it falls.
    radius : float
        The edge is searched within ``centers +- radius``.
    window, levels : int
        Half-width of the area window and number of level pixels each side.
    max_spread : float
        Largest spread of a level group relative to the contrast.
    relative_contrast : float
        Fraction of the median contrast below which an accepted line is dropped.
    noise_dark, noise_bright : float
        Standard deviation of the image's noise at its dark and its bright
        level (same units as ``img``; :func:`pipeline.extract.level_noise`):
        a level group whose far half differs from its near half by more than
        :data:`TREND_SIGMAS` of it (at least :data:`NOISE_FLOOR` of the
        contrast) is not flat.
    pos, contrast, blur : float64 arrays (N,)
        Out: edge position (column, px), ``R - L``, blur (px along the line).
    flag : int64 array (N,)
        Out: :data:`OK` or why the line gave no position.
    """
    h, w = img.shape
    near = max(levels // 2, 1)  # the near half of a level group (pixels next to the window)
    trend_scale = math.sqrt(1.0 / near + 1.0 / max(levels - near, 1))  # the trend's standard deviation per unit noise
    for k in range(lines.shape[0]):
        pos[k] = np.nan
        contrast[k] = 0.0
        blur[k] = np.nan
        r = lines[k]
        c = centers[k]
        if not (seg_lo[k] < seg_hi[k]):
            flag[k] = SKIPPED
            continue
        if r < 0 or r >= h or not (c == c):
            flag[k] = OUTSIDE
            continue
        lo = int(math.floor(c - radius))
        hi = int(math.ceil(c + radius))
        a0 = lo - window - levels
        a1 = hi + window + levels
        if a0 < 0 or a1 >= w:
            flag[k] = OUTSIDE
            continue
        # keep to the free segment: the crossing leaves room for the window and a level group on both sides
        a0 = int(math.ceil(max(seg_lo[k], a0)))
        a1 = int(math.floor(min(seg_hi[k], a1)))
        lo = max(lo, a0 + window + levels)
        hi = min(hi, a1 - window - levels)
        ic = min(max(int(math.floor(c + 0.5)), a0 + levels - 1), a1 - levels)
        if hi <= lo or ic < a0 + levels - 1:
            flag[k] = SKIPPED
            continue
        q_lo = _extreme_mean(img, r, a0, ic, levels, sign > 0)  # the lower columns' darkest (or brightest) group
        q_hi = _extreme_mean(img, r, ic + 1, a1 + 1, levels, sign < 0)
        if sign * (q_hi - q_lo) < 1.0:
            flag[k] = LOW_CONTRAST
            continue
        mid = 0.5 * (q_lo + q_hi)
        x0 = np.nan
        best = 1e300
        slope = 0.0
        for j in range(lo, hi):
            y0 = sign * (img[r, j] - mid)
            y1 = sign * (img[r, j + 1] - mid)
            if y0 < 0.0 and y1 >= 0.0:
                x = j - y0 / (y1 - y0)
                dist = abs(x - c)
                if dist < best:
                    best = dist
                    x0 = x
                    slope = y1 - y0
        if not (x0 == x0):
            flag[k] = NO_CROSSING
            continue
        k0 = int(math.floor(x0 + 0.5))
        lmin = 1e300
        lmax = -1e300
        rmin = 1e300
        rmax = -1e300
        left = 0.0
        right = 0.0
        left_far = 0.0
        right_far = 0.0
        for j in range(levels):
            vl = float(img[r, k0 - window - 1 - j])
            vr = float(img[r, k0 + window + 1 + j])
            left += vl
            right += vr
            if j >= near:
                left_far += vl
                right_far += vr
            lmin = min(lmin, vl)
            lmax = max(lmax, vl)
            rmin = min(rmin, vr)
            rmax = max(rmax, vr)
        # far half minus near half of each group (a trend: the tail of a stripe, an edge or a speck coming)
        left_trend = left_far / (levels - near) - (left - left_far) / near
        right_trend = right_far / (levels - near) - (right - right_far) / near
        left /= levels
        right /= levels
        span = right - left
        if sign * span < 1.0:
            flag[k] = LOW_CONTRAST
            continue
        if lmax - lmin > max_spread * abs(span) or rmax - rmin > max_spread * abs(span):
            flag[k] = NOT_FLAT
            continue
        floor = NOISE_FLOOR * abs(span)
        noise_left = max(noise_dark if sign > 0 else noise_bright, floor)
        noise_right = max(noise_bright if sign > 0 else noise_dark, floor)
        if abs(left_trend) > TREND_SIGMAS * trend_scale * noise_left or abs(right_trend) > TREND_SIGMAS * trend_scale * noise_right:
            flag[k] = NOT_FLAT
            continue
        s = 0.0
        inv = 1.0 / span
        for j in range(k0 - window, k0 + window + 1):
            s += (img[r, j] - left) * inv
        xe = k0 + window + 0.5 - s
        if abs(xe - x0) > 1.5:
            flag[k] = NOT_A_STEP
            continue
        pos[k] = xe
        contrast[k] = span
        blur[k] = abs(span) * _INV_SQRT_2PI / slope
        flag[k] = OK
    good = 0
    for k in range(lines.shape[0]):
        good += flag[k] == OK
    if good == 0:
        return
    spans = np.empty(good)
    j = 0
    for k in range(lines.shape[0]):
        if flag[k] == OK:
            spans[j] = abs(contrast[k])
            j += 1
    limit = relative_contrast * np.median(spans)
    for k in range(lines.shape[0]):
        if flag[k] == OK and abs(contrast[k]) < limit:
            flag[k] = LOW_CONTRAST


@numba.njit(cache=True, nogil=True)
def noise_samples(rows, mid, dark, bright):
    """``|I_3 + I_4 - I_1 - I_2| / 2`` of the runs of four pixels of ``rows`` that lie, with four pixels either way,
    wholly below (``dark``) or wholly above (``bright``) ``mid``; returns the counts written (see ``level_noise``)."""
    nd = 0
    nb = 0
    for r in range(rows.shape[0]):
        below = 0  # consecutive pixels below mid up to the current one
        above = 0
        for e in range(rows.shape[1]):
            if rows[r, e] < mid:
                below += 1
                above = 0
            else:
                above += 1
                below = 0
            if below >= 12 or above >= 12:  # pixels e-11 .. e on one side: the run e-7 .. e-4 and four either way
                k = e - 7
                t = abs(0.5 * (float(rows[r, k + 2]) + float(rows[r, k + 3]) - float(rows[r, k]) - float(rows[r, k + 1])))
                if below >= 12:
                    dark[nd] = t
                    nd += 1
                else:
                    bright[nb] = t
                    nb += 1
    return nd, nb


@numba.njit(cache=True)
def _extreme_mean(img, r, i0, i1, size, lowest):
    """The lowest (or highest) mean of ``size`` consecutive pixels of ``img[r, i0:i1]`` (all of them when fewer)."""
    size = min(size, i1 - i0)
    run = 0.0
    for j in range(i0, i0 + size):
        run += img[r, j]
    best = run
    for j in range(i0 + size, i1):
        run += float(img[r, j]) - float(img[r, j - size])  # (unsigned pixels would wrap around)
        if (run < best) if lowest else (run > best):
            best = run
    return best / size


_TUKEY = 4.685
_MAD = 1.4826
_KEEP = 3.0
_MIN_SCALE = 1e-3  # px: a scale floor so that exact (noise-free) points do not divide by zero


@numba.njit(cache=True, inline="always")
def _robust_scale(r):
    return max(_MAD * np.median(np.abs(r)), _MIN_SCALE)


@numba.njit(cache=True)
def _weighted_line(y, x, w):
    sw = 0.0
    sy = 0.0
    sx = 0.0
    for k in range(y.shape[0]):
        sw += w[k]
        sy += w[k] * y[k]
        sx += w[k] * x[k]
    ym = sy / sw
    xm = sx / sw
    syy = 0.0
    sxy = 0.0
    for k in range(y.shape[0]):
        dy = y[k] - ym
        syy += w[k] * dy * dy
        sxy += w[k] * dy * (x[k] - xm)
    b = sxy / syy if syy > 0.0 else 0.0
    return xm, b, ym


@numba.njit(cache=True, nogil=True)
def fit_line_kernel(y, x, pair_i, pair_j, threshold, min_points, keep):
    """RANSAC over the given pairs, Tukey IRLS, least squares on the inliers: ``x = a + b (y - y0)``.

    Returns ``(ok, a, b, y0, residual variance, count, syy, y_min, y_max)``; ``keep`` (bool, N) receives the inliers.
    """
    n = y.shape[0]
    ymin = y.min()
    ymax = y.max()
    best = -1
    a = 0.0
    b = 0.0
    for p in range(pair_i.shape[0]):
        i = pair_i[p]
        j = pair_j[p]
        dy = y[j] - y[i]
        if abs(dy) <= 0.1 * (ymax - ymin):
            continue
        slope = (x[j] - x[i]) / dy
        off = x[i] - slope * y[i]
        score = 0
        for k in range(n):
            if abs(x[k] - off - slope * y[k]) < threshold:
                score += 1
        if score > best:
            best = score
            a = off
            b = slope
    if best < 0:
        return False, 0.0, 0.0, 0.0, 0.0, 0, 0.0, 0.0, 0.0
    y0 = y.mean()
    a = a + b * y0
    r = x - a - b * (y - y0)
    w = np.empty(n)
    for _ in range(10):
        scale = _TUKEY * _robust_scale(r)
        total = 0.0
        for k in range(n):
            u = r[k] / scale
            w[k] = (1.0 - u * u) ** 2 if abs(u) < 1.0 else 0.0
            total += w[k]
        if total < min_points:
            return False, 0.0, 0.0, 0.0, 0.0, 0, 0.0, 0.0, 0.0
        a_new, b_new, y0_new = _weighted_line(y, x, w)
        done = abs(a_new - a - b * (y0_new - y0)) < 1e-6 and abs(b_new - b) < 1e-9
        a = a_new
        b = b_new
        y0 = y0_new
        r = x - a - b * (y - y0)
        if done:
            break
    limit = _KEEP * _robust_scale(r)
    count = 0
    for k in range(n):
        keep[k] = abs(r[k]) < limit
        w[k] = 1.0 if keep[k] else 0.0
        count += keep[k]
    if count < min_points:
        return False, 0.0, 0.0, 0.0, 0.0, 0, 0.0, 0.0, 0.0
    a, b, y0 = _weighted_line(y, x, w)
    ss = 0.0
    syy = 0.0
    lo = np.inf
    hi = -np.inf
    for k in range(n):
        if keep[k]:
            e = x[k] - a - b * (y[k] - y0)
            ss += e * e
            syy += (y[k] - y0) ** 2
            lo = min(lo, y[k])
            hi = max(hi, y[k])
    return True, a, b, y0, ss / max(count - 2, 1), count, syy, lo, hi


@numba.njit(cache=True, nogil=True)
def fit_location_kernel(values, variances, min_points, keep):
    """Tukey IRLS from the weighted median, then the inverse-variance mean of the inliers.

    Returns ``(ok, value, std, reduced chi-square, count)``; ``keep`` receives the inliers.
    """
    n = values.shape[0]
    order = np.argsort(values)
    total = 0.0
    for k in range(n):
        total += 1.0 / variances[k]
    acc = 0.0
    est = values[order[n - 1]]
    for k in range(n):
        acc += 1.0 / variances[order[k]]
        if acc >= 0.5 * total:
            est = values[order[k]]
            break
    sd = np.sqrt(variances)
    z = np.empty(n)
    for _ in range(10):
        for k in range(n):
            z[k] = (values[k] - est) / sd[k]
        scale = _TUKEY * _robust_scale(z)
        sw = 0.0
        sv = 0.0
        for k in range(n):
            u = z[k] / scale
            if abs(u) < 1.0:
                wk = (1.0 - u * u) ** 2 / variances[k]
                sw += wk
                sv += wk * values[k]
        if not sw > 0.0:
            return False, 0.0, 0.0, 0.0, 0
        new = sv / sw
        done = abs(new - est) < 1e-7
        est = new
        if done:
            break
    for k in range(n):
        z[k] = (values[k] - est) / sd[k]
    limit = _KEEP * _robust_scale(z)
    count = 0
    sw = 0.0
    sv = 0.0
    for k in range(n):
        keep[k] = abs(z[k]) < limit
        if keep[k]:
            count += 1
            sw += 1.0 / variances[k]
            sv += values[k] / variances[k]
    if count < min_points:
        return False, 0.0, 0.0, 0.0, 0
    est = sv / sw
    chi2 = 0.0
    for k in range(n):
        if keep[k]:
            chi2 += (values[k] - est) ** 2 / variances[k]
    chi2 /= max(count - 1, 1)
    return True, est, math.sqrt(chi2 / sw), chi2, count
