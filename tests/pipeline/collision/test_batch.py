"""detect_batch and detect_many agree with detect."""

import copy
import dataclasses
import pickle

import numpy as np
import pytest

from pipeline.collision import Cylinder, detect, detect_batch, detect_many

from .reference import pair, random_pairs, touching_pairs


def test_batch_equals_scalar_pair_by_pair():
    cfg = random_pairs(500, seed=21)
    res = detect_batch(**cfg)
    for k in range(500):
        a, b = pair(cfg, k)
        r = detect(a, b)
        # the same kernel; the axes are normalised row-wise in one and one by one in the
        # other, which may differ in the last bit: equal to 1e-12 relative
        assert res.case[k] == r.case and res.contact[k] == r.contact
        assert res.clearance_um[k] == pytest.approx(r.clearance_um, rel=1e-12, abs=1e-9)
        if r.contact:
            np.testing.assert_allclose(res.contact_point_um[k], r.contact_point_um, rtol=1e-9, atol=1e-6)
        else:
            assert np.all(np.isnan(res.contact_point_um[k]))
        assert res[k].params == pytest.approx(r.params, rel=1e-9, abs=1e-6)
        for name in ("normal", "witness_a_um", "witness_b_um"):
            np.testing.assert_allclose(getattr(res, name)[k], getattr(r, name), rtol=1e-9, atol=1e-6, err_msg=name)
        assert (r.feature_a, r.feature_b) == (res[k].feature_a, res[k].feature_b)


def test_detect_report_survives_copy_pickle_and_replace():
    # detect's report cuts its arrays from the kernel's output when first read: a copy, a
    # pickle or a replace made before any read holds the same fields as the original
    cfg = random_pairs(40, seed=22)
    for k in range(40):
        a, b = pair(cfg, k)
        r = detect(a, b)
        copies = [copy.copy(r), pickle.loads(pickle.dumps(r)), dataclasses.replace(r)]
        for c in copies:
            assert c.to_dict() == r.to_dict()
        assert (r.contact_point_um is None) == (not r.contact)
    with pytest.raises(AttributeError, match="no attribute 'clearance'"):
        r.clearance  # noqa: B018 (the access is the test)


def test_scalars_and_single_rows_broadcast():
    n = 6
    b_centers = np.column_stack([np.zeros(n), np.zeros(n), np.linspace(100, 600, n)])
    res = detect_batch((0, 0, 0), (0, 0, -1), 4000, b_centers, (0, 0, 1), 5000)
    # coaxial antiparallel disks: the clearance is the axial gap
    np.testing.assert_allclose(res.clearance_um, b_centers[:, 2], rtol=1e-12)
    assert res.contact_point_um.shape == (n, 3) and len(res) == n


def test_detect_many_covers_every_pair_on_the_first_cylinders_plane():
    rng = np.random.default_rng(4)
    cyl = [Cylinder(rng.uniform(-5000, 5000, 3), rng.normal(size=3), rng.uniform(500, 3000)) for _ in range(5)]
    many = detect_many(cyl)
    assert sorted(many) == [(i, j) for i in range(5) for j in range(i + 1, 5)]
    for (i, j), r in many.items():
        single = detect(cyl[i], cyl[j])
        assert r.case == single.case and r.clearance_um == single.clearance_um
    assert detect_many(cyl[:1]) == {}


def test_need_contact_gives_the_full_reports_contact_and_nothing_else():
    cfg = random_pairs(20_000, seed=23)
    full = detect_batch(**cfg)
    quick = detect_batch(**cfg, need="contact")
    np.testing.assert_array_equal(quick.contact, full.contact)
    assert 0.1 < quick.contact.mean() < 0.5  # both outcomes are exercised
    assert np.all(np.isnan(quick.clearance_um)) and np.all(np.isnan(quick.normal)) and np.all(quick.case == 0)


def test_need_contact_around_exact_touch():
    # issue 11's touching pairs: python-fcl's touch is good to ~0.03 µm, so 0.5 µm past it the
    # parts overlap and 0.5 µm short of it they are apart
    pairs = touching_pairs(300, seed=41)
    a_c, a_d, a_dia = (np.array([getattr(p[0], f) for p in pairs]) for f in ("end_center_um", "axis", "diameter_um"))
    b_c, b_d, b_dia = (np.array([getattr(p[1], f) for p in pairs]) for f in ("end_center_um", "axis", "diameter_um"))
    toward_a = np.array([p[3] for p in pairs])
    for shift, expected in ((0.5, True), (-0.5, False)):
        res = detect_batch(a_c, a_d, a_dia, b_c - shift * toward_a, b_d, b_dia, need="contact")
        assert np.all(res.contact == expected)


def test_need_is_checked():
    with pytest.raises(ValueError, match="need: expected 'report' or 'contact', got 'depth'"):
        detect_batch((0, 0, 0), (0, 0, -1), 1000, (0, 0, 10), (0, 0, 1), 1000, need="depth")
