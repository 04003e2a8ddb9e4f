"""The shared loop, the stage registry and the collision stage."""

import pytest

from microservo.errors import InputError
from pipeline.loop import Stage, Step, build_stages, effective_config, run, stage, stage_params
from pipeline.messages import CollisionMessage, ObjectPose, PosesMessage

A = ObjectPose((0.0, 0.0, 0.0), (0.0, 0.0, -1.0), 4000.0, "ok")


def side_by_side(gap_um, t_ns=0, frame=0):
    """a standing at the origin (axis down), b hanging beside it (axis up) with its end 1 mm below a's.

    Their bodies overlap over 1 mm of height, so the clearance is the lateral
    gap between the shells: axis distance minus the radii 2000 + 2500 um.
    """
    b = ObjectPose((4500.0 + gap_um, 0.0, -1000.0), (0.0, 0.0, 1.0), 5000.0, "ok")
    return PosesMessage(t_ns, frame, {"a": A, "b": b})


def collect(steps, config=None, start=None):
    out = []
    run(steps, build_stages(effective_config(config or {}), start=start), out.append)
    return out


def test_collision_stage_runs_on_truth_and_gives_exact_clearance():
    (step,) = collect([Step(0, 5, {"/truth": side_by_side(100.0, t_ns=5)})])
    m = step.messages["/collision"]
    assert isinstance(m, CollisionMessage) and (m.t_ns, m.frame, m.status) == (5, 0, "ok")
    assert m.contact is False
    assert m.clearance_um == pytest.approx(100.0, abs=1e-9)  # exact distance between parallel shells


def test_filtered_pose_is_preferred_over_truth():
    (step,) = collect([Step(0, 0, {"/truth": side_by_side(100.0), "/pose/filtered": side_by_side(-50.0)})])
    assert step.messages["/collision"].contact is True
    assert step.messages["/collision"].clearance_um == pytest.approx(-50.0, abs=1e-9)  # penetration depth of parallel shells


def test_inflating_a_changes_the_verdict():
    steps = [Step(0, 0, {"/truth": side_by_side(100.0)})]
    (plain,) = collect(steps)
    (inflated,) = collect(steps, {"collision": {"inflate_diameter_a_um": 400.0}})
    assert plain.messages["/collision"].contact is False
    # radius of a grows by 200 um: the 100 um gap becomes a 100 um overlap
    assert inflated.messages["/collision"].contact is True
    assert inflated.messages["/collision"].clearance_um == pytest.approx(-100.0, abs=1e-9)


def test_missing_pose_gives_a_status_and_no_inputs_skip_the_stage():
    lost = PosesMessage(0, 0, {"a": A, "b": ObjectPose(None, None, None, "missing")})
    first, second = collect([Step(0, 0, {"/truth": lost}), Step(1, 20, {})])
    assert first.messages["/collision"].status == "no_pose_b"
    assert first.messages["/collision"].contact is None
    assert second.messages == {}  # no stage's input: nothing runs


def test_a_predicted_pose_without_a_diameter_is_no_cylinder():
    # a filter predicting a part whose diameter was never known (issue 9: a TypeError on None + float before)
    predicted = PosesMessage(0, 0, {"a": ObjectPose((0.0, 0.0, 0.0), (0.0, 0.0, -1.0), None, "predicted"), "b": side_by_side(10.0).objects["b"]})
    (step,) = collect([Step(0, 0, {"/pose/filtered": predicted})])
    assert step.messages["/collision"].status == "no_pose_a" and step.messages["/collision"].contact is None


def test_sink_sees_every_step_in_order_and_count_is_returned():
    seen = []
    steps = [Step(k, 20 * k, {"/truth": side_by_side(10.0 * k, 20 * k, k)}) for k in range(4)]
    assert run(steps, build_stages(effective_config({})), seen.append) == 4
    assert [s.frame for s in seen] == [0, 1, 2, 3]
    assert [s.messages["/collision"].frame for s in seen] == [0, 1, 2, 3]


def test_registry_and_parameters():
    assert stage("collision").writes == ("/collision",)
    with pytest.raises(ValueError, match="stage: expected one of extract, reconstruct, track, collision, control, got 'focus'"):
        stage("focus")
    with pytest.raises(ValueError, match="expected one of"):
        build_stages({}, start="nope")
    assert [s for s, _ in build_stages({}, start="collision")] == [stage("collision"), stage("control")]
    assert stage_params({}, stage("collision")) == {"inflate_diameter_a_um": 0.0}
    assert stage_params({"collision": {"inflate_diameter_a_um": 3}}, stage("collision")) == {"inflate_diameter_a_um": 3.0}
    with pytest.raises(InputError, match=r"config\['collision'\]: unknown parameter 'inflate' \(known: inflate_diameter_a_um\)"):
        stage_params({"collision": {"inflate": 1.0}}, stage("collision"))
    with pytest.raises(InputError, match=r"expected a float, got 'big'"):
        stage_params({"collision": {"inflate_diameter_a_um": "big"}}, stage("collision"))
    full = effective_config({"scenario": "x"})
    assert full["scenario"] == "x" and full["collision"] == {"inflate_diameter_a_um": 0.0}
    assert set(full) == {"scenario", "extract", "reconstruct", "track", "collision", "control"}


