"""Pairing two cameras' frames by their time stamps."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["Slot", "pair_by_stamp"]


@dataclass(frozen=True)
class Slot:
    """One item of a paired sequence: a pair, or a single frame that could not be paired.

    Attributes
    ----------
    t_ns : int or None
        The pair's time (camera i's stamp), or the single frame's.
    members : dict of str to int
        Camera -> the frame's position in that camera's own sequence.
    status : str
        ``ok`` (a pair), ``unpaired``, ``non_increasing_time`` (a stamp seen
        before in the same camera) or ``unreadable_image`` (no stamp could be
        read).
    detail : str
    """

    t_ns: int | None
    members: dict[str, int]
    status: str = "ok"
    detail: str = ""


def pair_by_stamp(stamps: dict[str, list[int | None]], names: dict[str, str]) -> tuple[list[Slot], float | None]:
    """Pair camera i's and camera j's frames whose stamps are within half a frame interval.

    Parameters
    ----------
    stamps : dict of str to list of (int or None)
        Each camera's stamps (ns) in the order its frames were read (None: unreadable, or no time from 0 to 2^63 - 1 ns).
    names : dict of str to str
        How a camera's frames are named in details (a topic).

    Returns
    -------
    slots : list of Slot
        Pairs and single frames in time order (unreadable stamps last).
    interval_s : float or None
        The frame interval: the median difference between consecutive stamps
        of each camera, both cameras pooled (None with fewer than two frames).

    Notes
    -----
    Two frames pair when each is the other's nearest in time and they are
    less than half the interval apart, so a dropped frame of one camera
    leaves its partner single instead of shifting every later pair.  A stamp
    repeated within one camera keeps its first frame; the repeat is
    ``non_increasing_time``.
    """
    slots: list[Slot] = []
    unique: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    for cam, values in stamps.items():
        readable = [(t, k) for k, t in enumerate(values) if t is not None]
        no_stamp = "no readable stamp from 0 to 2^63 - 1 ns"
        slots += [Slot(None, {cam: k}, "unreadable_image", f"{names[cam]} message {k}: {no_stamp}") for k, t in enumerate(values) if t is None]
        readable.sort()
        keep_t: list[int] = []
        keep_k: list[int] = []
        for t, k in readable:
            if keep_t and t == keep_t[-1]:
                slots.append(Slot(t, {cam: k}, "non_increasing_time", f"{names[cam]} message {k}: stamp {t} repeats message {keep_k[-1]}'s"))
                continue
            keep_t.append(t)
            keep_k.append(k)
        unique[cam] = (np.array(keep_t, dtype=np.int64), np.array(keep_k, dtype=np.int64))
    diffs = np.concatenate([np.diff(t) for t, _ in unique.values()])
    interval_ns = float(np.median(diffs)) if diffs.size else None
    tolerance = interval_ns / 2 if interval_ns else np.inf
    (ti, ki), (tj, kj) = unique["i"], unique["j"]
    near_j = _nearest(ti, tj)
    near_i = _nearest(tj, ti)
    paired_j = set()
    for a, b in enumerate(near_j):
        if b >= 0 and near_i[b] == a and abs(int(tj[b]) - int(ti[a])) < tolerance:
            slots.append(Slot(int(ti[a]), {"i": int(ki[a]), "j": int(kj[b])}))
            paired_j.add(b)
        else:
            slots.append(_single("i", "j", int(ti[a]), int(ki[a]), names, tolerance))
    slots += [_single("j", "i", int(tj[b]), int(kj[b]), names, tolerance) for b in range(len(tj)) if b not in paired_j]
    slots.sort(key=lambda s: (s.t_ns is None, s.t_ns or 0, s.status != "ok"))
    return slots, (interval_ns * 1e-9 if interval_ns else None)


def _nearest(t: np.ndarray, other: np.ndarray) -> np.ndarray:
    """For each stamp of ``t``, the index of the nearest stamp of ``other`` (-1 when ``other`` is empty)."""
    if other.size == 0:
        return np.full(t.size, -1)
    right = np.clip(np.searchsorted(other, t), 0, other.size - 1)
    left = np.clip(right - 1, 0, other.size - 1)
    return np.where(np.abs(other[left] - t) <= np.abs(other[right] - t), left, right)


def _single(cam: str, other: str, t_ns: int, k: int, names: dict[str, str], tolerance: float) -> Slot:
    within = f"within {tolerance * 1e-6:.4g} ms" if np.isfinite(tolerance) else "at all"
    return Slot(t_ns, {cam: k}, "unpaired", f"{names[cam]} message {k} (stamp {t_ns}) has no frame of camera {other} {within}")
