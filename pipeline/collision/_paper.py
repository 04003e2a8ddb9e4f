r"""The paper's projection method: parameters Δ1..Δ12, the 11 cases, its contact point.

Implements section II of Xing et al., "Motion Control for Cylindrical Objects
in Microscope's View Using a Projection Method I: Collision Detection and
Detach Control", equations (1)-(34), on the projection plane that holds a's
end disk (``../shared/paper/projection-method-collision-detach.md``).

Everything is computed in world coordinates: a vector "in the projection
plane" is the world vector with its component along ``d_a`` removed, and
the third component of the paper's cross products in :math:`O_a-u_av_aw_a`
is a world cross product dotted with :math:`w_a = d_a` (the rotation
:math:`{}^pR` of eq. (1) is orthonormal, so nothing else changes).

Readings of the text where it is ambiguous (each is also listed in the
README):

* "= 0" tests (cases 2, 4, 10) hold within ``touch_tol_um`` and Δ1 = 0 within
  ``perp_tol`` (sin of the angle from perpendicular): Table I's inputs are
  rounded to 1 µm and 0.1 degree, so its touching rows sit within 0.3 µm of
  zero and its perpendicular rows 0.008 degree from perpendicular.
* Eq. (5) uses the acute angle θ; it places :math:`C_1^b` where b's axis meets
  the plane only when Δ1 < 0 (b's body rises away from a's).  The case tree
  uses eq. (5) as printed.
* With parallel axes the paper leaves :math:`{}^pd^b` undefined; the tree takes
  the in-plane direction perpendicular to :math:`\Delta^pC_0^{b-a}`, so that
  Δ4 compares the axis distance with the sum of the radii.
* Eq. (24) prints :math:`q_i = [r_x^n/2 \cos\alpha_i, r_y^n/2 \sin\alpha_i]`;
  the halves contradict :math:`q_i` lying on both ellipses, so :math:`q_i` is
  taken as the ellipses' intersection (where b's rim crosses the plane).
* In eq. (27) the garbled first factor is read as
  :math:`(v_1 \times \Delta^bC_0^{a-q_1}) \cdot (v_2 \times \Delta^bC_0^{a-q_2}) > 0`.
"""

from __future__ import annotations

import math

from numba import njit

from pipeline.collision._vec import axpy, cross, dot, norm, perp_basis, reject, scale, sub, unit

__all__ = ["paper_case", "N_PARAMS", "PARAM_NAMES"]

N_PARAMS = 12
#: The paper's twelve detection parameters Δ1..Δ12 by name (``CollisionReport.params``, ``CollisionMessage.params``).
PARAM_NAMES = tuple(f"delta{k}" for k in range(1, N_PARAMS + 1))
_NAN = math.nan


@njit(cache=True)
def _z(x, y, da):
    """Third component of ``x cross y`` in the projection frame."""
    return dot(cross(x, y), da)


@njit(cache=True)
def _curve_point(alpha, rx, ry, ra):
    """Point of the collision curve c_s, eq. (19), and of the ellipse, eq. (17), at ``alpha``."""
    c = math.cos(alpha)
    s = math.sin(alpha)
    nrm = math.sqrt((rx * s) ** 2 + (ry * c) ** 2)
    return rx * c + ra * ry * c / nrm, ry * s + ra * rx * s / nrm, rx * c, ry * s


@njit(cache=True)
def _ray_cross(alpha, bx, by, rx, ry, ra):
    """z of ``c_s(alpha) x (bx, by)`` and its derivative in alpha (eq. (19) differentiated)."""
    c = math.cos(alpha)
    s = math.sin(alpha)
    nrm = math.sqrt((rx * s) ** 2 + (ry * c) ** 2)
    dn = (rx * rx - ry * ry) * s * c / nrm
    xs = c * (rx + ra * ry / nrm)
    ys = s * (ry + ra * rx / nrm)
    dxs = -s * (rx + ra * ry / nrm) - c * ra * ry * dn / (nrm * nrm)
    dys = c * (ry + ra * rx / nrm) - s * ra * rx * dn / (nrm * nrm)
    return xs * by - ys * bx, dxs * by - dys * bx


