"""The pipeline's JSON messages: validation, JSON round trip, JSON Schemas."""

import dataclasses
import json
import math

import numpy as np
import orjson
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from jsonschema import Draft202012Validator, ValidationError

from microservo.errors import MessageError
from pipeline.collision import Cylinder, detect
from pipeline.messages import (
    MESSAGE_TYPES,
    PARAM_NAMES,
    BodyState,
    CollisionMessage,
    ControlMessage,
    Edge,
    FeaturesMessage,
    ObjectFeatures,
    ObjectPose,
    PosesMessage,
    StageMessage,
    StageState,
)

finite = st.floats(allow_nan=False, allow_infinity=False, width=64)
vec3 = st.tuples(finite, finite, finite)


def poses(t_ns=1_000, frame=3, cov=None):
    return PosesMessage(t_ns, frame, {
        "a": ObjectPose((0.0, 0.0, 0.0), (0.0, 0.0, -1.0), 4000.0, "ok", cov),
        "b": ObjectPose(None, None, 5000.0, "missing"),
    })


def examples():
    """One message of each type, with every kind of field filled."""
    feats = FeaturesMessage(7, 1, {
        "a": ObjectFeatures("ok", (Edge((10.0, 20.0), (10.0, 200.0), 0.3), Edge((50.0, 20.0), (50.0, 200.0), 0.25)), 0.01, (30.0, 20.0), 40.0),
        "b": ObjectFeatures("out_of_view", (), None, None, None),
    })
    collision = CollisionMessage(
        7, 1, "ok", 3, False, 12.5, None, (1.0, 0.0, 0.0), (2000.0, 0.0, 0.0), (2012.5, 0.0, 0.0), "lateral", "lateral",
        {name: (float(k) if k < 4 else None) for k, name in enumerate(PARAM_NAMES)},
    )
    body = BodyState((1.0, 2.0, 3.0), (0.0, 0.0, 1.0))
    control = ControlMessage(7, 1, "detach", body, body, BodyState((0.0, 0.0, 0.0), (0.0, 0.0, 0.0)),
                             (1.0, 0.0, 0.0), (0.0, 2.0, 0.0), (1.0, 2.0, 0.0), True)
    stage = StageMessage(7, 1, "ok", StageState((1.0, 2.0, 3.0), (0.0, 0.0, 0.0)), StageState((1.0, 2.0, 3.5), (0.1, 0.0, 0.0)))
    return [poses(cov=tuple(float(k) for k in range(36))), feats, collision, control, stage]


@pytest.mark.parametrize("message", examples(), ids=lambda m: type(m).__name__)
def test_json_round_trip_through_text(message):
    text = json.dumps(message.to_json(), allow_nan=False)
    assert type(message).from_json(json.loads(text)) == message


@settings(max_examples=60, deadline=None)
@given(t_ns=st.integers(0, 2**63 - 1), frame=st.integers(0, 10**9), end=vec3, axis=vec3, diameter=finite,
       cov=st.none() | st.tuples(*[finite] * 36))
def test_poses_round_trip_any_finite_values(t_ns, frame, end, axis, diameter, cov):
    m = PosesMessage(t_ns, frame, {"a": ObjectPose(end, axis, diameter, "ok", cov), "b": ObjectPose(None, None, None, "missing")})
    back = PosesMessage.from_json(json.loads(json.dumps(m.to_json(), allow_nan=False)))
    assert back == m
    # the exact bits survive JSON (shortest round-trip repr), -0.0 included
    assert [math.copysign(1.0, x) for x in back.objects["a"].end_center_um] == [math.copysign(1.0, x) for x in end]


def test_construction_converts_arrays_and_numpy_scalars():
    p = ObjectPose(np.array([1, 2, 3]), np.array([0.0, 0.0, 1.0]), np.float32(4.5), "ok")
    assert p.end_center_um == (1.0, 2.0, 3.0)
    assert all(type(x) is float for x in (*p.end_center_um, *p.axis, p.diameter_um))
    m = PosesMessage(np.int64(5), np.int32(2), {"a": p, "b": p})
    assert type(m.t_ns) is int and type(m.frame) is int
    assert json.dumps(m.to_json())  # plain JSON types only


