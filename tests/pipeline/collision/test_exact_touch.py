"""The signed distance through exact touch and at set depths, against independent references (issue 11 §1).

Pairs are built as the issue describes: python-fcl's distance of long
cylinders, then b moved along python-fcl's separating direction by that
distance, so that the parts touch; from there b goes further along the same
direction by a set depth.  The penetration depth is checked against
``lune_depth`` (a dense search over separating directions with a local
polish, tests/pipeline/collision/reference.py) and against the translation
that the construction knows to separate the parts.
"""

import numpy as np
import pytest

from pipeline.collision import Cylinder, detect, detect_batch

from .reference import fcl_collide, fcl_distance, lune_depth, touching_pairs

DEPTHS_UM = (0.0, 1e-6, 1e-3, 0.5, 5.0, 50.0, 500.0)


def arrays(pairs, depth_um):
    """(a centres, a axes, a radii, b centres, b axes, b radii) with b moved ``depth_um`` past touch."""
    a = [p[0] for p in pairs]
    b = [p[1] for p in pairs]
    toward_a = np.array([p[3] for p in pairs])
    return (
        np.array([c.end_center_um for c in a]),
        np.array([c.axis for c in a]),
        np.array([c.diameter_um / 2 for c in a]),
        np.array([c.end_center_um for c in b]) - depth_um * toward_a,
        np.array([c.axis for c in b]),
        np.array([c.diameter_um / 2 for c in b]),
    )


def overlap_along(w, ca, da, ra, cb, db, rb):
    """h_a(w) + h_b(-w) along rows w: the length of the translation of b along w that separates the parts.

    python-fcl's directions may leave the lune ``w.d_a <= 0 <= w.d_b`` by ~1e-10 (a support
    there is infinite), so they are first moved onto it.
    """
    w = w - np.maximum(np.einsum("ij,ij->i", w, da), 0.0)[:, None] * da
    w = w - np.minimum(np.einsum("ij,ij->i", w, db), 0.0)[:, None] * db
    w /= np.linalg.norm(w, axis=1)[:, None]
    wa = np.einsum("ij,ij->i", w, da)
    wb = np.einsum("ij,ij->i", w, db)
    assert np.all(wa <= 1e-12) and np.all(wb >= -1e-12)
    pa = np.linalg.norm(w - wa[:, None] * da, axis=1)
    pb = np.linalg.norm(w - wb[:, None] * db, axis=1)
    return -np.einsum("ij,ij->i", w, cb - ca) + ra * pa + rb * pb


def check_against_reference(pairs, depths_um):
    """detect and detect_batch at each depth: equal, matching the reference, never deeper than the known translation."""
    for depth in depths_um:
        ca, da, ra, cb, db, rb = arrays(pairs, depth)
        o_ref, _ = lune_depth(ca, da, ra, cb, db, rb)
        batch = detect_batch(ca, da, 2 * ra, cb, db, 2 * rb)
        scalar = np.array([detect(Cylinder(ca[k], da[k], 2 * ra[k]), Cylinder(cb[k], db[k], 2 * rb[k])).clearance_um for k in range(len(ra))])
        # the same kernel on the same floats: equal to the last bits of the axes' normalisation
        np.testing.assert_allclose(batch.clearance_um, scalar, rtol=1e-12, atol=1e-9)
        # the issue's tolerance; the reference itself agrees with the detector to ~1e-11 µm
        err = scalar + o_ref
        bad = np.abs(err) > 1e-6 * np.abs(o_ref) + 1e-3
        assert not bad.any(), f"depth {depth}: {bad.sum()} pairs off the reference, worst {err[np.argmax(np.abs(err))]:.4g} µm"
        # moving b by h_a(w) + h_b(-w) along the construction's direction w separates the parts, so
        # no depth exceeds it (1e-7 µm: w is good to ~1e-12 rad, times a ~10 mm scene)
        known = overlap_along(np.array([p[3] for p in pairs]), ca, da, ra, cb, db, rb)
        assert np.all(-scalar <= known + 1e-7), f"depth {depth}: deeper than a known separating translation"