@njit(cache=True)
def _ray_on_curve(bx, by, rx, ry, ra, n):
    """Solve eq. (21): the angle alpha whose c_s point lies on the ray to (bx, by).

    The offset curve of the half ellipse ``alpha + n pi in [pi, 2 pi)`` is
    convex around the ellipse's centre, so the cross product of its point
    with the ray changes sign once over the half: Newton steps from the
    ellipse's own parameter of the ray's direction, kept inside the bracket
    (bisection otherwise).  When the ray misses the half, the nearer end.
    """
    lo = 0.0 if n == 1 else math.pi
    hi = lo + math.pi
    flo = _ray_cross(lo, bx, by, rx, ry, ra)[0]
    fhi = _ray_cross(hi, bx, by, rx, ry, ra)[0]
    if flo == 0.0:
        return lo
    if (flo < 0.0) == (fhi < 0.0):
        return lo if abs(flo) < abs(fhi) else hi
    x = math.atan2(rx * by, ry * bx)  # the ellipse's parameter of the ray's direction
    while x < lo:
        x += 2.0 * math.pi
    while x > hi:
        x -= 2.0 * math.pi
    if not lo < x < hi:
        x = 0.5 * (lo + hi)
    for _ in range(60):
        fx, dfx = _ray_cross(x, bx, by, rx, ry, ra)
        if fx == 0.0:
            return x
        if (fx < 0.0) == (flo < 0.0):
            lo, flo = x, fx
        else:
            hi = x
        xn = x - fx / dfx if dfx != 0.0 else 0.5 * (lo + hi)
        if abs(xn - x) < 1e-13:
            # converged; tested before the bracket, which the last step may graze (x is
            # then an end of it and a bisection from there would start over)
            return xn
        if not lo < xn < hi:
            xn = 0.5 * (lo + hi)
        x = xn
    return x


