"""The pipeline's JSON messages: one frozen dataclass per record of DESIGN.md's topic table.

Every message carries ``t_ns`` (integer nanoseconds, the MCAP ``log_time`` of
its step) and ``frame`` (the step's frame index).  Each class has

* ``to_json() -> dict`` — plain JSON values (lists, not tuples);
* ``from_json(d)`` — the inverse, which validates every field and raises
  :class:`~microservo.errors.MessageError` naming the field with expected vs
  found;
* ``json_schema() -> dict`` — the JSON Schema written on the MCAP channel, so
  the Foxglove app knows every field (and the Plot panel completes paths such
  as ``/collision.clearance_um`` or ``/pose/raw.objects.a.end_center_um[2]``).

Constructing a message from Python validates and converts the same way:
arrays become tuples of floats, numpy scalars become Python numbers, nested
dicts become the nested dataclasses.  The stages' own outputs, built at every
step from values the pipeline computed itself, skip that: ``Cls.own(...)``
(:meth:`Record.own`) takes the constructor's arguments, turns float arrays into
tuples and checks only that every vector is finite and the fields' rules
(a pose with status ``ok`` has its values), not the types.  What a user or a file
hands in goes through the constructor (or :meth:`Record.from_json`).

Field conventions
-----------------
* Vectors are fixed-length tuples of floats: ``end_center_um`` and ``axis``
  in world coordinates (µm / unitless, DESIGN.md's cylinder convention),
  image points ``(u, v)`` in pixels.
* A field without a value is left out of the JSON, never written as ``null``:
  a *nullable* field (type ``X | None`` without a default) must be given when
  the message is built, e.g. ``contact_point_um`` (None when the parts are
  apart) or a Δ parameter of ``params`` the detector did not compute; an
  *optional* field (default ``None``) may be omitted, e.g. ``cov`` in ground
  truth poses.  :meth:`Record.from_json` takes an absent field and an
  explicit ``null`` alike as no value, so logs written before this rule
  (which wrote ``null``) still read.
* ``status`` is ``"ok"`` or a short word saying why a record has no value
  (e.g. ``"missing"``, ``"no_pose"``).

JSON Schemas
------------
The schemas use the subset of JSON Schema that the Foxglove app parses into
message definitions: each property has exactly one ``"type"`` (the app's
parser refuses type unions such as ``["number", "null"]``) and arrays hold
numbers or objects, never arrays (a 6×6 covariance is therefore a flat,
row-major list of 36 numbers).  A property that can lack a value is declared
with its type, left out of ``"required"`` and says when it is absent in its
description; so every message validates against its channel's schema (draft
2020-12).  :meth:`from_json` enforces the exact rules.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import types
import typing
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Annotated, ClassVar, TypeVar

import numpy as np

from microservo.errors import MessageError
from pipeline.collision import PARAM_NAMES, CollisionReport

__all__ = [
    "OBJECTS",
    "PARAM_NAMES",
    "Record",
    "ObjectPose",
    "PosesMessage",
    "Edge",
    "ObjectFeatures",
    "FeaturesMessage",
    "CollisionMessage",
    "BodyState",
    "ControlMessage",
    "StageState",
    "StageMessage",
    "MESSAGE_TYPES",
]

#: The two objects of every scene: a on the lower platform, b in the gripper.
OBJECTS = ("a", "b")

_R = TypeVar("_R", bound="Record")


@dataclass(frozen=True)
class _Length:
    """Annotation: a tuple of exactly ``n`` elements."""

    n: int


@dataclass(frozen=True)
class _Keys:
    """Annotation: a dict with exactly these keys."""

    names: tuple[str, ...]


Vec2 = Annotated[tuple[float, ...], _Length(2)]
Vec3 = Annotated[tuple[float, ...], _Length(3)]
Cov2 = Annotated[tuple[float, ...], _Length(4)]
Cov6 = Annotated[tuple[float, ...], _Length(36)]


class Record:
    """Base of the message dataclasses: validation, JSON and JSON Schema from the field types.

    Subclasses are frozen dataclasses whose field types are ``int``,
    ``float``, ``bool``, ``str``, the tuple aliases above, ``tuple[R, ...]`` of
    a record type ``R``, a record type, a keyed dict ``Annotated[dict[str, X],
    _Keys(...)]``, or ``X | None``.  A subclass may override :meth:`_check` for
    rules that involve several fields.
    """

    #: One-line description of each field, used in the JSON Schema.
    FIELD_DOCS: ClassVar[dict[str, str]] = {}

    def __post_init__(self) -> None:
        _compiled(type(self))[0](self)

    def _check(self, path: str) -> None:
        """Raise :class:`MessageError` if the fields contradict each other."""

    def to_json(self) -> dict:
        """The message as plain JSON values (fields without a value left out)."""
        return _compiled(type(self))[1](self)

    @classmethod
    def own(cls: type[_R], *args, **kwargs) -> _R:
        """The message of values the pipeline computed itself, at every step (its stages' outputs): without the checks.

        Takes the constructor's arguments.  A float vector given as a float
        ndarray becomes a tuple, as the constructor makes it, and every vector
        is still checked finite (a non-finite one goes to the constructor, which
        raises its error), and so are the fields' rules (:meth:`_check`, e.g.
        a pose with status ``ok`` has its values); the types are not looked
        at: the fields must already be what the constructor would make of
        them (floats, not numpy scalars; records; keyed dicts in the order of
        their keys).  Values that come from outside the pipeline (a user's, a
        file's) go through the constructor.
        """
        return _compiled(cls)[2](cls, *args, **kwargs)

    @classmethod
    def from_json(cls, d, path: str | None = None):
        """Build the message from JSON values, validating every field.

        Parameters
        ----------
        d : dict
            As produced by :meth:`to_json` (or parsed from a log).
        path : str, optional
            Where ``d`` came from, prefixed to error messages (default: the class name).

        Raises
        ------
        MessageError
            If a field is missing, unknown, of the wrong type or shape, or not finite.
        """
        path = path or cls.__name__
        if not isinstance(d, Mapping):
            raise MessageError(f"{path}: expected a JSON object, found {_show(d)}")
        plan = _plan(cls)
        names = {name for name, *_ in plan}
        unknown = sorted(set(d) - names)
        if unknown:
            raise MessageError(f"{path}: unknown field {unknown[0]!r} (expected fields: {', '.join(sorted(names))})")
        values = {}
        for name, nullable, convert, _ in plan:
            if name in d:
                values[name] = convert(d[name], f"{path}.{name}")
            elif nullable:
                values[name] = None
            else:
                raise MessageError(f"{path}: missing field {name!r}")
        obj = object.__new__(cls)
        for name, value in values.items():
            object.__setattr__(obj, name, value)
        obj._check(path)
        return obj

    @classmethod
    def json_schema(cls) -> dict:
        """The JSON Schema of the message (titled ``microservo.<ClassName>``)."""
        schema = _object_schema(cls)
        schema["title"] = f"microservo.{cls.__name__}"
        schema["$schema"] = "https://json-schema.org/draft/2020-12/schema"
        return schema


# ---------------------------------------------------------------------------
# Poses: /pose/raw, /pose/filtered, /truth
# ---------------------------------------------------------------------------


@dataclass(frozen=True)
class ObjectPose(Record):
    """The pose of one cylinder (DESIGN.md's convention) and how it was obtained.

    The covariance ``cov`` is the 6×6 covariance of ``(end_center_um, axis)``,
    i.e. of the vector ``(x_um, y_um, z_um, axis_x, axis_y, axis_z)``, stored
    row-major as 36 numbers (units µm², µm and 1).  Because ``axis`` is a unit
    vector the axis block has rank 2 (no variance along the axis itself).
    Estimates carry it; ground truth leaves it out.
    """

    end_center_um: Vec3 | None
    axis: Vec3 | None
    diameter_um: float | None
    status: str
    cov: Cov6 | None = None
    velocity_um_s: Vec3 | None = None
    axis_rate_per_s: Vec3 | None = None

    FIELD_DOCS: ClassVar[dict[str, str]] = {
        "end_center_um": "centre of the end disk facing the other object, world µm; absent unless status is ok",
        "axis": "unit axis from the end disk into the body; absent unless status is ok",
        "diameter_um": "diameter in µm; absent when unknown",
        "status": "ok, or why there is no pose (e.g. missing, out_of_view)",
        "cov": "6x6 covariance of (end_center_um, axis), row-major, 36 numbers; estimates only",
        "velocity_um_s": "rate of the end centre, µm/s; filtered estimates only",
        "axis_rate_per_s": "rate of the axis, 1/s; filtered estimates only",
    }

    def _check(self, path: str) -> None:
        if self.status == "ok":
            for name in ("end_center_um", "axis", "diameter_um"):
                if getattr(self, name) is None:
                    raise MessageError(f"{path}.{name}: expected a value when status is 'ok', found no value")


@dataclass(frozen=True)
class PosesMessage(Record):
    """Both objects' poses at one step: ``/pose/raw``, ``/pose/filtered`` and ``/truth``."""

    t_ns: int
    frame: int
    objects: Annotated[dict[str, ObjectPose], _Keys(OBJECTS)]

    FIELD_DOCS: ClassVar[dict[str, str]] = {
        "t_ns": "time of the step, integer ns (the MCAP log_time)",
        "frame": "frame index of the step",
        "objects": "object name (a, b) -> pose",
    }


# ---------------------------------------------------------------------------
# Image features: /cam_i/features, /cam_j/features
# ---------------------------------------------------------------------------


@dataclass(frozen=True)
class Edge(Record):
    """One fitted limb line of a silhouette, as a segment in pixels.

    ``p0_px`` is the segment's end at the object's end disk, ``p1_px`` the end
    further into the body, so the axis drawn in an overlay is the mean of the
    two edges of an object.
    """

    p0_px: Vec2
    p1_px: Vec2
    residual_px: float

    FIELD_DOCS: ClassVar[dict[str, str]] = {
        "p0_px": "segment end at the object's end disk, (u, v) px",
        "p1_px": "segment end further into the body, (u, v) px",
        "residual_px": "RMS distance of the edge points from the fitted line, px",
    }


@dataclass(frozen=True)
class ObjectFeatures(Record):
    """What one view shows of one object: its two limb lines, axis angle, end point and diameter.

    ``status`` is ``ok`` when everything was measured.  Otherwise the fields
    hold what was measured (e.g. the axis of an object whose end is hidden by
    the other object, ``partly_blocked`` without ``end_point_px``) and
    no value for the rest; :mod:`pipeline.extract` lists the status words.  The
    optional uncertainty fields come from the fits' residuals (px, rad).
    """

    status: str
    edges: tuple[Edge, ...]
    phi_rad: float | None
    end_point_px: Vec2 | None
    diameter_px: float | None
    end_cov_px: Cov2 | None = None
    phi_std_rad: float | None = None
    diameter_std_px: float | None = None
    axis_point_px: Vec2 | None = None
    axis_offset_std_px: float | None = None
    cap_points: int | None = None
    blur_px: float | None = None

    FIELD_DOCS: ClassVar[dict[str, str]] = {
        "status": "ok, or why the object was not (fully) measured in this view",
        "edges": "the fitted limb lines (two when status is ok)",
        "phi_rad": "the view's axis angle, the paper's phi (DESIGN.md, Table I); absent when the axis was not measured",
        "end_point_px": "image of the end centre, (u, v) px; absent when the end was not measured",
        "diameter_px": "apparent diameter (distance between the limbs), px; absent when not measured",
        "end_cov_px": "2x2 covariance of end_point_px, row-major, px^2",
        "phi_std_rad": "standard deviation of phi_rad",
        "diameter_std_px": "standard deviation of diameter_px",
        "axis_point_px": "a point of the image axis (the limbs' mid-line), (u, v) px",
        "axis_offset_std_px": "standard deviation of axis_point_px across the axis, px",
        "cap_points": "edge points of the end cap fitted for end_point_px",
        "blur_px": "edge blur of the limbs, px: this frame's, else the one measured before (the next frame's area window)",
    }


@dataclass(frozen=True)
class FeaturesMessage(Record):
    """The features one camera's image yields at one step."""

    t_ns: int
    frame: int
    objects: Annotated[dict[str, ObjectFeatures], _Keys(OBJECTS)]

    FIELD_DOCS: ClassVar[dict[str, str]] = PosesMessage.FIELD_DOCS | {"objects": "object name (a, b) -> features"}


# ---------------------------------------------------------------------------
# Collision: /collision
# ---------------------------------------------------------------------------


@dataclass(frozen=True)
class CollisionMessage(Record):
    """The projection collision detector's verdict on a and b at one step.

    Built from a :class:`pipeline.collision.CollisionReport` by
    :meth:`from_report`.  When the stage could not run (a pose missing),
    ``status`` says why and every other field is absent.
    """

    t_ns: int
    frame: int
    status: str
    case: int | None
    contact: bool | None
    clearance_um: float | None
    contact_point_um: Vec3 | None
    normal: Vec3 | None
    witness_a_um: Vec3 | None
    witness_b_um: Vec3 | None
    feature_a: str | None
    feature_b: str | None
    params: Annotated[dict[str, float | None], _Keys(PARAM_NAMES)]
    diameter_a_um: float | None = None

    FIELD_DOCS: ClassVar[dict[str, str]] = PosesMessage.FIELD_DOCS | {
        "status": "ok, or why the detector did not run (e.g. no_pose_a)",
        "case": "the paper's case 1..11",
        "contact": "true when the parts touch or overlap",
        "clearance_um": "distance when apart, minus the penetration depth in contact, µm",
        "contact_point_um": "contact point relative to a's end centre, µm; absent when apart",
        "normal": "unit normal from a towards b",
        "witness_a_um": "closest (deepest) point on a, world µm",
        "witness_b_um": "closest (deepest) point on b, world µm",
        "feature_a": "where a's witness lies: face, rim or lateral",
        "feature_b": "where b's witness lies: face, rim or lateral",
        "params": "the paper's Δ1..Δ12; those not computed are absent",
        "diameter_a_um": "a's diameter as the detector used it (enlarged for protection), µm",
    }

    def _check(self, path: str) -> None:
        if self.status == "ok":
            for name in ("case", "contact", "clearance_um", "normal", "witness_a_um", "witness_b_um", "feature_a", "feature_b"):
                if getattr(self, name) is None:
                    raise MessageError(f"{path}.{name}: expected a value when status is 'ok', found no value")

    @classmethod
    def from_report(cls, report, *, t_ns: int, frame: int, diameter_a_um: float | None = None) -> CollisionMessage:
        """The message of a :class:`pipeline.collision.CollisionReport` at step (t_ns, frame).

        Δ parameters the detector did not compute (NaN in ``report.deltas``) have no value.  The report is the
        detector's own (its fields Python's ints, bools, floats and float arrays): the message is built with
        :meth:`Record.own`.
        """
        return cls.own(
            t_ns=t_ns,
            frame=frame,
            status="ok",
            case=report.case,
            contact=report.contact,
            clearance_um=report.clearance_um,
            contact_point_um=report.contact_point_um,
            normal=report.normal,
            witness_a_um=report.witness_a_um,
            witness_b_um=report.witness_b_um,
            feature_a=report.feature_a,
            feature_b=report.feature_b,
            params=dict(zip(PARAM_NAMES, [None if v != v else v for v in report.deltas.tolist()])),  # v != v: NaN
            diameter_a_um=diameter_a_um,
        )

    def to_report(self):
        """The :class:`pipeline.collision.CollisionReport` this message records (status must be ok).

        Δ parameters without a value become NaN in ``deltas`` (not reached), as the detector writes them.
        """
        if self.status != "ok":
            raise ValueError(f"to_report: expected a message with status 'ok', got status {self.status!r}")
        return CollisionReport(
            case=self.case,
            contact=self.contact,
            clearance_um=self.clearance_um,
            contact_point_um=None if self.contact_point_um is None else np.array(self.contact_point_um),
            deltas=np.array([np.nan if self.params[k] is None else self.params[k] for k in PARAM_NAMES]),
            normal=np.array(self.normal),
            witness_a_um=np.array(self.witness_a_um),
            witness_b_um=np.array(self.witness_b_um),
            feature_a=self.feature_a,
            feature_b=self.feature_b,
        )

    @classmethod
    def unavailable(cls, *, t_ns: int, frame: int, status: str) -> CollisionMessage:
        """The message of a step at which the detector could not run, saying why."""
        return cls(
            t_ns=t_ns, frame=frame, status=status, case=None, contact=None, clearance_um=None,
            contact_point_um=None, normal=None, witness_a_um=None, witness_b_um=None, feature_a=None, feature_b=None,
            params=dict.fromkeys(PARAM_NAMES),
        )


# ---------------------------------------------------------------------------
# Control: /control
# ---------------------------------------------------------------------------


@dataclass(frozen=True)
class BodyState(Record):
    """Object b's state as the controller sees it: end centre and axis.

    In ``ControlMessage.error`` the same two fields hold the component-wise
    difference x − x_d (so ``axis`` there is not a unit vector).
    """

    end_center_um: Vec3
    axis: Vec3

    FIELD_DOCS: ClassVar[dict[str, str]] = {
        "end_center_um": "end centre of b, world µm",
        "axis": "axis of b (in error: the difference of axes)",
    }


@dataclass(frozen=True)
class ControlMessage(Record):
    """The detach controller's output at one step (the paper's Section III).

    ``u = u_a + u_d`` (the paper's (38)): the attraction command ``u_a`` and
    the detach command ``u_d``, translational, world frame, in the stage's
    command units (µm/s).
    """

    t_ns: int
    frame: int
    mode: str
    state: BodyState
    desired: BodyState
    error: BodyState
    u_a: Vec3
    u_d: Vec3
    u: Vec3
    detach_active: bool
    u_tilt_rad_s: Vec2 | None = None
    barrier_active: bool | None = None
    hold_reason: str | None = None

    FIELD_DOCS: ClassVar[dict[str, str]] = PosesMessage.FIELD_DOCS | {
        "mode": "controller mode (e.g. attract, detach, hold)",
        "state": "current state x of b",
        "desired": "desired state x_d of b",
        "error": "x - x_d, component-wise",
        "u_a": "attraction command, world, µm/s",
        "u_d": "detach command, world, µm/s",
        "u": "u_a + u_d, world, µm/s",
        "detach_active": "true while the detach term is non-zero",
        "u_tilt_rad_s": "the command's two tilt rates (theta_x, theta_y), rad/s",
        "barrier_active": "true while the avoid mode's safety filter changes the command",
        "hold_reason": "why the stage holds (mode hold): no_estimate_a/b, lost_a/b, axis_down_b, no_diameter_a; null otherwise",
    }


# ---------------------------------------------------------------------------
# Stage: /stage
# ---------------------------------------------------------------------------


@dataclass(frozen=True)
class StageState(Record):
    """Position, velocity and tilts of the 5-DOF stage carrying b, world frame (:mod:`pipeline.motion_stage`)."""

    position_um: Vec3
    velocity_um_s: Vec3
    tilt_rad: Vec2 | None = None
    tilt_rate_rad_s: Vec2 | None = None

    FIELD_DOCS: ClassVar[dict[str, str]] = {
        "position_um": "stage position (b's end centre), world µm",
        "velocity_um_s": "stage velocity, world µm/s",
        "tilt_rad": "tilts (theta_x, theta_y) of b's axis about world x and y, rad",
        "tilt_rate_rad_s": "tilt rates, rad/s",
    }


@dataclass(frozen=True)
class StageMessage(Record):
    """The commanded and the actual stage state at one step."""

    t_ns: int
    frame: int
    status: str
    commanded: StageState
    actual: StageState

    FIELD_DOCS: ClassVar[dict[str, str]] = PosesMessage.FIELD_DOCS | {
        "status": "ok, or the stage's fault (e.g. limit, timeout)",
        "commanded": "state the stage was commanded to",
        "actual": "state the stage reports",
    }


#: Schema name (``microservo.<ClassName>``) -> message class, for decoding logs.
MESSAGE_TYPES: dict[str, type[Record]] = {
    f"microservo.{c.__name__}": c
    for c in (PosesMessage, FeaturesMessage, CollisionMessage, ControlMessage, StageMessage)
}


# ---------------------------------------------------------------------------
# The field-type machinery
# ---------------------------------------------------------------------------

@functools.cache
def _fields(cls) -> list:
    """``[(dataclasses.Field, resolved type)]`` of a record class, cached."""
    hints = typing.get_type_hints(cls, include_extras=True)
    return [(f, hints[f.name]) for f in dataclasses.fields(cls)]


def _build_plan(cls: type) -> list:
    """``[(field name, nullable, converter, error path)]`` of a record class (cached: :data:`_plan`).

    Built once per class: :meth:`Record.from_json` and the generated construction
    (:func:`_compiled`) run at every message and only look their field types up here.
    """
    return [(f.name, _split_optional(tp)[1], _coercer(tp), f"{cls.__name__}.{f.name}") for f, tp in _fields(cls)]


#: :func:`_build_plan` cached per class; typed as a plain function of a class (mypy takes a class object for its
#: instances when it checks ``functools.cache``'s Hashable argument)
_plan: Callable[[type], list] = functools.cache(_build_plan)


def _compile(cls: type) -> tuple[Callable, Callable, Callable]:
    """``(post_init, to_json, own)`` of a record class: Python source generated from its plan (cached: :data:`_compiled`).

    Messages are built and serialised at every step of a run.  The generated
    functions do per field what the plan's converter and emitter do, without
    their calls for the common cases: a value already in its converted form
    (a finite float, an int, a str, a bool, a record of the field's class, a
    keyed dict of those, a tuple of finite floats) is kept as it is, a float
    ndarray of the right shape becomes a tuple; anything else goes through the
    plan's converter, which converts it or raises its error.  :meth:`Record.own` sets the fields as given
    (float ndarrays become tuples) and only checks that every vector is finite and the record's own rules (``_check``).

    The three are set on the class itself as its ``__post_init__``, ``to_json`` and ``own``, so that a message's
    construction calls its own directly; each hands an instance of another class (a subclass) to that class's own.
    """
    env: dict[str, object] = {"_set": object.__setattr__, "_ndarray": np.ndarray, "_new": object.__new__, "_cls": cls,
                              "_of": lambda other: _compiled(other)}
    init = ["def post_init(self):", "    if type(self) is not _cls:", "        return _of(type(self))[0](self)"]
    emit = ["def to_json(self):", "    if type(self) is not _cls:", "        return _of(type(self))[1](self)", "    out = {}"]
    params = []
    for f, _ in _fields(cls):
        if f.default is dataclasses.MISSING:
            params.append(f.name)
        elif f.default is None:
            params.append(f"{f.name}=None")
        else:
            raise TypeError(f"{cls.__name__}.{f.name}: a record field's default is None (or it has none)")
    names = [f.name for f, _ in _fields(cls)]
    own = [f"def own(cls, {', '.join(params)}):", "    if cls is not _cls:", f"        return _of(cls)[2](cls, {', '.join(names)})"]
    for k, ((name, nullable, converter, path), (_, tp)) in enumerate(zip(_plan(cls), _fields(cls))):
        inner = _split_optional(tp)[0]
        env[f"conv{k}"], env[f"emit{k}"], env[f"type{k}"] = converter, _emitter(tp), inner
        convert = f"_set(self, {name!r}, conv{k}(v, {path!r}))"
        init += [f"    v = self.{name}", "    if v is None:", f"        {'pass' if nullable else convert}"]
        length = _vector_length(inner)
        if length is not None:
            # a finite sum: every element is finite (a NaN or an infinity makes it NaN or infinite; an overflow goes the
            # converter's way, which takes it)
            env[f"floats{k}"] = (float,) * length
            init += [f"    elif type(v) is _ndarray and v.shape == ({length},) and v.dtype.kind == 'f':",
                     "        t = tuple(v.tolist())",
                     f"        _set(self, {name!r}, t if (s := sum(t)) - s == 0.0 else conv{k}(v, {path!r}))",
                     f"    elif not (type(v) is tuple and tuple(map(type, v)) == floats{k} and (s := sum(v)) - s == 0.0):",
                     f"        {convert}"]
            own += [f"    if type({name}) is _ndarray:", f"        {name} = tuple({name}.tolist())",
                    f"    if {name} is not None and (s := sum({name})) - s != 0.0:",
                    f"        return cls({', '.join(names)})"]
        else:
            test, keep = _fast_test(inner, f"type{k}", env, k)
            if test is not None:
                init += [f"    elif {test}:", f"        {keep.format(name=repr(name))}"]
            init += ["    else:", f"        {convert}"]
        value = "v" if inner in _JSON_TYPES else "list(v)" if length is not None else f"emit{k}(v)"
        emit += [f"    v = self.{name}"] + (["    if v is not None:", f"        out[{name!r}] = {value}"] if nullable
                                            else [f"    out[{name!r}] = {value}"])
    init.append(f"    self._check({cls.__name__!r})")
    emit.append("    return out")
    own += ["    self = _new(cls)"] + [f"    _set(self, {name!r}, {name})" for name in names]
    own += [f"    self._check({cls.__name__!r})", "    return self"]
    exec(compile("\n".join(init + emit + own), f"<microservo.{cls.__name__} fields>", "exec"), env)
    post_init, to_json, own_of = (typing.cast(Callable, env[name]) for name in ("post_init", "to_json", "own"))
    for name, function in (("__post_init__", post_init), ("to_json", to_json), ("own", classmethod(own_of))):
        setattr(cls, name, function)
    return post_init, to_json, own_of


#: :func:`_compile` cached per class (typed as :data:`_plan` is)
_compiled: Callable[[type], tuple[Callable, Callable, Callable]] = functools.cache(_compile)


def _vector_length(tp) -> int | None:
    """``n`` of a float vector type ``Annotated[tuple[float, ...], _Length(n)]``, else None."""
    if typing.get_origin(tp) is Annotated:
        base, meta = typing.get_args(tp)[0], typing.get_args(tp)[1]
        if isinstance(meta, _Length) and typing.get_args(base)[0] is float:
            return meta.n
    return None


def _fast_test(tp, type_name: str, env: dict, k: int) -> tuple[str | None, str]:
    """``(expression, statement)`` for :func:`_compiled`: the expression is true when ``v`` is already what the
    converter of type ``tp`` would return (None when there is no such shortcut), the statement keeps it."""
    scalar = {float: "type(v) is float and v - v == 0.0", int: "type(v) is int", bool: "type(v) is bool", str: "type(v) is str"}
    if tp in scalar:
        return scalar[tp], "pass"
    if isinstance(tp, type) and issubclass(tp, Record):
        return f"isinstance(v, {type_name})", "pass"
    if typing.get_origin(tp) is Annotated and isinstance(typing.get_args(tp)[1], _Keys):
        item, nullable = _split_optional(typing.get_args(typing.get_args(tp)[0])[1])
        env[f"names{k}"], env[f"item{k}"] = typing.get_args(tp)[1].names, item
        if isinstance(item, type) and issubclass(item, Record):
            each = f"type(x) is item{k}"
        elif item is float:
            each = "type(x) is float and x - x == 0.0"
        else:
            return None, ""
        if nullable:
            each = f"x is None or ({each})"
        # the converter's dict is a new one in the order of the names: so is the kept one
        return f"type(v) is dict and tuple(v) == names{k} and all({each} for x in v.values())", "_set(self, {name}, dict(v))"
    return None, ""


def _split_optional(tp):
    """``(inner type, nullable)`` of ``X | None``."""
    if isinstance(tp, types.UnionType) or typing.get_origin(tp) is typing.Union:
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        return args[0], True
    return tp, False


def _show(value) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


@functools.cache
def _coercer(tp):
    """The conversion function ``(value, path) -> value`` of a field type, built once per type.

    Messages are built at every step of a run, so the type is interpreted
    here once instead of at each field of each message.
    """
    inner, nullable = _split_optional(tp)
    convert = _converter(inner)
    if nullable:
        return lambda value, path: None if value is None else convert(value, path)

    def required(value, path):
        if value is None:
            raise MessageError(f"{path}: expected {_describe(inner)}, found null")
        return convert(value, path)

    return required


def _converter(tp):
    if typing.get_origin(tp) is Annotated:
        base, meta = typing.get_args(tp)[0], typing.get_args(tp)[1]
        if isinstance(meta, _Length):
            item = typing.get_args(base)[0]
            if item is float:
                return functools.partial(_float_tuple, n=meta.n)
            return functools.partial(_coerce_tuple, item, n=meta.n)
        return functools.partial(_coerce_keyed, typing.get_args(base)[1], names=meta.names)
    if typing.get_origin(tp) is tuple:
        return functools.partial(_coerce_tuple, typing.get_args(tp)[0], n=None)
    if isinstance(tp, type) and issubclass(tp, Record):
        return lambda value, path: value if isinstance(value, tp) else tp.from_json(value, path)
    return functools.partial(_coerce_scalar, tp)


def _float_tuple(value, path: str, n: int) -> tuple:
    """A fixed-length vector of finite floats; float arrays, tuples and lists (JSON's) take a fast path."""
    if isinstance(value, np.ndarray) and value.dtype.kind == "f" and value.shape == (n,):
        out = tuple(value.tolist())
        if all(map(math.isfinite, out)):
            return out
    elif type(value) in (tuple, list) and len(value) == n and all(type(x) is float and math.isfinite(x) for x in value):
        return tuple(value)
    return _coerce_tuple(float, value, path, n)


def _coerce_scalar(tp, value, path: str):
    if tp is float:
        if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, float, np.integer, np.floating)):
            raise MessageError(f"{path}: expected a number, found {_show(value)}")
        x = float(value)
        if not math.isfinite(x):
            raise MessageError(f"{path}: expected a finite number, found {x}")
        return x
    if tp is int:
        if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)):
            raise MessageError(f"{path}: expected an integer, found {_show(value)}")
        return int(value)
    if tp is bool:
        if not isinstance(value, (bool, np.bool_)):
            raise MessageError(f"{path}: expected true or false, found {_show(value)}")
        return bool(value)
    if not isinstance(value, str):
        raise MessageError(f"{path}: expected a string, found {_show(value)}")
    return value


