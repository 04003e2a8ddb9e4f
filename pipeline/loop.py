"""The one loop shared by ``servo``, ``process`` and ``replay``.

A **source** yields one :class:`Step` per frame: its frame index, time and the
messages available (topic -> message: images as 2-D arrays, everything else
as :mod:`pipeline.messages` records).  The **stages** run in order; each is a
:class:`Stage` that reads some topics of the step and returns one message on
its output topic (or ``None``); a stage with several output topics (the
extract stage writes both cameras' features) returns a tuple of messages, one
per topic.  The **sink** receives the completed step (normally
:meth:`pipeline.log.RunWriter.write_step`)::

    for step in source:
        for stage, fn in stages:
            step = step.with_outputs(stage, fn(step))
        sink(step)

Only the source, the stateful stages (filter, stage) and the sink hold state.
A stateful stage that needs what happened later in a step (the tracker takes
the command the motion stage sent, for its next prediction) has a method
``observe(step)``, which :func:`run` calls with every completed step.
``servo`` and ``process`` differ only in their source (synthetic renders,
recorded frames); ``replay --rerun-from STAGE`` uses a log as the source,
with the outputs of STAGE and everything after it removed, and the stages
from STAGE onward (:func:`build_stages` with ``start``).

The stage registry :data:`STAGES` lists the stages in pipeline order; a new
stage is one more entry.  A stage's parameters come from the run
configuration: section ``config[stage.name]``, whose keys must be among the
stage's defaults (:func:`stage_params`).
"""

from __future__ import annotations

import functools
import importlib
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from microservo.errors import InputError
from pipeline.messages import CollisionMessage

__all__ = [
    "Step",
    "Stage",
    "STAGES",
    "build_stages",
    "collision_stage",
    "effective_config",
    "run",
    "stage",
    "stage_params",
]


@dataclass(frozen=True)
class Step:
    """One frame's messages.

    Attributes
    ----------
    frame : int
        Frame index (as in the messages' ``frame``).
    t_ns : int
        Time of the step, integer ns (the messages' ``t_ns`` and the MCAP ``log_time``).
    messages : Mapping[str, Any]
        Topic -> message.  Treat as read-only; :meth:`with_message` makes a new step.
    """

    frame: int
    t_ns: int
    messages: Mapping[str, Any] = field(default_factory=dict)

    def with_message(self, topic: str, message) -> Step:
        """This step with ``message`` on ``topic`` (unchanged when ``message`` is None)."""
        if message is None:
            return self
        return Step(self.frame, self.t_ns, {**self.messages, topic: message})

    def with_outputs(self, stage: Stage, result) -> Step:
        """This step with a stage's result on its output topic(s) (a tuple of messages for several topics)."""
        if len(stage.outputs) == 1:
            return self.with_message(stage.outputs[0], result)
        step = self
        for topic, message in zip(stage.outputs, result or ()):
            step = step.with_message(topic, message)
        return step

    def without(self, topics: Iterable[str]) -> Step:
        """This step without the given topics."""
        drop = set(topics)
        return Step(self.frame, self.t_ns, {t: m for t, m in self.messages.items() if t not in drop})


@dataclass(frozen=True)
class Stage:
    """A registered stage.

    Attributes
    ----------
    name : str
        Name used on the command line (``--rerun-from NAME``) and as its section of the run configuration.
    inputs : tuple of str
        Topics it reads; the stage is skipped for a step that holds none of them.
    output : str or tuple of str
        The topic it writes, or the topics (its step function then returns one message per topic).
    factory : callable
        ``factory(**params)`` returns the step function ``Step -> message or None``
        (a class for a stateful stage, :func:`functools.partial` of a pure function otherwise).
    defaults : Mapping[str, Any]
        The parameters and their default values.
    """

    name: str
    inputs: tuple[str, ...]
    output: str | tuple[str, ...]
    factory: Callable[..., Callable[[Step], Any]]
    defaults: Mapping[str, Any]

    @property
    def outputs(self) -> tuple[str, ...]:
        """The output topics, as a tuple."""
        return self.output if isinstance(self.output, tuple) else (self.output,)


