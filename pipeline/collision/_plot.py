"""The projection plane of a pair, drawn as in the paper's Fig. 8."""

from __future__ import annotations

import numpy as np

from pipeline.collision._api import CollisionReport, Cylinder
from pipeline.collision._vec import perp_basis

__all__ = ["projected_contour", "plot_projection"]


def projected_contour(a: Cylinder, b: Cylinder, *, samples: int = 720, reach_um: float | None = None) -> np.ndarray:
    """Outline of b's part below a's end plane, projected along a's axis onto that plane.

    Parameters
    ----------
    a, b : Cylinder
    samples : int, optional
        Points per sampled circle.
    reach_um : float, optional
        How far an unbounded projection (b's body running into a's half-space)
        is drawn; default ten times the larger diameter.

    Returns
    -------
    ndarray, shape (M, 2)
        Convex outline in a's plane coordinates ``(u_a, v_a)`` (µm), counter-
        clockwise; empty when no part of b lies below a's end plane.  The
        plane axes are ``v_a = e_v`` (b's projected axis, eq. (2)) and
        ``u_a = e_v x d_a``, eq. (1).
    """
    from scipy.spatial import ConvexHull, QhullError

    u_a, v_a = plane_axes(a, b)
    da, db, rb = a.axis, b.axis, 0.5 * b.diameter_um
    e1, e2 = (np.array(e) for e in perp_basis(tuple(db.tolist())))
    beta = np.linspace(0.0, 2.0 * np.pi, samples, endpoint=False)
    radial = rb * (np.cos(beta)[:, None] * e1 + np.sin(beta)[:, None] * e2)
    rim = b.end_center_um + radial
    depth_rim = (rim - a.end_center_um) @ da
    pts = [rim[depth_rim >= 0.0]]
    cos_ab = da @ db
    reach = reach_um if reach_um is not None else 10.0 * max(a.diameter_um, b.diameter_um)
    if cos_ab < 0.0:
        t = -depth_rim / cos_ab  # where each generator line of b meets a's plane
        pts.append((rim + t[:, None] * db)[t >= 0.0])
    elif cos_ab > 0.0:
        entry = rim + np.maximum(-depth_rim / cos_ab, 0.0)[:, None] * db
        pts += [entry, entry + reach * db]
    else:
        pts.append((rim + reach * db)[depth_rim >= 0.0])
    pts = np.concatenate(pts)
    if len(pts) < 3:
        return np.empty((0, 2))
    rel = pts - a.end_center_um
    uv = np.column_stack([rel @ u_a, rel @ v_a])
    try:
        hull = ConvexHull(uv)
    except QhullError:
        return np.empty((0, 2))
    return uv[hull.vertices]


def plane_axes(a: Cylinder, b: Cylinder) -> tuple[np.ndarray, np.ndarray]:
    """The projection plane's axes ``u_a = e_v x d_a`` and ``v_a = e_v``, eq. (1)."""
    ev = b.axis - (b.axis @ a.axis) * a.axis
    if np.linalg.norm(ev) < 1e-12:
        ev = np.array(perp_basis(tuple(a.axis.tolist()))[0])
    ev = ev / np.linalg.norm(ev)
    return np.cross(ev, a.axis), ev


def plot_projection(a: Cylinder, b: Cylinder, report: CollisionReport, path) -> None:
    """Write a PNG of a's circle, b's projected contour and the contact point (Fig. 8).

    The title carries the case, the contact decision, the clearance and the
    paper's Δ parameters reached.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    u_a, v_a = plane_axes(a, b)
    fig, ax = plt.subplots(figsize=(6.4, 6.4), dpi=110)
    ra = 0.5 * a.diameter_um
    ang = np.linspace(0.0, 2.0 * np.pi, 361)
    ax.fill(ra * np.cos(ang), ra * np.sin(ang), color="tab:red", alpha=0.25, label="a (end disk)")
    ax.plot(ra * np.cos(ang), ra * np.sin(ang), color="tab:red")
    contour = projected_contour(a, b)
    if len(contour):
        closed = np.vstack([contour, contour[:1]])
        ax.fill(closed[:, 0], closed[:, 1], color="tab:blue", alpha=0.25, label="b below a's plane")
        ax.plot(closed[:, 0], closed[:, 1], color="tab:blue")
    c0 = b.end_center_um - a.end_center_um
    ax.plot([c0 @ u_a], [c0 @ v_a], "o", color="tab:blue", label="$^pC_0^b$")
    if report.contact_point_um is not None:
        xc = report.contact_point_um
        ax.plot([xc @ u_a], [xc @ v_a], "*", color="black", markersize=14, label="contact point")
    else:
        for w, style in ((report.witness_a_um, "x"), (report.witness_b_um, "+")):
            rel = w - a.end_center_um
            ax.plot([rel @ u_a], [rel @ v_a], style, color="black", markersize=10)
    deltas = ", ".join(f"Δ{k[5:]}={v:.4g}" for k, v in report.params.items())
    state = "contact" if report.contact else "apart"
    ax.set_title(f"case {report.case}: {state}, clearance {report.clearance_um:.4g} µm\n{deltas}", fontsize=9)
    ax.set_xlabel("$u_a$ (µm)")
    ax.set_ylabel("$v_a$ (µm)")
    ax.set_aspect("equal")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
