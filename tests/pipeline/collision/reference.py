"""Independent references for the detector: python-fcl, closed-form point distances, brute force.

Nothing here calls microservo's kernels: the distance reference is primal
(closest points searched on a's surface with scipy), the penetration
reference samples directions and rim points densely, and contact decisions
come from python-fcl's collide on long finite cylinders.
"""

from __future__ import annotations

import fcl
import numpy as np
from scipy.optimize import minimize

from pipeline.bench.collision import FCL_LENGTH_UM, fcl_pose, pair, random_pairs  # noqa: F401  (re-exported for the tests)
from pipeline.collision import Cylinder


def fcl_collide(a: Cylinder, b: Cylinder) -> bool:
    """python-fcl's verdict on cylinders FCL_LENGTH_UM long standing in for semi-infinite ones."""
    objs = []
    for c in (a, b):
        rot, t = fcl_pose(c.end_center_um, c.axis)
        objs.append(fcl.CollisionObject(fcl.Cylinder(c.diameter_um / 2, FCL_LENGTH_UM), fcl.Transform(rot, t)))
    return bool(fcl.collide(objs[0], objs[1], fcl.CollisionRequest(), fcl.CollisionResult()))


def basis(d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    h = np.eye(3)[int(np.argmin(np.abs(d)))]
    e1 = h - (h @ d) * d
    e1 /= np.linalg.norm(e1)
    return e1, np.cross(d, e1)


def closest_point(x: np.ndarray, c: Cylinder) -> np.ndarray:
    """Closest point of the solid semi-infinite cylinder ``c`` to each row of ``x`` (N, 3)."""
    x = np.atleast_2d(x)
    r = c.diameter_um / 2
    v = x - c.end_center_um
    s = v @ c.axis
    radial = v - s[:, None] * c.axis
    rho = np.linalg.norm(radial, axis=1)
    unit = np.divide(radial, rho[:, None], out=np.zeros_like(radial), where=rho[:, None] > 0)
    rho_c = np.minimum(rho, r)
    s_c = np.maximum(s, 0.0)
    return c.end_center_um + s_c[:, None] * c.axis + rho_c[:, None] * unit


def point_distance(x: np.ndarray, c: Cylinder) -> np.ndarray:
    """Euclidean distance from each row of ``x`` to the solid cylinder ``c`` (0 inside)."""
    x = np.atleast_2d(x)
    return np.linalg.norm(x - closest_point(x, c), axis=1)


def _surface(c: Cylinder, length_um: float):
    """Parametrisations of c's end face (r, phi) and lateral surface (s, phi)."""
    e1, e2 = basis(c.axis)
    r = c.diameter_um / 2

    def face(u):
        return c.end_center_um + u[..., :1] * (np.cos(u[..., 1:]) * e1 + np.sin(u[..., 1:]) * e2)

    def lateral(u):
        return c.end_center_um + u[..., :1] * c.axis + r * (np.cos(u[..., 1:]) * e1 + np.sin(u[..., 1:]) * e2)

    face_grid = np.stack(np.meshgrid(np.linspace(0, r, 41), np.linspace(0, 2 * np.pi, 181)), -1).reshape(-1, 2)
    lat_grid = np.stack(np.meshgrid(np.linspace(0, length_um, 401), np.linspace(0, 2 * np.pi, 181)), -1).reshape(-1, 2)
    return [(face, face_grid, [(0, r), (None, None)]), (lateral, lat_grid, [(0, None), (None, None)])]


def primal_distance(a: Cylinder, b: Cylinder, *, starts: int = 4) -> tuple[float, np.ndarray, np.ndarray]:
    """Distance of apart cylinders by brute force over a's surface, polished with scipy.

    Returns the distance and the closest points on a and b.  The search runs
    over a dense grid of a's end face and lateral surface (up to a length
    that covers the scene four times), then polishes the best grid points
    with L-BFGS-B on the closed-form squared point distance to b; the same is
    done from b's surface towards a, and the smaller answer wins.
    """
    best = (np.inf, None, None)
    for body, other in ((a, b), (b, a)):
        length = 4.0 * (np.linalg.norm(b.end_center_um - a.end_center_um) + a.diameter_um + b.diameter_um)
        for param, grid, bounds in _surface(body, length):
            d = point_distance(param(grid), other)
            for k in np.argsort(d)[:starts]:

                def f(u, param=param, other=other):
                    x = param(u)
                    q = closest_point(x, other)[0]
                    return float(np.sum((x - q) ** 2))

                res = minimize(f, grid[k], method="L-BFGS-B", bounds=bounds, options={"ftol": 1e-15, "gtol": 1e-12, "maxiter": 500})
                x = param(res.x)
                dist = float(point_distance(x, other)[0])
                if dist < best[0]:
                    q = closest_point(x, other)[0]
                    best = (dist, x, q) if body is a else (dist, q, x)
    return best


def sampled_penetration(a: Cylinder, b: Cylinder, *, directions: int = 40_000, rim: int = 3600, seed: int = 0) -> float:
    """Penetration depth of overlapping cylinders from densely sampled supports.

    The depth is ``min_w h_a(w) + h_b(-w)`` over unit directions ``w`` for which
    both supports are finite (``w . d_a <= 0 <= w . d_b``); there each support
    is attained on the body's rim circle, which is sampled with ``rim``
    points.  Directions are uniform on the sphere (seeded), then refined once
    around the best ones.  Sampling makes the answer an estimate within
    about ``(r_a + r_b) * (pi / rim)^2 / 2`` plus the direction resolution.
    """
    rng = np.random.default_rng(seed)

    def rim_points(c):
        e1, e2 = basis(c.axis)
        t = np.linspace(0, 2 * np.pi, rim, endpoint=False)
        return c.end_center_um + c.diameter_um / 2 * (np.cos(t)[:, None] * e1 + np.sin(t)[:, None] * e2)

    pa, pb = rim_points(a), rim_points(b)

    def overlap(w):
        ok = (w @ a.axis <= 0) & (w @ b.axis >= 0)
        o = np.full(len(w), np.inf)
        wk = w[ok]
        o[ok] = (wk @ pa.T).max(axis=1) - (wk @ pb.T).min(axis=1)
        return o

    w = rng.normal(size=(directions, 3))
    w /= np.linalg.norm(w, axis=1)[:, None]
    o = overlap(w)
    best = float(o.min())
    for spread in (0.05, 0.005, 0.0005):
        top = w[np.argsort(o)[:20]]
        w = (top[:, None, :] + spread * rng.normal(size=(20, 500, 3))).reshape(-1, 3)
        w /= np.linalg.norm(w, axis=1)[:, None]
        o = overlap(w)
        best = min(best, float(o.min()))
    return best


def fcl_distance(a: Cylinder, b: Cylinder) -> tuple[float, np.ndarray, np.ndarray]:
    """python-fcl's distance and nearest points (world µm) of a and b as FCL_LENGTH_UM-long cylinders."""
    objs = []
    for c in (a, b):
        rot, t = fcl_pose(c.end_center_um, c.axis)
        objs.append(fcl.CollisionObject(fcl.Cylinder(c.diameter_um / 2, FCL_LENGTH_UM), fcl.Transform(rot, t)))
    result = fcl.DistanceResult()
    d = fcl.distance(objs[0], objs[1], fcl.DistanceRequest(enable_nearest_points=True), result)
    return float(d), np.array(result.nearest_points[0]), np.array(result.nearest_points[1])


def touching_pairs(n: int, seed: int, *, min_gap_um: float = 60.0) -> list[tuple[Cylinder, Cylinder, np.ndarray, np.ndarray]]:
    """Pairs brought into exact touch along python-fcl's separating direction (issue 11's construction).

    Axes uniform on the sphere, b's end centre uniform in +-7 mm, diameters
    uniform in 300-5000 µm, a at the origin; pairs that python-fcl puts more
    than ``min_gap_um`` apart are kept and b is moved by its nearest point's
    offset to a's, so that the two nearest points coincide.  Returns
    ``(a, b_touching, touch_point_um, unit_direction_a_to_b)`` per pair.
    """
    rng = np.random.default_rng(seed)
    out = []
    while len(out) < n:
        da, db = rng.normal(size=(2, 3))
        a = Cylinder((0.0, 0.0, 0.0), da, rng.uniform(300.0, 5000.0))
        b = Cylinder(rng.uniform(-7000.0, 7000.0, 3), db, rng.uniform(300.0, 5000.0))
        d, pa, pb = fcl_distance(a, b)
        if d > min_gap_um:
            shift = pa - pb
            out.append((a, Cylinder(b.end_center_um + shift, b.axis, b.diameter_um), pa, -shift / np.linalg.norm(shift)))
    return out


def _lune_frame(da, db):
    """Per pair: n (normal to both axes), m1 = d_b, m2 (with d_a = cos g m1 + sin g m2) and g, the axes' angle."""
    n = np.cross(da, db)
    nn = np.linalg.norm(n, axis=1)
    # parallel axes: any normal of d_a
    fallback = np.cross(da, np.where(np.abs(da[:, :1]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]]))
    n = np.where(nn[:, None] > 1e-12, n, fallback)
    n /= np.linalg.norm(n, axis=1)[:, None]
    m1 = db
    m2 = np.cross(m1, n)
    g = np.arctan2(np.einsum("ij,ij->i", da, m2), np.einsum("ij,ij->i", da, m1))
    return n, m1, m2, g


