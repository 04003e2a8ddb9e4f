"""Orthographic silhouettes of cylinders in one view, exactly.

A cylinder with end centre ``C0``, unit axis ``d``, radius ``r`` and length
``L`` seen by a camera ``q = o + J p`` has the silhouette

    H = { q0 + s Delta + A u : s in [0, 1], |u| <= 1 },
    q0 = o + J C0,   Delta = L J d,   A = r J [e1 e2]

(``e1, e2`` an orthonormal basis of the disk plane): the end ellipse
``E = {A u}`` swept along ``Delta``, i.e. the convex hull of the end
ellipses.  With ``t = Delta / |Delta|`` and ``n = perp(t)``, the ellipse
matrix ``M = A A^T`` gives the limb half-width ``w = sqrt(n^T M n)`` and the
tangent point ``e_T = M n / w``; the limbs are the segments
``q0 +- e_T + s t``, ``s in [0, |Delta|]``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from calibration import Camera
from synth_images import _kernels as K
from synth_images._scene import Part

__all__ = ["Outline", "outline", "disk_outline", "pack", "clip_line", "line_inside_interval"]

_ARC_OFFSETS = np.linspace(-0.5 * math.pi, 0.5 * math.pi, K._NSAMP)


@dataclass(frozen=True, eq=False)
class Outline:
    """The silhouette of one cylinder in one view (px).

    Attributes
    ----------
    end_px : ndarray (2,)
        Image of the end-disk centre.
    delta_px : ndarray (2,)
        Image of the body vector ``L d``.
    ellipse_px : ndarray (2, 2)
        ``A``: the end ellipse is ``{end_px + A u : |u| <= 1}``.
    t, n : ndarray (2,)
        Unit projected axis and its left normal ``(-t_v, t_u)``.  When the
        axis is seen end-on (``|delta| ~ 0``) ``t`` is the ellipse's major
        axis.
    half_width_px : float
        Distance of each limb from the axis line.
    tangent_px : ndarray (2,)
        ``e_T``: the limbs start at ``end_px +- tangent_px``.
    semi_axes_px : (float, float)
        ``a >= b`` of the end ellipse; ``major_px`` its major axis (unit).
    """

    end_px: np.ndarray
    delta_px: np.ndarray
    ellipse_px: np.ndarray
    t: np.ndarray
    n: np.ndarray
    half_width_px: float
    tangent_px: np.ndarray
    semi_axes_px: tuple[float, float]
    major_px: np.ndarray

    @property
    def length_px(self) -> float:
        return math.hypot(self.delta_px[0], self.delta_px[1])

    @property
    def shape_matrix(self) -> np.ndarray:
        """``M = A A^T``: the end ellipse is ``(q - end)^T M^-1 (q - end) <= 1``."""
        return self.ellipse_px @ self.ellipse_px.T


def _outline(end_px, delta_px, ellipse_px) -> Outline:
    (p, q), (_, r) = ellipse_px @ ellipse_px.T
    # eigen-decomposition of the symmetric 2x2 M = [[p, q], [q, r]] in closed form
    mean, rad = 0.5 * (p + r), math.hypot(0.5 * (p - r), q)
    a, b = math.sqrt(mean + rad), math.sqrt(max(mean - rad, 0.0))
    if a - b <= 1e-12 * a:  # a circle: exactly equal semi-axes select the kernel's disk path
        b = a
    angle = 0.5 * math.atan2(2.0 * q, p - r)
    major = np.array([math.cos(angle), math.sin(angle)])
    length = math.hypot(delta_px[0], delta_px[1])
    t = delta_px / length if length > 1e-9 else major.copy()
    n = np.array([-t[1], t[0]])
    mn = np.array([p * n[0] + q * n[1], q * n[0] + r * n[1]])  # M n
    wh = math.sqrt(max(float(n @ mn), 0.0))
    return Outline(end_px, delta_px if length > 1e-9 else np.zeros(2), ellipse_px, t, n, wh, mn / wh, (a, b), major)


def outline(camera: Camera, part: Part) -> Outline:
    """The silhouette of ``part`` in ``camera``."""
    jac = camera.jacobian_px_per_um
    dx, dy, dz = part.axis
    # an orthonormal basis (e1, e2) of the disk plane: e1 = d x helper, e2 = d x e1
    e1 = np.array([0.0, dz, -dy]) if abs(dx) < 0.9 else np.array([-dz, 0.0, dx])
    e1 /= math.sqrt(e1 @ e1)
    e2 = np.array([dy * e1[2] - dz * e1[1], dz * e1[0] - dx * e1[2], dx * e1[1] - dy * e1[0]])
    basis = np.empty((3, 2))
    basis[:, 0], basis[:, 1] = e1, e2
    ellipse = 0.5 * part.diameter_um * (jac @ basis)
    return _outline(camera.origin_px + jac @ part.end_center_um, part.length_um * (jac @ part.axis), ellipse)


def disk_outline(center_px, radius_px: float) -> Outline:
    """A disk drawn directly in the image (a dust speck)."""
    return _outline(np.asarray(center_px, dtype=np.float64), np.zeros(2), radius_px * np.eye(2))


def pack(
    o: Outline,
    *,
    opacity: float,
    sigma0_px: float,
    defocus_px_per_um: float,
    depth0_um: float,
    depth_per_px_um: float,
    image_size_px: tuple[int, int],
) -> np.ndarray | None:
    """Parameter vector of the kernel for one outline, or None when it misses the image.

    ``depth0_um`` is the signed distance of the end centre from the focal
    plane and ``depth_per_px_um`` its change per px along ``t``; the blur at
    axis position ``s`` is ``hypot(sigma0, k (depth0 + s depth_per_px))``.
    """
    w, h = image_size_px
    a, b = o.semi_axes_px
    length = o.length_px
    tm = o.ellipse_px.T @ o.t
    ht = math.sqrt(float(tm @ tm))  # support of the end ellipse along t: |A^T t|

    def sigma(s):
        return math.hypot(sigma0_px, defocus_px_per_um * (depth0_um + depth_per_px_um * s))

    # sigma is convex along the axis: its largest value on a range is at an end
    band_all = 0.71 + K._BAND_SIGMAS * max(sigma(0.0), sigma(length))
    margin = o.half_width_px + ht + band_all + 2.0
    seen = clip_line(o.end_px, o.t, 0.0, length, ((-0.5 - margin, w - 0.5 + margin), (-0.5 - margin, h - 0.5 + margin)))
    if seen is None:
        return None
    band = 0.71 + K._BAND_SIGMAS * max(sigma(seen[0]), sigma(seen[1]))
    p = np.zeros(K.NPARAM)
    p[K.P0X], p[K.P0Y] = o.end_px
    p[K.TX], p[K.TY] = o.t
    p[K.LEN] = length
    p[K.ETX], p[K.ETY] = o.tangent_px
    p[K.WH] = o.half_width_px
    p[K.LT] = float(o.tangent_px @ o.t)
    p[K.E1X], p[K.E1Y] = o.major_px
    p[K.AX], p[K.BX] = a, b
    p[K.INVA], p[K.INVB], p[K.INVWH] = 1.0 / a, (1.0 / b if b >= K._FLAT_B else 0.0), 1.0 / o.half_width_px
    p[K.OPA] = opacity
    p[K.SIG0], p[K.KDEF], p[K.DEP0], p[K.DDEP] = sigma0_px, defocus_px_per_um, depth0_um, depth_per_px_um
    p[K.BAND] = band
    p[K.HT] = ht
    p[K.CW] = band * math.hypot(o.tangent_px[0], o.tangent_px[1]) / o.half_width_px
    p[K.LW1], p[K.LW2] = sorted((abs(o.n[0]), abs(o.n[1])), reverse=True)
    p[K.INVW] = 1.0 / p[K.LW1] if p[K.LW2] < 1e-3 else 1.0 / (p[K.LW1] * p[K.LW2])
    # samples along the outer arc of the end disk, (a cos th, b sin th): the half where the ellipse
    # normal (b cos th, a sin th) points against t, centred on th = atan2(a t2, b t1) + pi
    t1, t2 = float(o.t @ o.major_px), float(o.t @ np.array([-o.major_px[1], o.major_px[0]]))
    th = math.atan2(a * t2, b * t1) + math.pi + _ARC_OFFSETS
    p[K.SAMP : K.SAMP + 2 * K._NSAMP] = np.stack([np.cos(th), np.sin(th)], axis=1).ravel()
    # rows of the rectangle lam in [-ht - band, length + ht + band], |mu| <= wh + band
    lams, mus = (-ht - band, length + ht + band), (-o.half_width_px - band, o.half_width_px + band)
    ys = [o.end_px[1] + lam * o.t[1] + mu * o.n[1] for lam in lams for mu in mus]
    p[K.ROW0], p[K.ROW1] = max(math.floor(min(ys)), 0), min(math.ceil(max(ys)), h - 1)
    if p[K.ROW1] < p[K.ROW0]:
        return None
    return p


def clip_line(p, r, lo, hi, bounds):
    """Sub-interval of ``[lo, hi]`` where ``p + s r`` lies in the box ``bounds``; None if empty.

    ``bounds`` gives ``(min, max)`` for each coordinate of ``p + s r``.
    """
    for c, (v0, v1) in enumerate(bounds):
        if abs(r[c]) < 1e-15:
            if not v0 <= p[c] <= v1:
                return None
            continue
        sa, sb = (v0 - p[c]) / r[c], (v1 - p[c]) / r[c]
        lo, hi = max(lo, min(sa, sb)), min(hi, max(sa, sb))
    return (lo, hi) if lo <= hi else None


def _line_in_ellipse(c, m_inv, p, r):
    """Parameter interval of p + s r inside the ellipse (q - c)^T m_inv (q - c) <= 1, or None."""
    y = p - c
    qa = float(r @ m_inv @ r)
    qb = 2.0 * float(r @ m_inv @ y)
    qc = float(y @ m_inv @ y) - 1.0
    disc = qb * qb - 4 * qa * qc
    if qa <= 0 or disc < 0:
        return None
    sq = math.sqrt(disc)
    return (-qb - sq) / (2 * qa), (-qb + sq) / (2 * qa)


def line_inside_interval(o: Outline, p, r):
    """Parameter interval ``[s0, s1]`` of the line ``p + s r`` inside the silhouette ``o``, or None.

    The silhouette is convex, so the set is one interval: the hull of its
    intersections with the two end ellipses and with the parallelogram
    between them.
    """
    p = np.asarray(p, dtype=np.float64)
    r = np.asarray(r, dtype=np.float64)
    pieces = []
    a, b = o.semi_axes_px
    if b > K._FLAT_B:
        m_inv = np.linalg.inv(o.shape_matrix)
        for c in (o.end_px, o.end_px + o.delta_px):
            iv = _line_in_ellipse(c, m_inv, p, r)
            if iv is not None:
                pieces.append(iv)
    # parallelogram: |beta| <= 1, 0 <= alpha <= L with y = alpha t + beta e_T
    length = o.length_px
    if length > 0:
        inv = np.linalg.inv(np.stack([o.t, o.tangent_px], axis=1))
        iv = clip_line(inv @ (p - o.end_px), inv @ r, -np.inf, np.inf, ((0.0, length), (-1.0, 1.0)))
        if iv is not None:
            pieces.append(iv)
    if not pieces:
        return None
    return min(x[0] for x in pieces), max(x[1] for x in pieces)