def test_fields_without_a_value_are_left_out_not_written_as_null():
    d = poses().to_json()
    assert "cov" not in d["objects"]["a"]
    assert set(d["objects"]["b"]) == {"diameter_um", "status"}
    d = CollisionMessage.unavailable(t_ns=1, frame=0, status="no_pose_b").to_json()
    assert d == {"t_ns": 1, "frame": 0, "status": "no_pose_b", "params": {}}
    assert "null" not in json.dumps([m.to_json() for m in examples()])


def test_logs_that_wrote_null_still_read():
    # the form logs had before fields without a value were left out: every nullable field written as null
    old = {"t_ns": 1, "frame": 0, "status": "no_pose_b", "case": None, "contact": None, "clearance_um": None,
           "contact_point_um": None, "normal": None, "witness_a_um": None, "witness_b_um": None, "feature_a": None,
           "feature_b": None, "params": dict.fromkeys(PARAM_NAMES)}
    assert CollisionMessage.from_json(old) == CollisionMessage.unavailable(t_ns=1, frame=0, status="no_pose_b")
    pose = {"t_ns": 1, "frame": 0, "objects": {n: {"end_center_um": None, "axis": None, "diameter_um": None, "status": "missing"}
                                               for n in ("a", "b")}}
    assert PosesMessage.from_json(pose).objects["a"] == ObjectPose(None, None, None, "missing")


@pytest.mark.parametrize(
    "edit, field, words",
    [
        (lambda d: d.pop("frame"), "PosesMessage", "missing field 'frame'"),
        (lambda d: d.update(extra=1), "PosesMessage", "unknown field 'extra'"),
        (lambda d: d.update(t_ns=1.5), "PosesMessage.t_ns", "expected an integer, found 1.5"),
        (lambda d: d.update(frame=True), "PosesMessage.frame", "expected an integer, found True"),
        (lambda d: d["objects"]["a"].update(axis=[0, 1]), "PosesMessage.objects.a.axis", "expected an array of 3 numbers, found 2 elements"),
        (lambda d: d["objects"]["a"].update(axis=[0, "x", 1]), "PosesMessage.objects.a.axis[1]", "expected a number, found 'x'"),
        (lambda d: d["objects"]["a"].update(diameter_um=float("inf")), "PosesMessage.objects.a.diameter_um", "expected a finite number, found inf"),
        (lambda d: d["objects"]["a"].update(end_center_um=None), "PosesMessage.objects.a.end_center_um", "expected a value when status is 'ok'"),
        (lambda d: d["objects"].pop("b"), "PosesMessage.objects", "expected keys a, b, found keys a"),
        (lambda d: d["objects"]["a"].update(status=None), "PosesMessage.objects.a.status", "expected a string, found null"),
        (lambda d: d.update(objects=[1, 2]), "PosesMessage.objects", "expected an object with keys a, b"),
    ],
)
def test_from_json_names_the_field_with_expected_and_found(edit, field, words):
    d = poses().to_json()
    edit(d)
    with pytest.raises(MessageError) as info:
        PosesMessage.from_json(d)
    assert str(info.value).startswith(field + ":")
    assert words in str(info.value)


def test_constructor_validates_like_from_json():
    with pytest.raises(MessageError, match=r"ObjectPose.axis: expected an array of 3 numbers"):
        ObjectPose((0.0, 0.0, 0.0), (1.0, 0.0), 10.0, "ok")
    with pytest.raises(MessageError, match=r"CollisionMessage.params: expected some of keys delta1, .* found keys delta13"):
        CollisionMessage(0, 0, "no_pose_a", None, None, None, None, None, None, None, None, None, params={"delta13": 1.0})


