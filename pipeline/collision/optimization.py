r"""The paper's optimisation comparison, eqs. (39)-(41), with scipy's SLSQP.

The closest point of b to a's axis that lies in b and not above a's disk:

.. math::

    \min_x f(x) = \|(x - x_0^a) \times d^a\|_2 - \frac{D^a}{2}
    \quad \text{s.t.} \quad
    \|(x - x_0^b) \times d^b\|_2 \le \frac{D^b}{2},\;
    0 \le (x - x_0^b) \cdot d^b \le \lambda^b,\;
    0 \le (x - x_0^a) \cdot d^a \le \lambda^a .

:math:`f_{min} > 0` means no contact, otherwise contact at
:math:`x_c = x^* - x_0^a` (eq. (41)).  The norms are squared inside the
solver (the same minimiser; smooth where the norms are not), and the start
is :math:`C_0^b`, as in the paper.  The problem is convex, so SLSQP's answer
is the global one to its tolerance: a cross-check of contact decisions and a
benchmark peer, not a distance.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import minimize

from microservo._validation import check_positive
from pipeline.collision._api import Cylinder

__all__ = ["OptimizationResult", "detect_optimization", "LAMBDA_UM"]

#: Default lengths λ^a, λ^b (µm) of the parts inside the region of interest:
#: 20 mm, longer than any view of the two microscopes at 1x (8.4 mm).
LAMBDA_UM = 20_000.0


@dataclass(frozen=True)
class OptimizationResult:
    """Result of eqs. (39)-(41).

    Attributes
    ----------
    contact : bool
        ``f_min_um <= 0``.
    f_min_um : float
        Distance of x* from a's axis minus a's radius (µm); ``inf`` when no
        point of b lies in the slab below a's disk (the problem is infeasible).
    x_star_um : ndarray, shape (3,)
        The minimiser (world µm).
    contact_point_um : ndarray, shape (3,), or None
        ``x* - x0^a`` when in contact, eq. (41).
    iterations : int
        SLSQP iterations, over every start tried.
    success : bool
        Whether SLSQP reported convergence.
    """

    contact: bool
    f_min_um: float
    x_star_um: np.ndarray
    contact_point_um: np.ndarray | None
    iterations: int
    success: bool


def detect_optimization(
    a: Cylinder, b: Cylinder, *, lambda_a_um: float = LAMBDA_UM, lambda_b_um: float = LAMBDA_UM
) -> OptimizationResult:
    """Solve the paper's constrained problem (39)-(40) for cylinders ``a`` and ``b``.

    Parameters
    ----------
    a, b : Cylinder
    lambda_a_um, lambda_b_um : float, optional
        λ^a, λ^b: lengths of the parts in the region of interest (µm), > 0.

    Returns
    -------
    OptimizationResult
    """
    for name, c in (("a", a), ("b", b)):
        if not isinstance(c, Cylinder):
            raise ValueError(f"{name}: expected a Cylinder, got {type(c).__name__}")
    lam_a = check_positive(lambda_a_um, "lambda_a_um")
    lam_b = check_positive(lambda_b_um, "lambda_b_um")
    xa, da, ra = a.end_center_um, a.axis, 0.5 * a.diameter_um
    xb, db, rb = b.end_center_um, b.axis, 0.5 * b.diameter_um
    scale = max(ra, rb)  # solve in units of the larger radius: well-scaled for SLSQP
    pa, pb = np.eye(3) - np.outer(da, da), np.eye(3) - np.outer(db, db)

    def radial2(x, x0, proj):
        v = proj @ (x * scale - x0)
        return v @ v / scale**2, 2.0 * (proj @ v) / scale

    constraints = [
        {"type": "ineq", "fun": lambda x: rb**2 / scale**2 - radial2(x, xb, pb)[0], "jac": lambda x: -radial2(x, xb, pb)[1]},
        {"type": "ineq", "fun": lambda x: (x * scale - xb) @ db / scale, "jac": lambda x: db},
        {"type": "ineq", "fun": lambda x: lam_b / scale - (x * scale - xb) @ db / scale, "jac": lambda x: -db},
        {"type": "ineq", "fun": lambda x: (x * scale - xa) @ da / scale, "jac": lambda x: da},
        {"type": "ineq", "fun": lambda x: lam_a / scale - (x * scale - xa) @ da / scale, "jac": lambda x: -da},
    ]
    # the paper starts at C0^b; where SLSQP fails from there (an infeasible start far
    # inside a's half-space), it is run again from two more points of b's axis
    t_foot = _axis_foot(xa, da, xb, db)
    starts = [xb, xb + np.clip(t_foot, 0.0, lam_b) * db, xb + 0.5 * lam_b * db]
    iterations = 0
    for x0 in starts:
        res = minimize(
            lambda x: radial2(x, xa, pa),
            x0 / scale,
            jac=True,
            method="SLSQP",
            constraints=constraints,
            options={"maxiter": 200, "ftol": 1e-12},
        )
        iterations += int(res.nit)
        if res.success:
            break
    x_star = res.x * scale
    feasible = min(c["fun"](res.x) for c in constraints) >= -1e-9
    # no point of b is inside the slab below a's disk (b wholly above it): no contact
    f_min = float(np.linalg.norm(pa @ (x_star - xa)) - ra) if feasible else float("inf")
    contact = f_min <= 0.0
    return OptimizationResult(
        contact=contact,
        f_min_um=f_min,
        x_star_um=x_star,
        contact_point_um=(x_star - xa) if contact else None,
        iterations=iterations,
        success=bool(res.success),
    )


def _axis_foot(xa, da, xb, db) -> float:
    """Parameter t of the point ``xb + t db`` nearest a's axis line (0 when parallel)."""
    w = xb - xa
    b = da @ db
    denom = 1.0 - b * b
    if denom < 1e-12:
        return 0.0
    return float((b * (w @ da) - (w @ db)) / denom)