def collision_stage(step: Step, *, inflate_diameter_a_um: float) -> CollisionMessage:
    """The collision stage: :func:`pipeline.collision.detect` on the step's poses.

    Reads ``/pose/filtered``, or ``/truth`` when the step has no estimate.
    Object a's diameter is enlarged by ``inflate_diameter_a_um`` (the paper's
    protective enlargement of a, Section IV-B); the message records the
    diameter used.  A pose without a value (or without a diameter) gives a
    message with status ``no_pose_a`` / ``no_pose_b`` / ``no_pose_ab``.
    """
    from pipeline.collision import Cylinder, detect

    poses = step.messages.get("/pose/filtered") or step.messages["/truth"]
    a, b = poses.objects["a"], poses.objects["b"]
    # a filtered pose keeps its value while predicting (status predicted, rejected, ...); one whose diameter was
    # never known (a recording without meta.json whose first frames gave no measurement) is no cylinder yet
    missing = "".join(name for name, p in (("a", a), ("b", b)) if p.end_center_um is None or p.diameter_um is None)
    if missing:
        return CollisionMessage.unavailable(t_ns=step.t_ns, frame=step.frame, status=f"no_pose_{missing}")
    diameter_a = a.diameter_um + inflate_diameter_a_um
    report = detect(Cylinder(a.end_center_um, a.axis, diameter_a), Cylinder(b.end_center_um, b.axis, b.diameter_um))
    return CollisionMessage.from_report(report, t_ns=step.t_ns, frame=step.frame, diameter_a_um=diameter_a)


def _pure(fn: Callable[..., Any]) -> Callable[..., Callable[[Step], Any]]:
    """Factory of a pure stage function: binds its parameters."""
    return functools.wraps(fn)(lambda **params: functools.partial(fn, **params))


def _lazy(module: str, name: str) -> Callable[..., Callable[[Step], Any]]:
    """Factory of a stateful stage's class, imported when the stage is built (the registry stays cheap to import)."""

    def factory(**params):
        return getattr(importlib.import_module(module), name)(**params)

    return factory


#: The stages in pipeline order.  (The motion stage, which moves b, is not
#: here: it is the plant, built by ``servo`` around its stage driver.)
STAGES: tuple[Stage, ...] = (
    Stage(
        "extract", ("/cam_i/image", "/cam_j/image"), ("/cam_i/features", "/cam_j/features"), _lazy("pipeline.extract", "ExtractStage"),
        {"calibration": {}, "diameter_a_um": 0.0, "diameter_b_um": 0.0, "search_px": 8.0, "detect_search_px": 16.0,
         "blur_px": 2.0, "lost_after_frames": 5, "limb_length_diameters": 3.0, "cap_fraction": 0.8, "margin_px": 4.0},
    ),
    Stage(
        "reconstruct", ("/cam_i/features", "/cam_j/features"), "/pose/raw", _lazy("pipeline.reconstruct", "ReconstructStage"),
        {"calibration": {}, "floor_end_px": 0.01, "floor_phi_rad": 1e-5, "max_residual_px": 1.0,
         "diameter_a_um": 0.0, "diameter_b_um": 0.0},
    ),
    Stage(
        # /stage: the stage's command, which the tracker takes once the step is complete (TrackStage.observe),
        # or a recording's stage position; a re-run reads it from the log like the other inputs
        "track", ("/pose/raw", "/stage"), "/pose/filtered", _lazy("pipeline.track", "TrackStage"),
        {"dt_s": 0.02, "accel_um_s2": 5.0, "axis_accel_per_s2": 5e-4, "jerk_um_s3": 3000.0, "axis_jerk_per_s3": 0.3,
         "fast_jerk_um_s3": 1e5, "fast_axis_jerk_per_s3": 10.0, "switch_probability": 0.005, "driven": "none", "stage_lag_s": 0.02, "driven_accel_um_s2": 5.0,
         "driven_axis_accel_per_s2": 5e-4, "stage_noise_um": 0.5, "gate_probability": 0.9999, "max_rejections": 5, "max_coast_steps": 10,
         "axis_floor": 1e-8, "keep_history": False},
    ),
    Stage("collision", ("/pose/filtered", "/truth"), "/collision", _pure(collision_stage), {"inflate_diameter_a_um": 0.0}),
    Stage(
        "control", ("/pose/filtered",), "/control", _lazy("pipeline.control", "ControlStage"),
        {"mode": "detach", "k_pp": [0.3] * 5, "k_pd": [0.002] * 5, "eps_d": 10.0, "avoid_margin_um": 30.0,
         "avoid_rate_per_s": 5.0, "stage_lag_s": 0.02, "desired_end_center_um": [0.0, 0.0, 0.0], "desired_axis": [0.0, 0.0, 1.0]},
    ),
)  # fmt: skip


