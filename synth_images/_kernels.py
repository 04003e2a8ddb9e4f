"""Compiled kernels of the renderer: per-pixel coverage in the edge bands and the noisy output pass.

Each dark shape of a view is the orthographic silhouette of a finite
cylinder: the end ellipse ``E`` (the image of the end disk) swept along the
projected axis ``Delta``, i.e. the convex hull ``H`` of the ellipses at
both ends.  Its outline is two straight limb segments (the tangents of
``E`` parallel to the projected axis) and two outer half-ellipse arcs.
(Dust specks are the same shape with ``Delta = 0`` and a circle.)

Coverage of a pixel
-------------------
A pixel at signed distance ``d`` from a straight edge with outward unit
normal ``n`` (``d > 0`` outside), integrated over the unit pixel square and
blurred by a Gaussian of standard deviation ``sigma``, is covered by

    c(d) = E[ Phi((-d - U) / sigma) ],   U = n . delta,  delta uniform in the pixel,

where ``U`` (the projection of the pixel square on ``n``) is the sum of two
uniform variables of widths ``w1 = max(|n_u|, |n_v|)`` and
``w2 = min(|n_u|, |n_v|)``.  Twice integrating the blurred step gives the
closed form

    c(d) = [Psi(y + s) - Psi(y + r) - Psi(y - r) + Psi(y - s)] / (w1 w2),
    y = -d,  s = (w1 + w2) / 2,  r = (w1 - w2) / 2,
    Psi(x) = sigma^2 psi(x / sigma),  psi(t) = (t^2 + 1)/2 Phi(t) + t phi(t) / 2,

(``Psi(x) = max(x, 0)^2 / 2`` for ``sigma = 0``: the exact area of the
pixel on the inside of the line; for ``w2 -> 0`` the first difference of
``Psi'`` is used).  This is exact for straight edges at any blur, so the
limbs are rendered exactly.  ``psi`` and ``psi'`` come from tables on
[-8, 8] with spacing 1/64, interpolated by cubic Hermite polynomials
(interpolation error 4e-11 in ``psi``).

On the curved arcs the same formula is applied at the distance to the
nearest outline point, shifted by the curvature term
``kappa (sigma^2 + 1/12) / 2`` (the second-order effect of a boundary of
curvature ``kappa`` under a blur of variance ``sigma^2`` plus the pixel's
1/12), so the arcs are right to second order in the curvature.  Where the
arc turns within the blur or the pixel (the two tips of a thin end ellipse,
where it meets the limbs) ``kappa sigma_t`` is capped at 0.3 and the
corner comes out rounded: up to 0.2 in coverage in the one or two pixels
at each tip (measured in ``tests/synth_images/test_coverage.py``).  The
blur of a body varies along its axis; a run of limb pixels along a row
uses the blur at its first pixel.

Transmission and output
-----------------------
Each shape ``k`` transmits ``t_k = 1 - opacity_k c_k``; shapes at different
depths blur with their own ``sigma`` and their transmissions multiply, so
overlapping silhouettes (mutual blocking) stay dark and an edge hidden
behind another silhouette disappears.  The expected signal of a pixel is
``mu = black + S0 Vu[u] Vv[v] T`` (DN) with the separable vignetting
``Vu Vv``, and its noise has variance ``read_var + gain (mu - black)``
(read noise plus shot noise in the Gaussian approximation of Poisson
statistics, ``gain`` in DN per electron).  The standard normal sample of a
pixel is read from a precomputed field, see :mod:`synth_images._noise`.

Harsher images
--------------
:func:`render_view_harsh` draws the bodies back to front and composites a
relative radiance ``R <- R t_k + e_k`` (``R = 1`` for the bare back light,
``e_k`` a body's specular stripe, :func:`_stripe_run`), so that a body in
front hides the stripe of one behind; it does so at each of the exposure's
instants and averages them (motion blur), then multiplies by the dust's
transmission (the specks are still and in front of everything: drawn once),
the illumination field ``F(X, Y)`` (evaluated per pixel, a quadratic in ``X``
along each row) and the vignetting, and adds the noise as above with ``S0``
times the frame's lamp brightness.
"""

from __future__ import annotations

import math

import numba
import numpy as np
from scipy.special import ndtr

__all__ = ["NPARAM", "NSTRIPE", "psi_tables", "layer_spans", "render_view", "render_view_harsh", "coverage_at"]

# --- layout of one shape's parameter vector (all in px of the view) --------
P0X, P0Y = 0, 1  # image of the end-disk centre
TX, TY = 2, 3  # unit projected axis t (into the body)
LEN = 4  # |Delta|, projected length of the body
ETX, ETY = 5, 6  # tangent point e_T of the end ellipse (support point along n = perp(t))
WH = 7  # half-width: support of E along n
LT = 8  # e_T . t
E1X, E1Y = 9, 10  # major axis of E (unit); minor axis is perp(e1)
AX, BX = 11, 12  # semi-axes a >= b >= 0
OPA = 13  # opacity (1 for parts, < 1 for dust)
SIG0, KDEF, DEP0, DDEP = 14, 15, 16, 17  # sigma(s) = hypot(SIG0, KDEF * (DEP0 + DDEP * s))
BAND = 18  # half-width of the edge band, px
HT = 19  # support of E along t
CW = 20  # margin of the deep interior along the oblique axis
LW1, LW2 = 21, 22  # pixel-square projection widths w1 >= w2 for the limb normal
ROW0, ROW1 = 23, 24  # rows the dilated shape can touch
INVA, INVB, INVWH = 25, 26, 27  # 1/a, 1/b (0 for a flat ellipse), 1/WH
INVW = 28  # 1 / (LW1 LW2), or 1 / LW1 when LW2 < 1e-3 (the first-difference form)
SAMP = 29  # (cos th_k, sin th_k) of _NSAMP samples along the outer arc of the end disk
_NSAMP = 17  # the samples include both arc ends (the tangent points)
NPARAM = SAMP + 2 * _NSAMP

# --- layout of one specular stripe's parameter vector (px of the view) ------
S_Q0X, S_Q0Y = 0, 1  # start of the stripe (the end disk's rim)
S_TX, S_TY = 2, 3  # unit direction along the body
S_LEN = 4  # length (px)
S_PEAK = 5  # peak radiance in focus (fraction of the back light); 0: no stripe
S_WIDTH = 6  # standard deviation across it in focus (px)
S_SIG0, S_KDEF, S_DEP0, S_DDEP = 7, 8, 9, 10  # the body's blur along it, as SIG0 .. DDEP
S_BAND = 11  # half-width of the band drawn (px)
S_ROW0, S_ROW1 = 12, 13  # rows it can touch
NSTRIPE = 14