def lune_depth(ca, da, ra, cb, db, rb, *, chunk: int = 500, **options):
    """Reference signed overlap ``min o(w)`` of semi-infinite cylinders, dense search plus local polish.

    Vectorised over N pairs (arrays (N, 3) and (N,)).  ``o(w) = h_a(w) +
    h_b(-w)`` with the textbook supports of a semi-infinite cylinder,
    ``h(w) = w.c + r |w - (w.d) d|`` where ``w.d <= 0`` (``+inf`` elsewhere), so
    ``o`` is finite on the lune ``w.d_a <= 0 <= w.d_b``; its minimum over unit
    ``w`` is the penetration depth when the bodies overlap and minus their
    distance when apart (support-function duality).  The lune is mapped
    exactly onto a box: ``w = cos phi n + sin phi (cos th d_b + sin th m)``,
    ``phi in [0, pi]``, ``th = -pi/2 + s g``, ``s in [0, 1]`` (``g`` the
    angle between the axes).  A ``grid`` over (phi, s) gives the ``starts``
    lowest local minima of the grid, the lowest point of each lune edge and
    the end faces' normals (kinks of ``o``);
    each is polished in the box by rounds that try a compass pattern (8
    directions turned at random, the step growing after a move and halving
    when none improves) and Newton steps on a finite-difference gradient and
    Hessian (full, and along each coordinate alone, for minima on an edge),
    clipped to the box, keeping the lowest point; after a quarter of the
    rounds only the three lowest starts go on.  Exactly parallel axes
    (g = 0) are not covered.  ``options``: ``grid`` (default (49, 25)),
    ``starts`` (8), ``iterations`` (150), ``seed`` (0); pairs go ``chunk`` at a
    time.

    Returns ``(o_min (N,), w (N, 3))``.
    """
    ca, da, cb, db = (np.atleast_2d(np.asarray(x, float)) for x in (ca, da, cb, db))
    ra, rb = np.atleast_1d(np.asarray(ra, float)), np.atleast_1d(np.asarray(rb, float))
    parts = [_lune_depth(*(x[i : i + chunk] for x in (ca, da, ra, cb, db, rb)), **options) for i in range(0, len(ra), chunk)]
    return np.concatenate([o for o, _ in parts]), np.concatenate([w for _, w in parts])


