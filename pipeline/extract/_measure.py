r"""Measuring one object in one view near a predicted outline: the two limbs, then the end cap.

**Scan lines.**  The limbs are crossed by image rows when the predicted axis
is closer to the image's vertical than to its horizontal, by columns
otherwise; the cap is crossed the other way.  Rows and columns are read
without interpolation; the area estimate of :mod:`pipeline.extract._kernels`
is exact for an edge crossing a scan line at any angle.

**Limbs.**  Each limb is scanned on every line along the body from past the
tangent point (the search radius plus the window past it, so the cap's
corner stays out of the window) for ``limb_length_diameters`` diameters,
within ``search_px`` of the predicted limb.  Each line is read only where
it stays ``margin_px`` plus the window away from another object's predicted
silhouette (mutual blocking: edges are assigned to an object by the other
object's prediction, which comes from the other view and the track); a line
on which the other silhouette covers the predicted edge, or leaves no room
for the window and the levels beside it, is not used, nor are lines that
leave the image.  So two parts whose edges face each other across a gap
(b lowered onto a) are both measured while the gap holds both windows.
The kernel's checks reject lines crossing another edge
(the gripper, the platform, dust); lines with less than 80 % of the median
contrast are dropped too (where the background darkens towards another
edge).  Each limb's points get a robust line fit
(:func:`pipeline.extract._fit.fit_line`).  The image axis is the mid-line of
the two limbs, its angle the paper's :math:`\varphi = \operatorname{atan2}(t_u, -t_v)`,
the diameter the distance between the limbs.  With one limb only (the other
hidden), the axis is that limb moved inwards by the predicted half-width and
the diameter is not measured.

**Cap.**  The end cap is scanned on every line across the central
``cap_fraction`` of the width, near the predicted cap curve.  Each edge
point :math:`p` gives, in the axis frame :math:`p - m_0 = \lambda t + \mu n`,
an estimate :math:`s = \lambda - \alpha(\mu)` of the end point's position
:math:`m_0 + s t` on the axis, where :math:`\alpha` is the cap curve of the
end ellipse :math:`M` (:mod:`pipeline.extract._geometry`).  ``M`` comes from
the 3-D axis and diameter (both views, or the track), rescaled so that its
half-width equals the measured one; the error of the end point therefore
does not grow with the tilt, as the tip of the silhouette would.  The
estimates' robust weighted mean (weights from each point's sensitivity
:math:`(\partial s/\partial x)^{-2}` along its scan line) is the end point.

Uncertainties come from the fits' residuals: the limb lines' offset and slope
variances give the axis's lateral position, angle and width variances; the
cap mean's variance the position along the axis.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from pipeline.extract import _kernels as K
from pipeline.extract._fit import LineFit, fit_line, fit_location
from pipeline.extract._geometry import CapCurve, ViewOutline

_RELATIVE_CONTRAST = 0.8  # lines with less contrast than this fraction of the median are dropped

__all__ = ["MeasureParams", "Limb", "Limbs", "Cap", "measure_limbs", "measure_cap", "scan_to_image", "window_for_blur", "level_noise"]

_NOISE_ROWS = 12  # rows sampled by level_noise (0.2 ms a 2448x2048 view)


@dataclass(frozen=True)
class MeasureParams:
    """Parameters of the measurement of one object in one view.

    Attributes
    ----------
    search_px : float
        Edges are searched within this distance of the predicted ones.
    levels_px : int
        Pixels on each side of an edge's window from which the two levels are taken.
    max_spread : float
        Largest spread of a level group relative to the contrast.
    limb_length_diameters : float
        Length of the scanned part of each limb, in diameters.
    max_limb_lines : int
        At most this many scan lines per limb (every k-th line of the scanned length).
    cap_fraction : float
        Central part of the width across which the cap is scanned.
    margin_px : float
        Least distance of a scan window from another object's predicted silhouette.
    max_rms_px : float
        A limb whose inliers scatter more than this (px RMS) is not accepted.
    min_points : int
        Fewest inliers of a limb, and of the cap.
    """

    search_px: float = 8.0
    levels_px: int = 4
    max_spread: float = 0.25
    limb_length_diameters: float = 3.0
    max_limb_lines: int = 400
    cap_fraction: float = 0.8
    margin_px: float = 4.0
    max_rms_px: float = 0.5
    min_points: int = 20


def level_noise(image) -> tuple[float, float]:
    r"""Standard deviation of an image's noise at its dark and at its bright level (in the image's own units).

    Measured through the statistic the levels' trend test uses
    (:func:`pipeline.extract._kernels.scan_edges`): along
    :data:`_NOISE_ROWS` evenly spaced rows, each run of four pixels gives
    :math:`t = (I_3 + I_4 - I_1 - I_2) / 2`, of variance :math:`\sigma^2`
    for white noise on a flat (or linearly varying) level; 1.4826 times the
    median of :math:`|t|` over the runs wholly below (dark) and wholly above
    (bright) half-way between the rows' 2nd and 98th percentiles, and whose
    neighbours four pixels either way are too (clear of the edges' blurred
    tails), estimates
    :math:`\sigma` at each level.  Edges, specular stripes and dust are a
    small share of the groups and do not move the medians.  Noise that is
    not white (a JPEG's, or a camera's own filtering) is measured as the
    test sees it: second differences would take a JPEG's noise for three
    times smaller than it is at the scale of a level group.  The estimate is
    in the image's units and scales with them, so a 12-bit image in a 16-bit
    container and the same image scaled to 16 bits get the same thresholds
    relative to their contrast.

    Parameters
    ----------
    image : ndarray (H, W)

    Returns
    -------
    (float, float)
        ``(sigma_dark, sigma_bright)``; 0 for a level with no pixels.
    """
    h, w = image.shape
    rows = np.ascontiguousarray(image[np.linspace(0, h - 1, min(_NOISE_ROWS, h)).astype(int)])
    lo, hi = _order_statistics(rows[:, ::8].ravel(), (0.02, 0.98))
    dark, bright = np.empty(rows.size, np.float32), np.empty(rows.size, np.float32)
    nd, nb = K.noise_samples(rows, 0.5 * (lo + hi), dark, bright)
    return tuple(1.4826 * _order_statistics(v[:n], (0.5,))[0] if n else 0.0 for v, n in ((dark, nd), (bright, nb)))


def _order_statistics(values: np.ndarray, fractions) -> list[float]:
    """The order statistics of ``values`` at the given fractions of its length (np.partition: linear time)."""
    ks = [min(int(f * values.size), values.size - 1) for f in fractions]
    part = np.partition(values, ks)
    return [float(part[k]) for k in ks]


def window_for_blur(blur_px: float) -> int:
    """Half-width of the area window for an edge blurred by ``blur_px`` (px): 3.5 sigma, at least 3 px."""
    return int(min(max(math.ceil(3.5 * blur_px), 3), 20))


@dataclass(frozen=True)
class Limb:
    """One fitted limb: its line in the image and the scan-line bookkeeping.

    Attributes
    ----------
    side : int
        +1 for the limb on the ``+n`` side of the predicted axis, -1 for the other.
    fit : LineFit or None
        In scan coordinates (``y`` the scan line, ``x`` the position along it).
    point_px, direction_px : ndarray, shape (2,)
        A point of the line (at ``fit.y0``) and its unit direction (oriented along the axis).
    rms_px : float
        RMS perpendicular residual (px).
    planned, blocked, outside : int
        Scan lines planned, left out for another object's silhouette, left out at the image border.
    """

    side: int
    fit: LineFit | None
    point_px: np.ndarray | None
    direction_px: np.ndarray | None
    rms_px: float
    planned: int
    blocked: int
    outside: int


@dataclass(frozen=True)
class Limbs:
    """The axis line of one object in one view, from its limbs.

    Attributes
    ----------
    point_px : ndarray, shape (2,)
        ``m0``: a point of the axis line, in the middle of the measured limbs.
    t, n : ndarray, shape (2,)
        Unit axis into the body and its left normal.
    phi_rad, phi_std_rad : float
        The paper's image angle ``atan2(t_u, -t_v)`` and its standard deviation.
    lateral_std_px : float
        Standard deviation of the axis line's position across itself at ``m0``.
    half_width_px : float
    half_width_std_px : float or None
        None when the width was not measured (one limb only).
    limbs : tuple of Limb
        Both sides, fitted or not.
    blur_px : float
        Median blur of the limb edges (px, across the edge).
    rows : bool
        The limbs were scanned along image rows (columns otherwise).
    """

    point_px: np.ndarray
    t: np.ndarray
    n: np.ndarray
    phi_rad: float
    phi_std_rad: float
    lateral_std_px: float
    half_width_px: float
    half_width_std_px: float | None
    limbs: tuple[Limb, ...]
    blur_px: float
    rows: bool

    def lateral_var_at(self, s_px: float) -> float:
        """Variance of the axis line's lateral position ``s_px`` along ``t`` from ``m0`` (px²)."""
        return self.lateral_std_px**2 + (s_px * self.phi_std_rad) ** 2

    @property
    def fitted(self) -> tuple[Limb, ...]:
        return tuple(limb for limb in self.limbs if limb.fit is not None)

    @property
    def blocked_fraction(self) -> float:
        planned = sum(limb.planned for limb in self.limbs)
        return sum(limb.blocked for limb in self.limbs) / planned if planned else 0.0


