"""The targets' scaling by the same-run yardstick."""

import pytest

from pipeline.bench._timing import QUIET_CANNY_MS, scaled_target


def test_a_rate_target_scales_down_and_a_time_target_up_on_a_slower_machine():
    slower = 4 * QUIET_CANNY_MS  # a machine on which the Canny pair takes four times as long
    assert scaled_target(10.0, slower, rate=True) == pytest.approx(2.5)  # 10 pairs/s -> 2.5 pairs/s
    assert scaled_target(10.0, slower, rate=False) == pytest.approx(40.0)  # 10 ms -> 40 ms
    assert scaled_target(2000.0, QUIET_CANNY_MS, rate=True) == 2000.0  # the quiet machine: the target as stated