def check_touch(pairs):
    """At touch: |clearance| <= 0.01 µm and the witness on a within 0.1 µm of the touch point."""
    ca, da, ra, cb, db, rb = arrays(pairs, 0.0)
    o_ref, _ = lune_depth(ca, da, ra, cb, db, rb)
    # python-fcl's distance leaves some pairs overlapping by up to ~0.03 µm; judged only where
    # the reference confirms the touch to 1e-7 µm (the contact patch is then < 0.02 µm wide)
    exact = np.abs(o_ref) <= 1e-7
    assert exact.mean() > 0.5
    single = np.abs(np.einsum("ij,ij->i", da, db)) < 0.99  # parallel-ish axes touch along a line
    worst_gap, worst_point = 0.0, 0.0
    for k in np.flatnonzero(exact):
        a, b, touch_um, _ = pairs[k]
        r = detect(a, b)
        worst_gap = max(worst_gap, abs(r.clearance_um))
        if single[k]:
            worst_point = max(worst_point, float(np.linalg.norm(r.witness_a_um - touch_um)))
    assert worst_gap <= 0.01
    assert worst_point <= 0.1


@pytest.fixture(scope="module")
def few_pairs():
    return touching_pairs(60, seed=31)


def test_touch_is_exact_on_a_few_pairs(few_pairs):
    check_touch(few_pairs)


def test_depths_match_the_reference_on_a_few_pairs(few_pairs):
    check_against_reference(few_pairs, DEPTHS_UM)


@pytest.mark.slow
def test_touch_and_seven_depths_on_10500_pairs():
    pairs = touching_pairs(1500, seed=11)
    check_touch(pairs)
    check_against_reference(pairs, DEPTHS_UM)


def nearly_parallel_pairs(n, seed):
    """Touching pairs (issue 11's construction) with b's axis 0.1-5 degrees from a's."""
    rng = np.random.default_rng(seed)
    out = []
    while len(out) < n:
        da = rng.normal(size=3)
        da /= np.linalg.norm(da)
        v = rng.normal(size=3)
        v -= (v @ da) * da
        angle = np.radians(rng.uniform(0.1, 5.0))
        db = np.cos(angle) * da + np.sin(angle) * v / np.linalg.norm(v)
        a = Cylinder((0.0, 0.0, 0.0), da, rng.uniform(300.0, 5000.0))
        b = Cylinder(rng.uniform(-7000.0, 7000.0, 3), db, rng.uniform(300.0, 5000.0))
        d, pa, pb = fcl_distance(a, b)
        if d > 60.0:
            out.append((a, Cylinder(b.end_center_um + pa - pb, db, b.diameter_um), pa, (pb - pa) / np.linalg.norm(pb - pa)))
    return out


def test_nearly_parallel_axes_match_the_reference():
    check_against_reference(nearly_parallel_pairs(80, seed=5), (0.0, 5.0, 50.0))


def test_issue_11_two_degree_example_is_a_deep_overlap_far_along_the_axes():
    # the issue's pair (axes 2.0 degrees apart) is said to be 5 µm deep; as semi-infinite
    # cylinders it overlaps 1734.48 µm deep, where the bodies cross ~100 mm along the axes:
    # python-fcl's collide on 1 m cylinders and the independent lune search both say so
    a = Cylinder((0, 0, 0), (0.933708, -0.35782, 0.012436), 3854.87)
    b = Cylinder((1159.88, -4482.09, -3097.35), (0.944429, -0.327581, 0.027291), 2124.14)
    r = detect(a, b)
    o_ref, w_ref = lune_depth(a.end_center_um, a.axis, a.diameter_um / 2, b.end_center_um, b.axis, b.diameter_um / 2)
    assert -r.clearance_um == pytest.approx(o_ref[0], rel=1e-6, abs=1e-3)
    assert -r.clearance_um == pytest.approx(1734.4759, abs=1e-3)  # the reference's value, to its 4 decimals
    # along the normal: 1 nm short of the depth still overlaps, 1 nm past it separates
    for extra, overlapping in ((-1e-3, True), (1e-3, False)):
        moved = Cylinder(b.end_center_um + (-r.clearance_um + extra) * r.normal, b.axis, b.diameter_um)
        assert fcl_collide(a, moved) == overlapping
    # python-fcl's distance on the same 1 m cylinders reports them in contact too (-1)
    assert fcl_distance(a, b)[0] < 0