@njit(cache=True)
def paper_case(ca, da, dia_a, cb, db, dia_b, touch_tol_um, perp_tol, deltas):
    """The paper's case, Δ parameters, contact decision and contact point.

    Parameters
    ----------
    ca, da, cb, db : tuple of 3 float
        End centres (µm) and unit axes of a and b.
    dia_a, dia_b : float
        Diameters D^a, D^b (µm).
    touch_tol_um : float
        Band around zero in which Δ2, Δ4 and Δ10 count as "= 0".
    perp_tol : float
        |Δ1| at or below which the axes count as perpendicular.
    deltas : ndarray, shape (12,)
        Filled with Δ1..Δ12; NaN for those the procedure of Fig. 5 does not
        reach.

    Returns
    -------
    case : int
        1..11.
    contact : bool
        The paper's own decision (Δ <= 0).
    xc : tuple of 3 float
        The paper's contact point relative to a's end centre (eqs. (8), (12),
        (23), (26)-(27), (30), (33)-(34)); NaN when it reports no contact.
    """
    for k in range(N_PARAMS):
        deltas[k] = _NAN
    nanv = (_NAN, _NAN, _NAN)
    ra = 0.5 * dia_a
    rb = 0.5 * dia_b
    d = sub(cb, ca)
    d_dot_a = dot(d, da)
    delta1 = dot(da, db)
    deltas[0] = delta1
    pc0 = reject(d, da)  # eq. (3)
    pdb_raw = reject(db, da)
    sin_t = norm(pdb_raw)
    cos_t = abs(delta1)
    # below 1e-12 (relative) a rejection is rounding noise, not a direction
    if sin_t > 1e-12:
        pdb = scale(pdb_raw, 1.0 / sin_t)  # eq. (2)
    elif norm(pc0) > 1e-12 * norm(d):
        pdb = unit(reject(cross(da, pc0), da))
    else:
        pdb = perp_basis(da)[0]
    nb_raw = reject(da, db)
    nb = unit(nb_raw) if norm(nb_raw) > 1e-12 else (0.0, 0.0, 0.0)  # db x da x db, normalised
    c_perp = sub(pc0, scale(pdb, dot(pc0, pdb)))  # eq. (10)

    if abs(delta1) <= perp_tol:
        # ---- perpendicular instances, section II-C
        delta10 = -d_dot_a - rb  # eq. (28)
        deltas[9] = delta10
        if delta10 > touch_tol_um:
            return 9, False, nanv
        if delta10 >= -touch_tol_um:
            near = (norm(c_perp) <= ra and dot(pc0, pdb) < 0.0) or norm(pc0) <= ra  # eq. (29)
            deltas[10] = -1.0 if near else 1.0
            if not near:
                return 10, False, nanv
            return 10, True, (pc0 if dot(pc0, pdb) > 0.0 else c_perp)  # eq. (30)
        if delta10 >= -rb:
            m_width = 2.0 * math.sqrt(max(0.0, rb * rb - d_dot_a * d_dot_a))  # eq. (31)
        else:
            m_width = dia_b
        xb = cross(pdb, da)
        bx = -dot(pc0, xb)  # eq. (20): a's centre seen from pC0 in b's frame
        by = -dot(pc0, pdb)
        if by >= 0.0:
            delta12 = abs(bx) - ra - 0.5 * m_width  # eq. (32)
            xcb = (-ra * math.copysign(1.0, bx), 0.0)  # eq. (33)
        elif abs(bx) <= 0.5 * m_width:
            delta12 = -by - ra
            xcb = (0.0, ra)
        else:
            pcx = 0.5 * m_width * math.copysign(1.0, bx)
            dist = math.hypot(bx - pcx, by)
            delta12 = dist - ra
            xcb = (ra * (pcx - bx) / dist, ra * (-by) / dist) if dist > 0.0 else (0.0, 0.0)
        deltas[11] = delta12
        if delta12 > 0.0:
            return 11, False, nanv
        return 11, True, axpy(xcb[0], xb, scale(pdb, xcb[1]))  # eq. (34)

    # ---- non-perpendicular instances, section II-B
    delta2 = -dot(axpy(rb, nb, d), da)  # eq. (6)
    deltas[1] = delta2
    if delta2 > touch_tol_um:
        return 1, False, nanv
    if delta2 >= -touch_tol_um:
        if abs(d_dot_a) <= 1e-12 * (1.0 + norm(d)):  # eq. (7)
            delta3 = norm(d) - ra - rb
            xc = axpy(rb / norm(d), d, d) if norm(d) > 0.0 else d  # eq. (8)
        else:
            low = axpy(rb, nb, d)
            delta3 = norm(low) - ra
            xc = low
        deltas[2] = delta3
        if delta3 > 0.0:
            return 2, False, nanv
        return 2, True, xc

    tan_t = sin_t / cos_t
    pc1 = axpy(tan_t * d_dot_a, pdb, pc0)  # eq. (5)
    delta4 = abs(_z(pc0, pdb, da)) - ra - rb  # eq. (9)
    deltas[3] = delta4
    delta5 = _z(c_perp, pc0, da) * _z(c_perp, pc1, da)  # eq. (11)
    deltas[4] = delta5
    if delta4 > touch_tol_um:
        deltas[4] = _NAN
        return 3, False, nanv
    if delta4 >= -touch_tol_um or delta5 <= 0.0:
        case = 4 if delta4 >= -touch_tol_um else 5
        if delta5 > 0.0:
            return case, False, nanv
        # eq. (12): the point on b's axis whose projection is C_perp, moved onto a's shell
        t = dot(sub(c_perp, pc0), pdb) / sin_t if sin_t > 0.0 else 0.0
        ncp = norm(c_perp)
        shell = scale(c_perp, ra / ncp) if ncp > 0.0 else (0.0, 0.0, 0.0)
        xc = sub(axpy(t, db, d), sub(c_perp, shell))
        return case, True, xc

    xi = norm(pc0) - norm(pc1)
    ry1 = rb / cos_t
    if xi >= 0.0:
        delta6 = norm(pc1) - ry1 - ra  # eq. (13)
    else:
        delta6 = norm(pc0) - rb - ra
    deltas[5] = delta6
    if delta6 > 0.0:
        return 6, False, nanv

    delta7 = dot(axpy(-rb, nb, d), da)  # eq. (14)
    deltas[6] = delta7
    n = 1 if (d_dot_a < 0.0 or (xi > 0.0 and delta7 >= 0.0)) else 0  # eq. (15)
    pcn = pc1 if n == 1 else pc0
    rx = rb
    ry = ry1 if n == 1 else rb * cos_t
    xb = cross(pdb, da)  # b's frame, eq. (16): y_b = pd^b, z_b = w_a
    bx = -dot(pcn, xb)  # eq. (20)
    by = -dot(pcn, pdb)
    alpha = _ray_on_curve(bx, by, rx, ry, ra, n)  # eqs. (19)-(21)
    xs, ys, ex, ey = _curve_point(alpha, rx, ry, ra)
    delta8 = (bx - xs) * bx + (by - ys) * by  # eq. (22)
    deltas[7] = delta8
    depth = (d_dot_a + ey * tan_t) if n == 0 else 0.0  # Δp_s^c of eq. (23)

    if delta7 >= 0.0:
        if delta8 > 0.0:
            return 7, False, nanv
        xc = axpy(ex - bx, xb, scale(pdb, ey - by))  # eq. (23)
        return 7, True, axpy(depth, da, xc)

    # case 8: b's disk crosses the plane; q_i where b's rim meets it, eq. (24)
    yf = dot(sub(pc0 if n == 1 else pc1, pcn), pdb)
    ryf = rb * cos_t if n == 1 else ry1
    qy = math.nan
    for cand in (-yf * ry / (ryf - ry) if ryf != ry else math.nan, yf * ry / (ryf + ry)):
        if abs(cand) <= ry and not math.isnan(cand):
            qy = cand
    if math.isnan(qy):
        qy = math.copysign(ry, yf)
    qx = rx * math.sqrt(max(0.0, 1.0 - (qy / ry) ** 2))
    delta9 = delta8  # eq. (25), last row
    xcb = (ex - bx, ey - by)  # eq. (26), last row
    crosses = 1.0
    corner = 0
    dist_corner = 0.0
    corner_xcb = (0.0, 0.0)
    for i in (1, 2):
        sgn = 1.0 if i == 1 else -1.0
        qix = sgn * qx
        pix, piy, _, _ = _curve_point(math.atan2(qy / ry, qix / rx), rx, ry, ra)
        vx, vy = pix - qix, piy - qy  # v_i = p_i - q_i
        wx, wy = bx - qix, by - qy  # Δ^bC_n^{a-q_i}
        crosses *= vx * wy - vy * wx
        if corner == 0 and sgn * (vx * wy - vy * wx) > 0.0 and sgn * wx < 0.0:
            corner = i
            dist_corner = math.hypot(wx, wy)
            corner_xcb = (-wx, -wy)
    if abs(bx) <= qx:
        delta9 = -(by - qy) - ra  # first row: a's centre below the line l0
        xcb = (0.0, ra)
    elif corner > 0:
        delta9 = dist_corner - ra  # middle row: nearest the arc around q_i
        xcb = corner_xcb
    deltas[8] = delta9
    if delta9 > 0.0:
        return 8, False, nanv
    xc = axpy(xcb[0], xb, scale(pdb, xcb[1]))
    if d_dot_a >= 0.0 and xi < 0.0 and crosses > 0.0:  # eq. (27)
        xc = axpy(depth, da, xc)
    return 8, True, xc