@dataclass(frozen=True)
class Cap:
    """The end point of one object in one view, from its cap.

    Attributes
    ----------
    end_px : ndarray, shape (2,), or None
        None when too few cap edge points were found.
    cov_px : ndarray, shape (2, 2), or None
        Covariance of ``end_px`` (px²).
    offset_px : float
        Position of the end point along the axis from ``Limbs.point_px`` (px).
    count : int
        Cap edge points used.
    rms_px : float
        Their RMS residual along the axis (px).
    planned, blocked, outside : int
        Scan lines planned, left out for another object, left out at the image border.
    """

    end_px: np.ndarray | None
    cov_px: np.ndarray | None
    offset_px: float
    count: int
    rms_px: float
    planned: int
    blocked: int
    outside: int


# --- scan geometry -------------------------------------------------------------


def scan_to_image(y, x, rows: bool):
    """Image points (u, v) of scan coordinates (line ``y``, position ``x``) on rows (``rows``) or columns."""
    if np.ndim(y) == 0:
        return np.array([x, y]) if rows else np.array([y, x])
    return np.stack([x, y], axis=-1) if rows else np.stack([y, x], axis=-1)


def _along(vec, rows: bool):
    """(y, x) components of an image vector for scan lines that are rows (y = v, x = u) or columns."""
    return (vec[1], vec[0]) if rows else (vec[0], vec[1])


