"""The trackers: the driven filter against filterpy's procedural functions and a batch least-squares solve,
the commanded move followed without lag, the IMM on the three kinds of motion."""

import dataclasses

import numpy as np
import pytest
from filterpy.kalman import predict, rts_smoother, update

from pipeline.loop import Step
from pipeline.messages import ObjectPose, PosesMessage, StageMessage, StageState
from pipeline.motion_stage import SimulatedClock, StagePose, SyntheticStage, axis_from_tilt, tilt_from_axis
from pipeline.track import TrackConfig, Tracker, TrackStage, driven_model, imm_models, smooth

from .track_sequence import REFERENCE, all_runs

SIGMA_UM, SIGMA_AXIS = 0.02, 5e-6  # the rendered rig's raw errors per coordinate (bench accuracy: 0.035 µm, 0.0012 deg RMS)
R = np.diag([SIGMA_UM**2] * 3 + [SIGMA_AXIS**2] * 3)
DT = 0.02


def minimum_jerk(tau):
    return 10 * tau**3 - 15 * tau**4 + 6 * tau**5


def recorded_positions(n, seed, *, jitter_um=0.0, noise_um=SIGMA_UM):
    """A stage stepping about, its recorded positions, and b's measured end centre (an unknown gripper offset away).

    ``jitter_um``: how far b really is from where the recorded position says (the stage's repeatability).
    """
    rng = np.random.default_rng(seed)
    stage = np.cumsum(rng.normal(0.0, 20.0, (n, 3)), axis=0)
    p = stage + np.array([12.0, -7.0, 3.0]) + rng.normal(0, jitter_um, (n, 3)) if jitter_um else stage + np.array([12.0, -7.0, 3.0])
    d = np.array([0.1, 0.05, 1.0]) / np.linalg.norm([0.1, 0.05, 1.0])
    return stage, p, p + rng.normal(0, noise_um, (n, 3)), d + rng.normal(0, SIGMA_AXIS, (n, 3))


def floored(r, z):
    """R plus the tracker's axis floor along the measured axis."""
    r = r.copy()
    dk = z[3:] / np.linalg.norm(z[3:])
    r[3:, 3:] += TrackConfig().axis_floor * np.outer(dk, dk)
    return r


H_STAGE = np.zeros((6, 12))
H_STAGE[0:3, 0:3] = H_STAGE[0:3, 3:6] = np.eye(3)  # end centre = stage position + offset + the position's error
H_STAGE[3:6, 6:9] = np.eye(3)
H_POSE = H_STAGE.copy()
H_POSE[3:6, 9:12] = np.eye(3)  # axis = the stage's rotation (set per frame) of the gripper's axis + the tilts' error


