"""Argument validation: finite vectors and unit vectors (microservo._validation)."""

import numpy as np
import pytest

from microservo._validation import check_unit_vector, check_vector


@pytest.mark.parametrize("bad, index", [([0.0, np.nan, 1.0], 1), ([np.inf, 0.0, 0.0], 0), ([1.0, np.inf, -np.inf], 1)])
def test_check_vector_refuses_each_non_finite_element_by_its_index(bad, index):
    with pytest.raises(ValueError, match=rf"^v: expected finite numbers, got \S+ at index \({index},\)$"):
        check_vector(np.array(bad), "v")


def test_check_vector_takes_finite_numbers_whose_sum_overflows():
    # the finite check looks at the sum first: a sum that overflows to inf must still pass on its finite elements
    big = np.array([1.7e308, 1.7e308, 1.0])
    assert sum(big.tolist()) == np.inf
    assert check_vector(big, "v") is big


def test_check_unit_vector_divides_by_numpys_norm_exactly():
    rng = np.random.default_rng(3)
    for v in rng.normal(size=(200, 3)) * 10.0 ** rng.integers(-5, 6, size=(200, 1)):
        assert np.array_equal(check_unit_vector(v, "v"), v / np.linalg.norm(v))  # bit for bit: the same dot and sqrt