def _free_segments(others: list[ViewOutline], y, x_pred, reach: float, clearance: float, rows: bool):
    """The part of each scan segment ``x_pred +- reach`` on line ``y`` that stays ``clearance`` away from other silhouettes.

    Another object's silhouette is taken as the half-band ``|mu| <= w``,
    ``lambda >= -sqrt(t^T M t)`` of its predicted outline (it contains the end
    ellipse), dilated by ``clearance``: convex, so each line crosses it in one
    interval.  An interval that holds the predicted edge ``x_pred`` blocks the
    line (an empty segment); one on either side of it ends the segment there.

    Returns
    -------
    seg_lo, seg_hi : ndarray (N,)
        Columns (or rows) of the free segments; -inf / inf where nothing
        else is near, ``seg_lo >= seg_hi`` for a blocked line.
    """
    seg_lo = np.full(len(y), -np.inf)
    seg_hi = np.full(len(y), np.inf)
    if not len(y):
        return seg_lo, seg_hi
    for o in others:
        n = o.n
        ty, tx = _along(o.t, rows)
        ny, nx = _along(n, rows)
        ey, ex = _along(o.end_px, rows)
        # the scan segments' centres lie on a straight line: test its two ends first (all lines far away)
        ends = [((y[k] - ey), x_pred[k] - ex) for k in (0, -1)]
        lam = [dy * ty + dx * tx for dy, dx in ends]
        mu = [dy * ny + dx * nx for dy, dx in ends]
        if (max(lam) + reach < -(o.cap_depth_px + clearance)
                or min(mu) - reach > o.half_width_px + clearance or max(mu) + reach < -(o.half_width_px + clearance)):
            continue
        # mu(x) = (x - ex) nx + (y - ey) ny;  lam(x) = (x - ex) tx + (y - ey) ty
        lo = np.full(len(y), -np.inf)
        hi = np.full(len(y), np.inf)
        for coef, base, bound_lo, bound_hi in (
            (nx, (y - ey) * ny, -(o.half_width_px + clearance), o.half_width_px + clearance),
            (tx, (y - ey) * ty, -(o.cap_depth_px + clearance), np.inf),
        ):
            if abs(coef) < 1e-12:
                inside = (base >= bound_lo) & (base <= bound_hi)
                lo = np.where(inside, lo, np.inf)
                continue
            xa = ex + (bound_lo - base) / coef
            xb = ex + (bound_hi - base) / coef
            lo = np.maximum(lo, np.minimum(xa, xb))
            hi = np.minimum(hi, np.maximum(xa, xb))
        crossed = lo <= hi
        blocked = crossed & (lo <= x_pred) & (hi >= x_pred)
        seg_lo = np.where(crossed & (hi < x_pred), np.maximum(seg_lo, hi), seg_lo)
        seg_hi = np.where(crossed & (lo > x_pred), np.minimum(seg_hi, lo), seg_hi)
        seg_lo[blocked] = np.inf
    return seg_lo, seg_hi


