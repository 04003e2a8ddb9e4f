r"""Exact signed distance between two semi-infinite solid cylinders.

A cylinder here is ``X = {c + s d + u : s >= 0, u . d = 0, |u| <= r}``: an end
disk of radius ``r`` centred on ``c`` and a body that runs from the disk along
the unit axis ``d`` without end (DESIGN.md: both parts extend out of the
region of interest).

Method
------
For two convex bodies the signed distance is the support-function duality

.. math::

    \operatorname{sd}(A, B) = -\min_{|w| = 1} o(w), \qquad
    o(w) = h_A(w) + h_B(-w),

where :math:`h_X(w) = \sup_{x \in X} w \cdot x`.  When the bodies are apart,
``-o(w*)`` is their Euclidean distance and ``w*`` the unit direction from A
to B; when they overlap, ``o(w*)`` is the penetration depth (the length of
the shortest translation of B that separates them).  For a semi-infinite
cylinder the support is finite only on a half-space of directions, which
leaves the spherical lune :math:`K = \{w : w \cdot d_a \le 0,\ w \cdot d_b \ge 0\}`,
and there

.. math::

    o(w) = -w \cdot (C_0^b - C_0^a) + r_a |P_a w| + r_b |P_b w|,
    \qquad P_x w = w - (w \cdot d_x) d_x .

Every local minimum of ``o`` on ``K`` belongs to one pair of features of the
two bodies, and each kind is found exactly:

* end face of A against B (``w = -d_a``) and of B against A (``w = d_b``);
* lateral surface against lateral surface: the vertices ``w = +-n`` of the
  lune, ``n = d_a x d_b / |d_a x d_b|`` (any normal when the axes are parallel);
* lateral surface of one body against the rim of the other: on the lune's
  edges ``w . d_a = 0`` (``w . d_b = 0``); these are the critical points of the
  squared distance from the rim circle of B to the axis line of A (of A to
  B), a trigonometric polynomial of degree 2;
* rim against rim: the critical points of the distance from A's rim circle to
  the nearest (and, for deep penetration, the farthest) point of B's rim circle.

Each 1-D critical-point search brackets the sign changes of an analytic
derivative on a grid (refined where two rims come close) and polishes every root with safeguarded Newton
steps to ~1e-12 rad; ``o`` is stationary at its critical points, so the
distance error is quadratic in that residual (far below 1e-9 relative).
Every candidate ``w`` gives a valid bound, so the minimum over candidates is
exact as soon as the true minimiser is among them; when the bodies are apart
the search stops early once witness points on the two bodies close the
duality gap (``|q - p| = -o(w)``), which certifies the distance.

Because each candidate is a valid separating-direction bound, an imperfect
search can only make the bodies look *closer* than they are, never report a
contact as clearance.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from pipeline.collision._vec import add, axpy, clamp_disk, cross, dot, norm, perp_basis, reject, scale, sub, unit

__all__ = ["signed_distance", "FEATURE_NAMES", "SCRATCH_LEN"]

#: Feature codes returned for the witness points.
FACE, RIM, LATERAL = 0, 1, 2
FEATURE_NAMES = ("face", "rim", "lateral")

_K_EPS = 1e-12  # tolerance of the lune test w.d_a <= 0, w.d_b >= 0 (rounding of unit vectors)
_PARALLEL_EPS = 1e-9  # |d_a x d_b| below this the axes count as parallel (their vertex direction is noise)
_FEATURE_EPS = 1e-6  # |P w| or w.d below this: take the support as a face or a generator line
_GAP_REL = 1e-11  # duality gap, relative to the scene size, that certifies a distance
_ROOT_TOL = 1e-10  # rad; Newton step that ends a root polish (o errs by its square)
_DECREMENT_REL = 1e-16  # a descent stops where Newton's model gains less than this fraction of |o|
_O_ROUND_REL = 1e-15  # rounding of o, relative to the scene: an edge step that gains less is not for o to judge
_DIP_REL = 0.1  # a derivative dip below this fraction of its largest sample may hide two roots
_HEIGHT_REL = 1e-9  # a rim point this far below the other's end plane, relative to the scene, is below it beyond rounding


# The 1-D searches run over a rim angle x in two halves, x = 2 atan(t) (front)
# and x = pi + 2 atan(t) (back), t in [-T, T]: cos and sin are rational in t,
# so no trigonometric function is called while searching.  T = tan(52.5 deg)
# lets the halves overlap by 15 degrees of x, so that a root where they meet
# is bracketed inside one of them whatever the rounding at the seam.
_T_MAX = float(np.tan(np.radians(52.5)))
_T_GRID = np.tan(np.radians(np.linspace(-52.5, 52.5, 15)))  # 15 degree steps of x
# each grid interval in 16 equal steps of x (row k from _T_GRID[k]), for the rescan of rims
# that come close: a table, so that the rescan calls no trigonometric function either
_T_FINE = np.tan(np.radians(np.linspace(-52.5, 52.5, 15)[:-1, None] + np.linspace(0.0, 7.5, 17)))
_GRID_MAX = _T_GRID.shape[0]
# cos x and sin x of the front half's grid points, as _cs computes them (the same roundings):
# the grid's samples then divide nothing either
_C_GRID = (1.0 - _T_GRID * _T_GRID) * (1.0 / (1.0 + _T_GRID * _T_GRID))
_S_GRID = 2.0 * _T_GRID * (1.0 / (1.0 + _T_GRID * _T_GRID))
#: Length of the work space signed_distance needs: quartic breaks, roots, samples, slopes, gaps and blocked intervals (1.0).
SCRATCH_LEN = 24 + 48 + 4 * _GRID_MAX


@njit(cache=True, error_model="numpy", inline="always")
def _cs(t, back):
    """cos x, sin x for the half-angle parameter ``t`` of the given half."""
    d = 1.0 / (1.0 + t * t)
    c = (1.0 - t * t) * d
    s = 2.0 * t * d
    if back:
        return -c, -s
    return c, s


@njit(cache=True, error_model="numpy", inline="always")
def _o(w, delta, da, ra, db, rb):
    """The overlap ``h_A(w) + h_B(-w)`` of the bodies along the unit ``w`` in the lune."""
    # |P w| as the norm of the rejection, not sqrt(1 - (w.d)^2): exact at the faces' kinks
    return -dot(w, delta) + ra * norm(reject(w, da)) + rb * norm(reject(w, db))


@njit(cache=True, error_model="numpy", inline="always")
def _in_lune(w, da, db):
    return dot(w, da) <= _K_EPS and dot(w, db) >= -_K_EPS


# ---------------------------------------------------------------------------
# Rim against lateral surface: real roots of a quartic, isolated exactly
# ---------------------------------------------------------------------------


@njit(cache=True, error_model="numpy", inline="always")
def _horner(c4, c3, c2, c1, c0, t):
    return (((c4 * t + c3) * t + c2) * t + c1) * t + c0


@njit(cache=True, error_model="numpy")
def _monotone_root(c4, c3, c2, c1, c0, lo, hi, flo, fhi, tol):
    """The root of a polynomial monotone on [lo, hi] with values ``flo``, ``fhi`` of opposite sign."""
    d4, d3, d2, d1 = 4.0 * c4, 3.0 * c3, 2.0 * c2, c1
    x = lo - flo * (hi - lo) / (fhi - flo)
    for _ in range(60):
        fx = _horner(c4, c3, c2, c1, c0, x)
        if fx == 0.0:
            return x
        if (fx < 0.0) == (flo < 0.0):
            lo, flo = x, fx
        else:
            hi = x
        dfx = ((d4 * x + d3) * x + d2) * x + d1
        xn = x - fx / dfx if dfx != 0.0 else 0.5 * (lo + hi)
        if abs(xn - x) < tol:
            # converged: tested before the bracket, which the last step may graze (x is
            # then an end of it, and a bisection from there would start the search over)
            return xn
        if not (lo < xn < hi):
            xn = 0.5 * (lo + hi)
        x = xn
    return x


@njit(cache=True, error_model="numpy")
def _roots_between(c4, c3, c2, c1, c0, breaks, nb, tol, out, m):
    """Append to ``out`` the roots of the polynomial on each monotone piece between ``breaks``."""
    fhi = _horner(c4, c3, c2, c1, c0, breaks[0])
    for k in range(nb - 1):
        lo = breaks[k]
        hi = breaks[k + 1]
        flo = fhi
        fhi = _horner(c4, c3, c2, c1, c0, hi)
        if flo == 0.0:
            out[m] = lo
            m += 1
        elif flo * fhi < 0.0:
            out[m] = _monotone_root(c4, c3, c2, c1, c0, lo, hi, flo, fhi, tol)
            m += 1
    if fhi == 0.0:
        out[m] = breaks[nb - 1]
        m += 1
    return m


@njit(cache=True, error_model="numpy")
def _quadratic_roots(a, b, c):
    """Real roots of ``a t^2 + b t + c`` (``a`` may be 0): (r0, r1, count), ascending."""
    if a == 0.0:
        if b == 0.0:
            return 0.0, 0.0, 0
        return -c / b, 0.0, 1
    disc = b * b - 4.0 * a * c
    if disc < 0.0:
        return 0.0, 0.0, 0
    q = -0.5 * (b + math.copysign(math.sqrt(disc), b))
    r0 = q / a
    r1 = c / q if q != 0.0 else r0
    return min(r0, r1), max(r0, r1), 2


@njit(cache=True, error_model="numpy")
def _cubic_polish(x, b, c, d):
    """Two Newton steps on the monic cubic ``t^3 + b t^2 + c t + d`` from ``x``."""
    for _ in range(2):
        f = ((x + b) * x + c) * x + d
        df = (3.0 * x + 2.0 * b) * x + c
        if df == 0.0:
            break
        x -= f / df
    return x


@njit(cache=True, error_model="numpy")
def _cubic_roots(a, b, c, d):
    """Real roots of ``a t^3 + b t^2 + c t + d``: (r0, r1, r2, count), each polished by Newton.

    Closed form (trigonometric for three real roots, Cardano for one); a
    leading coefficient negligible against the others falls back to the
    quadratic.
    """
    if abs(a) <= 1e-12 * (abs(b) + abs(c) + abs(d)):
        r0, r1, m = _quadratic_roots(b, c, d)
        return r0, r1, 0.0, m
    b, c, d = b / a, c / a, d / a
    shift = b / 3.0
    p = c - b * shift
    q = d - shift * c + 2.0 * shift * shift * shift
    # scalars, not a list: a list is a heap allocation per call
    if p < 0.0 and 4.0 * p * p * p + 27.0 * q * q <= 0.0:
        m_ = 2.0 * math.sqrt(-p / 3.0)
        arg = max(-1.0, min(1.0, 3.0 * q / (p * m_)))
        phi = math.acos(arg) / 3.0
        r0 = _cubic_polish(m_ * math.cos(phi) - shift, b, c, d)
        r1 = _cubic_polish(m_ * math.cos(phi - 2.0 * math.pi / 3.0) - shift, b, c, d)
        r2 = _cubic_polish(m_ * math.cos(phi - 2.0 * math.pi * 2 / 3.0) - shift, b, c, d)
        return r0, r1, r2, 3
    sq = math.sqrt(max(0.0, q * q / 4.0 + p * p * p / 27.0))
    u = -0.5 * q + math.copysign(sq, -q)
    u = math.copysign(abs(u) ** (1.0 / 3.0), u)
    r0 = _cubic_polish((u - p / (3.0 * u) if u != 0.0 else 0.0) - shift, b, c, d)
    return r0, 0.0, 0.0, 1


@njit(cache=True, error_model="numpy")
def _quartic_roots(c4, c3, c2, c1, c0, work, out):
    """Real roots in [-T, T] (T = ``_T_MAX``) of ``c4 t^4 + ... + c0``.

    The extrema of the quartic (the roots of its derivative, a cubic solved
    in closed form) split [-T, T] into monotone pieces, each holding at most
    one root, which Newton steps safeguarded by bisection find.  Extrema where
    the quartic is tiny are returned too: a double root that rounding shows
    as a near miss.
    """
    e0, e1, e2, ne = _cubic_roots(4.0 * c4, 3.0 * c3, 2.0 * c2, c1)
    nb = 0
    work[nb] = -_T_MAX
    nb += 1
    ext = (e0, e1, e2)
    for k in range(ne):
        # ascending insertion of the extrema inside (-T, T)
        x = ext[k]
        if -_T_MAX < x < _T_MAX:
            j = nb
            while j > 1 and work[j - 1] > x:
                work[j] = work[j - 1]
                j -= 1
            work[j] = x
            nb += 1
    work[nb] = _T_MAX
    nb += 1
    m = _roots_between(c4, c3, c2, c1, c0, work, nb, _ROOT_TOL, out, 0)
    scale_ = abs(c4) + abs(c3) + abs(c2) + abs(c1) + abs(c0)
    for k in range(1, nb - 1):
        if abs(_horner(c4, c3, c2, c1, c0, work[k])) <= 1e-9 * scale_:
            out[m] = work[k]
            m += 1
    return m


# ---------------------------------------------------------------------------
# Rim against rim: sampled and polished
# ---------------------------------------------------------------------------


@njit(cache=True, error_model="numpy", inline="always")
def _rimrim(t, back, sig, k0, a1, b1, a2, b2, s0, s1, s2, rb):
    """h = d/dx of s^2 + (rho - sig rb)^2 and dh/dx at the rim angle of ``t``.

    ``s`` (a degree-1 trigonometric polynomial in x) is the height of the rim
    point over the other disk's plane, ``rho^2`` (degree 2, coefficients k0,
    a1, b1, a2, b2) its squared distance from the other axis; ``sig`` = 1 for
    the nearest point of the other rim, -1 for the farthest.
    """
    c, sn = _cs(t, back)
    return _rimrim_cs(c, sn, sig, k0, a1, b1, a2, b2, s0, s1, s2, rb)


@njit(cache=True, error_model="numpy")
def _rimrim_cs(c, sn, sig, k0, a1, b1, a2, b2, s0, s1, s2, rb):
    """:func:`_rimrim` at the rim angle of cosine ``c`` and sine ``sn``."""
    c2 = c * c - sn * sn
    sn2 = 2.0 * sn * c
    s = s0 + s1 * c + s2 * sn
    ds = -s1 * sn + s2 * c
    dds = -s1 * c - s2 * sn
    # rho^2, kept off zero (the rim point on the other axis: a pole of h, never a root)
    r = max(k0 + a1 * c + b1 * sn + a2 * c2 + b2 * sn2, 1e-24 * rb * rb)
    dr = -a1 * sn + b1 * c - 2.0 * a2 * sn2 + 2.0 * b2 * c2
    ddr = -a1 * c - b1 * sn - 4.0 * a2 * c2 - 4.0 * b2 * sn2
    rho = math.sqrt(r)
    g = 1.0 - sig * rb / rho
    h = 2.0 * s * ds + dr * g
    dh = 2.0 * ds * ds + 2.0 * s * dds + ddr * g + sig * rb * dr * dr / (2.0 * r * rho)
    return h, dh


@njit(cache=True, error_model="numpy")
def _rimrim_root(lo, hi, flo, fhi, back, sig, k0, a1, b1, a2, b2, s0, s1, s2, rb):
    """The root of the rim-to-rim derivative bracketed by ``lo``, ``hi`` (values ``flo``, ``fhi``)."""
    x = lo - flo * (hi - lo) / (fhi - flo)
    for _ in range(40):
        fx, dfx = _rimrim(x, back, sig, k0, a1, b1, a2, b2, s0, s1, s2, rb)
        if fx == 0.0:
            break
        if (fx < 0.0) == (flo < 0.0):
            lo, flo = x, fx
        else:
            hi = x
        dfdt = dfx * 2.0 / (1.0 + x * x)
        xn = x - fx / dfdt if dfdt != 0.0 else 0.5 * (lo + hi)
        if abs(xn - x) < _ROOT_TOL:
            # converged (tested before the bracket, as in _monotone_root)
            return xn
        if not (min(lo, hi) < xn < max(lo, hi)):
            xn = 0.5 * (lo + hi)
        x = xn
    return x


@njit(cache=True, error_model="numpy")
def _rimrim_scan(lo, hi, flo, fhi, dlo, dhi, back, sig, k0, a1, b1, a2, b2, s0, s1, s2, rb, out, m):
    """Append the roots of the rim-to-rim derivative h between two samples (``flo`` != 0).

    A sign change brackets a root.  Two roots can hide between samples of one
    sign: where |h| falls at ``lo`` and rises at ``hi``, the minimum of |h| (a
    root of h') is found by bisection; it splits the interval into two
    brackets when h changes sign there, and is kept as a candidate otherwise
    (a near-double root).
    """
    if flo * fhi < 0.0:
        out[m] = _rimrim_root(lo, hi, flo, fhi, back, sig, k0, a1, b1, a2, b2, s0, s1, s2, rb)
        return m + 1
    if flo * dlo < 0.0 and fhi * dhi > 0.0:
        a, b, da_ = lo, hi, dlo
        for _ in range(24):
            mid = 0.5 * (a + b)
            dmid = _rimrim(mid, back, sig, k0, a1, b1, a2, b2, s0, s1, s2, rb)[1]
            if (dmid < 0.0) == (da_ < 0.0):
                a, da_ = mid, dmid
            else:
                b = mid
        mid = 0.5 * (a + b)
        fm = _rimrim(mid, back, sig, k0, a1, b1, a2, b2, s0, s1, s2, rb)[0]
        if fm * flo < 0.0:
            out[m] = _rimrim_root(lo, mid, flo, fm, back, sig, k0, a1, b1, a2, b2, s0, s1, s2, rb)
            out[m + 1] = _rimrim_root(mid, hi, fm, fhi, back, sig, k0, a1, b1, a2, b2, s0, s1, s2, rb)
            return m + 2
        out[m] = mid
        return m + 1
    return m


@njit(cache=True, error_model="numpy")
def _rimrim_critical(back, sig, k0, a1, b1, a2, b2, s0, s1, s2, h_a, cos_ab, ra, rb, limit, cut, s_min, lip, f, df, g, blocked, out, m):
    """Append the rim-to-rim critical points of one half (as ``t``) to ``out``.

    The derivative h is sampled on a 15-degree grid of x (``_T_GRID``) and
    each interval scanned by :func:`_rimrim_scan`; roots are polished with
    safeguarded Newton steps in ``t`` (dx/dt = 2 / (1 + t^2)).  A small rim
    near a large one, or nearly coincident rims, pack three or four critical
    points into a few degrees (nearly antiparallel rims into 1.3): an
    interval where the gap |p - q| may drop below ``limit`` (a rim-rim
    candidate in contact has o = |p - q|; ``lip`` bounds the gap's rate in x;
    a negative ``limit`` turns this off) and below ``ra`` times half a step
    (farther apart, the rims vary smoothly over an interval) is scanned
    again in 16 parts.  A grid point where |h| dips below its neighbours is
    polished and kept too: an extra candidate costs time, never accuracy.
    An interval where the gap stays at or above ``cut`` is not scanned (in
    contact a rim-rim minimum has o = |p - q|, so it cannot beat a candidate
    ``cut``; ``math.inf`` scans all; a finite ``cut`` needs ``limit >= 0``).
    The gap is the distance of the rim point from B's rim circle (nearest or
    farthest point), 1-Lipschitz in the point, which moves ``ra`` per radian:
    between ends with gaps g0, g1 it stays >= (g0 + g1) / 2 - ra * half a step.
    In contact a rim-rim minimum's direction (p - q) / |p - q| lies in the lune, which
    puts the rim point p at or above B's end plane and q at or above A's (``s_min``
    below zero by more than rounding; ``-math.inf`` scans all): an interval where
    either height stays below ``s_min`` is not scanned.  p's height over B's plane,
    ``s``, is a sinusoid of amplitude |(s1, s2)|; q's over A's plane is
    ``h_a - sig rb (h_a + s cos_ab) / rho`` (``h_a`` = delta . d_a, ``cos_ab`` =
    d_a . d_b, rho the distance of p from B's axis, which moves at most ``ra`` per
    radian), and q moves at most ``rb ra / rho`` per radian.
    ``f``, ``df``, ``g`` and ``blocked`` are work space of length >= ``_GRID_MAX``.
    """
    grid = _T_GRID
    n = grid.shape[0]
    half_step = 0.5 * math.radians(210.0 / (n - 1))
    # the gap at each grid point and the intervals that cannot hold a candidate; a half
    # with none left has no candidate to give
    scan = limit < 0.0
    if not scan:
        rise = math.sqrt(s1 * s1 + s2 * s2) * half_step
        s_prev = 0.0
        hq_prev = 0.0
        rho_prev = 0.0
        for k in range(n):
            c, sn = (-_C_GRID[k], -_S_GRID[k]) if back else (_C_GRID[k], _S_GRID[k])
            h = s0 + s1 * c + s2 * sn
            # a bound for the skips, so no need for hypot's care (a libm call)
            rho = math.sqrt(max(k0 + a1 * c + b1 * sn + a2 * (c * c - sn * sn) + b2 * 2.0 * sn * c, 0.0))
            u = rho - sig * rb
            g[k] = math.sqrt(h * h + u * u)
            hq = h_a - sig * rb * (h_a + h * cos_ab) / rho if rho > 0.0 else math.inf
            if k > 0:
                rho_lo = 0.5 * (rho_prev + rho) - ra * half_step
                q_rise = rb * ra * half_step / rho_lo if rho_lo > 0.0 else math.inf
                blocked[k - 1] = (
                    0.5 * (g[k - 1] + g[k]) - ra * half_step >= cut
                    or 0.5 * (s_prev + h) + rise < s_min
                    or 0.5 * (hq_prev + hq) + q_rise < s_min
                )
                scan = scan or not blocked[k - 1]
            s_prev, hq_prev, rho_prev = h, hq, rho
    if not scan:
        return m
    fmax = 0.0
    for k in range(n):
        c, sn = (-_C_GRID[k], -_S_GRID[k]) if back else (_C_GRID[k], _S_GRID[k])
        f[k], df[k] = _rimrim_cs(c, sn, sig, k0, a1, b1, a2, b2, s0, s1, s2, rb)
        fmax = max(fmax, abs(f[k]))
    # rims apart by more than ra times half a step vary smoothly over one interval
    limit = min(limit, ra * half_step)
    cap = out.shape[0] - 1
    skip = False
    for k in range(n - 1):
        if m >= cap:
            break
        f0 = f[k]
        f1 = f[k + 1]
        g0 = g[k]
        g1 = g[k + 1]
        skipped = skip
        skip = limit >= 0.0 and blocked[k] != 0.0
        if f0 == 0.0:
            out[m] = grid[k]
            m += 1
            continue
        if skip:
            # a dip at grid[k] polishes into (grid[k - 1], grid[k + 1]): kept unless both sides are skipped
            if not skipped:
                m = _rimrim_dip(k, f, fmax, back, sig, k0, a1, b1, a2, b2, s0, s1, s2, rb, out, m)
            continue
        if limit >= 0.0 and min(g0, g1) - lip * half_step < limit:
            tl, fl, dl = grid[k], f0, df[k]
            for j in range(1, 17):
                tr = grid[k + 1] if j == 16 else _T_FINE[k, j]
                fr, dr = _rimrim(tr, back, sig, k0, a1, b1, a2, b2, s0, s1, s2, rb)
                if m >= cap:
                    break
                if fl == 0.0:
                    out[m] = tl
                    m += 1
                else:
                    m = _rimrim_scan(tl, tr, fl, fr, dl, dr, back, sig, k0, a1, b1, a2, b2, s0, s1, s2, rb, out, m)
                tl, fl, dl = tr, fr, dr
            continue
        m0 = m
        m = _rimrim_scan(grid[k], grid[k + 1], f0, f1, df[k], df[k + 1], back, sig, k0, a1, b1, a2, b2, s0, s1, s2, rb, out, m)
        if m == m0:
            m = _rimrim_dip(k, f, fmax, back, sig, k0, a1, b1, a2, b2, s0, s1, s2, rb, out, m)
    return m


@njit(cache=True, error_model="numpy")
def _rimrim_dip(k, f, fmax, back, sig, k0, a1, b1, a2, b2, s0, s1, s2, rb, out, m):
    """Append grid point ``k`` polished when |h| dips there below its neighbours without a sign change (``f``: h on the grid)."""
    grid = _T_GRID
    f0 = f[k]
    if 0 < k and abs(f0) < _DIP_REL * fmax and abs(f0) < abs(f[k - 1]) and abs(f0) < abs(f[k + 1]) and f[k - 1] * f0 > 0.0:
        x = grid[k]
        for _ in range(6):
            fx, dfx = _rimrim(x, back, sig, k0, a1, b1, a2, b2, s0, s1, s2, rb)
            dfdt = dfx * 2.0 / (1.0 + x * x)
            if dfdt == 0.0:
                break
            xn = x - fx / dfdt
            if not (grid[k - 1] < xn < grid[k + 1]):
                break
            x = xn
        out[m] = x
        m += 1
    return m


# ---------------------------------------------------------------------------
# Witness points
# ---------------------------------------------------------------------------


@njit(cache=True, error_model="numpy")
def _ray_closest(pa, ua, pb, ub):
    """Closest points of the rays ``pa + s ua`` and ``pb + t ub``, ``s, t >= 0``."""
    r = sub(pa, pb)
    b = dot(ua, ub)
    d = dot(ua, r)
    e = dot(ub, r)
    denom = 1.0 - b * b
    best = math.inf
    bs = 0.0
    bt = 0.0
    if denom > 1e-15:
        s = (b * e - d) / denom
        t = e + b * s
        if s >= 0.0 and t >= 0.0:
            bs, bt, best = s, t, 0.0
    if best > 0.0:
        # boundaries s = 0 and t = 0
        t0 = max(0.0, e)
        g0 = norm(sub(r, scale(ub, t0)))
        s1 = max(0.0, -d)
        g1 = norm(axpy(s1, ua, r))
        if g0 <= g1:
            bs, bt = 0.0, t0
        else:
            bs, bt = s1, 0.0
    return axpy(bs, ua, pa), axpy(bt, ub, pb)


@njit(cache=True, error_model="numpy")
def _rim_above(cx, dx, cy, dy, ry):
    """The point of Y's rim nearest the point of X's axis ray nearest Y's end centre, and its height over X's end plane.

    The rim point is ``c_y + r_y u``, ``u`` the unit rejection from ``d_y`` of the offset from ``c_y`` to
    that axis point (``c_y`` when the axis point is on Y's axis).
    """
    y = axpy(ry, unit(reject(sub(axpy(max(0.0, dot(sub(cy, cx), dx)), dx, cx), cy), dy)), cy)
    return y, dot(sub(y, cx), dx)


@njit(cache=True, error_model="numpy")
def _witness(w, ca, da, ra, cb, db, rb):
    """Support points ``p`` of A in ``w`` and ``q`` of B in ``-w``, with their features.

    Where a support is a whole face or generator line, the point of it
    nearest the other body's support is taken.
    """
    wa = dot(w, da)
    wb = dot(w, db)
    pw_a = reject(w, da)
    npa = norm(pw_a)
    pw_b = reject(w, db)
    npb = norm(pw_b)
    fa = FACE if npa < _FEATURE_EPS else (LATERAL if -wa < _FEATURE_EPS else RIM)
    fb = FACE if npb < _FEATURE_EPS else (LATERAL if wb < _FEATURE_EPS else RIM)
    rim_a = axpy(ra / npa, pw_a, ca) if npa > 0.0 else ca
    rim_b = axpy(-rb / npb, pw_b, cb) if npb > 0.0 else cb
    if fa == FACE and fb == FACE:
        q = add(cb, clamp_disk(reject(sub(ca, cb), db), rb))
        p = add(ca, clamp_disk(reject(sub(q, ca), da), ra))
    elif fa == FACE:
        if fb == RIM:
            q = rim_b
        else:
            q = axpy(max(0.0, dot(sub(ca, rim_b), db)), db, rim_b)
        p = add(ca, clamp_disk(reject(sub(q, ca), da), ra))
    elif fb == FACE:
        if fa == RIM:
            p = rim_a
        else:
            p = axpy(max(0.0, dot(sub(cb, rim_a), da)), da, rim_a)
        q = add(cb, clamp_disk(reject(sub(p, cb), db), rb))
    elif fa == LATERAL and fb == LATERAL:
        p, q = _ray_closest(rim_a, da, rim_b, db)
    elif fa == LATERAL:
        q = rim_b
        p = axpy(max(0.0, dot(sub(q, rim_a), da)), da, rim_a)
    elif fb == LATERAL:
        p = rim_a
        q = axpy(max(0.0, dot(sub(p, rim_b), db)), db, rim_b)
    else:
        p = rim_a
        q = rim_b
    return p, q, fa, fb


@njit(cache=True, error_model="numpy")
def _rim_axis_coeffs(cr, e1, e2, rr, cx, dx):
    """Coefficients of the squared distance of the rim ``cr + rr (cos x e1 + sin x e2)`` from the axis line ``cx + s dx``.

    ``k0 + a1 cos x + b1 sin x + a2 cos 2x + b2 sin 2x``.
    """
    v0 = reject(sub(cr, cx), dx)
    v1 = scale(reject(e1, dx), rr)
    v2 = scale(reject(e2, dx), rr)
    k0 = dot(v0, v0) + 0.5 * (dot(v1, v1) + dot(v2, v2))
    return k0, 2.0 * dot(v0, v1), 2.0 * dot(v0, v2), 0.5 * (dot(v1, v1) - dot(v2, v2)), dot(v1, v2)


@njit(cache=True, error_model="numpy")
def _rim_vs_axis(cr, e1, e2, rr, cx, dx, towards, coeffs, delta, da, ra, db, rb, best, bw, work, roots):
    """Candidates where one body's rim touches the other's lateral surface.

    At each critical point of the rim's squared distance from the other axis
    (``coeffs``, from :func:`_rim_axis_coeffs`) the candidate direction is the
    radial one from that axis through the rim point, both ways (``towards``
    is +1 when the rim belongs to B, -1 when it belongs to A, so that the
    first sign tried points from A to B).
    """
    _, a1, b1, a2, b2 = coeffs
    for back in (False, True):
        # derivative times (1 + t^2)^2 as a quartic in t = tan(x / 2) (x - pi for the back half)
        a1h = -a1 if back else a1
        b1h = -b1 if back else b1
        m = _quartic_roots(2.0 * b2 - b1h, 8.0 * a2 - 2.0 * a1h, -12.0 * b2, -2.0 * a1h - 8.0 * a2, b1h + 2.0 * b2, work, roots)
        for k in range(m):
            c, sn = _cs(roots[k], back)
            x = axpy(rr * c, e1, axpy(rr * sn, e2, cr))
            # rejected twice: a rim point close to the other axis leaves a short u whose
            # rounding along dx would otherwise push w off the lune's edge
            u = reject(reject(sub(x, cx), dx), dx)
            uu = norm(u)
            if uu > 0.0:
                for sgn in (towards, -towards):
                    w = scale(u, sgn / uu)
                    if _in_lune(w, da, db):
                        o = _o(w, delta, da, ra, db, rb)
                        if o < best:
                            best, bw = o, w
    return best, bw


@njit(cache=True, error_model="numpy")
def _rho_range(coeffs):
    """Bounds of ``sqrt(k0 + a1 cos x + b1 sin x + a2 cos 2x + b2 sin 2x)`` over x."""
    k0, a1, b1, a2, b2 = coeffs
    # a bound, so no need for hypot's care (a libm call)
    amp = math.sqrt(a1 * a1 + b1 * b1) + math.sqrt(a2 * a2 + b2 * b2)
    return math.sqrt(max(0.0, k0 - amp)), math.sqrt(max(0.0, k0 + amp))


@njit(cache=True, error_model="numpy")
def _rim_relevant(coeffs, r_axis, r_rim, cos_t, off_axis, best, overlap):
    """Whether the rim-against-lateral family (:func:`_rim_vs_axis`) can beat ``best``.

    At its critical points the direction is radial from the axis body (radius
    ``r_axis``) through a rim point q at distance rho from that axis, and
    ``o = r_axis - rho`` (outwards) or ``o = r_axis + rho`` (inwards), with rho
    bounded by :func:`_rho_range`.  When the bodies are known to ``overlap``
    every valid o is >= 0, so an outward candidate needs rho <= r_axis.  A
    bound independent of q: ``o >= r_axis + r_rim |cos theta| - |P delta|``.
    """
    if r_axis + r_rim * cos_t - off_axis >= best:
        return False
    lo, hi = _rho_range(coeffs)
    outwards = r_axis - hi
    if overlap:
        outwards = r_axis - min(hi, r_axis) if lo <= r_axis else math.inf
    return min(outwards, r_axis + lo) < best


@njit(cache=True, error_model="numpy", inline="always")
def _inside(x, c, d, r):
    """Whether the point ``x`` lies in the semi-infinite cylinder (c, d, r)."""
    v = sub(x, c)
    return dot(v, d) >= 0.0 and norm(reject(v, d)) <= r


@njit(cache=True, error_model="numpy")
def _overlap_shown(p, q, ca, da, ra, cb, db, rb):
    """True when a point in both bodies is at hand: a witness inside the other
    body, or the point between the axes' closest points at a's radius."""
    if _inside(p, cb, db, rb) or _inside(q, ca, da, ra):
        return True
    xa, xb = _ray_closest(ca, da, cb, db)
    d = sub(xb, xa)
    dd = norm(d)
    x = xa if dd == 0.0 else axpy(min(ra, dd) / dd, d, xa)
    return _inside(x, ca, da, ra) and _inside(x, cb, db, rb)


@njit(cache=True, error_model="numpy")
def _rims_within(coeffs_a, coeffs_b, delta, da, ra, db, rb):
    """A lower bound of the distance between the two rim circles.

    In contact a rim-against-rim candidate has ``o = |p - q|`` for rim points
    p, q, so this bounds that family from below.  The bound is the largest of:
    the centres' distance less both radii; each circle's clearance from the
    other's plane; and how far A's rim stays from B's radius (``coeffs_a``:
    A's rim around B's axis) or B's rim from A's (``coeffs_b``).
    """
    bound = norm(delta) - ra - rb
    for off, r, d_plane, d_other in ((dot(delta, da), rb, da, db), (-dot(delta, db), ra, db, da)):
        reach = r * norm(reject(d_plane, d_other))
        bound = max(bound, abs(off) - reach)
    lo, hi = _rho_range(coeffs_a)
    bound = max(bound, lo - rb, rb - hi)
    lo, hi = _rho_range(coeffs_b)
    bound = max(bound, lo - ra, ra - hi)
    return bound


@njit(cache=True, error_model="numpy", inline="always")
def _certified(best, bw, ca, da, ra, cb, db, rb, scene):
    """Witness points of ``bw`` and whether they close the duality gap (bodies apart)."""
    p, q, fa, fb = _witness(bw, ca, da, ra, cb, db, rb)
    return best < 0.0 and norm(sub(q, p)) + best <= _GAP_REL * scene, p, q, fa, fb


# ---------------------------------------------------------------------------
# Descent for bodies that are apart
# ---------------------------------------------------------------------------
#
# ``o`` is convex and positively homogeneous on R^3, so along any great circle
# f'' + f >= 0: where o < 0 it is strictly geodesically convex.  Newton steps
# that start at a negative value therefore reach the unique minimum, and the
# duality gap then certifies it.


@njit(cache=True, error_model="numpy")
def _grad(w, delta, da, ra, db, rb):
    """Gradient of ``o`` (the difference of the support points) and ``|P_a w|``, ``|P_b w|``."""
    pa = reject(w, da)
    npa = norm(pa)
    pb = reject(w, db)
    npb = norm(pb)
    g = scale(delta, -1.0)
    if npa > 0.0:
        g = axpy(ra / npa, pa, g)
    if npb > 0.0:
        g = axpy(rb / npb, pb, g)
    return g, pa, npa, pb, npb


@njit(cache=True, error_model="numpy", inline="always")
def _hess(t1, t2, d, pw, npw, r):
    """``t1' H t2`` for the term ``r |P_d w|`` of ``o``."""
    return r / npw * (dot(t1, t2) - dot(t1, d) * dot(t2, d) - dot(t1, pw) * dot(t2, pw) / (npw * npw))