def _coerce_tuple(item, value, path: str, n: int | None) -> tuple:
    if isinstance(value, (str, bytes, Mapping)) or not hasattr(value, "__len__"):
        raise MessageError(f"{path}: expected {_describe_list(item, n)}, found {_show(value)}")
    if n is not None and len(value) != n:
        raise MessageError(f"{path}: expected {_describe_list(item, n)}, found {len(value)} elements: {_show(value)}")
    convert = _coercer(item)
    return tuple(convert(v, f"{path}[{k}]") for k, v in enumerate(value))


def _coerce_keyed(item, value, path: str, names: tuple[str, ...]) -> dict:
    """A dict with the keys ``names``; when ``item`` is nullable a key without a value may be absent (it becomes None)."""
    if not isinstance(value, Mapping):
        raise MessageError(f"{path}: expected an object with keys {', '.join(names)}, found {_show(value)}")
    nullable = _split_optional(item)[1]
    if not set(value) <= set(names) or (not nullable and set(value) != set(names)):
        some = "some of " if nullable else ""
        raise MessageError(f"{path}: expected {some}keys {', '.join(names)}, found keys {', '.join(map(str, value)) or 'none'}")
    convert = _coercer(item)
    return {name: convert(value.get(name), f"{path}.{name}") for name in names}