_FLAT_B = 1e-3  # end ellipse thinner than this (px) is treated as a segment
_T_MAX = 8.0  # psi tables span [-T_MAX, T_MAX]
_T_STEP = 1.0 / 64.0
_BAND_SIGMAS = 4.0  # tail beyond the band: Phi(-4) = 3.2e-5 of the background
_KAPPA_CAP = 0.3
_ARC_STEP = math.pi / (_NSAMP - 1)


def psi_tables() -> np.ndarray:
    """Tables of ``psi``, ``psi'`` and ``Phi`` on ``[-8, 8]``, shape (3, 1025)."""
    t = np.linspace(-_T_MAX, _T_MAX, int(round(2 * _T_MAX / _T_STEP)) + 1)
    phi = np.exp(-0.5 * t * t) / math.sqrt(2 * math.pi)
    cdf = ndtr(t)
    return np.stack([0.5 * (t * t + 1) * cdf + 0.5 * t * phi, t * cdf + phi, cdf])


@numba.njit(cache=True)
def _hermite(tab, row, drow, t):
    """Cubic Hermite interpolation of tab[row] with derivative tab[drow] at t (|t| < T_MAX)."""
    x = (t + _T_MAX) * (1.0 / _T_STEP)
    i = int(x)
    f = x - i
    y0 = tab[row, i]
    y1 = tab[row, i + 1]
    m0 = tab[drow, i] * _T_STEP
    m1 = tab[drow, i + 1] * _T_STEP
    g = 1.0 - f
    return g * g * ((1.0 + 2.0 * f) * y0 + f * m0) + f * f * ((3.0 - 2.0 * f) * y1 - g * m1)


@numba.njit(cache=True)
def _psi2(x, sigma, inv_sigma, tab):
    """Second antiderivative of the blurred step, Psi(x)."""
    if sigma <= 0.0:
        return 0.5 * x * x if x > 0.0 else 0.0
    t = x * inv_sigma
    if t <= -_T_MAX:
        return 0.0
    if t >= _T_MAX:
        return 0.5 * (x * x + sigma * sigma)
    return sigma * sigma * _hermite(tab, 0, 1, t)


@numba.njit(cache=True)
def _psi1(x, sigma, inv_sigma, tab):
    """First antiderivative of the blurred step, Psi'(x)."""
    if sigma <= 0.0:
        return x if x > 0.0 else 0.0
    t = x * inv_sigma
    if t <= -_T_MAX:
        return 0.0
    if t >= _T_MAX:
        return x
    return sigma * _hermite(tab, 1, 2, t)


@numba.njit(cache=True)
def _edge_coverage(d, w1, w2, sigma, tab):
    """Coverage of a pixel at signed distance d (px, > 0 outside) from a straight edge.

    w1 >= w2 are the widths of the pixel square projected on the edge
    normal (|n_u| and |n_v| sorted).
    """
    y = -d
    inv_sigma = 1.0 / sigma if sigma > 0.0 else 0.0
    if w2 < 1e-3:
        c = (_psi1(y + 0.5 * w1, sigma, inv_sigma, tab) - _psi1(y - 0.5 * w1, sigma, inv_sigma, tab)) / w1
    else:
        s = 0.5 * (w1 + w2)
        r = 0.5 * (w1 - w2)
        c = (
            _psi2(y + s, sigma, inv_sigma, tab)
            - _psi2(y + r, sigma, inv_sigma, tab)
            - _psi2(y - r, sigma, inv_sigma, tab)
            + _psi2(y - s, sigma, inv_sigma, tab)
        ) / (w1 * w2)
    if c < 0.0:
        return 0.0
    if c > 1.0:
        return 1.0
    return c


@numba.njit(cache=True)
def _widths(nx, ny):
    ax = abs(nx)
    ay = abs(ny)
    return (ax, ay) if ax > ay else (ay, ax)


@numba.njit(cache=True)
def _turn(c, s, step):
    """Rotate the unit vector (c, s) by a small angle (|step| <= pi/16: Taylor series to step^7)."""
    d2 = step * step
    cd = 1.0 - d2 * (0.5 - d2 * (1.0 / 24.0 - d2 * (1.0 / 720.0)))
    sd = step * (1.0 - d2 * (1.0 / 6.0 - d2 * (1.0 / 120.0 - d2 * (1.0 / 5040.0))))
    c, s = c * cd - s * sd, s * cd + c * sd
    nrm = 1.5 - 0.5 * (c * c + s * s)  # one Newton step back to unit length
    return c * nrm, s * nrm


@numba.njit(cache=True)
def _arc_descend(sh, sign, p1, p2, a, b, k):
    """Newton steps on D'(th) = 0 (D the squared distance to (p1, p2)) from sample ``k`` of an outer half ellipse,
    staying within one sample spacing of it (see :func:`_arc_nearest`), up to 16 of them, until one is below 1e-6.

    Returns (D, c, s), never worse than the sample itself.
    """
    c0 = sign * sh[SAMP + 2 * k]
    s0 = sign * sh[SAMP + 2 * k + 1]
    lo = -_ARC_STEP if k > 0 else 0.0
    hi = _ARC_STEP if k < _NSAMP - 1 else 0.0
    c, s = c0, s0
    moved = 0.0
    ab = a * a - b * b
    for _ in range(16):
        f = ab * s * c - a * p1 * s + b * p2 * c  # -D'/2
        fp = ab * (c * c - s * s) - a * p1 * c - b * p2 * s  # -D''/2
        if fp < 0.0:
            step = -f / fp
        else:
            step = 0.25 * _ARC_STEP if f > 0.0 else -0.25 * _ARC_STEP
        if moved + step < lo:
            step = lo - moved
        if moved + step > hi:
            step = hi - moved
        moved += step
        c, s = _turn(c, s, step)
        if abs(step) < 1e-6:  # the distance is stationary: its error is ~ a step^2
            break
    ex = p1 - a * c
    ey = p2 - b * s
    dd = ex * ex + ey * ey
    ex0 = p1 - a * c0
    ey0 = p2 - b * s0
    d0 = ex0 * ex0 + ey0 * ey0
    if dd > d0:
        return d0, c0, s0
    return dd, c, s