def _scan(image, rows: bool, y, x_pred, sign: int, radius: float, window: int, params: MeasureParams, others, noise):
    """Run the kernel on the planned lines; returns (y, x, blur, outside count, blocked count) of the accepted edge points."""
    img = image if rows else image.T
    reach = radius + window + params.levels_px
    x_pred = np.ascontiguousarray(x_pred, dtype=np.float64)
    # another object's edge is blurred over the window too: keep the segments clear of it by the margin and the window
    seg_lo, seg_hi = _free_segments(others, y, x_pred, reach, params.margin_px + window, rows)
    lines = y.astype(np.int64)
    m = len(lines)
    pos, con, blur = np.empty(m), np.empty(m), np.empty(m)
    flag = np.empty(m, dtype=np.int64)
    if m:
        K.scan_edges(img, lines, x_pred, seg_lo, seg_hi, sign, float(radius), int(window),
                     int(params.levels_px), float(params.max_spread), _RELATIVE_CONTRAST, float(noise[0]), float(noise[1]), pos, con,
                     blur, flag)
    counts = np.bincount(flag, minlength=K.SKIPPED + 1)
    good = flag == K.OK
    return y[good], pos[good], blur[good], int(counts[K.OUTSIDE]), int(counts[K.SKIPPED])


# --- limbs -----------------------------------------------------------------------


def _limb_rows(guess: ViewOutline, side: int, start: float, length: float, rows: bool, max_lines: int, n_lines: int):
    """Integer scan lines along one predicted limb and the predicted edge on each.

    The lines within the image (``0 .. n_lines - 1``) are kept, at most
    ``max_lines`` of them, evenly spaced.
    """
    t, n = guess.t, guess.n
    base = guess.end_px + side * guess.half_width_px * n
    ty, tx = _along(t, rows)
    by, bx = _along(base, rows)
    y_a, y_b = by + start * ty, by + (start + length) * ty
    y0, y1 = max(math.ceil(min(y_a, y_b)), 0), min(math.floor(max(y_a, y_b)), n_lines - 1)
    step = max(1, math.ceil((y1 - y0 + 1) / max_lines))
    y = np.arange(y0, y1 + 1, step, dtype=np.float64)
    lam = (y - by) / ty
    return y, bx + lam * tx