def _describe(tp) -> str:
    if typing.get_origin(tp) is Annotated:
        base, meta = typing.get_args(tp)[0], typing.get_args(tp)[1]
        if isinstance(meta, _Length):
            return _describe_list(typing.get_args(base)[0], meta.n)
        return f"an object with keys {', '.join(meta.names)}"
    if typing.get_origin(tp) is tuple:
        return _describe_list(typing.get_args(tp)[0], None)
    if isinstance(tp, type) and issubclass(tp, Record):
        return f"a {tp.__name__} object"
    return {float: "a number", int: "an integer", bool: "true or false", str: "a string"}[tp]


def _describe_list(item, n: int | None) -> str:
    what = "numbers" if item is float else f"{item.__name__} objects"
    return f"an array of {n} {what}" if n is not None else f"an array of {what}"


@functools.cache
def _emitter(tp):
    """The function turning a converted field value (not None) into plain JSON values."""
    tp, _ = _split_optional(tp)
    if typing.get_origin(tp) is Annotated:
        base, meta = typing.get_args(tp)[0], typing.get_args(tp)[1]
        if isinstance(meta, _Length):
            item = typing.get_args(base)[0]
            if item is float:
                return list
            emit = _emitter(item)
            return lambda value: [emit(v) for v in value]
        emit = _emitter(typing.get_args(base)[1])
        return lambda value: {k: emit(v) for k, v in value.items() if v is not None}
    if typing.get_origin(tp) is tuple:
        emit = _emitter(typing.get_args(tp)[0])
        return lambda value: [emit(v) for v in value]
    if isinstance(tp, type) and issubclass(tp, Record):
        return lambda value: value.to_json()
    return _identity