def _lune_depth(ca, da, ra, cb, db, rb, *, grid=(49, 25), starts=8, iterations=150, seed=0):
    """:func:`lune_depth` on one chunk of pairs."""
    n, m1, m2, g = _lune_frame(da, db)
    delta = cb - ca
    npairs = len(g)

    def direction(phi, s):
        th = -0.5 * np.pi + s * g[:, None]
        u = np.cos(th)[..., None] * m1[:, None] + np.sin(th)[..., None] * m2[:, None]
        return np.cos(phi)[..., None] * n[:, None] + np.sin(phi)[..., None] * u

    def overlap(phi, s):
        w = direction(phi, s)
        wa = np.einsum("nkj,nj->nk", w, da)
        wb = np.einsum("nkj,nj->nk", w, db)
        pa = np.linalg.norm(w - wa[..., None] * da[:, None], axis=-1)
        pb = np.linalg.norm(w - wb[..., None] * db[:, None], axis=-1)
        return -np.einsum("nkj,nj->nk", w, delta) + ra[:, None] * pa + rb[:, None] * pb

    n_phi, n_s = grid
    phi_g, s_g = np.meshgrid(np.linspace(0.0, np.pi, n_phi), np.linspace(0.0, 1.0, n_s), indexing="ij")
    o_grid = overlap(np.broadcast_to(phi_g.ravel(), (npairs, phi_g.size)), np.broadcast_to(s_g.ravel(), (npairs, s_g.size)))
    o_grid = o_grid.reshape(npairs, n_phi, n_s)
    padded = np.pad(o_grid, ((0, 0), (1, 1), (1, 1)), constant_values=np.inf)
    local = np.ones_like(o_grid, bool)
    for di in (-1, 0, 1):
        for dj in (-1, 0, 1):
            if di or dj:
                local &= o_grid <= padded[:, 1 + di : 1 + di + n_phi, 1 + dj : 1 + dj + n_s]
    ranked = np.where(local, o_grid, np.inf).reshape(npairs, -1)
    pick = np.argsort(ranked, axis=1)[:, :starts]
    # too few local minima: repeat the best
    pick = np.where(np.take_along_axis(ranked, pick, 1) < np.inf, pick, pick[:, :1])
    # and the lowest grid point of each edge (s = 0: w.d_b = 0; s = 1: w.d_a = 0)
    edges = [np.argmin(o_grid[:, :, j], axis=1) * n_s + j for j in (0, n_s - 1)]
    pick = np.column_stack([pick, *edges])
    # and the end faces' normals w = d_b, w = -d_a (kinks of o, in the lune when g >= pi/2)
    gc = np.maximum(g, 1e-12)[:, None]
    phi = np.column_stack([phi_g.ravel()[pick], np.full((npairs, 2), 0.5 * np.pi)])
    s = np.column_stack([s_g.ravel()[pick], np.clip(np.column_stack([0.5 * np.pi / gc, 1.0 - 0.5 * np.pi / gc]), 0.0, 1.0)])
    o = overlap(phi, s)
    step_phi = np.full(phi.shape, np.pi / (n_phi - 1))
    step_s = np.full(phi.shape, 1.0 / (n_s - 1))
    # finite-difference steps: 1e-5 rad in both coordinates
    h_phi = 1e-5
    h_s = (1e-5 / np.maximum(g, 1e-12))[:, None]
    rng = np.random.default_rng(seed)
    k = np.arange(8)
    for it in range(iterations):
        if it == iterations // 4:
            # a quarter of the way: polish on only the three lowest starts of each pair
            keep = np.argsort(o, axis=1)[:, :3]
            o, phi, s, step_phi, step_s = (np.take_along_axis(x, keep, 1) for x in (o, phi, s, step_phi, step_s))
        cands = []
        turn = rng.uniform(0.0, 2.0 * np.pi)
        for j in range(8):
            cands.append((phi + step_phi * np.cos(turn + k[j] * np.pi / 4), s + step_s * np.sin(turn + k[j] * np.pi / 4)))
        f = {(i, j): overlap(phi + i * h_phi, s + j * h_s) for i in (-1, 0, 1) for j in (-1, 0, 1)}
        gp = (f[1, 0] - f[-1, 0]) / (2 * h_phi)
        gs = (f[0, 1] - f[0, -1]) / (2 * h_s)
        hpp = (f[1, 0] - 2 * f[0, 0] + f[-1, 0]) / h_phi**2
        hss = (f[0, 1] - 2 * f[0, 0] + f[0, -1]) / h_s**2
        hps = (f[1, 1] - f[1, -1] - f[-1, 1] + f[-1, -1]) / (4 * h_phi * h_s)
        det = hpp * hss - hps * hps
        with np.errstate(divide="ignore", invalid="ignore"):
            full = det > 0
            dp = np.where(full, -(hss * gp - hps * gs) / det, 0.0)
            ds = np.where(full, -(hpp * gs - hps * gp) / det, 0.0)
            cands.append((phi + dp, s + ds))
            cands.append((phi - np.where(hpp > 0, gp / hpp, 0.0), s))
            cands.append((phi, s - np.where(hss > 0, gs / hss, 0.0)))
        best_o, best_phi, best_s = o, phi, s
        for cp, cs in cands:
            tp = np.clip(np.nan_to_num(cp, nan=0.0), 0.0, np.pi)
            ts = np.clip(np.nan_to_num(cs, nan=0.0), 0.0, 1.0)
            to = overlap(tp, ts)
            better = to < best_o
            best_o = np.where(better, to, best_o)
            best_phi = np.where(better, tp, best_phi)
            best_s = np.where(better, ts, best_s)
        grow = np.where(best_o < o, 1.5, 0.5)
        step_phi = step_phi * grow
        step_s = step_s * grow
        o, phi, s = best_o, best_phi, best_s
    j = np.argmin(o, axis=1)
    rows = np.arange(npairs)
    w = direction(phi, s)[rows, j]
    return o[rows, j], w