def _fit_limb(image, guess: ViewOutline, side: int, rows: bool, window: int, radius: float, params, others, noise) -> tuple[Limb, np.ndarray]:
    t, n = guess.t, guess.n
    corner = abs(float(t @ guess.cap_px @ n)) / guess.half_width_px
    start = corner + radius + window + params.levels_px + 2.0
    length = params.limb_length_diameters * 2.0 * guess.half_width_px
    y, x_pred = _limb_rows(guess, side, start, length, rows, params.max_limb_lines, image.shape[0 if rows else 1])
    ny, nx = _along(n, rows)
    # the silhouette lies on the -side*n side of the limb: dark at lower x when side * n_x > 0
    sign = 1 if side * nx > 0 else -1
    ys, xs, blur, outside, blocked = _scan(image, rows, y, x_pred, sign, radius, window, params, others, noise)
    fit = fit_line(ys, xs, min_points=params.min_points)
    rms = fit.rms_px / math.sqrt(1.0 + fit.b**2) if fit is not None else math.nan  # perpendicular to the line
    if fit is None or rms > params.max_rms_px:
        return Limb(side, None, None, None, math.nan, len(y), blocked, outside), blur
    direction = scan_to_image(1.0, fit.b, rows)
    direction = direction / np.linalg.norm(direction)
    if direction @ t < 0:
        direction = -direction
    point = scan_to_image(fit.y0, fit.a, rows)
    return Limb(side, fit, point, direction, rms, len(y), blocked, outside), blur


def measure_limbs(
    image, guess: ViewOutline, others: list[ViewOutline], params: MeasureParams, *, window: int, radius: float,
    noise: tuple[float, float],
) -> tuple[Limbs | None, tuple[Limb, Limb]]:
    """Fit both limbs of one object near ``guess``.

    Returns the axis line (None when neither limb could be fitted) and both
    :class:`Limb` records (their scan-line counts say why one failed).

    Parameters
    ----------
    image : ndarray (H, W)
    guess : ViewOutline
        The predicted outline (from the track, or a first detection).
    others : list of ViewOutline
        The other objects' predicted outlines in this view (their silhouettes are avoided).
    params : MeasureParams
    window : int
        Half-width of the kernel's area window (:func:`window_for_blur`).
    radius : float
        Search radius around the predicted limbs (px).
    noise : (float, float)
        The image's noise at its dark and bright levels (:func:`level_noise`).
    """
    rows = abs(guess.t[1]) >= abs(guess.t[0])
    limbs, blurs = [], []
    for side in (1, -1):
        limb, blur = _fit_limb(image, guess, side, rows, window, radius, params, others, noise)
        limbs.append(limb)
        blurs.append(blur)
    fitted = [limb for limb in limbs if limb.fit is not None]
    if not fitted:
        return None, tuple(limbs)
    blur_all = np.concatenate(blurs)
    slope_blur = float(np.median(blur_all)) if blur_all.size else math.nan
    if len(fitted) == 2:
        left, right = limbs  # +n and -n sides of the guess
        fl, fr = left.fit, right.fit
        yc = 0.5 * (fl.y0 + fr.y0)
        b = 0.5 * (fl.b + fr.b)
        sec = math.sqrt(1.0 + b * b)
        xl, xr = float(fl.at(yc)), float(fr.at(yc))
        var_l, var_r = fl.var_at(yc), fr.var_at(yc)
        point = scan_to_image(yc, 0.5 * (xl + xr), rows)
        half = abs(xr - xl) / (2.0 * sec)
        half_std = math.sqrt(var_l + var_r) / (2.0 * sec)
        lateral_std = half_std
        var_b = 0.25 * (fl.var_b + fr.var_b)
    else:
        (limb,) = fitted
        f = limb.fit
        b = f.b
        sec = math.sqrt(1.0 + b * b)
        direction = scan_to_image(1.0, b, rows) / sec
        nn = np.array([-direction[1], direction[0]])
        if nn @ guess.n < 0:
            nn = -nn
        point = limb.point_px - limb.side * guess.half_width_px * nn
        half, half_std = guess.half_width_px, None
        lateral_std = math.sqrt(f.var_a) / sec
        var_b = f.var_b
        yc = f.y0
    t = scan_to_image(1.0, b, rows) / sec
    if t @ guess.t < 0:
        t = -t
    n = np.array([-t[1], t[0]])
    phi = math.atan2(t[0], -t[1])
    phi_std = math.sqrt(var_b) / (1.0 + b * b)
    # the kernel's blur is along the scan line; across the edge it is shorter by the secant
    return Limbs(point, t, n, phi, phi_std, lateral_std, half, half_std, tuple(limbs), slope_blur / sec, rows), tuple(limbs)