_C9 = np.cos(np.linspace(0.0, np.pi, 9))
_S9 = np.sin(np.linspace(0.0, np.pi, 9))


@njit(cache=True, error_model="numpy")
def _edge_descent(n, m, axis, other, sign, delta, da, ra, db, rb, best, bw, start):
    """Minimise ``o`` on the lune edge ``cos th n + sin th m``, th in [0, pi].

    The edge is the half great circle perpendicular to ``axis`` on which
    ``sign * w . other >= 0``.  It starts from the point of the edge nearest
    the unit ``start`` when ``o`` is negative there (the zero vector: no start),
    else from the lowest negative of nine samples; then Newton steps along the
    circle (strictly convex where o < 0), each step kept only if it lowers ``o``
    and stays on the edge, until a step is below ``_ROOT_TOL`` or the quadratic
    model's gain (Newton's decrement) is below ``_DECREMENT_REL`` of |o| or
    below o's own rounding (``_O_ROUND_REL`` of the scene): that last step is
    taken in full, whatever the rounding of ``o`` says, so the end is the root
    of the derivative to the double, wherever the descent started.
    """
    scene = ra + rb + norm(delta)
    o = 0.0
    # in the edge's own basis (a rejection from the axis would leave the rounding of a start
    # near the axis across the edge, where o changes fast)
    w = unit(axpy(dot(start, n), n, scale(m, dot(start, m))))
    if norm(w) > 0.0 and sign * dot(w, other) >= 0.0:
        o = _o(w, delta, da, ra, db, rb)
    if not o < 0.0:
        kb = -1
        o = 0.0
        for k in range(9):
            w = axpy(_C9[k], n, scale(m, _S9[k]))
            sample = _o(w, delta, da, ra, db, rb)
            if sample < o:
                o, kb = sample, k
        if kb < 0:
            return best, bw
        w = axpy(_C9[kb], n, scale(m, _S9[kb]))
    for _ in range(40):
        dw = cross(axis, w)
        g, pa, npa, pb, npb = _grad(w, delta, da, ra, db, rb)
        if npa < _FEATURE_EPS or npb < _FEATURE_EPS:
            break
        d1 = dot(g, dw)
        d2 = _hess(dw, dw, da, pa, npa, ra) + _hess(dw, dw, db, pb, npb, rb) - dot(g, w)
        if not d2 > 0.0:
            break
        xi = -d1 / d2
        if 0.5 * d1 * d1 / d2 <= max(_DECREMENT_REL * abs(o), _O_ROUND_REL * scene):
            # the model gains next to nothing, or less than o's rounding could show: this
            # step, taken in full, is the last
            wn = axpy(xi, dw, w)
            wn = scale(wn, 1.0 / norm(wn))
            if sign * dot(wn, other) >= 0.0:
                w, o = wn, _o(wn, delta, da, ra, db, rb)
            break
        on = math.inf
        wn = w
        for _ in range(20):
            wn = axpy(xi, dw, w)
            wn = scale(wn, 1.0 / norm(wn))
            on = _o(wn, delta, da, ra, db, rb) if sign * dot(wn, other) >= 0.0 else math.inf
            if on <= o:
                break
            xi *= 0.5
        if not on <= o:
            break
        w, o = wn, on
        if abs(xi) < _ROOT_TOL:
            break
    if o < best:
        best, bw = o, w
    return best, bw


