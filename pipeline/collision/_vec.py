"""Three-vectors as tuples of floats for the compiled kernels.

Numba keeps tuples in registers, so the collision kernels allocate nothing
per query.  Every function here is pure and takes and returns 3-tuples.
"""

from __future__ import annotations

import math

from numba import njit

__all__ = ["add", "sub", "scale", "dot", "cross", "norm", "unit", "reject", "perp_basis", "clamp_disk", "axpy"]


@njit(cache=True)
def add(a, b):
    return (a[0] + b[0], a[1] + b[1], a[2] + b[2])


@njit(cache=True)
def sub(a, b):
    return (a[0] - b[0], a[1] - b[1], a[2] - b[2])


@njit(cache=True)
def scale(a, s):
    return (a[0] * s, a[1] * s, a[2] * s)


@njit(cache=True)
def axpy(s, x, y):
    """``s * x + y``."""
    return (s * x[0] + y[0], s * x[1] + y[1], s * x[2] + y[2])


@njit(cache=True)
def dot(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


@njit(cache=True)
def cross(a, b):
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


@njit(cache=True)
def norm(a):
    n = math.sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2])
    if n < 1e-100:
        # squares of tiny components underflow: rescale by the largest one first
        m = max(abs(a[0]), abs(a[1]), abs(a[2]))
        if m == 0.0:
            return 0.0
        x, y, z = a[0] / m, a[1] / m, a[2] / m
        return m * math.sqrt(x * x + y * y + z * z)
    return n


@njit(cache=True)
def unit(a):
    """``a / |a|``, or the zero vector when ``a`` is zero."""
    n = norm(a)
    if n == 0.0:
        return (0.0, 0.0, 0.0)
    return (a[0] / n, a[1] / n, a[2] / n)


@njit(cache=True)
def reject(v, d):
    """Component of ``v`` perpendicular to the unit vector ``d``: ``v - (v.d) d``."""
    s = v[0] * d[0] + v[1] * d[1] + v[2] * d[2]
    return (v[0] - s * d[0], v[1] - s * d[1], v[2] - s * d[2])


@njit(cache=True)
def perp_basis(d):
    """Two unit vectors ``e1, e2`` with ``(e1, e2, d)`` right-handed orthonormal."""
    if abs(d[0]) < 0.57:
        h = (1.0, 0.0, 0.0)
    elif abs(d[1]) < 0.57:
        h = (0.0, 1.0, 0.0)
    else:
        h = (0.0, 0.0, 1.0)
    e1 = unit(reject(h, d))
    e2 = cross(d, e1)
    return e1, e2


@njit(cache=True)
def clamp_disk(v, r):
    """``v`` shortened to length ``r`` if it is longer."""
    n = math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
    if n <= r:
        return v
    return (v[0] * (r / n), v[1] * (r / n), v[2] * (r / n))