# --- cap ---------------------------------------------------------------------------


def _cap_lines(limbs: Limbs, curve: CapCurve, offset: float, fraction: float, rows: bool):
    """Integer scan lines across the cap and the predicted cap position on each."""
    m0, t, n = limbs.point_px, limbs.t, limbs.n
    ty, tx = _along(t, rows)
    ny, nx = _along(n, rows)
    my, mx = _along(m0, rows)
    mu_max = fraction * limbs.half_width_px
    y_ends = [my + (offset + float(curve.offset(mu))) * ty + mu * ny for mu in (-mu_max, mu_max)]
    y = np.arange(math.ceil(min(y_ends)), math.floor(max(y_ends)) + 1, dtype=np.float64)
    mu = np.clip((y - my - offset * ty) / ny, -mu_max, mu_max) if abs(ny) > 1e-9 else np.zeros_like(y)
    for _ in range(4):  # Newton on y(mu) = y
        yy = my + (offset + curve.offset(mu)) * ty + mu * ny
        mu = np.clip(mu - (yy - y) / (curve.slope(mu) * ty + ny), -mu_max, mu_max)
    lam = offset + curve.offset(mu)
    yy = my + lam * ty + mu * ny
    keep = np.abs(yy - y) < 0.5
    return y[keep], (mx + lam * tx + mu * nx)[keep]


def measure_cap(
    image, limbs: Limbs, cap_px, offset_px: float, others: list[ViewOutline], params: MeasureParams, *, window: int, radius: float,
    noise: tuple[float, float],
) -> Cap:
    """The end point on the axis line of ``limbs`` from the cap's edge points (``end_px`` None when too few were found).

    Parameters
    ----------
    image : ndarray (H, W)
    limbs : Limbs
        The measured axis line.
    cap_px : array_like, shape (2, 2)
        The end ellipse ``M`` (from the 3-D axis and diameter); rescaled to the measured half-width.
    offset_px : float
        Predicted position of the end point along ``limbs.t`` from ``limbs.point_px``.
    others : list of ViewOutline
        The other objects' predicted outlines (their silhouettes are avoided).
    params : MeasureParams
    window : int
    radius : float
        Search radius around the predicted cap curve (px).
    noise : (float, float)
        The image's noise at its dark and bright levels (:func:`level_noise`).
    """
    m0, t, n = limbs.point_px, limbs.t, limbs.n
    m = np.asarray(cap_px, dtype=np.float64)
    curve = CapCurve.of(m * (limbs.half_width_px**2 / float(n @ m @ n)), t, n)
    rows = not limbs.rows  # across the limbs' scan direction
    y, x_pred = _cap_lines(limbs, curve, offset_px, params.cap_fraction, rows)
    ty, tx = _along(t, rows)
    ny, nx = _along(n, rows)
    # inside (dark) lies along +t: the level falls with x when t_x > 0
    sign = -1 if tx > 0 else 1
    ys, xs, _, outside, blocked = _scan(image, rows, y, x_pred, sign, radius, window, params, others, noise)
    need = max(params.min_points // 2, int(0.2 * len(y)), 5)
    missing = Cap(None, None, math.nan, len(ys), math.nan, len(y), blocked, outside)
    if len(ys) < need:
        return missing
    p = scan_to_image(ys, xs, rows) - m0
    lam, mu = p @ t, p @ n
    inside = np.abs(mu) < limbs.half_width_px
    s = lam - curve.offset(mu)
    ds_dx = tx - curve.slope(mu) * nx
    loc = fit_location(s[inside], (ds_dx**2)[inside], min_points=need)
    if loc is None:
        return missing
    end = m0 + loc.value * t
    lat_var = limbs.lateral_var_at(loc.value)
    cov = loc.std**2 * np.outer(t, t) + lat_var * np.outer(n, n)
    return Cap(end, cov, loc.value, loc.count, loc.rms, len(y), blocked, outside)