@pytest.mark.parametrize(
    "value, words",
    [
        (np.array([0.0, np.nan, 1.0]), "ObjectPose.end_center_um[1]: expected a finite number, found nan"),
        (np.array([0.0, 0.0, np.inf]), "ObjectPose.end_center_um[2]: expected a finite number, found inf"),
        ((1.0, -np.inf, 0.0), "ObjectPose.end_center_um[1]: expected a finite number, found -inf"),
        (np.zeros((3, 1)), "ObjectPose.end_center_um[0]: expected a number, found array([0.])"),
        (np.zeros(4), "ObjectPose.end_center_um: expected an array of 3 numbers, found 4 elements"),
        ((1.0, 2.0), "ObjectPose.end_center_um: expected an array of 3 numbers, found 2 elements"),
    ],
)
def test_constructor_refuses_non_finite_and_misshapen_vectors_of_every_form(value, words):
    # arrays and tuples of floats are taken without the converter's calls (messages.py's generated checks): each way
    # in must still refuse what the converter refuses, with its words
    with pytest.raises(MessageError) as info:
        ObjectPose(value, (0.0, 0.0, 1.0), 10.0, "ok")
    assert str(info.value).startswith(words)


def test_constructor_takes_every_form_as_from_json_does():
    # ints, numpy scalars and float32 inside tuples and dicts become floats; a keyed dict is copied in its keys' order
    raw = {"b": ObjectPose(None, None, None, "missing"), "a": ObjectPose((1, np.float64(2.0), np.float32(0.5)), [0, 0, 1], 3, "ok")}
    m = PosesMessage(1, 0, raw)
    assert list(m.objects) == ["a", "b"] and m.objects is not raw
    assert m.objects["a"].end_center_um == (1.0, 2.0, 0.5) and all(type(x) is float for x in m.objects["a"].end_center_um)
    assert type(m.objects["a"].diameter_um) is float
    assert PosesMessage.from_json(json.loads(json.dumps(m.to_json()))) == m
    same = {"a": raw["a"], "b": raw["b"]}
    assert PosesMessage(1, 0, same).objects is not same  # the message keeps its own dict whatever it was given
    with pytest.raises(MessageError, match=r"^ObjectPose.diameter_um: expected a finite number, found nan$"):
        ObjectPose(None, None, np.float64("nan"), "missing")
    with pytest.raises(MessageError, match=r"^CollisionMessage.params.delta2: expected a finite number, found inf$"):
        CollisionMessage(0, 0, "no_pose_a", None, None, None, None, None, None, None, None, None, params={"delta2": math.inf})


def _fields_of(message) -> tuple:
    """Every field of a record, nested records as their fields: the constructor's and ``own``'s results compared with
    their types (``==`` would take 1 for 1.0)."""
    def value(v):
        if dataclasses.is_dataclass(v):
            return (type(v).__name__, _fields_of(v))
        if isinstance(v, dict):
            return tuple((k, value(x)) for k, x in v.items())
        if isinstance(v, tuple):
            return tuple((type(x), x) for x in v)
        return (type(v), v)
    return tuple((f.name, value(getattr(message, f.name))) for f in dataclasses.fields(message))


@pytest.mark.parametrize("message", examples(), ids=lambda m: type(m).__name__)
def test_own_builds_the_constructors_record_of_the_pipelines_values(message):
    # the stages' own values (floats, float arrays, records, keyed dicts in order): own makes the very record the
    # constructor makes, arrays as tuples of floats, and the same JSON
    def arrays(v):
        return np.array(v) if isinstance(v, tuple) and v and all(type(x) is float for x in v) else v
    args = {f.name: arrays(getattr(message, f.name)) for f in dataclasses.fields(message)}
    own = type(message).own(**args)
    assert _fields_of(own) == _fields_of(message) == _fields_of(type(message)(**args))
    assert orjson.dumps(own.to_json()) == orjson.dumps(message.to_json())


def test_own_refuses_a_non_finite_vector_and_a_broken_rule_with_the_constructors_words():
    # own does not look at the types, but every vector is still checked finite (records hold finite numbers only, which
    # the log's JSON relies on): a non-finite vector goes to the constructor and its error
    with pytest.raises(MessageError, match=r"^ObjectPose.axis\[2\]: expected a finite number, found nan$"):
        ObjectPose.own(np.zeros(3), np.array([0.0, 0.0, np.nan]), 10.0, "ok")
    with pytest.raises(MessageError, match=r"^BodyState.end_center_um\[0\]: expected a finite number, found inf$"):
        BodyState.own((math.inf, 0.0, 0.0), (0.0, 0.0, 1.0))
    assert ObjectPose.own(None, None, 10.0, "missing").end_center_um is None
    # and the record's own rules, as the constructor words them
    with pytest.raises(MessageError, match=r"^ObjectPose.diameter_um: expected a value when status is 'ok', found no value$"):
        ObjectPose.own(np.zeros(3), np.array([0.0, 0.0, 1.0]), None, "ok")