def test_step_is_immutable_in_use():
    s = Step(1, 2, {"/truth": side_by_side(0.0)})
    t = s.with_message("/collision", "x").without(["/truth"])
    assert set(s.messages) == {"/truth"} and set(t.messages) == {"/collision"}
    assert s.with_message("/collision", None) is s


def test_each_step_gets_the_previous_steps_messages_on_the_declared_topics():
    seen = []
    probe = Stage("probe", "records what it gets of the step before", ("/truth",), ("/probe",), reads_previous=("/collision",))
    stages = [*build_stages(effective_config({}), start="collision", stop="collision"), (probe, lambda step: seen.append(step.previous))]
    steps = [Step(k, 20 * k, {"/truth": side_by_side(10.0 * k, 20 * k, k)}) for k in range(3)]
    run(steps, stages, lambda step: None)
    assert seen[0] == {}  # nothing before the first step
    assert [p["/collision"].frame for p in seen[1:]] == [0, 1]  # the collision report of the step before
    assert seen[2]["/collision"].clearance_um == pytest.approx(10.0, abs=1e-9)  # step 1's gap, exact
    given = {"/collision": "logged"}  # a source that knows the step before (a log) keeps its own
    seen.clear()
    run([Step(5, 100, {"/truth": side_by_side(0.0)}, given)], stages, lambda step: None)
    assert seen == [given]


def test_an_older_logs_flat_extract_keys_are_read_into_their_sub_table():
    old = {"extract": {"search_px": 10.0, "cap_fraction": 0.7, "lost_after_frames": 5, "blur_px": 3.0}}
    params = stage_params(old, stage("extract"))
    assert params["measure"]["search_px"] == 10.0 and params["measure"]["cap_fraction"] == 0.7
    assert params["blur_px"] == 3.0 and "lost_after_frames" not in params  # the track decides when a part is lost now
    with pytest.raises(InputError, match=r"config\['extract'\]\['measure'\]\['search_px'\]: expected a float, got 'x'"):
        stage_params({"extract": {"measure": {"search_px": "x"}}}, stage("extract"))
    with pytest.raises(InputError, match=r"config\['extract'\]\['detect'\]: unknown parameter 'size'"):
        stage_params({"extract": {"detect": {"size": 1}}}, stage("extract"))


def test_a_messages_cylinder_is_the_checked_constructors_to_the_bit():
    import numpy as np

    from pipeline.collision import Cylinder
    from pipeline.loop import pose_cylinder

    rng = np.random.default_rng(7)
    for _ in range(200):
        center, axis = tuple(rng.normal(0.0, 3000.0, 3).tolist()), tuple(rng.normal(0.0, 1.0, 3).tolist())
        diameter = float(rng.uniform(100.0, 5000.0))
        fast, checked = pose_cylinder(center, axis, diameter), Cylinder(np.asarray(center), np.asarray(axis), diameter)
        for name in ("end_center_um", "axis", "_packed"):
            assert getattr(fast, name).tobytes() == getattr(checked, name).tobytes(), name
        assert fast.diameter_um == checked.diameter_um
    with pytest.raises(ValueError, match="axis: expected a non-zero direction"):
        pose_cylinder((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 1000.0)
    with pytest.raises(ValueError, match="diameter_um: expected a number > 0"):
        pose_cylinder((0.0, 0.0, 0.0), (0.0, 0.0, 1.0), 0.0)


def test_the_loop_moves_what_its_first_step_left_out_of_the_collectors_way_until_it_ends():
    import gc

    frozen = []

    def sink(step):
        frozen.append(gc.get_freeze_count())
        if step.frame == 3:
            raise KeyboardInterrupt  # as Ctrl-C would

    assert gc.get_freeze_count() == 0
    with pytest.raises(KeyboardInterrupt):
        run((Step(k, k * 20_000_000) for k in range(10)), [], sink)
    # nothing frozen while the first step ran, every object then alive frozen for the others, none once the loop ended
    assert frozen[0] == 0 and min(frozen[1:]) > 1000 and len(frozen) == 4
    assert gc.get_freeze_count() == 0