def _identity(value):
    return value


_JSON_TYPES = {float: "number", int: "integer", bool: "boolean", str: "string"}


def _object_schema(cls) -> dict:
    properties, required = {}, []
    for f, tp in _fields(cls):
        inner, nullable = _split_optional(tp)
        prop = _schema(inner)
        doc = cls.FIELD_DOCS.get(f.name, "")
        if doc:
            prop["description"] = doc
        properties[f.name] = prop
        if not nullable:
            required.append(f.name)
    return {"type": "object", "description": (cls.__doc__ or "").strip().split("\n")[0], "properties": properties, "required": required}


def _schema(tp) -> dict:
    tp, _ = _split_optional(tp)
    if typing.get_origin(tp) is Annotated:
        base, meta = typing.get_args(tp)[0], typing.get_args(tp)[1]
        if isinstance(meta, _Length):
            return {"type": "array", "items": _schema(typing.get_args(base)[0]), "minItems": meta.n, "maxItems": meta.n}
        item_type = typing.get_args(base)[1]
        item = _schema(item_type)
        nullable = _split_optional(item_type)[1]
        if nullable:
            item["description"] = "absent when it has no value"
        return {"type": "object", "properties": {name: dict(item) for name in meta.names},
                "required": [] if nullable else list(meta.names)}
    if typing.get_origin(tp) is tuple:
        return {"type": "array", "items": _schema(typing.get_args(tp)[0])}
    if isinstance(tp, type) and issubclass(tp, Record):
        return _object_schema(tp)
    return {"type": _JSON_TYPES[tp]}