def stage(name: str) -> Stage:
    """The registered stage called ``name``; ``ValueError`` naming the stages otherwise."""
    for s in STAGES:
        if s.name == name:
            return s
    raise ValueError(f"stage: expected one of {', '.join(s.name for s in STAGES)}, got {name!r}")


def stage_params(config: Mapping[str, Any], stage: Stage) -> dict[str, Any]:
    """The stage's parameters: its defaults overridden by ``config[stage.name]``.

    Raises
    ------
    InputError
        If the section holds a key the stage does not know, or a value of another
        type than the default's (an integer is accepted for a float).
    """
    section = config.get(stage.name, {})
    if not isinstance(section, Mapping):
        raise InputError(f"config[{stage.name!r}]: expected a table of parameters, got {section!r}")
    params = dict(stage.defaults)
    for key, value in section.items():
        if key not in params:
            raise InputError(f"config[{stage.name!r}]: unknown parameter {key!r} (known: {', '.join(params)})")
        default = params[key]
        ok = type(value) is type(default) or (type(default) is float and type(value) is int)
        if not ok:
            raise InputError(f"config[{stage.name!r}][{key!r}]: expected a {type(default).__name__}, got {value!r}")
        params[key] = type(default)(value)
    return params


def effective_config(config: Mapping[str, Any]) -> dict[str, Any]:
    """``config`` with every stage's section complete (defaults filled in), as a run log records it."""
    return {**config, **{s.name: stage_params(config, s) for s in STAGES}}


def build_stages(config: Mapping[str, Any], *, start: str | None = None) -> list[tuple[Stage, Callable[[Step], Any]]]:
    """``[(stage, step function)]`` of the registered stages from ``start`` (default: the first) on."""
    first = 0 if start is None else STAGES.index(stage(start))
    return [(s, s.factory(**stage_params(config, s))) for s in STAGES[first:]]


def run(
    source: Iterable[Step],
    stages: Sequence[tuple[Stage, Callable[[Step], Any]]],
    sink: Callable[[Step], None],
    timings: dict[str, float] | None = None,
) -> int:
    """Run the stages on every step of ``source`` and hand each completed step to ``sink``.

    Every stage function with an ``observe`` method sees each completed step
    (all stages' outputs) before the sink does.

    Parameters
    ----------
    timings : dict, optional
        If given, the seconds spent in the source, each stage (by name) and
        the sink are added up in it (``microservo bench`` reports them).

    Returns
    -------
    int
        The number of steps processed.
    """
    count = 0
    clock = time.perf_counter
    steps = iter(source)
    observers = [fn.observe for _, fn in stages if hasattr(fn, "observe")]
    while True:
        t0 = clock()
        step = next(steps, None)
        if step is None:
            break
        if timings is not None:
            timings["source"] = timings.get("source", 0.0) + clock() - t0
        for s, fn in stages:
            if any(t in step.messages for t in s.inputs):
                t0 = clock()
                step = step.with_outputs(s, fn(step))
                if timings is not None:
                    timings[s.name] = timings.get(s.name, 0.0) + clock() - t0
        for observe in observers:
            observe(step)
        t0 = clock()
        sink(step)
        if timings is not None:
            timings["sink"] = timings.get("sink", 0.0) + clock() - t0
        count += 1
    return count