@njit(cache=True, error_model="numpy")
def _sphere_newton(w, o, delta, da, ra, db, rb, stay):
    """Riemannian Newton descent of ``o`` on the unit sphere from ``w`` (``o(w) < 0``).

    It stops as :func:`_edge_descent` does: after a step below ``_ROOT_TOL``,
    or after the full step taken where the model gains below ``_DECREMENT_REL`` of |o|.

    ``stay``: stop at the first step that leaves the lune (that step's ``w``
    is returned), where the minimum is likely on the lune's boundary.
    """
    for _ in range(30):
        g, pa, npa, pb, npb = _grad(w, delta, da, ra, db, rb)
        if npa < _FEATURE_EPS or npb < _FEATURE_EPS:
            break
        t1, t2 = perp_basis(w)
        gw = dot(g, w)
        h11 = _hess(t1, t1, da, pa, npa, ra) + _hess(t1, t1, db, pb, npb, rb) - gw
        h22 = _hess(t2, t2, da, pa, npa, ra) + _hess(t2, t2, db, pb, npb, rb) - gw
        h12 = _hess(t1, t2, da, pa, npa, ra) + _hess(t1, t2, db, pb, npb, rb)
        g1 = dot(g, t1)
        g2 = dot(g, t2)
        det = h11 * h22 - h12 * h12
        if not (h11 > 0.0 and det > 0.0):
            break
        x1 = -(h22 * g1 - h12 * g2) / det
        x2 = -(h11 * g2 - h12 * g1) / det
        last = -0.5 * (g1 * x1 + g2 * x2) <= _DECREMENT_REL * abs(o)
        lam = 1.0
        for _ in range(30):
            wn = axpy(lam * x1, t1, axpy(lam * x2, t2, w))
            wn = scale(wn, 1.0 / norm(wn))
            on = _o(wn, delta, da, ra, db, rb)
            if on <= o:
                break
            lam *= 0.5
        if on > o:
            break
        w, o = wn, on
        if lam * math.sqrt(x1 * x1 + x2 * x2) < _ROOT_TOL or (last and lam == 1.0) or (stay and not _in_lune(w, da, db)):
            break
    return w, o