@numba.njit(cache=True)
def _arc_nearest(sh, sign, p1, p2, a, b):
    """Nearest point of an outer half ellipse to (p1, p2), principal frame.

    The arc is {(a c, b s)} for the unit vectors (c, s) = sign * samples
    (sign -1 for the far disk, whose outer arc is the opposite half).
    Descends (:func:`_arc_descend`) from the best of the _NSAMP samples and
    from the better of its two neighbours, and keeps the nearer point: near
    the tips of a thin ellipse the distance can have a minimum at the arc's
    end sample and the nearest one between it and its neighbour, out of the
    end sample's reach.

    Returns (distance, c, s).
    """
    best = 1e300
    kbest = 0
    before = 1e300  # the distance of the sample before kbest
    after = 1e300  # ... after it
    prev = 1e300
    for k in range(_NSAMP):
        ex = p1 - a * sign * sh[SAMP + 2 * k]
        ey = p2 - b * sign * sh[SAMP + 2 * k + 1]
        dd = ex * ex + ey * ey
        if k == kbest + 1:
            after = dd
        if dd < best:
            best = dd
            kbest = k
            before = prev
            after = 1e300
        prev = dd
    dd, c, s = _arc_descend(sh, sign, p1, p2, a, b, kbest)
    if kbest == 0:
        k2 = 1
    elif kbest == _NSAMP - 1:
        k2 = _NSAMP - 2
    else:
        k2 = kbest - 1 if before < after else kbest + 1
    dd2, c2, s2 = _arc_descend(sh, sign, p1, p2, a, b, k2)
    if dd2 < dd:
        return math.sqrt(dd2), c2, s2
    return math.sqrt(dd), c, s


@numba.njit(cache=True)
def _arc_refine(p1, p2, a, b, c, s, on_arc_t1, on_arc_t2, sign):
    """Newton steps from (c, s), the previous pixel's nearest point on the same arc.

    Returns (distance, c, s, ok); ok is False when the steps do not settle
    within 4 iterations or leave the arc (then the caller searches afresh).
    """
    ab = a * a - b * b
    for _ in range(4):
        f = ab * s * c - a * p1 * s + b * p2 * c
        fp = ab * (c * c - s * s) - a * p1 * c - b * p2 * s
        if not fp < 0.0:
            return 0.0, c, s, False
        step = -f / fp
        if abs(step) > _ARC_STEP:
            return 0.0, c, s, False
        c, s = _turn(c, s, step)
        if abs(step) < 1e-6:  # converged: the distance is stationary, its error ~ a step^2
            # still on the outer arc: normal (b c, a s) against t (sign +1) or along it (far disk)
            if sign * (b * c * on_arc_t1 + a * s * on_arc_t2) > 0.0:
                return 0.0, c, s, False
            ex = p1 - a * c
            ey = p2 - b * s
            return math.sqrt(ex * ex + ey * ey), c, s, True
    return 0.0, c, s, False


@numba.njit(cache=True)
def _segment_distance(x, y, qx, qy, tx, ty, length):
    """Distance from (x, y) to the segment q + s t, s in [0, length]; whether the foot is interior; offset."""
    s = (x - qx) * tx + (y - qy) * ty
    interior = True
    if s < 0.0:
        s = 0.0
        interior = False
    elif s > length:
        s = length
        interior = False
    ex = x - qx - s * tx
    ey = y - qy - s * ty
    return math.sqrt(ex * ex + ey * ey), interior, ex, ey


@numba.njit(cache=True)
def _axis_frame(sh, x, y):
    """Unit axis t, its normal n and the coordinates (lam along t, mu along n) of (x, y) from the end point."""
    tx = sh[TX]
    ty = sh[TY]
    px = x - sh[P0X]
    py = y - sh[P0Y]
    return tx, ty, -ty, tx, px, py, px * tx + py * ty, py * tx - px * ty


@numba.njit(cache=True)
def _sigma_at(sh, lam):
    """Blur (px) at axis position lam, clamped to the body: hypot(SIG0, KDEF (DEP0 + DDEP s))."""
    sa = lam if lam > 0.0 else 0.0
    if sa > sh[LEN]:
        sa = sh[LEN]
    dep = sh[KDEF] * (sh[DEP0] + sh[DDEP] * sa)
    return math.sqrt(sh[SIG0] * sh[SIG0] + dep * dep)