def test_collision_report_converts_both_ways():
    # b's end 300 um above a's end disk, coaxial: apart, clearance 300 um by construction
    report = detect(Cylinder((0, 0, 0), (0, 0, -1), 4000.0), Cylinder((0, 0, 300), (0, 0, 1), 5000.0))
    m = CollisionMessage.from_report(report, t_ns=42, frame=2)
    assert (m.t_ns, m.frame, m.status, m.contact) == (42, 2, "ok", False)
    assert m.clearance_um == pytest.approx(300.0, abs=1e-9)  # exact kernel: distance exact to rounding
    assert m.contact_point_um is None
    assert set(m.params) == set(PARAM_NAMES)
    assert {k for k, v in m.params.items() if v is not None} == set(report.params)
    back = CollisionMessage.from_json(json.loads(json.dumps(m.to_json()))).to_report()
    assert (back.case, back.contact, back.clearance_um, back.params) == (report.case, report.contact, report.clearance_um, report.params)
    np.testing.assert_array_equal(back.normal, report.normal)
    np.testing.assert_array_equal(back.witness_b_um, report.witness_b_um)


def test_unavailable_collision_has_only_nulls_and_no_report():
    m = CollisionMessage.unavailable(t_ns=1, frame=0, status="no_pose_b")
    assert all(v is None for v in m.params.values()) and m.case is None and m.contact is None
    with pytest.raises(ValueError, match="status 'ok'"):
        m.to_report()


# -- JSON Schemas ---------------------------------------------------------------------

# Foxglove's JSON Schema parser (foxglove/studio packages/mcap-support/src/parseJsonSchema.ts)
# accepts one "type" string per property among these, and arrays of primitives or objects only.
_FOXGLOVE_TYPES = {"boolean", "string", "number", "integer", "object", "array"}


def _check_foxglove_subset(schema, path):
    assert schema["type"] == "object", path
    for name, prop in schema["properties"].items():
        assert isinstance(prop.get("type"), str) and prop["type"] in _FOXGLOVE_TYPES, f"{path}.{name}"
        if prop["type"] == "object":
            _check_foxglove_subset(prop, f"{path}.{name}")
        if prop["type"] == "array":
            assert prop["items"]["type"] != "array", f"{path}.{name}: array of arrays"
            if prop["items"]["type"] == "object":
                _check_foxglove_subset(prop["items"], f"{path}.{name}[]")
    assert set(schema.get("required", [])) <= set(schema["properties"]), path




@pytest.mark.parametrize("cls", list(MESSAGE_TYPES.values()), ids=lambda c: c.__name__)
def test_schema_is_in_the_subset_foxglove_parses(cls):
    schema = cls.json_schema()
    assert schema["title"] == f"microservo.{cls.__name__}"
    assert {"t_ns", "frame"} <= set(schema["required"])
    _check_foxglove_subset(schema, cls.__name__)
    json.dumps(schema)


@pytest.mark.parametrize("message", [*examples(), CollisionMessage.unavailable(t_ns=1, frame=0, status="no_pose_a")],
                         ids=lambda m: type(m).__name__)
def test_messages_validate_against_their_schema(message):
    schema = type(message).json_schema()
    Draft202012Validator.check_schema(schema)
    Draft202012Validator(schema).validate(message.to_json())


def test_the_schema_refuses_null():
    # the validator is not lenient: a null where a number is declared fails, as in the logs before this rule
    d = CollisionMessage.unavailable(t_ns=1, frame=0, status="no_pose_a").to_json() | {"clearance_um": None}
    with pytest.raises(ValidationError, match="None is not of type 'number'"):
        Draft202012Validator(CollisionMessage.json_schema()).validate(d)
