"""Pairing two cameras by stamp: dropped frames, clock jitter, repeated stamps."""

from pipeline.sources import pair_by_stamp

NAMES = {"i": "/left", "j": "/right"}
MS = 1_000_000


def statuses(slots):
    return [(s.status, s.members) for s in slots]


def test_jittered_stamps_pair_and_a_dropped_frame_stays_single():
    ti = [0, 50 * MS, 100 * MS, 150 * MS, 200 * MS]
    tj = [1 * MS, 52 * MS, 149 * MS, 199 * MS]  # camera j dropped the frame at 100 ms; its clock runs 1-2 ms late
    slots, interval = pair_by_stamp({"i": ti, "j": tj}, NAMES)
    assert interval == 0.05
    assert statuses(slots) == [("ok", {"i": 0, "j": 0}), ("ok", {"i": 1, "j": 1}), ("unpaired", {"i": 2}),
                               ("ok", {"i": 3, "j": 2}), ("ok", {"i": 4, "j": 3})]
    assert [s.t_ns for s in slots] == ti  # a pair takes camera i's stamp
    assert "/left message 2 (stamp 100000000) has no frame of camera j within 25 ms" == slots[2].detail


def test_frames_more_than_half_an_interval_apart_do_not_pair():
    slots, _ = pair_by_stamp({"i": [0, 100 * MS, 200 * MS], "j": [0, 151 * MS, 200 * MS]}, NAMES)
    assert [s.status for s in slots] == ["ok", "unpaired", "unpaired", "ok"]


def test_order_of_reading_does_not_matter_and_repeats_are_named():
    slots, _ = pair_by_stamp({"i": [100 * MS, 0, 100 * MS, None], "j": [0, 100 * MS]}, NAMES)
    assert statuses(slots) == [("ok", {"i": 1, "j": 0}), ("ok", {"i": 0, "j": 1}), ("non_increasing_time", {"i": 2}),
                               ("unreadable_image", {"i": 3})]
    assert "stamp 100000000 repeats message 0's" in slots[2].detail


def test_single_frames_pair_without_an_interval():
    slots, interval = pair_by_stamp({"i": [5], "j": [7]}, NAMES)
    assert interval is None and statuses(slots) == [("ok", {"i": 0, "j": 0})]
    slots, _ = pair_by_stamp({"i": [5, 10], "j": []}, NAMES)
    assert [s.status for s in slots] == ["unpaired", "unpaired"] and "at all" not in slots[0].detail