@njit(cache=True, error_model="numpy")
def _interior(p, q, fa, fb, best, bw, ca, da, ra, cb, db, rb, delta, scene, stay):
    """Newton inside the lune from the best candidate so far (``best < 0``, witnesses ``p``, ``q``, features ``fa``, ``fb``).

    Starts from the primal direction q - p when it is a negative one (a face
    or an edge point, where the best candidate may sit, is a kink of o).
    Returns the best candidate, whether its witnesses certify it, and the
    descent's end ``w`` (outside the lune when the minimum is on its boundary);
    ``stay`` as in :func:`_sphere_newton`.
    """
    w = unit(sub(q, p))
    o = _o(w, delta, da, ra, db, rb)
    if not o < 0.0:
        w, o = bw, best
    w, o = _sphere_newton(w, o, delta, da, ra, db, rb, stay)
    if o < best and _in_lune(w, da, db):
        best, bw = o, w
        ok, p, q, fa, fb = _certified(best, bw, ca, da, ra, cb, db, rb, scene)
        return best, bw, ok, p, q, fa, fb, w
    return best, bw, False, p, q, fa, fb, w


# ---------------------------------------------------------------------------
# The kernel
# ---------------------------------------------------------------------------


@njit(cache=True, error_model="numpy")
def signed_distance(ca, da, ra, cb, db, rb, scratch, contact_only):
    """Exact signed distance of two semi-infinite cylinders, or only its sign.

    Parameters
    ----------
    ca, cb : tuple of 3 float
        End-disk centres (µm).
    da, db : tuple of 3 float
        Unit axes, from the end disk into the body.
    ra, rb : float
        Radii (µm), > 0.
    scratch : ndarray of float64, shape (>= SCRATCH_LEN,)
        Work space, so that the kernel allocates nothing.
    contact_only : int
        1: stop as soon as the sign of ``sd`` is certain: apart once a
        direction of the lune has ``o(w) < 0`` (a separating plane), in contact
        once a point of both bodies is at hand.  ``sd`` then has the right sign
        but is only a bound (a lower bound of the distance, an upper bound of
        the depth), and ``w``, ``p``, ``q`` belong to that bound.

    Returns
    -------
    sd : float
        Euclidean distance (µm) when apart (> 0); minus the penetration depth
        when the bodies overlap (<= 0).
    w : tuple
        Unit direction from A to B: the separating direction when apart, the
        direction in which B must move to separate when in contact.
    p, q : tuple
        Witness points on A's and B's surface (µm, world): the closest points
        when apart; the deepest points of the overlap along ``w`` otherwise.
    fa, fb : int
        Feature of each body that carries the witness (FACE, RIM, LATERAL).
    """
    delta = sub(cb, ca)
    scene = ra + rb + norm(delta)
    best = math.inf
    bw = (0.0, 0.0, 0.0)
    n = cross(da, db)
    nn = norm(n)

    # end faces: w = -d_a (B's lowest point onto A's disk), w = d_b; when they lie
    # outside the lune (d_a . d_b > 0), the nearest points of the lune's edges to them
    if dot(da, db) <= _K_EPS:
        w = scale(da, -1.0)
        o = _o(w, delta, da, ra, db, rb)
        if o < best:
            best, bw = o, w
        o = _o(db, delta, da, ra, db, rb)
        if o < best:
            best, bw = o, db
    elif nn > _PARALLEL_EPS:
        for r, d in ((reject(scale(da, -1.0), db), db), (reject(db, da), da)):
            w = unit(reject(r, d))
            if _in_lune(w, da, db):
                o = _o(w, delta, da, ra, db, rb)
                if o < best:
                    best, bw = o, w

    # lateral against lateral: the lune's vertices
    if nn > _PARALLEL_EPS:
        n = scale(n, 1.0 / nn)
        for sgn in (1.0, -1.0):
            w = scale(n, sgn)
            o = _o(w, delta, da, ra, db, rb)
            if o < best:
                best, bw = o, w
    else:
        # parallel axes: the lune is the great circle perpendicular to them; below
        # 1e-12 of |delta| the rejection is rounding noise, not a direction
        m = reject(delta, da)
        w = unit(reject(m, da)) if norm(m) > 1e-12 * norm(delta) else perp_basis(da)[0]
        o = _o(w, delta, da, ra, db, rb)
        if o < best:
            best, bw = o, w

    ok, p, q, fa, fb = _certified(best, bw, ca, da, ra, cb, db, rb, scene)
    if ok or (contact_only and best < 0.0):
        return -best, bw, p, q, fa, fb

    # a point in both bodies at hand (no candidate separates them yet): they touch or
    # overlap, no direction has o < 0, and the descents that look for one are skipped
    overlap = best >= 0.0 and _overlap_shown(p, q, ca, da, ra, cb, db, rb)
    if contact_only and overlap:
        return -best, bw, p, q, fa, fb

    # fast path, from negative starts: the descent along the edge that the rims' heights
    # point to, which ends the search when it certifies; else Newton inside the lune, then
    # descents along each edge (the one the interior descent left the lune through first),
    # then inside again
    if nn > _PARALLEL_EPS and not overlap:
        a_first = True
        # where the interior descent left the lune: the edge descents start from its nearest points
        w = (0.0, 0.0, 0.0)
        if best < 0.0:
            # B's rim point nearest A's axis above A's end plane: most often that rim against A's
            # lateral surface, a minimum on A's edge of the lune (and the same with A and B swapped);
            # that edge first, from the direction from its axis to that rim point, and of two such
            # edges the one where o starts lower
            qr, h_q = _rim_above(ca, da, cb, db, rb)
            pr, h_p = _rim_above(cb, db, ca, da, ra)
            edge_a = h_q >= 0.0
            edge_b = h_p >= 0.0
            wa = unit(reject(sub(qr, ca), da)) if edge_a else da
            wb = unit(reject(sub(cb, pr), db)) if edge_b else db
            if edge_a and edge_b:
                oa = _o(wa, delta, da, ra, db, rb) if dot(wa, db) >= 0.0 else math.inf
                ob = _o(wb, delta, da, ra, db, rb) if dot(wb, da) <= 0.0 else math.inf
                edge_a = oa <= ob
                edge_b = not edge_a
            if edge_a or edge_b:
                if edge_a:
                    o, wo = _edge_descent(n, unit(reject(db, da)), da, db, 1.0, delta, da, ra, db, rb, best, bw, wa)
                else:
                    o, wo = _edge_descent(n, scale(unit(reject(da, db)), -1.0), db, da, -1.0, delta, da, ra, db, rb, best, bw, wb)
                ok, po, qo, fpo, fqo = _certified(o, wo, ca, da, ra, cb, db, rb, scene)
                if ok:
                    return -o, wo, po, qo, fpo, fqo
                # not certified: the search goes on from the first candidates, as if this had not run
            best, bw, ok, p, q, fa, fb, w = _interior(p, q, fa, fb, best, bw, ca, da, ra, cb, db, rb, delta, scene, 1)
            if ok:
                return -best, bw, p, q, fa, fb
            # left through B's side only: B's edge first
            a_first = not (dot(w, db) < -_K_EPS and dot(w, da) <= _K_EPS)
        for edge in range(2):
            if (edge == 0) == a_first:
                best, bw = _edge_descent(n, unit(reject(db, da)), da, db, 1.0, delta, da, ra, db, rb, best, bw, w)
            else:
                best, bw = _edge_descent(n, scale(unit(reject(da, db)), -1.0), db, da, -1.0, delta, da, ra, db, rb, best, bw, w)
            ok, p, q, fa, fb = _certified(best, bw, ca, da, ra, cb, db, rb, scene)
            if ok or (contact_only and best < 0.0):
                return -best, bw, p, q, fa, fb
        if best < 0.0:
            best, bw, ok, p, q, fa, fb, _ = _interior(p, q, fa, fb, best, bw, ca, da, ra, cb, db, rb, delta, scene, 0)
            if ok:
                return -best, bw, p, q, fa, fb

    # the full search: every critical point of every kind of feature pair, each
    # family skipped when a bound shows it cannot beat the best (see _rim_relevant)
    work = scratch[:24]
    roots = scratch[24:72]
    samples = scratch[72 : 72 + _GRID_MAX]
    slopes = scratch[72 + _GRID_MAX : 72 + 2 * _GRID_MAX]
    gaps = scratch[72 + 2 * _GRID_MAX : 72 + 3 * _GRID_MAX]
    blocked = scratch[72 + 3 * _GRID_MAX : 72 + 4 * _GRID_MAX]
    cos_t = abs(dot(da, db))
    overlap = overlap or _overlap_shown(p, q, ca, da, ra, cb, db, rb)
    if contact_only and overlap:
        return -best, bw, p, q, fa, fb
    # the rims' bases, needed from here on only (most pairs end before)
    e1a, e2a = perp_basis(da)
    e1b, e2b = perp_basis(db)
    coeffs_b = _rim_axis_coeffs(cb, e1b, e2b, rb, ca, da)  # B's rim around A's axis
    if _rim_relevant(coeffs_b, ra, rb, cos_t, norm(reject(delta, da)), best, overlap):
        best, bw = _rim_vs_axis(cb, e1b, e2b, rb, ca, da, 1.0, coeffs_b, delta, da, ra, db, rb, best, bw, work, roots)
        ok, p, q, fa, fb = _certified(best, bw, ca, da, ra, cb, db, rb, scene)
        if ok or (contact_only and best < 0.0):
            return -best, bw, p, q, fa, fb
    coeffs = _rim_axis_coeffs(ca, e1a, e2a, ra, cb, db)  # A's rim around B's axis
    if _rim_relevant(coeffs, rb, ra, cos_t, norm(reject(delta, db)), best, overlap):
        best, bw = _rim_vs_axis(ca, e1a, e2a, ra, cb, db, -1.0, coeffs, delta, da, ra, db, rb, best, bw, work, roots)
        ok, p, q, fa, fb = _certified(best, bw, ca, da, ra, cb, db, rb, scene)
        if ok or (contact_only and best < 0.0):
            return -best, bw, p, q, fa, fb
    k0, a1, b1, a2, b2 = coeffs
    # in contact a rim-against-rim minimum has o = |p - q| >= the rims' distance, and its direction
    # (p - q) / |p - q| in the lune puts q at or above A's end plane and p at or above B's: none
    # when B's rim lies wholly below A's end plane (A's rim below B's: the scan's intervals)
    s_min = -_HEIGHT_REL * scene if overlap else -math.inf
    rimrim = not overlap or (
        _rims_within(coeffs, coeffs_b, delta, da, ra, db, rb) < best and dot(delta, da) + rb * norm(reject(da, db)) >= s_min
    )

    # rim against rim: A's rim point to the nearest (then farthest) point of B's rim;
    # rho_B^2 on A's rim has the coefficients k0..b2
    # the gap |p - q| moves at most |p'| + |q'| <= ra (1 + rb / rho) per radian of A's rim angle;
    # where rho < rb / 2 the gap exceeds rb / 2, so rho is taken >= rb / 2 (the rims come close
    # only where rho is near rb)
    lip = ra * (1.0 + rb / max(_rho_range(coeffs)[0], 0.5 * rb))
    s0 = -dot(delta, db)
    s1 = ra * dot(e1a, db)
    s2 = ra * dot(e2a, db)
    h_a = dot(delta, da)
    cos_ab = dot(da, db)
    for sig in (1.0, -1.0):
        if not rimrim or (sig < 0.0 and best < rb):
            # the farthest point of B's rim can only carry a penetration deeper than rb;
            # apart (best < 0), the nearest branch completes the candidates
            break
        for back in (False, True):
            # in contact (a common point shown) no o is negative: intervals whose gap stays >= best are skipped
            cut = best if overlap else math.inf
            m = _rimrim_critical(
                back, sig, k0, a1, b1, a2, b2, s0, s1, s2, h_a, cos_ab, ra, rb, best, cut, s_min, lip, samples, slopes, gaps, blocked, roots, 0
            )
            for k in range(m):
                c, sn = _cs(roots[k], back)
                p = axpy(ra * c, e1a, axpy(ra * sn, e2a, ca))
                u = reject(sub(p, cb), db)
                uu = norm(u)
                if uu == 0.0:
                    continue
                # at a critical point q - p is normal to both rims, so parallel to the
                # cross product of their tangents: a direction that stays sharp when the
                # rims touch (q - p vanishes) and q - p itself is rounding noise
                t_a = axpy(-sn, e1a, scale(e2a, c))
                for d in (sub(axpy(sig * rb / uu, u, cb), p), cross(t_a, cross(db, u))):
                    dd = norm(d)
                    if dd == 0.0:
                        continue
                    for sgn in (1.0, -1.0):
                        w = scale(d, sgn / dd)
                        if _in_lune(w, da, db):
                            o = _o(w, delta, da, ra, db, rb)
                            if o < best:
                                best, bw = o, w

    p, q, fa, fb = _witness(bw, ca, da, ra, cb, db, rb)
    return -best, bw, p, q, fa, fb
