"""A seeded sequence through every path of the trackers, and what they output on it.

Used by ``test_track.py``'s refactor-equivalence check: ``data/track_reference.npz``
holds these outputs as computed by ``pipeline/track.py`` before its speed-up
(commit ccf190b), except those that changed on purpose since: the ``stage_position`` run's (the recorded
stage's error spread taken per stretch between restarts, and the smoother's forward pass run again with the
variance the whole recording shows) and every output of the IMM (a in every run, b in ``none`` and b's axis in
``stage_position``: the continuous white jerk, the lag model and the smoother's fusion check; the driven
filter's outputs, b in ``command``, are still ccf190b's); and the ``fixed`` run's (a by the fixed model, servo's),
added from the code of commit b5d41f9, before the fixed and driven filters' speed-up that took filterpy's own
:math:`S^{-1}` for the gate; ``python tests/pipeline/track_sequence.py`` rewrites it all,
which only a deliberate change of the trackers' results may do.
"""

from pathlib import Path

import numpy as np

from pipeline.loop import Step
from pipeline.messages import ObjectPose, PosesMessage, StageMessage, StageState
from pipeline.motion_stage import SimulatedClock, StagePose, SyntheticStage
from pipeline.track import TrackStage

REFERENCE = Path(__file__).parent / "data" / "track_reference.npz"
FRAMES = 160
_DRIVEN = ("none", "command", "stage_position")


def _sequence(rng, a_jumps: bool = False):
    """Per frame: a's and b's measured poses, the stage's accepted command and its recorded state.

    b rides a synthetic stage (lag 0.05 s) under a smooth command; a stands still.  Outliers at
    frames 40-41 (gated), no measurement at 60-63 (and of a at 0-2), a 400 µm jump of b's
    measurement from frame 110 on (rejected five times, then the track restarts).  With ``a_jumps``
    a's measurement has the same: outliers at frames 80-81, a 400 µm jump from frame 130 on.
    """
    clock = SimulatedClock()
    stage = SyntheticStage(StagePose((0.0, 0.0, 800.0), (0.1, -0.05)), lag_s=0.05, clock=clock)
    cov = np.diag([0.02**2] * 3 + [5e-6**2] * 3)
    out = []
    for k in range(FRAMES):
        t_s = k * 0.02
        clock.t_s = t_s
        pose = stage.true_pose()
        objects = {}
        for name, truth, axis in (("a", np.array([0.0, 0.0, -3000.0]), np.array([0.0, 0.0, -1.0])), ("b", pose.position_um, pose.axis)):
            d = axis + rng.normal(0.0, 5e-6, 3)
            p = truth + rng.normal(0.0, 0.02, 3) + (400.0 if name == "b" and k >= 110 else 0.0)
            if name == "b" and k in (40, 41):
                p = p + 50.0
            if name == "a" and a_jumps and k >= 80:
                p = p + (50.0 if k in (80, 81) else 400.0 if k >= 130 else 0.0)
            if 60 <= k < 64 or (name == "a" and k < 3):
                objects[name] = ObjectPose(None, None, 985.0, "missing")
            else:
                objects[name] = ObjectPose(p, d / np.linalg.norm(d), 985.0, "ok", cov.ravel())
        recorded_um = pose.position_um - [12.0, -7.0, 3.0] + rng.normal(0.0, 0.3, 3)
        recorded = StageState(tuple(recorded_um), tuple(stage.read_state().velocity[:3]))
        accepted = stage.command((2000.0 * np.sin(2.0 * t_s), 1500.0 * np.cos(3.0 * t_s), 300.0), (0.02 * np.sin(t_s), -0.01))
        commanded = StageState(accepted.pose.position_um, accepted.velocity[:3], accepted.pose.tilt_rad, accepted.velocity[3:])
        out.append((objects, commanded, recorded))
    return out


def run(driven: str, a_fixed: bool = False) -> dict[str, np.ndarray]:
    """Every step's filtered and smoothed (end centre, velocity, axis, axis rate, cov) of a and b, and their statuses.

    With ``a_fixed`` a's filter is the fixed model, and a's measurements jump as b's do.
    """
    # the defaults of ccf190b, where the reference was first recorded (the IMM's noise defaults changed since)
    track = TrackStage(keep_history=True, driven=driven, stage_lag_s=0.05, accel_um_s2=5.0, fast_jerk_um_s3=1e5, a_fixed=a_fixed)
    filtered = []
    previous: dict = {}
    for k, (objects, commanded, recorded) in enumerate(_sequence(np.random.default_rng(14), a_jumps=a_fixed)):
        t_ns = k * 20_000_000
        messages = {"/pose/raw": PosesMessage(t_ns, k, objects)}
        if driven == "stage_position":
            messages["/stage"] = StageMessage(t_ns, k, "recorded", recorded, recorded)
        filtered.append(track(Step(k, t_ns, messages, previous)))
        # the command the plant accepted at this step reaches the track as the next step's previous /stage
        previous = {"/stage": StageMessage(t_ns, k, "ok", commanded, commanded)} if driven == "command" else {}
    return {**_table("filtered", filtered), **_table("smoothed", track.smoothed())}


def _table(kind: str, messages) -> dict[str, np.ndarray]:
    out = {}
    for name in "ab":
        poses = [m.objects[name] for m in messages]
        for field, size in (("end_center_um", 3), ("velocity_um_s", 3), ("axis", 3), ("axis_rate_per_s", 3), ("cov", 36)):
            out[f"{kind}.{name}.{field}"] = np.array([getattr(p, field) if getattr(p, field) is not None else [np.nan] * size for p in poses], float)
        out[f"{kind}.{name}.status"] = np.array([p.status for p in poses])
    return out


def all_runs() -> dict[str, np.ndarray]:
    runs = {f"{driven}.{key}": value for driven in _DRIVEN for key, value in run(driven).items()}
    return runs | {f"fixed.{key}": value for key, value in run("command", a_fixed=True).items()}


if __name__ == "__main__":
    np.savez_compressed(REFERENCE, **all_runs())