@numba.njit(cache=True)
def coverage_at(sh, x, y, tab, hint):
    """Coverage (0..1, before opacity) of pixel centre (x, y) by one shape, blurred and pixel-integrated.

    ``hint`` (6 floats) carries the nearest points found on the two outer
    arcs from one pixel to the next along a row, as ``(c, s, valid)`` each;
    zeros start a fresh search.
    """
    tx, ty, nx, ny, px, py, lam, mu = _axis_frame(sh, x, y)
    length = sh[LEN]
    wh = sh[WH]
    sigma = _sigma_at(sh, lam)
    reach = 0.71 + _BAND_SIGMAS * sigma
    amu = abs(mu)
    if amu > wh + reach or lam < -sh[HT] - reach or lam > length + sh[HT] + reach:
        return 0.0
    lt = abs(sh[LT])
    if length == 0.0 and sh[AX] == sh[BX]:
        # a disk (dust speck): the distance is radial
        rad = math.sqrt(px * px + py * py)
        d = rad - sh[AX]
        if d >= reach:
            return 0.0
        if d <= -reach:
            return 1.0
        var_t = sigma * sigma + 1.0 / 12.0
        kap = min(1.0 / sh[AX], _KAPPA_CAP / math.sqrt(var_t))
        if rad > 0.0:
            w1, w2 = _widths(px / rad, py / rad)
        else:
            w1, w2 = 1.0, 0.0
        return _edge_coverage(d + 0.5 * kap * var_t, w1, w2, sigma, tab)
    if lam > lt + reach and lam < length - lt - reach:
        # between the end arcs: only the limbs are within reach
        d = amu - wh
        if d >= reach:
            return 0.0
        if d <= -reach:
            return 1.0
        return _edge_coverage(d, sh[LW1], sh[LW2], sigma, tab)

    a = sh[AX]
    b = sh[BX]
    e1x = sh[E1X]
    e1y = sh[E1Y]
    flat = b < _FLAT_B
    near0 = lam <= lt + reach  # within reach of the end disk's arc (its points have lam <= lt)
    near1 = lam >= length - lt - reach  # ... of the far disk's arc
    q1 = q2 = r1 = r2 = 0.0
    if near0:  # principal-frame coordinates about the end disk's centre
        q1 = px * e1x + py * e1y
        q2 = -px * e1y + py * e1x
    if near1:  # ... about the far disk's centre
        fx = px - length * tx
        fy = py - length * ty
        r1 = fx * e1x + fy * e1y
        r2 = -fx * e1y + fy * e1x

    beta = mu * sh[INVWH]
    alpha = lam - beta * sh[LT]
    inside = abs(beta) <= 1.0 and alpha >= 0.0 and alpha <= length
    if amu < wh - reach and alpha > sh[CW] and alpha < length - sh[CW]:
        return 1.0  # deep inside the parallelogram: the limbs and both arcs are beyond reach
    if not flat:
        ia = sh[INVA]
        ib = sh[INVB]
        # inside an end ellipse but outside the parallelogram means near that end (alpha < 0 or > length)
        lim = (1.0 - reach * ib) ** 2 if b > reach else -1.0  # a ball of radius (1 - k) b fits around k E
        if near0:
            g0 = (q1 * ia) ** 2 + (q2 * ib) ** 2
            if g0 <= lim:
                return 1.0
            inside = inside or g0 <= 1.0
        if near1:
            g1 = (r1 * ia) ** 2 + (r2 * ib) ** 2
            if g1 <= lim:
                return 1.0
            inside = inside or g1 <= 1.0

    dmin = 1e300
    onx = nx
    ony = ny
    if amu > wh - reach:  # limb segments (both are farther than reach otherwise)
        etx = sh[ETX]
        ety = sh[ETY]
        dmin, interior, ex, ey = _segment_distance(px, py, etx, ety, tx, ty, length)
        onx, ony = (nx, ny) if interior else (ex, ey)
        d2, interior2, ex2, ey2 = _segment_distance(px, py, -etx, -ety, tx, ty, length)
        if d2 < dmin:
            dmin = d2
            onx, ony = (-nx, -ny) if interior2 else (ex2, ey2)
    kap = 0.0
    # outer arcs
    for end in range(2):
        if end == 0:
            if not near0:
                continue
            u1, u2, sign = q1, q2, 1.0
        else:
            if not near1:
                continue
            u1, u2, sign = r1, r2, -1.0
        if flat:
            dd, inter, exf, eyf = _segment_distance(u1, u2, -a, 0.0, 1.0, 0.0, 2.0 * a)
            if dd < dmin:
                dmin = dd
                kap = 0.0
                if inter:  # the side of the segment facing away from the body
                    side = -e1y * tx + e1x * ty
                    nn1, nn2 = 0.0, (1.0 if (side > 0.0) == (end == 1) else -1.0)
                else:
                    nn1, nn2 = exf, eyf
                onx = nn1 * e1x - nn2 * e1y
                ony = nn1 * e1y + nn2 * e1x
        else:
            ok = False
            if hint[3 * end + 2] > 0.0:
                t1 = tx * e1x + ty * e1y
                t2 = -tx * e1y + ty * e1x
                dd, c, s, ok = _arc_refine(u1, u2, a, b, hint[3 * end], hint[3 * end + 1], t1, t2, sign)
            if not ok:
                dd, c, s = _arc_nearest(sh, sign, u1, u2, a, b)
            hint[3 * end] = c
            hint[3 * end + 1] = s
            hint[3 * end + 2] = 1.0
            if dd < dmin:
                dmin = dd
                nn1 = b * c
                nn2 = a * s
                den = a * a * s * s + b * b * c * c
                kap = a * b / (den * math.sqrt(den))
                onx = nn1 * e1x - nn2 * e1y
                ony = nn1 * e1y + nn2 * e1x
    d = -dmin if inside else dmin
    if d >= reach:
        return 0.0
    if d <= -reach:
        return 1.0
    nrm = math.sqrt(onx * onx + ony * ony)
    if nrm > 0.0:
        inv = 1.0 / nrm
        onx *= inv
        ony *= inv
    else:
        onx, ony = nx, ny
    if kap > 0.0:
        var_t = sigma * sigma + 1.0 / 12.0
        kmax = _KAPPA_CAP / math.sqrt(var_t)
        if kap > kmax:
            kap = kmax
        d += 0.5 * kap * var_t
    w1, w2 = _widths(onx, ony)
    return _edge_coverage(d, w1, w2, sigma, tab)


@numba.njit(cache=True)
def _clip_linear(lo, hi, c0, c1):
    """Intersect [lo, hi] with {x : c0 + c1 x <= 0}."""
    if c1 > 0.0:
        v = -c0 / c1
        if v < hi:
            hi = v
    elif c1 < 0.0:
        v = -c0 / c1
        if v > lo:
            lo = v
    elif c0 > 0.0:
        return 1.0, 0.0
    return lo, hi


@numba.njit(cache=True)
def _row_spans(sh, yrow, width):
    """Pixel columns of row yrow that the dilated shape can touch, and its deep interior, as int ranges."""
    tx = sh[TX]
    ty = sh[TY]
    nx = -ty
    ny = tx
    py = yrow - sh[P0Y]
    # px = x - P0X: lam = px tx + py ty, mu = px nx + py ny
    band = sh[BAND]
    ht = sh[HT]
    wh = sh[WH]
    length = sh[LEN]
    lo, hi = -0.5, width - 0.5
    x0 = sh[P0X]
    # lam >= -ht - band ; lam <= length + ht + band
    lo, hi = _clip_linear(lo, hi, -(-x0 * tx + py * ty) - ht - band, -tx)
    lo, hi = _clip_linear(lo, hi, (-x0 * tx + py * ty) - length - ht - band, tx)
    # |mu| <= wh + band
    lo, hi = _clip_linear(lo, hi, (-x0 * nx + py * ny) - wh - band, nx)
    lo, hi = _clip_linear(lo, hi, -(-x0 * nx + py * ny) - wh - band, -nx)
    if hi < lo:
        return 0, -1, 0, -1
    ilo = int(math.ceil(lo - 1e-9))
    ihi = int(math.floor(hi + 1e-9))
    # deep interior: |mu| <= wh - band, CW <= alpha <= length - CW, alpha = lam - (mu/wh) LT
    dlo, dhi = lo, hi
    mu0 = -x0 * nx + py * ny
    dlo, dhi = _clip_linear(dlo, dhi, mu0 - (wh - band), nx)
    dlo, dhi = _clip_linear(dlo, dhi, -mu0 - (wh - band), -nx)
    k = sh[LT] / wh
    al0 = (-x0 * tx + py * ty) - k * mu0
    al1 = tx - k * nx
    dlo, dhi = _clip_linear(dlo, dhi, sh[CW] - al0, -al1)
    dlo, dhi = _clip_linear(dlo, dhi, al0 - (length - sh[CW]), al1)
    if dhi < dlo or wh <= band:
        return ilo, ihi, 0, -1
    return ilo, ihi, int(math.ceil(dlo)), int(math.floor(dhi))


