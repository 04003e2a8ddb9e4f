"""The targets' scaling by the same-run yardstick."""

import pytest

from pipeline.bench._timing import QUIET_CANNY_MS, scaled_target


def test_a_rate_target_scales_down_and_a_time_target_up_on_a_slower_machine():
    slower = 4 * QUIET_CANNY_MS  # a machine on which the Canny pair takes four times as long
    assert scaled_target(10.0, slower, rate=True) == pytest.approx(2.5)  # 10 pairs/s -> 2.5 pairs/s
    assert scaled_target(10.0, slower, rate=False) == pytest.approx(40.0)  # 10 ms -> 40 ms
    assert scaled_target(2000.0, QUIET_CANNY_MS, rate=True) == 2000.0  # the quiet machine: the target as stated


def test_interleaved_medians_times_the_rows_in_turn_and_takes_each_rows_median(monkeypatch):
    from pipeline.bench import _timing

    clock, calls = [0.0], []
    durations = {"a": iter([9.0, 1.0, 3.0, 2.0]), "b": iter([9.0, 10.0, 30.0, 20.0])}  # the warm-up call, then three rounds

    def row(name):
        def call():
            calls.append(name)
            clock[0] += next(durations[name])

        return call

    monkeypatch.setattr(_timing.time, "perf_counter", lambda: clock[0])  # a clock that moves only by the rows' own durations
    assert _timing.interleaved_medians([row("a"), row("b")], repeat=3) == [2.0, 20.0]  # medians of (1, 3, 2) and (10, 30, 20)
    assert calls == ["a", "b", "a", "b", "a", "b", "a", "b"]  # warm-ups, then one call of each per round