def test_the_stage_position_filter_equals_procedural_filterpy():
    cfg = TrackConfig(driven="stage_position")
    trk = Tracker(cfg, driven=True)
    stage, _, zp, zd = recorded_positions(60, seed=1)
    est = [trk.step(zp[k], zd[k], R, u=stage[k]) for k in range(60)]
    f, _, _ = driven_model(cfg)
    x, p = trk.history[0][0], trk.history[0][1]
    for k in range(1, 60):
        z = np.concatenate([zp[k], zd[k]])
        x, p = predict(x, p, f, trk.history[k][5])  # the Q the tracker predicted with (its estimate of the stage's error)
        x, p = update(x, p, z - np.concatenate([stage[k], np.zeros(3)]), floored(R, z), H_STAGE)
        np.testing.assert_allclose(trk.history[k][0], x, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(trk.history[k][1], p, rtol=1e-9, atol=1e-15)
    assert all(e.status == "ok" for e in est)
    # an exact stage: the estimated error of its positions falls to the floor
    assert trk.history[-1][5][3, 3] == pytest.approx(1e-6)


@pytest.mark.parametrize("tilted", [False, True])
def test_the_driven_smoother_is_the_batch_least_squares_solution(tilted):
    # independent reference: the MAP trajectory of the linear-Gaussian model in one dense solve.  Unknowns: x_0 ~ N(start)
    # and each step's process noise a_k ~ N(0, I) with x_{k+1} = F x_k + G_k a_k, G_k G_k^T = Q_k (Q_k has rank < 12:
    # the white acceleration has rank 1 per coordinate), z_k = H_k x_k + (s_k, 0) + v, v ~ N(0, R).
    # The smoother's model has one variance of the stage's position error (and of its tilts') over the whole recording,
    # the one the recording shows (the tracker's at the end): in the start prior and in every Q_k
    cfg = TrackConfig(driven="stage_pose" if tilted else "stage_position")
    trk = Tracker(cfg, driven=True)
    n = 25
    stage, _, zp, zd = recorded_positions(n, seed=2, jitter_um=0.05)
    tilts, rotations, d_true, _ = recorded_tilts(n, seed=2)
    if tilted:  # a stage whose tilts are off by 1e-5 rad, well below the prior's 1e-4
        zd = d_true + np.random.default_rng(2).normal(0, 1e-5, (n, 3)) + np.random.default_rng(3).normal(0, SIGMA_AXIS, (n, 3))
    for k in range(n):
        trk.step(zp[k], zd[k], R, u=np.concatenate([stage[k], tilts[k]]) if tilted else stage[k])
    f, _, _ = driven_model(cfg)
    dim = len(f)
    n_theta = dim * n
    var, prior_var = trk.jitter_var_um2, cfg.stage_noise_um**2
    assert var < 0.1 * prior_var  # the recording shows a far better stage than the prior: the case that matters
    jitter, axis_jitter = np.arange(3, 6), np.arange(9, 12)
    x0, p0 = trk.history[0][0], trk.history[0][1].copy()
    p0[:6, :6] += (var - prior_var) * np.block([[np.eye(3), -np.eye(3)], [-np.eye(3), np.eye(3)]])  # offset, jitter
    if tilted:
        tilt_var, tilt_prior = trk.tilt_var_rad2, cfg.stage_tilt_noise_rad**2
        assert tilt_var < 0.1 * tilt_prior
        r0 = rotations[0]
        p0[6:, 6:] += (tilt_var - tilt_prior) * np.block([[np.eye(3), -r0.T], [-r0, np.eye(3)]])  # axis, axis jitter
    a_map = np.zeros((dim, n_theta))
    a_map[:, :dim] = np.eye(dim)
    vals, vecs = np.linalg.eigh(p0)
    w0 = (vecs / np.sqrt(vals)).T  # whitening of the start prior
    rows, rhs = [w0 @ a_map.copy()], [w0 @ x0]
    rows.append(np.hstack([np.zeros((n_theta - dim, dim)), np.eye(n_theta - dim)]))
    rhs.append(np.zeros(n_theta - dim))
    maps = [a_map.copy()]
    for k in range(1, n):
        q = trk.history[k][5].copy()
        q[jitter, jitter] = var
        if tilted:
            q[axis_jitter, axis_jitter] = tilt_var
        vals, vecs = np.linalg.eigh(q)
        a_map = f @ a_map
        a_map[:, dim * k : dim * (k + 1)] += vecs * np.sqrt(np.clip(vals, 0.0, None))
        maps.append(a_map.copy())
        z = np.concatenate([zp[k], zd[k]])
        w = np.linalg.inv(np.linalg.cholesky(floored(R, z)))
        h = H_POSE.copy() if tilted else H_STAGE
        if tilted:
            h[3:6, 6:9] = rotations[k]
        rows.append(w @ h @ a_map)
        rhs.append(w @ (z - np.concatenate([stage[k], np.zeros(3)])))
    theta = np.linalg.lstsq(np.vstack(rows), np.concatenate(rhs), rcond=None)[0]
    batch = np.array([a @ theta for a in maps])
    smoothed = smooth(trk)
    np.testing.assert_allclose([s.end_center_um for s in smoothed], stage + batch[:, 0:3] + batch[:, 3:6], atol=1e-7)
    axis = np.einsum("kij,kj->ki", rotations, batch[:, 6:9]) + batch[:, 9:12] if tilted else batch[:, 6:9]
    np.testing.assert_allclose([s.axis for s in smoothed], axis / np.linalg.norm(axis, axis=1)[:, None], atol=1e-9)


def run_recorded(stage, zp, zd, tilts=None, **params):
    """b's filtered and smoothed poses from a TrackStage fed the recorded stage positions (and tilts) as /stage
    (process's way)."""
    track = TrackStage(keep_history=True, **params)
    a = ObjectPose((0, 0, -3000), (0, 0, -1), 985.0, "ok", R.ravel())
    filtered = []
    for k in range(len(zp)):
        b = ObjectPose(zp[k], zd[k], 985.0, "ok", R.ravel())
        position = StageState(stage[k], (0.0, 0.0, 0.0), None if tilts is None else tilts[k])
        messages = {"/pose/raw": PosesMessage(k * 20_000_000, k, {"a": a, "b": b}),
                    "/stage": StageMessage(k * 20_000_000, k, "recorded", position, position)}
        filtered.append(track(Step(k, k * 20_000_000, messages)).objects["b"])
    return filtered, [m.objects["b"] for m in track.smoothed()]


def rms_ratio(estimates, p, zp):
    e = np.array([m.end_center_um for m in estimates]) - p
    return np.sqrt(np.mean(np.sum(e**2, axis=1)) / np.mean(np.sum((zp - p) ** 2, axis=1)))


def test_recorded_stage_positions_make_the_filter_far_better_than_the_images_alone():
    stage, p, zp, zd = recorded_positions(80, seed=3)
    filtered, smoothed = run_recorded(stage, zp, zd, driven="stage_position")
    images_f, images_s = run_recorded(stage, zp, zd)
    # the stage steps by 20 µm per frame at random: from images alone that is motion the filter must follow;
    # with the positions, b is the stage plus one offset that every frame measures
    assert rms_ratio(filtered, p, zp) <= 0.6 and rms_ratio(smoothed, p, zp) <= 0.4  # issue 12's targets
    assert rms_ratio(images_f, p, zp) > 0.9
    assert all(m.status == "ok" for m in filtered)


def test_a_stage_that_reports_worse_than_the_images_is_not_rejected_and_adds_nothing():
    # 0.3 µm repeatability (the calibration recordings' jitter) against 0.02 µm measurements
    stage, p, zp, zd = recorded_positions(80, seed=4, jitter_um=0.3)
    filtered, smoothed = run_recorded(stage, zp, zd, driven="stage_position")
    assert all(m.status == "ok" for m in filtered)
    assert rms_ratio(filtered, p, zp) <= 1.05 and rms_ratio(smoothed, p, zp) <= 1.05  # no worse than raw (5 %: 80 frames)


def test_the_smoother_takes_the_stage_error_the_whole_recording_shows_from_the_first_frame():
    # an exact stage (1 nm) under 0.02 µm measurements: the first 10 frames were filtered with the prior stage_noise_um
    # (0.5 µm), which left their estimates at their raw measurements; the offset is one constant that all 80 frames
    # measure, so the smoother puts those frames at the offset too
    stage, p, zp, zd = recorded_positions(80, seed=6, jitter_um=0.001)
    filtered, smoothed = run_recorded(stage, zp, zd, driven="stage_position")
    first = slice(0, 10)
    assert rms_ratio(filtered[first], p[first], zp[first]) > 0.9  # the prior: the filter could not do better there
    assert rms_ratio(smoothed[first], p[first], zp[first]) < 0.3  # ~1/sqrt(80) = 0.11 for white noise; 0.3 leaves room


def test_a_fixed_part_is_the_running_mean_filtered_and_the_mean_smoothed_and_is_never_lost():
    # a part that nothing moves, with a drift far below the noise: the best estimate of a constant from equally
    # weighted measurements is their mean (running, causally), and without measurements it stays where it was
    cfg = TrackConfig(fixed_drift_um=1e-9, fixed_axis_drift=1e-12)
    trk = Tracker(cfg, fixed=True)
    rng = np.random.default_rng(7)
    truth_p, truth_d = np.array([10.0, -20.0, -3000.0]), np.array([0.0, 0.0, -1.0])
    zp = truth_p + rng.normal(0.0, SIGMA_UM, (40, 3))
    zd = truth_d + rng.normal(0.0, SIGMA_AXIS, (40, 3))
    est = [trk.step(zp[k], zd[k], R) for k in range(40)]
    coast = [trk.step() for _ in range(3 * cfg.max_coast_steps)]
    assert all(e.status == "ok" for e in est) and all(e.status == "predicted" for e in coast)
    running = np.cumsum(zp, axis=0) / np.arange(1, 41)[:, None]
    np.testing.assert_allclose([e.end_center_um for e in est], running, atol=1e-6)  # 1e-6 µm: the drift's share
    np.testing.assert_allclose(coast[-1].end_center_um, running[-1], atol=1e-6)
    assert np.all(coast[-1].velocity_um_s == 0.0) and np.all(coast[-1].axis_rate_per_s == 0.0)
    mean_axis = zd.mean(axis=0) / np.linalg.norm(zd.mean(axis=0))
    sm = smooth(trk)
    np.testing.assert_allclose([s.end_center_um for s in sm], np.broadcast_to(zp.mean(axis=0), (70, 3)), atol=1e-6)
    np.testing.assert_allclose(sm[0].axis, mean_axis, atol=1e-9)
    assert trk.step(zp[0], zd[0], R).status == "ok"  # a measurement again after the long gap: accepted


def test_the_servo_track_stage_keeps_a_fixed_and_b_driven():
    from pipeline import SCENARIOS_DIR
    from pipeline.servo import load_servo_scenario

    scenario, _ = load_servo_scenario(SCENARIOS_DIR / "paper-sim.toml")
    stage = TrackStage(**dataclasses.asdict(scenario.track))
    assert stage.trackers["a"].fixed and stage.trackers["b"].driven
    assert TrackStage().trackers["a"].imm  # process: a's platform may move, from the images alone


def stage_run(commands, seed=0, lag_s=0.02):
    """b on a synthetic stage driven by ``commands`` (velocity, tilt rates per step), measured with the rig's noise."""
    rng = np.random.default_rng(seed)
    clock = SimulatedClock()
    stage = SyntheticStage(StagePose((0.0, 0.0, 500.0), (0.1, -0.05)), lag_s=lag_s, clock=clock)
    truth, z, accepted = [], [], []
    for k, (v, w) in enumerate(commands):
        clock.t_s = k * DT
        pose = stage.true_pose()
        truth.append((pose.position_um, pose.axis))
        d = pose.axis + rng.normal(0, SIGMA_AXIS, 3)
        z.append((pose.position_um + rng.normal(0, SIGMA_UM, 3), d / np.linalg.norm(d)))
        acc = stage.command(v, w)
        accepted.append(StageState(acc.pose.position_um, acc.velocity[:3], acc.pose.tilt_rad, acc.velocity[3:]))
    return truth, z, accepted


def track_run(truth, z, accepted, *, driven, blind=()):
    """TrackStage over a stage run; frames in ``blind`` have no measurement (the estimate is the prediction)."""
    track = TrackStage(driven=driven, stage_lag_s=0.02)
    a = ObjectPose((0, 0, -3000), (0, 0, -1), 985.0, "ok", R.ravel())
    out = []
    for k, (p, d) in enumerate(z):
        b = ObjectPose(None, None, 985.0, "missing") if k in blind else ObjectPose(p, d, 985.0, "ok", R.ravel())
        # the command the stage accepted at the previous step, as the loop hands it on
        previous = {"/stage": StageMessage((k - 1) * 20_000_000, k - 1, "ok", accepted[k - 1], accepted[k - 1])} if k else {}
        step = Step(k, k * 20_000_000, {"/pose/raw": PosesMessage(k * 20_000_000, k, {"a": a, "b": b})}, previous)
        est = track(step)
        out.append(est.objects["b"])
    return out


def test_a_commanded_move_is_followed_with_no_lag_in_the_prediction():
    # rest, then 3 mm/s along x with the tilts turning, then reversed at once, then rest
    n = 90
    commands = [((0, 0, 0), (0, 0))] * 10 + [((3000, 500, 0), (0.1, -0.05))] * 30 + [((-3000, -500, 0), (-0.1, 0.05))] * 30
    commands += [((0, 0, 0), (0, 0))] * (n - len(commands))
    truth, z, accepted = stage_run(commands)
    blind = {12, 25, 41, 42, 43, 72}  # just after each change of command, and in between: the estimate is the prediction
    driven = track_run(truth, z, accepted, driven="command", blind=blind)
    images = track_run(truth, z, accepted, driven="none", blind=blind)
    pred_err = {name: max(np.linalg.norm(np.subtract(est[k].end_center_um, truth[k][0])) for k in blind)
                for name, est in (("driven", driven), ("images", images))}
    # the prediction follows the commanded reversal: within 5 sigma of the noise of one measurement
    assert pred_err["driven"] < 5 * SIGMA_UM
    # from images alone the reversal (6 mm/s of change through a 20 ms lag) is tens of µm off
    assert pred_err["images"] > 10.0
    assert not {e.status for e in driven} & {"rejected", "restarted", "lost"}  # the gate never rejected b
    # no lag: the mean signed error along the motion, filtered, over the moving steps
    moving = [k for k in range(11, 71) if k not in blind]
    signed = [np.subtract(driven[k].end_center_um, truth[k][0]) @ (np.sign(commands[k - 1][0][0]) * np.array([1.0, 0, 0])) for k in moving]
    # the target is 0.1 µm; an unbiased filter's mean over ~55 steps lies well within one sigma of the noise
    assert abs(np.mean(signed)) <= SIGMA_UM
    ang = [np.degrees(np.arccos(min(1.0, np.dot(driven[k].axis, truth[k][1])))) for k in blind]
    assert max(ang) < np.degrees(5 * SIGMA_AXIS * np.sqrt(2))


def motion(kind, seed, frames=75):
    """One seeded sequence: b standing, moving steadily or on a minimum-jerk move of 100-400 µm over 1.5 s."""
    rng = np.random.default_rng(seed)
    start = rng.uniform(-300, 300, 3)
    step = rng.normal(size=3)
    goal = start + rng.uniform(100, 400) * step / np.linalg.norm(step)
    d0, turn = np.array([0.1, 0.05, 1.0]), rng.normal(size=3) * 0.01
    truth, z = [], []
    for k in range(frames):
        s = {"standing": 0.0, "steady": k / (frames - 1), "accelerating": minimum_jerk(k / (frames - 1))}[kind]
        p, d = start + s * (goal - start), d0 + s * turn
        d /= np.linalg.norm(d)
        truth.append((p, d))
        z.append((p + rng.normal(0, SIGMA_UM, 3), d + rng.normal(0, SIGMA_AXIS, 3)))
    return truth, z, (goal - start) / np.linalg.norm(goal - start)


@pytest.mark.parametrize(
    "kind, filtered_max, smoothed_max",
    [("standing", 0.6, 0.4), ("steady", 0.6, 0.4), ("accelerating", 1.0, 0.6)],  # issue 12's targets from images alone
)
def test_the_imm_on_the_three_kinds_of_motion(kind, filtered_max, smoothed_max):
    sq = {"raw": 0.0, "filtered": 0.0, "smoothed": 0.0, "raw_axis": 0.0, "filtered_axis": 0.0, "smoothed_axis": 0.0}
    signed = []
    for seed in range(8):
        truth, z, direction = motion(kind, seed)
        trk = Tracker(TrackConfig())
        est = [trk.step(p, d, R) for p, d in z]
        assert all(e.status == "ok" for e in est)
        for k, ((p, d), sm) in enumerate(zip(truth, smooth(trk))):
            raw_d = z[k][1] / np.linalg.norm(z[k][1])
            for name, (pe, de) in (("raw", (z[k][0], raw_d)), ("filtered", (est[k].end_center_um, est[k].axis)),
                                    ("smoothed", (sm.end_center_um, sm.axis))):
                sq[name] += np.sum((pe - p) ** 2)
                sq[name + "_axis"] += np.sum((de - d) ** 2)
            signed.append((est[k].end_center_um - p) @ direction)
    for suffix in ("", "_axis"):
        assert np.sqrt(sq["filtered" + suffix] / sq["raw" + suffix]) <= filtered_max, suffix
        assert np.sqrt(sq["smoothed" + suffix] / sq["raw" + suffix]) <= smoothed_max, suffix
    assert abs(np.mean(signed)) <= 0.1  # no lag along the motion (µm), the target


def test_the_imm_gives_the_accelerating_stretch_to_the_acceleration_models():
    truth, z, _ = motion("accelerating", 0)
    trk = Tracker(TrackConfig())
    mus = []
    for p, d in z:
        trk.step(p, d, R)
        mus.append(trk._filter.mu.copy())
    mus = np.array(mus)
    standing_truth, standing_z, _ = motion("standing", 0)
    still = Tracker(TrackConfig())
    for p, d in standing_z:
        still.step(p, d, R)
    assert mus[10:65, 1:].sum(axis=1).mean() > 0.5  # CA models carry most of the move
    assert still._filter.mu[0] > 0.9  # the CV model a part standing still


def test_a_fast_manoeuvre_is_followed_not_rejected():
    # 400 µm in 0.5 s: beyond what the slow CA model admits; the fast one takes it
    truth, z, _ = motion("accelerating", 3, frames=25)
    trk = Tracker(TrackConfig())
    est = [trk.step(p, d, R) for p, d in z]
    assert all(e.status == "ok" for e in est)
    err = [np.linalg.norm(e.end_center_um - p) for e, (p, _) in zip(est, truth)]
    raw = [np.linalg.norm(zp - p) for (zp, _), (p, _) in zip(z, truth)]
    assert np.sqrt(np.mean(np.square(err))) <= 1.5 * np.sqrt(np.mean(np.square(raw)))


def _rms(errors) -> float:
    return float(np.sqrt(np.mean(np.square(errors))))


@pytest.mark.parametrize("fps", [20.0, 50.0])
@pytest.mark.parametrize("distance_um, duration_s", [(560.0, 0.5), (300.0, 0.3), (2000.0, 1.0)])
def test_a_fast_move_that_stops_keeps_every_frame_at_any_frame_rate(fps, distance_um, duration_s):
    # a rig's rapid minimum-jerk moves (the sample recording's 560 µm in 0.5 s at 20 fps among them), standing before
    # and after: no good frame rejected at the stop, and neither the filter nor the smoother worse than the raw poses
    # (the "never worse than raw on any motion"); 6 seeds
    dt, before, moving = 1.0 / fps, 10, int(round(duration_s * fps))
    d = np.array([0.1, 0.05, 1.0]) / np.linalg.norm([0.1, 0.05, 1.0])
    raw, filtered, smoothed = [], [], []
    for seed in range(6):
        rng = np.random.default_rng(seed)
        start, step = rng.uniform(-300, 300, 3), rng.normal(size=3)
        goal = start + distance_um * step / np.linalg.norm(step)
        truth = [start + minimum_jerk(np.clip((k - before) / moving, 0.0, 1.0)) * (goal - start) for k in range(before + moving + 10)]
        z = [p + rng.normal(0, SIGMA_UM, 3) for p in truth]
        trk = Tracker(TrackConfig(dt_s=dt))
        est = [trk.step(zp, d + rng.normal(0, SIGMA_AXIS, 3), R) for zp in z]
        assert [e.status for e in est] == ["ok"] * len(est)
        raw += [np.linalg.norm(zp - p) for zp, p in zip(z, truth)]
        filtered += [np.linalg.norm(e.end_center_um - p) for e, p in zip(est, truth)]
        smoothed += [np.linalg.norm(s.end_center_um - p) for s, p in zip(smooth(trk), truth)]
    assert _rms(filtered) <= _rms(raw) and _rms(smoothed) <= _rms(raw)


def test_a_steady_move_from_rest_through_the_stage_lag_is_averaged_like_a_steady_one():
    # a constant commanded velocity from rest, through the stage's first-order lag (time constant tau): the stage's
    # own response p(t) = v (t - tau (1 - exp(-t / tau))), as bench accuracy's steady moves start; issue 12's steady
    # targets from images alone (filtered <= 0.6x, smoothed <= 0.4x raw), 8 seeds of 75 frames
    tau = TrackConfig().stage_lag_s
    d = np.array([0.1, 0.05, 1.0]) / np.linalg.norm([0.1, 0.05, 1.0])
    raw, filtered, smoothed = [], [], []
    for seed in range(8):
        rng = np.random.default_rng(seed)
        start, step = rng.uniform(-300, 300, 3), rng.normal(size=3)
        v = rng.uniform(70, 270) * step / np.linalg.norm(step)  # 100-400 µm in 1.5 s
        truth = [start + v * (t - tau * (1.0 - np.exp(-t / tau))) for t in np.arange(75) * DT]
        z = [p + rng.normal(0, SIGMA_UM, 3) for p in truth]
        trk = Tracker(TrackConfig())
        est = [trk.step(zp, d + rng.normal(0, SIGMA_AXIS, 3), R) for zp in z]
        raw += [np.linalg.norm(zp - p) for zp, p in zip(z, truth)]
        filtered += [np.linalg.norm(e.end_center_um - p) for e, p in zip(est, truth)]
        smoothed += [np.linalg.norm(s.end_center_um - p) for s, p in zip(smooth(trk), truth)]
    assert _rms(filtered) <= 0.6 * _rms(raw) and _rms(smoothed) <= 0.4 * _rms(raw)


def test_the_imm_models_discretise_their_continuous_dynamics_exactly():
    # independent references: the matrix exponential of each model's continuous dynamics, and Van Loan's method for the
    # process noise (C. F. Van Loan, "Computing integrals involving the matrix exponential", IEEE TAC 23(3), 1978)
    from scipy.linalg import expm

    cfg = TrackConfig(dt_s=0.05)
    dt, tau = cfg.dt_s, cfg.stage_lag_s
    models = imm_models(cfg)
    assert len(models) == 4 and len(imm_models(dataclasses.replace(cfg, stage_lag_s=0.0))) == 3
    chain = np.diag([1.0, 1.0], 1)  # p' = v, v' = a, a' = white jerk
    g = np.array([[0.0], [0.0], [1.0]])
    van_loan = expm(np.block([[-chain, g @ g.T], [np.zeros((3, 3)), chain.T]]) * dt)
    unit_jerk_q = van_loan[3:, 3:].T @ van_loan[:3, 3:]
    for (f, q), jerk in zip(models[1:3], (cfg.jerk_um_s3, cfg.fast_jerk_um_s3)):
        np.testing.assert_allclose(f[np.ix_([0, 3, 6], [0, 3, 6])], expm(chain * dt), rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(q[np.ix_([0, 3, 6], [0, 3, 6])], jerk**2 * unit_jerk_q, rtol=1e-9)
    lag = chain.copy()
    lag[2, 2] = -1.0 / tau  # the acceleration dies out with the stage's time constant
    np.testing.assert_allclose(models[3][0][np.ix_([0, 3, 6], [0, 3, 6])], expm(lag * dt), rtol=1e-12, atol=1e-15)


def test_the_switch_matrix_enters_the_lag_model_rarely_and_leaves_it_soon():
    cfg = TrackConfig()
    trk = Tracker(cfg)
    m = trk._switch
    np.testing.assert_allclose(m.sum(axis=1), 1.0, rtol=1e-15)
    np.testing.assert_allclose(1.0 - np.diag(m)[:3], cfg.switch_probability, rtol=1e-12)
    np.testing.assert_allclose(m[:3, 3], cfg.lag_entry_probability, rtol=1e-12)
    np.testing.assert_allclose(1.0 - m[3, 3], cfg.lag_exit_probability, rtol=1e-12)
    with pytest.raises(ValueError, match="lag_entry_probability"):
        TrackConfig(lag_entry_probability=0.02)


def test_the_smoother_fuses_only_a_backward_prior_that_agrees_with_the_forward_estimate():
    from pipeline.track import _fuse

    rng = np.random.default_rng(3)
    a = rng.normal(size=(4, 4))
    pf, pb = a @ a.T + np.eye(4), np.diag([0.5, 2.0, 1.0, 3.0])
    xf = rng.normal(size=4)
    gate = 13.28  # chi-square, 4 degrees of freedom, 0.99
    near = xf + np.array([0.5, -0.5, 0.2, 0.1])
    x, p = _fuse((xf, pf), (near, pb), gate)
    information = np.linalg.inv(pf) + np.linalg.inv(pb)  # the information form of the same fusion
    np.testing.assert_allclose(p, np.linalg.inv(information), rtol=1e-10)
    np.testing.assert_allclose(x, np.linalg.solve(information, np.linalg.solve(pf, xf) + np.linalg.solve(pb, near)), rtol=1e-10)
    far = xf + np.array([0.0, 0.0, 0.0, 20.0])  # disagrees in one state entry only, by 20 / sqrt(3 + P_f) sigmas
    x, p = _fuse((xf, pf), (far, pb), gate)
    assert x is xf and p is pf


def test_outlier_is_gated_missing_is_predicted_and_a_long_gap_is_lost():
    cfg = TrackConfig(max_coast_steps=5)
    trk = Tracker(cfg)
    _, z, _ = motion("steady", 3, frames=30)
    for k in range(20):
        trk.step(*z[k], R)
    jump = trk.step(z[20][0] + 500.0, z[20][1], R)  # 500 µm off: far outside the gate
    assert jump.status == "rejected" and jump.nis > cfg.gate
    assert abs(jump.end_center_um[0] - z[20][0][0]) < 5  # the prediction, not the outlier
    statuses = [trk.step().status for _ in range(5)]
    assert statuses[:3] == ["predicted"] * 3 and statuses[-1] == "lost"


def feed_with_gap_and_slip(trk, stage, zp, zd):
    for k in range(60):
        if 20 <= k < 25:
            trk.step(u=stage[k])  # no measurement: the filter predicts
        elif k >= 40:
            trk.step(zp[k] + 800.0, zd[k], R, u=stage[k])  # b slipped 800 um in the gripper: rejected twice, then restarted
        else:
            trk.step(zp[k], zd[k], R, u=stage[k])


def test_the_smoother_splits_at_restarts_and_smooths_through_gaps():
    cfg = TrackConfig(max_rejections=2, driven="stage_position")
    trk = Tracker(cfg, driven=True)
    stage, p, zp, zd = recorded_positions(60, seed=5, jitter_um=0.05)
    feed_with_gap_and_slip(trk, stage, zp, zd)
    assert trk.starts == [0, 41]
    assert trk.statuses[20:25] == ["predicted"] * 5 and trk.statuses[40:42] == ["rejected", "restarted"]
    sm = smooth(trk)
    assert [s.status for s in sm] == trk.statuses
    # through the gap the smoother uses the frames after it too: closer to the truth than the filter
    gap = slice(20, 25)
    filtered = np.array([stage[k] + h[0][0:3] + h[0][3:6] for k, h in enumerate(trk.history)])
    smoothed = np.array([s.end_center_um for s in sm])
    assert np.abs(smoothed[gap] - p[gap]).max() < np.abs(filtered[gap] - p[gap]).max()
    # each stretch is filterpy's rts_smoother with the Q per step (no input in these dynamics) of the forward pass with
    # the stage error's variance the whole recording shows (the smoother's model): a tracker built with it
    pinned = Tracker(cfg, driven=True, jitter_var_um2=trk.jitter_var_um2)
    feed_with_gap_and_slip(pinned, stage, zp, zd)
    assert pinned.statuses == trk.statuses
    f, _, _ = driven_model(cfg)
    ref = []
    for lo, hi in ((0, 41), (41, 60)):
        hist = pinned.history[lo:hi]
        xs, ps = np.array([h[0] for h in hist]), np.array([h[1] for h in hist])
        ref.append(rts_smoother(xs, ps, [f] * (hi - lo), [h[5] for h in hist][1:] + [hist[-1][5]])[0])
    ref = np.concatenate(ref)
    np.testing.assert_allclose(smoothed, stage + ref[:, 0:3] + ref[:, 3:6], rtol=1e-9, atol=1e-9)


def test_the_command_filter_starts_only_from_an_axis_the_stage_can_hold():
    trk = Tracker(TrackConfig(driven="command"), driven=True)
    assert trk.step((0, 0, 0), (0.6, 0, -0.8), R) is None  # pointing down: no tilt gives it
    est = trk.step((0, 0, 0), axis_from_tilt((0.2, -0.1)), R)
    assert est is not None and est.status == "ok"
    np.testing.assert_allclose(tilt_from_axis(est.axis), (0.2, -0.1), atol=1e-12)


def test_track_stage_smooths_every_step_it_saw():
    _, z, _ = motion("steady", 6, frames=30)
    stage = TrackStage(keep_history=True)
    for k in range(30):
        p, d = z[k]
        a = ObjectPose(p, d, 985.0 + 0.1 * (k % 3), "ok", R.ravel()) if k >= 3 else ObjectPose(None, None, None, "not_found")
        b = ObjectPose(p + 1000.0, d, 500.0, "ok", R.ravel())
        stage(Step(k, 20_000_000 * k, {"/pose/raw": PosesMessage(20_000_000 * k, k, {"a": a, "b": b})}))
    out = stage.smoothed()
    assert [m.frame for m in out] == list(range(30))
    assert [m.objects["a"].status for m in out[:3]] == ["no_track"] * 3 and out[3].objects["a"].status == "ok"
    assert out[10].objects["a"].diameter_um == 985.1  # the median of the measured diameters
    ref = smooth(stage.trackers["b"])
    np.testing.assert_allclose(out[17].objects["b"].end_center_um, ref[17].end_center_um)
    assert TrackStage().keep_history is False


def test_the_models_and_config_are_checked():
    assert len(imm_models(TrackConfig())) == 4 and len(imm_models(TrackConfig(), lag=False)) == 3
    with pytest.raises(ValueError, match="driven"):
        TrackConfig(driven="magic")
    with pytest.raises(ValueError, match="driven_model"):
        driven_model(TrackConfig())
    with pytest.raises(ValueError, match="switch_probability"):
        dataclasses.replace(TrackConfig(), switch_probability=1.0)


def test_the_speed_up_left_every_output_as_it_was():
    # a refactor-equivalence check, not a correctness test: the trackers' outputs on a seeded sequence through every
    # path (start, gating, coasting, restart, smoothing; all three kinds of filter) against those of track.py before
    # its speed-up (tests/pipeline/track_sequence.py wrote data/track_reference.npz at commit ccf190b)
    reference = np.load(REFERENCE)
    now = all_runs()
    assert sorted(now) == sorted(reference.files)
    for key in reference.files:
        if key.endswith(".status"):
            assert list(now[key]) == list(reference[key]), key
        else:
            # 1e-9 of the array's largest entry: the same arithmetic up to reassociation (the smallest covariance
            # entries are differences of large ones)
            np.testing.assert_allclose(now[key], reference[key], rtol=1e-9, atol=1e-9 * np.nanmax(np.abs(reference[key])), err_msg=key)


@pytest.mark.filterwarnings("ignore:invalid value:RuntimeWarning")  # LAPACK's NaNs of a singular matrix, before np.linalg's error
def test_the_filters_inverse_and_the_gates_solve_are_numpys_to_the_bit():
    # filterpy's inv hook and the gate take numpy's LAPACK call without np.linalg's wrapper: the very same numbers
    # (the servo logs' bytes depend on it), and np.linalg's LinAlgError for a singular matrix
    from pipeline.track import _inverse, _solve

    rng = np.random.default_rng(3)
    for n in (6, 10):
        a = rng.normal(size=(n, n))
        s = a @ a.T + np.diag(rng.uniform(1e-12, 1e3, n))  # a covariance's spread of scales
        b = rng.normal(size=n)
        assert np.array_equal(_inverse(s), np.linalg.inv(s))
        assert np.array_equal(_solve(s, b), np.linalg.solve(s, b))
    singular = np.ones((6, 6))
    with pytest.raises(np.linalg.LinAlgError):
        _inverse(singular)
    with pytest.raises(np.linalg.LinAlgError):
        _solve(singular, np.ones(6))


def recorded_tilts(n, seed):
    """A stage tilting about, its recorded tilts, and b's true and measured axis: the gripper's axis (a mount error
    off the stage's z) turned by the stage's rotation, written with scipy (R_y(theta_y) R_x(theta_x): intrinsic YX)."""
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(seed)
    tilts = np.cumsum(rng.normal(0.0, 0.004, (n, 2)), axis=0) + [0.1, -0.05]  # a 0.2 deg step per frame at random
    gripper_axis = np.array([0.01, -0.02, 1.0]) / np.linalg.norm([0.01, -0.02, 1.0])
    rotations = Rotation.from_euler("YX", tilts[:, ::-1]).as_matrix()
    d = rotations @ gripper_axis
    return tilts, rotations, d, d + rng.normal(0, SIGMA_AXIS, (n, 3))


def axis_rms_ratio(estimates, d, zd):
    e = np.array([m.axis for m in estimates]) - d
    raw = zd / np.linalg.norm(zd, axis=1)[:, None] - d
    return np.sqrt(np.mean(np.sum(e**2, axis=1)) / np.mean(np.sum(raw**2, axis=1)))


def test_the_stage_position_filter_with_tilts_equals_procedural_filterpy_with_the_rotated_axis():
    cfg = TrackConfig(driven="stage_pose")
    trk = Tracker(cfg, driven=True)
    stage, _, zp, _ = recorded_positions(60, seed=1)
    tilts, rotations, _, zd = recorded_tilts(60, seed=1)
    for k in range(60):
        trk.step(zp[k], zd[k], R, u=np.concatenate([stage[k], tilts[k]]))
    f, _, _ = driven_model(cfg)
    x, p = trk.history[0][0], trk.history[0][1]
    np.testing.assert_allclose(x[6:9], rotations[0].T @ zd[0], rtol=1e-12)  # the start: the axis turned into the gripper
    for k in range(1, 60):
        z = np.concatenate([zp[k], zd[k]])
        h = H_POSE.copy()
        h[3:6, 6:9] = rotations[k]  # the measured axis is the stage's rotation of the gripper's axis, plus the tilts' error
        x, p = predict(x, p, f, trk.history[k][5])
        x, p = update(x, p, z - np.concatenate([stage[k], np.zeros(3)]), floored(R, z), h)
        np.testing.assert_allclose(trk.history[k][0], x, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(trk.history[k][1], p, rtol=1e-9, atol=1e-15)
    # the gripper's axis is constant up to a random walk of fixed_axis_drift per square root of a second
    np.testing.assert_allclose(trk.history[-1][5][6:9, 6:9], cfg.fixed_axis_drift**2 * DT * np.eye(3), rtol=1e-12)


def test_recorded_tilts_make_b_s_axis_far_better_than_the_images_alone():
    stage, p, zp, _ = recorded_positions(80, seed=3)
    tilts, _, d, zd = recorded_tilts(80, seed=3)
    filtered, smoothed = run_recorded(stage, zp, zd, tilts=tilts, driven="stage_pose")
    images_f, images_s = run_recorded(stage, zp, zd, tilts=tilts, driven="stage_position")  # the axis from the images alone
    # the stage turns b by 0.2 deg per frame at random: from images alone the axis filter must follow it; with the
    # tilts, b's axis is the stage's rotation of one constant axis that every frame measures
    assert axis_rms_ratio(filtered, d, zd) <= 0.6 and axis_rms_ratio(smoothed, d, zd) <= 0.4  # issue 12's targets
    assert axis_rms_ratio(images_f, d, zd) > 0.9
    assert all(m.status == "ok" for m in filtered)
    # the reported axis rate is the stage's turning of it, from the recorded tilts' backward differences: against the
    # truth's backward differences (1 %: the turn's curvature over one step)
    rates = np.array([m.axis_rate_per_s for m in smoothed[1:]])
    np.testing.assert_allclose(rates, np.diff(d, axis=0) / DT, atol=0.01 * np.abs(np.diff(d, axis=0) / DT).max())


def test_tilts_that_are_worse_than_the_images_are_not_rejected_and_add_nothing():
    # tilts off by 2e-4 rad per frame (a worn goniometer) against 5e-6 rad axis measurements: the spread of the axis in
    # the gripper shows the tilts' error, and b's axis follows the images
    stage, p, zp, _ = recorded_positions(80, seed=4)
    tilts, _, d, zd = recorded_tilts(80, seed=4)
    worn = tilts + np.random.default_rng(5).normal(0.0, 2e-4, tilts.shape)
    filtered, smoothed = run_recorded(stage, zp, zd, tilts=worn, driven="stage_pose")
    assert all(m.status == "ok" for m in filtered)
    # no worse than raw (10 %: the first 10 frames are weighed by the tilts' prior error, 1e-4 rad, before the spread shows)
    assert axis_rms_ratio(filtered, d, zd) <= 1.1 and axis_rms_ratio(smoothed, d, zd) <= 1.1


def test_the_recorded_stage_filters_start_at_the_first_frame_with_a_recorded_stage():
    stage, _, zp, _ = recorded_positions(5, seed=9)
    tilts, _, _, zd = recorded_tilts(5, seed=9)
    for driven, u in (("stage_position", stage), ("stage_pose", np.hstack([stage, tilts]))):
        trk = Tracker(TrackConfig(driven=driven), driven=True)
        assert trk.step(zp[0], zd[0], R) is None  # a measurement, no stage yet: nothing to take b's offset from
        est = trk.step(zp[1], zd[1], R, u=u[1])
        assert est.status == "ok" and np.allclose(est.end_center_um, zp[1]) and trk.starts == [0]