@numba.njit(cache=True, fastmath=True)
def _output_row(orow, trow, zrow, off, flip, vu, vvr, black, s0, read_var, gain, max_dn):
    """Noisy output of one row from its transmission (float32 arithmetic, vectorised)."""
    n = orow.shape[0]
    top = np.float32(max_dn + 0.5)
    black = np.float32(black + 0.5)  # + 0.5: round to nearest by truncation
    s0 = np.float32(s0 * vvr)
    read_var = np.float32(read_var)
    gain = np.float32(gain)
    zero = np.float32(0.0)
    z = zrow[off : off + n]
    if flip:
        for x in range(n):
            sig = s0 * vu[x] * trow[x]
            v = black + sig + np.sqrt(read_var + gain * sig) * np.float32(z[np.uint64(n - 1 - x)])
            orow[x] = np.int32(min(max(v, zero), top))
    else:
        for x in range(n):
            sig = s0 * vu[x] * trow[x]
            v = black + sig + np.sqrt(read_var + gain * sig) * np.float32(z[x])
            orow[x] = np.int32(min(max(v, zero), top))


@numba.njit(cache=True)
def _inner_columns(sh, yrow, end):
    """Columns ``(lo, hi)`` of row ``yrow`` that :func:`coverage_at` finds covered (exactly 1) before any arc.

    They are the pixels whose centres lie in the end ellipse (``end`` 0) or
    the far one (``end`` 1) shrunk about its centre to ``k E``, ``k = 1 -
    reach / b``, with ``reach`` (plus 1e-6 px for rounding) the largest
    band half-width ``0.71 + 4 sigma`` over the axis positions of that
    ellipse (sigma is convex along the axis: its largest at an end).  Such a
    pixel passes :func:`coverage_at`'s test ``g <= (1 - reach / b)^2`` of
    that end, or, where it is not within reach of that end's arc, lies
    between the arcs with ``|mu| <= k wh <= wh - reach`` (a body longer than
    ``ht + |lt| + reach``): covered either way, without the arcs' hint.
    ``(1, 0)`` (none) for a flat ellipse, a disk, or one thinner than reach.
    """
    length = sh[LEN]
    b = sh[BX]
    ht = sh[HT]
    if end == 0:
        s_lo, s_hi = 0.0, min(ht, length)
    else:
        s_lo, s_hi = max(length - ht, 0.0), length
    reach = 0.71 + _BAND_SIGMAS * max(_sigma_at(sh, s_lo), _sigma_at(sh, s_hi)) + 1e-6
    if not (b >= _FLAT_B and b > reach and length > ht + abs(sh[LT]) + reach):
        return 1, 0
    k = 1.0 - reach * sh[INVB]
    cx = sh[P0X] + end * length * sh[TX]
    py = yrow - (sh[P0Y] + end * length * sh[TY])
    e1x = sh[E1X]
    e1y = sh[E1Y]
    ia2 = sh[INVA] * sh[INVA]
    ib2 = sh[INVB] * sh[INVB]
    # g(x) = (q1 / a)^2 + (q2 / b)^2 <= k^2, a quadratic in px = x - cx
    qa = e1x * e1x * ia2 + e1y * e1y * ib2
    qb = 2.0 * py * e1x * e1y * (ia2 - ib2)
    qc = py * py * (e1y * e1y * ia2 + e1x * e1x * ib2) - k * k
    disc = qb * qb - 4.0 * qa * qc
    if disc <= 0.0:
        return 1, 0
    sq = math.sqrt(disc)
    return int(math.ceil(cx + (-qb - sq) / (2.0 * qa))), int(math.floor(cx + (-qb + sq) / (2.0 * qa)))


@numba.njit(cache=True)
def _shape_run(trow, sh, yrow, x0, x1, tab, hint, fac, fbase):
    """Multiply ``trow[x0:x1+1]`` by the transmission of one shape (pixels of row ``yrow``).

    Where ``fac`` is not empty, each pixel's factor (float64 ``1 - opacity c``)
    is also written to ``fac[fbase + x]`` (on a row of ones, which skips none).

    Pixels between the end arcs (``lt + band < lam < length - lt - band``)
    see only the limbs, whose signed distance is ``|mu| - wh``: a run of such
    pixels (one call) uses the blur of its first one, and when the limb is steeper
    than 45 degrees (``|n_u| = w1``) consecutive pixels share two of the four
    ``Psi`` values of :func:`_edge_coverage` (their abscissae differ by
    exactly ``w1``).  All other pixels go through :func:`coverage_at`, but for
    those deep in an end ellipse (:func:`_inner_columns`), which it would
    find covered.  Pixels already black are skipped: drawing the large occluders first
    (platform, gripper) saves the work behind them.

    Callers pass ``fbase`` as an int64 (``np.int64(0)`` where nothing is
    recorded), never as a literal, which numba would compile as a second
    ``_shape_run``.
    """
    tx, ty, nx, ny, px, py, lam, mu = _axis_frame(sh, float(x0), yrow)
    length = sh[LEN]
    wh = sh[WH]
    band = sh[BAND]
    lt = abs(sh[LT])
    opa = sh[OPA]
    w1 = sh[LW1]
    w2 = sh[LW2]
    rs = 0.5 * (w1 + w2)
    rr = 0.5 * (w1 - w2)
    first_diff = w2 < 1e-3
    inv_w = sh[INVW]
    shares = abs(nx) >= abs(ny)
    for i in range(6):
        hint[i] = 0.0
    valid = False  # the previous pixel's Psi values can be shared
    side = 0.0
    sigma = -1.0  # not yet computed for this run
    inv_sigma = 0.0
    reach = 0.0
    pa = pb = pc = pd = 0.0
    in0, in1 = _inner_columns(sh, yrow, 0)
    far0, far1 = _inner_columns(sh, yrow, 1)
    record = fac.shape[0] > 0
    for x in range(x0, x1 + 1):
        f = 1.0
        if trow[x] == 0.0:  # already black (a shape drawn before covers it): nothing to multiply
            valid = False
            lam += tx
            mu += nx
            continue
        elif lam > lt + band and lam < length - lt - band:
            if sigma < 0.0:
                sigma = _sigma_at(sh, lam)
                inv_sigma = 1.0 / sigma if sigma > 0.0 else 0.0
                reach = 0.71 + _BAND_SIGMAS * sigma
            sgn = 1.0 if mu >= 0.0 else -1.0
            d = sgn * mu - wh
            if d >= reach:
                valid = False
            elif d <= -reach:
                f = 1.0 - opa
                valid = False
            else:
                y = -d
                step_out = sgn * nx > 0.0  # moving to x + 1 goes outward
                if first_diff:
                    if valid and shares and sgn == side:
                        if step_out:
                            pa = pb
                            pb = _psi1(y - 0.5 * w1, sigma, inv_sigma, tab)
                        else:
                            pb = pa
                            pa = _psi1(y + 0.5 * w1, sigma, inv_sigma, tab)
                    else:
                        pa = _psi1(y + 0.5 * w1, sigma, inv_sigma, tab)
                        pb = _psi1(y - 0.5 * w1, sigma, inv_sigma, tab)
                    c = (pa - pb) * inv_w
                else:
                    if valid and shares and sgn == side:
                        if step_out:
                            pa = pc
                            pb = pd
                            pc = _psi2(y - rr, sigma, inv_sigma, tab)
                            pd = _psi2(y - rs, sigma, inv_sigma, tab)
                        else:
                            pc = pa
                            pd = pb
                            pa = _psi2(y + rs, sigma, inv_sigma, tab)
                            pb = _psi2(y + rr, sigma, inv_sigma, tab)
                    else:
                        pa = _psi2(y + rs, sigma, inv_sigma, tab)
                        pb = _psi2(y + rr, sigma, inv_sigma, tab)
                        pc = _psi2(y - rr, sigma, inv_sigma, tab)
                        pd = _psi2(y - rs, sigma, inv_sigma, tab)
                    c = (pa - pb - pc + pd) * inv_w
                if c < 0.0:
                    c = 0.0
                elif c > 1.0:
                    c = 1.0
                f = 1.0 - opa * c
                valid = True
                side = sgn
        else:
            valid = False
            if (x >= in0 and x <= in1) or (x >= far0 and x <= far1):
                f = 1.0 - opa  # coverage_at's 1.0, exactly
            else:
                f = 1.0 - opa * coverage_at(sh, float(x), yrow, tab, hint)
        trow[x] *= f  # (by 1.0 where the shape does not reach: the same value)
        if record:
            fac[fbase + x] = f
        lam += tx
        mu += nx


@numba.njit(cache=True)
def _image_spans(sh, r, w):
    """:func:`_row_spans` of row ``r`` clipped to the image's ``w`` columns (``ihi < ilo``: none; ``dhi < dlo``: no deep interior)."""
    ilo, ihi, dlo, dhi = _row_spans(sh, float(r), w)
    if ilo < 0:
        ilo = 0
    if ihi > w - 1:
        ihi = w - 1
    if dlo < ilo:
        dlo = ilo
    if dhi > ihi:
        dhi = ihi
    return ilo, ihi, dlo, dhi


@numba.njit(cache=True)
def _draw_shape(trow, sh, r, w, tab, hint, nofac):
    """Draw one shape into row ``r`` of ``trow``; returns the range ``(lo, hi)`` of columns it can touch (``hi < lo``: none).

    ``nofac`` is an empty float64 array (:func:`_shape_run` records nothing).
    """
    if r < sh[ROW0] or r > sh[ROW1]:
        return w, -1
    ilo, ihi, dlo, dhi = _image_spans(sh, r, w)
    if ihi < ilo:
        return w, -1
    if dhi >= dlo:
        _shape_run(trow, sh, float(r), ilo, dlo - 1, tab, hint, nofac, np.int64(0))
        deep = trow[dlo : dhi + 1]  # a slice: the loop vectorises
        keep = np.float32(1.0 - sh[OPA])
        for x in range(deep.shape[0]):
            deep[x] *= keep
        _shape_run(trow, sh, float(r), dhi + 1, ihi, tab, hint, nofac, np.int64(0))
    else:
        _shape_run(trow, sh, float(r), ilo, ihi, tab, hint, nofac, np.int64(0))
    return ilo, ihi


@numba.njit(cache=True)
def _draw_row(trow, shapes, stripes, r, w, tab, hint, nofac):
    """Draw every shape (and its stripe, where ``stripes`` has one) into row ``r`` of ``trow``, in order.

    Returns the range ``(lo, hi)`` of columns touched (``hi < lo``: none).
    ``stripes`` has a row per shape or none at all (shape (0, NSTRIPE));
    ``nofac`` is an empty float64 array (:func:`_shape_run` records nothing).
    """
    lo_all = w
    hi_all = -1
    with_stripes = stripes.shape[0] == shapes.shape[0]
    for k in range(shapes.shape[0]):
        ilo, ihi = _draw_shape(trow, shapes[k], r, w, tab, hint, nofac)
        lo_all = min(lo_all, ilo)
        hi_all = max(hi_all, ihi)
        if with_stripes and stripes[k, S_PEAK] > 0.0:
            slo, shi = _stripe_run(trow, stripes[k], float(r), w)
            if shi >= slo:
                lo_all = min(lo_all, slo)
                hi_all = max(hi_all, shi)
    return lo_all, hi_all


@numba.njit(cache=True)
def _stripe_run(trow, st, yrow, width):
    """Add one specular stripe's radiance to row ``yrow`` of ``trow``; returns the columns touched.

    At axis position ``lam`` (px from the stripe's start) and distance ``mu``
    across it, the radiance is ``B s / s_b exp(-mu^2 / (2 s_b^2))
    Phi(lam / s_a) Phi((L - lam) / s_a)`` with ``s_a^2 = sigma^2 + 1/12``
    (the body's blur there and the pixel) and ``s_b^2 = s^2 + s_a^2``.
    """
    if yrow < st[S_ROW0] or yrow > st[S_ROW1]:
        return 0, -1
    tx = st[S_TX]
    ty = st[S_TY]
    nx = -ty
    ny = tx
    py = yrow - st[S_Q0Y]
    x0 = st[S_Q0X]
    band = st[S_BAND]
    lo, hi = -0.5, width - 0.5
    lo, hi = _clip_linear(lo, hi, -(-x0 * tx + py * ty) - band, -tx)
    lo, hi = _clip_linear(lo, hi, (-x0 * tx + py * ty) - st[S_LEN] - band, tx)
    lo, hi = _clip_linear(lo, hi, (-x0 * nx + py * ny) - band, nx)
    lo, hi = _clip_linear(lo, hi, -(-x0 * nx + py * ny) - band, -nx)
    if hi < lo:
        return 0, -1
    ilo = int(math.ceil(lo - 1e-9))
    ihi = int(math.floor(hi + 1e-9))
    if ilo < 0:
        ilo = 0
    if ihi > width - 1:
        ihi = width - 1
    peak = st[S_PEAK]
    s2 = st[S_WIDTH] * st[S_WIDTH]
    length = st[S_LEN]
    for x in range(ilo, ihi + 1):
        px = x - x0
        lam = px * tx + py * ty
        mu = px * nx + py * ny
        sa = lam if lam > 0.0 else 0.0
        if sa > length:
            sa = length
        dep = st[S_KDEF] * (st[S_DEP0] + st[S_DDEP] * sa)
        var_a = st[S_SIG0] * st[S_SIG0] + dep * dep + 1.0 / 12.0
        var_b = s2 + var_a
        inv_a = 1.0 / math.sqrt(2.0 * var_a)
        along = 0.25 * math.erfc(-lam * inv_a) * math.erfc((lam - length) * inv_a)
        trow[x] += peak * math.sqrt(s2 / var_b) * math.exp(-0.5 * mu * mu / var_b) * along
    return ilo, ihi


@numba.njit(cache=True)
def layer_spans(shapes, w, h):
    """Room for what drawing each of ``shapes`` does to a row, to be recorded and replayed by :func:`_replay_shape`.

    A shape multiplies the pixels of its band by ``1 - opacity c`` (float64,
    ``c`` its coverage) and those of its deep interior by ``1 - opacity``
    (float32).  Recorded on a row of ones, the band's factors replay bit for
    bit the same drawing of every run of the band (the columns left of the
    deep interior, those right of it) in which no pixel is black yet: a
    run's coverage depends on what was drawn before it only through the
    black pixels it skips (which also restart the limbs' shared ``Psi``
    values and leave the arcs' hint as it was).

    Parameters
    ----------
    shapes : ndarray (L, NPARAM)
    w, h : int
        Image size (px).

    Returns
    -------
    tuple
        ``shapes``; ``meta`` int64 (L, 4): first row, number of rows, index
        of the first row in ``spans``, and where the shape is drawn among
        the others (:func:`render_view`'s ``head``; 0 here, set by the
        caller); ``spans`` int64 (R, 5): ``ilo, ihi, dlo, dhi``
        (:func:`_image_spans`) and the offset of the row's factors in
        ``factors`` (float64, unset until recorded: the band's columns left
        to right, the deep interior left out); ``keep`` float32 (L,): ``1 -
        opacity``.
    """
    n = shapes.shape[0]
    meta = np.zeros((n, 4), dtype=np.int64)
    keep = np.empty(n, dtype=np.float32)
    nrows = 0
    for k in range(n):
        r0 = max(int(math.ceil(shapes[k, ROW0])), 0)
        r1 = min(int(math.floor(shapes[k, ROW1])), h - 1)
        meta[k, 0] = r0
        meta[k, 1] = max(r1 - r0 + 1, 0)
        meta[k, 2] = nrows
        nrows += meta[k, 1]
        keep[k] = np.float32(1.0 - shapes[k, OPA])
    spans = np.zeros((nrows, 5), dtype=np.int64)
    nfac = 0
    for k in range(n):
        for i in range(meta[k, 1]):
            ilo, ihi, dlo, dhi = _image_spans(shapes[k], meta[k, 0] + i, w)
            row = spans[meta[k, 2] + i]
            row[0], row[1], row[2], row[3], row[4] = ilo, ihi, dlo, dhi, nfac
            if ihi >= ilo:
                nfac += ihi - ilo + 1 - (dhi - dlo + 1 if dhi >= dlo else 0)
    return shapes, meta, spans, np.empty(nfac), keep


@numba.njit(cache=True)
def _layer_rows(layers, h):
    """Whether each of the ``h`` rows is a row of one of the shapes of :func:`layer_spans`, bool (h,)."""
    meta = layers[1]
    rows = np.zeros(h, dtype=np.bool_)
    for k in range(meta.shape[0]):
        rows[meta[k, 0] : meta[k, 0] + meta[k, 1]] = True
    return rows


@numba.njit(cache=True)
def _any_black(trow, lo, hi):
    """Whether one of ``trow[lo:hi+1]`` is 0."""
    for x in range(lo, hi + 1):
        if trow[x] == 0.0:
            return True
    return False


@numba.njit(cache=True)
def _replay_run(trow, sh, yrow, lo, hi, factors, fbase, tab, hint):
    """Multiply ``trow[lo:hi+1]`` by the recorded ``factors[fbase + x]``, or draw the run where a pixel of it is black."""
    if _any_black(trow, lo, hi):
        _shape_run(trow, sh, yrow, lo, hi, tab, hint, factors[:0], np.int64(0))
    else:
        for x in range(lo, hi + 1):
            trow[x] *= factors[fbase + x]


@numba.njit(cache=True)
def _replay_shape(trow, ones, layers, k, record, r, tab, hint, lo_all, hi_all):
    """Multiply row ``r`` of ``trow`` by shape ``k`` of :func:`layer_spans` as :func:`_draw_shape` would.

    With ``record``, the shape's factors are first recorded by drawing it
    on ``ones`` (a row of ones, left so).  Widens ``(lo_all, hi_all)`` to
    the columns touched and returns it.
    """
    shapes, meta, spans, factors, keep = layers
    i = r - meta[k, 0]
    if i < 0 or i >= meta[k, 1]:
        return lo_all, hi_all
    ilo, ihi, dlo, dhi, off = spans[meta[k, 2] + i]
    if ihi < ilo:
        return lo_all, hi_all
    if dhi < dlo:
        dlo = ihi + 1
        dhi = ihi
    right = off + dlo - ilo - dhi - 1  # factors[right + x] is column x of the run right of the deep interior
    yrow = float(r)
    if record:
        _shape_run(ones, shapes[k], yrow, ilo, dlo - 1, tab, hint, factors, off - ilo)
        _shape_run(ones, shapes[k], yrow, dhi + 1, ihi, tab, hint, factors, right)
        ones[ilo : ihi + 1] = 1.0
    _replay_run(trow, shapes[k], yrow, ilo, dlo - 1, factors, off - ilo, tab, hint)
    kk = keep[k]
    for x in range(dlo, dhi + 1):
        trow[x] *= kk
    _replay_run(trow, shapes[k], yrow, dhi + 1, ihi, factors, right, tab, hint)
    return min(lo_all, ilo), max(hi_all, ihi)


@numba.njit(cache=True)
def _layer_row(trow, ones, layers, record, r, tab, hint, lo_all, hi_all):
    """:func:`_replay_shape` of every shape of :func:`layer_spans`, in order."""
    for k in range(layers[1].shape[0]):
        lo_all, hi_all = _replay_shape(trow, ones, layers, k, record, r, tab, hint, lo_all, hi_all)
    return lo_all, hi_all


@numba.njit(cache=True, nogil=True)
def render_view(out, head, shapes, tail, record, tab, zfield, src_rows, col_offs, flips, vu, vv, black, s0, read_var, gain,
                max_dn, r0, step):
    """Render rows ``r0, r0 + step, ...`` of one view into ``out`` (H, W) uint8/uint16.

    Parameters
    ----------
    out : ndarray (H, W)
    head : tuple
        :func:`layer_spans` of the bodies replayed (or of none), each drawn
        before the shape ``meta[k, 3]`` of ``shapes`` (after all of them for
        ``K``).
    shapes : ndarray (K, NPARAM)
        The shapes drawn, in order.
    tail : tuple
        :func:`layer_spans` of disks drawn after the bodies (the dust).
    record : ndarray bool (2,)
        Whether the factors of ``head`` and of ``tail`` are to be recorded
        (in this call's rows) before they are replayed.
    tab : ndarray (3, n), :func:`psi_tables`
    zfield : ndarray (Hz, Wz) int8
        Standard normal samples in units of the noise scale, read row
        ``src_rows[v]`` from column ``col_offs[v]``, reversed where
        ``flips[v]`` (:mod:`synth_images._noise`).
    vu, vv : ndarray float32 (W,), (H,)
        Separable vignetting.
    black, s0, read_var, gain, max_dn : float
        Black level, background signal above black at the centre (DN), read
        noise variance and DN per electron, both times the squared noise
        scale, and the largest code.
    r0, step : int
        The rows rendered (the others of ``out`` are left as they are).
    """
    h, w = out.shape
    trow = np.ones(w, dtype=np.float32)
    ones = np.ones(w, dtype=np.float32)
    hint = np.zeros(6)
    nofac = np.zeros(0)
    in_head = _layer_rows(head, h)
    in_tail = _layer_rows(tail, h)
    before = head[1][:, 3]
    nhead = before.shape[0]
    for r in range(r0, h, step):
        lo_all = w
        hi_all = -1
        j = 0
        for k in range(shapes.shape[0] + 1):
            while j < nhead and before[j] == k:
                if in_head[r]:  # (a call costs ~75 ns: skipped where it has nothing to do)
                    lo_all, hi_all = _replay_shape(trow, ones, head, j, record[0], r, tab, hint, lo_all, hi_all)
                j += 1
            if k < shapes.shape[0]:
                lo, hi = _draw_shape(trow, shapes[k], r, w, tab, hint, nofac)
                lo_all = min(lo_all, lo)
                hi_all = max(hi_all, hi)
        if in_tail[r]:
            lo_all, hi_all = _layer_row(trow, ones, tail, record[1], r, tab, hint, lo_all, hi_all)
        _output_row(out[r], trow, zfield[src_rows[r]], col_offs[r], flips[r], vu, vv[r], black, s0, read_var, gain, max_dn)
        if hi_all >= lo_all:
            trow[lo_all : hi_all + 1] = 1.0


@numba.njit(cache=True, nogil=True)
def render_view_harsh(out, shapes, stripes, dust, field, tab, zfield, src_rows, col_offs, flips, vu, vv, black, s0, read_var, gain,
                      max_dn, r0, step):
    """Render one view with an uneven light, specular stripes and an exposure of several instants.

    Parameters
    ----------
    out : ndarray (H, W)
    shapes : ndarray (N, K, NPARAM)
        The K bodies at each of N instants of the exposure, back to front
        (a body drawn later hides the stripes of those drawn before).
    stripes : ndarray (N, K, NSTRIPE)
        Each body's stripe (``S_PEAK`` 0: none).
    dust : ndarray (D, NPARAM)
        The dust specks, in front of everything and still: drawn once.
    field : ndarray (6,)
        ``[1, g_X, g_Y, c_XX, c_XY, c_YY]`` of the light's field
        (:class:`synth_images.Illumination`).
    tab, zfield, src_rows, col_offs, flips, vu, vv, black, s0, read_var, gain, max_dn, r0, step
        As :func:`render_view` (``s0`` times this frame's lamp brightness).

    Each row's relative radiance (1 for the bare back light) is composited
    back to front at each instant, ``R <- R t_k + e_k`` (``t_k`` a body's
    transmission, ``e_k`` its stripe), averaged over the instants, times the
    dust's transmission, the field and the vignetting before the noisy
    output.
    """
    h, w = out.shape
    nsub = shapes.shape[0]
    trow = np.ones(w, dtype=np.float32)
    acc = np.zeros(w)  # sum over the instants of (R - 1)
    rad = np.empty(w, dtype=np.float32)
    hint = np.zeros(6)
    none = np.zeros((0, NSTRIPE))
    nofac = np.zeros(0)
    inv_n = 1.0 / nsub
    uc = 0.5 * (w - 1)
    vc = 0.5 * (h - 1)
    inv_u = 1.0 / uc if uc > 0 else 0.0
    inv_v = 1.0 / vc if vc > 0 else 0.0
    for r in range(r0, h, step):
        lo_row = w
        hi_row = -1
        for n in range(nsub):
            lo, hi = _draw_row(trow, shapes[n], stripes[n], r, w, tab, hint, nofac)
            for x in range(lo, hi + 1):
                acc[x] += trow[x] - 1.0
                trow[x] = 1.0
            if lo < lo_row:
                lo_row = lo
            if hi > hi_row:
                hi_row = hi
        lo_dust, hi_dust = _draw_row(trow, dust, none, r, w, tab, hint, nofac)
        y = (r - vc) * inv_v
        a0 = field[0] + field[2] * y + field[5] * y * y
        a1 = field[1] + field[4] * y
        a2 = field[3]
        for x in range(w):
            xx = (x - uc) * inv_u
            rad[x] = (a0 + (a1 + a2 * xx) * xx) * (1.0 + acc[x] * inv_n) * trow[x]
        for x in range(lo_row, hi_row + 1):
            acc[x] = 0.0
        for x in range(lo_dust, hi_dust + 1):
            trow[x] = 1.0
        _output_row(out[r], rad, zfield[src_rows[r]], col_offs[r], flips[r], vu, vv[r], black, s0, read_var, gain, max_dn)
