"""The one loop shared by ``servo``, ``process`` and ``replay``, and the stage graph it runs.

A **source** yields one :class:`Step` per frame: its frame index, time and the
messages available (topic -> message: images as 2-D arrays, everything else
as :mod:`pipeline.messages` records).  The **stages** run in order; each is a
:class:`Stage` that reads some topics of the step (and of the previous step)
and returns one message on its output topic (or ``None``); a stage with
several output topics (the extract stage writes both cameras' features)
returns a tuple of messages, one per topic.  The **sink** receives the
completed step (normally :meth:`pipeline.log.RunWriter.write_step`)::

    for step in source:
        step = step with the previous completed step's messages (the topics the stages read from it)
        for stage, fn in stages:
            step = step.with_outputs(stage, fn(step))
        sink(step)

:data:`GRAPH` declares every node once: the frame source, the stages
(:data:`STAGES`, in pipeline order) and the plant (the motion stage, which
moves b).  A node's declaration says which topics it reads from this step,
which from the previous step, which it writes, and its parameter dataclass,
whose defaults are the only defaults.  The loop, ``replay --rerun-from``, the
logged configuration (:func:`effective_config`) and ``microservo stages``
(:func:`graph_lines`, which the README's diagram is) all come from it.

Words: a **stage** is one step function of the pipeline (``extract`` ...
``control``); the motion stage, the hardware that moves b, is the **plant**
(node ``plant``).  Its topic ``/stage``, its message
:class:`~pipeline.messages.StageMessage` and the scenario's ``[stage]`` table
keep their names: they are the log and scenario formats.

A stage's state is its own (the filter's, the controller's); what it needs of
the step before comes through the declared previous-step topics, so that a
re-run from a log (``replay --rerun-from STAGE``, :func:`pipeline.log.rerun`)
hands it the logged previous step: open loop and exact.  A stage's
parameters come from the run configuration: section ``config[stage.name]``,
its dataclass as a table (:mod:`pipeline._params`; :func:`stage_params`).
"""

from __future__ import annotations

import functools
import gc
import importlib
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from microservo.errors import InputError
from pipeline._params import merge_section
from pipeline.messages import CollisionMessage

__all__ = [
    "Step",
    "Stage",
    "GRAPH",
    "STAGES",
    "SOURCE",
    "PLANT",
    "CollisionParams",
    "build_stages",
    "collision_stage",
    "effective_config",
    "graph_lines",
    "pose_cylinder",
    "previous_topics",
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
    previous : Mapping[str, Any] or None
        The previous step's messages on the topics the stages read from it
        (:func:`previous_topics`; empty at the first step).  None until
        :func:`run` fills it from the step it completed before; a source
        that knows the previous step (a log) gives it itself.
    """

    frame: int
    t_ns: int
    messages: Mapping[str, Any] = field(default_factory=dict)
    previous: Mapping[str, Any] | None = None

    def with_message(self, topic: str, message) -> Step:
        """This step with ``message`` on ``topic`` (unchanged when ``message`` is None)."""
        if message is None:
            return self
        return Step(self.frame, self.t_ns, {**self.messages, topic: message}, self.previous)

    def with_outputs(self, stage: Stage, result) -> Step:
        """This step with a stage's result on its output topic(s) (a tuple of messages for several topics)."""
        if len(stage.writes) == 1:
            return self.with_message(stage.writes[0], result)
        step = self
        for topic, message in zip(stage.writes, result or ()):
            step = step.with_message(topic, message)
        return step

    def without(self, topics: Iterable[str]) -> Step:
        """This step without the given topics."""
        drop = set(topics)
        return Step(self.frame, self.t_ns, {t: m for t, m in self.messages.items() if t not in drop}, self.previous)


@dataclass(frozen=True)
class Stage:
    """A node of the graph: the frame source, a stage, or the plant.

    Attributes
    ----------
    name : str
        Name used on the command line (``--rerun-from NAME``) and as its section of the run configuration.
    summary : str
        What it does, one line (``microservo stages``).
    reads : tuple of str
        Topics it reads from this step; a stage is skipped for a step that holds none of them.
    writes : tuple of str
        The topics it writes (with several, its step function returns one message per topic).
    reads_previous : tuple of str
        Topics it reads from the previous step (:attr:`Step.previous`).
    params : str or None
        ``"module:Class"`` of its parameter dataclass (the run configuration's
        section ``name``); None for the source and the plant, which the command builds.
    factory : callable or None
        ``factory(**params)`` returns the step function ``Step -> message or None``
        (a class for a stateful stage, :func:`functools.partial` of a pure function otherwise).
    renamed : Mapping[str, str or None]
        Keys of older logs' sections: the sub-table key they now live under
        (``"measure"``), or None for a parameter that no longer exists (dropped).
    """

    name: str
    summary: str
    reads: tuple[str, ...]
    writes: tuple[str, ...]
    reads_previous: tuple[str, ...] = ()
    params: str | None = None
    factory: Callable[..., Callable[[Step], Any]] | None = None
    renamed: Mapping[str, str | None] = field(default_factory=dict)

    @property
    def params_type(self) -> type:
        """The parameter dataclass (imported on first use: the graph stays cheap to import)."""
        if self.params is None:
            raise ValueError(f"{self.name}: has no parameters of the run configuration")
        return _resolve(self.params)


@functools.cache
def _resolve(ref: str):
    module, _, name = ref.partition(":")
    return getattr(importlib.import_module(module), name)


@dataclass(frozen=True)
class CollisionParams:
    """Parameters of the collision stage.

    Attributes
    ----------
    inflate_diameter_a_um : float
        Protective enlargement of a's diameter (µm; the paper's, Section IV-B).
    """

    inflate_diameter_a_um: float = 0.0


def collision_stage(step: Step, *, inflate_diameter_a_um: float) -> CollisionMessage:
    """The collision stage: :func:`pipeline.collision.detect` on the step's poses.

    Reads ``/pose/filtered``, or ``/truth`` when the step has no estimate.
    Object a's diameter is enlarged by ``inflate_diameter_a_um`` (the paper's
    protective enlargement of a, Section IV-B); the message records the
    diameter used.  A pose without a value (or without a diameter) gives a
    message with status ``no_pose_a`` / ``no_pose_b`` / ``no_pose_ab``.
    """
    from pipeline.collision import detect

    poses = step.messages.get("/pose/filtered") or step.messages["/truth"]
    a, b = poses.objects["a"], poses.objects["b"]
    # a filtered pose keeps its value while predicting (status predicted, rejected, ...); one whose diameter was
    # never known (a recording without meta.json whose first frames gave no measurement) is no cylinder yet
    missing = "".join(name for name, p in (("a", a), ("b", b)) if p.end_center_um is None or p.diameter_um is None)
    if missing:
        return CollisionMessage.unavailable(t_ns=step.t_ns, frame=step.frame, status=f"no_pose_{missing}")
    diameter_a = a.diameter_um + inflate_diameter_a_um
    report = detect(pose_cylinder(a.end_center_um, a.axis, diameter_a), pose_cylinder(b.end_center_um, b.axis, b.diameter_um))
    return CollisionMessage.from_report(report, t_ns=poses.t_ns, frame=poses.frame, diameter_a_um=diameter_a)  # the poses' ints


@functools.lru_cache(maxsize=8)
def pose_cylinder(end_center_um: tuple[float, ...], axis: tuple[float, ...], diameter_um: float):
    """The :class:`pipeline.collision.Cylinder` of a pose's fields (a message's tuples), for :func:`detect`.

    Cached: a part that stands still (a's true pose) is the same cylinder at
    every step, built once.  The cylinder is shared: read it, never change its arrays.  A message holds finite
    floats only (checked when it was built): the cylinder is built without checking them again.
    """
    from pipeline.collision import Cylinder

    return Cylinder._of_finite(end_center_um, axis, diameter_um)


def _pure(fn: Callable[..., Any]) -> Callable[..., Callable[[Step], Any]]:
    """Factory of a pure stage function: binds its parameters."""
    return functools.wraps(fn)(lambda **params: functools.partial(fn, **params))


def _lazy(ref: str) -> Callable[..., Callable[[Step], Any]]:
    """Factory of a stateful stage's class, imported when the stage is built (the graph stays cheap to import)."""

    def factory(**params):
        return _resolve(ref)(**params)

    return factory


_IMAGES = ("/cam_i/image", "/cam_j/image")
_FEATURES = ("/cam_i/features", "/cam_j/features")

#: The frame source: renders, a recording, a camera, or a log (``servo``, ``process``, ``replay``).
SOURCE = Stage("source", "synthetic renders | recorded frames | cameras | a log; b where the plant holds it", (),
               (*_IMAGES, "/truth"))
#: The plant: the motion stage that moves b (built by ``servo`` around its stage driver).
PLANT = Stage("plant", "the 5-DOF motion stage moves b", ("/control",), ("/stage",))

#: The stages in pipeline order; a new stage is one more entry.
STAGES: tuple[Stage, ...] = (
    Stage("extract", "per view: sub-pixel silhouette edges, limb lines, axis angle, end point, diameter", _IMAGES, _FEATURES,
          reads_previous=("/pose/filtered", *_FEATURES), params="pipeline.extract:ExtractStageParams",
          factory=_lazy("pipeline.extract:ExtractStage"),
          renamed={"search_px": "measure", "limb_length_diameters": "measure", "cap_fraction": "measure", "margin_px": "measure",
                   "lost_after_frames": None}),
    Stage("reconstruct", "both views through the image Jacobians: end centre, axis, diameter, covariance", _FEATURES,
          ("/pose/raw",), params="pipeline.reconstruct:ReconstructParams", factory=_lazy("pipeline.reconstruct:ReconstructStage")),
    # /stage of this step: a recording's stage position; of the previous step: the command the plant accepted
    Stage("track", "Kalman filters (filterpy): b's driven by the plant's commands or recorded positions, a's fixed in servo, else an IMM",
          ("/pose/raw", "/stage"), ("/pose/filtered",), reads_previous=("/stage",), params="pipeline.track:TrackParams",
          factory=_lazy("pipeline.track:TrackStage")),
    Stage("collision", "the paper's 11 cases and Δ1..Δ12: exact contact, clearance, contact point", ("/pose/filtered", "/truth"),
          ("/collision",), params="pipeline.loop:CollisionParams", factory=_pure(collision_stage)),
    Stage("control", "PD attraction + detach force (+ safety filter)", ("/pose/filtered", "/collision"), ("/control",),
          params="pipeline.control:ControlParams", factory=_lazy("pipeline.control:ControlStage")),
)

#: Every node, in the order a step runs them.
GRAPH: tuple[Stage, ...] = (SOURCE, *STAGES, PLANT)


def stage(name: str) -> Stage:
    """The registered stage called ``name``; ``ValueError`` naming the stages otherwise."""
    for s in STAGES:
        if s.name == name:
            return s
    raise ValueError(f"stage: expected one of {', '.join(s.name for s in STAGES)}, got {name!r}")


def stage_params(config: Mapping[str, Any], stage: Stage) -> dict[str, Any]:
    """The stage's parameters: its dataclass's defaults overridden by ``config[stage.name]`` (a table).

    A key of an older log's section that :attr:`Stage.renamed` knows is moved
    under its sub-table (or dropped when the parameter no longer exists).

    Raises
    ------
    InputError
        If the section holds a key the stage does not know, or a value of another
        type than the default's (an integer is accepted for a float).
    """
    where = f"config[{stage.name!r}]"
    section = config.get(stage.name, {})
    if not isinstance(section, Mapping):
        raise InputError(f"{where}: expected a table of parameters, got {section!r}")
    if any(key in stage.renamed for key in section):
        section = dict(section)
        for key, table in stage.renamed.items():
            if key in section:
                value = section.pop(key)
                if table is not None:
                    section[table] = {key: value, **section.get(table, {})}
    return merge_section(stage.params_type, section, where)


def effective_config(config: Mapping[str, Any]) -> dict[str, Any]:
    """``config`` with every stage's section complete (defaults filled in), as a run log records it."""
    return {**config, **{s.name: stage_params(config, s) for s in STAGES}}


def build_stages(
    config: Mapping[str, Any], *, start: str | None = None, stop: str | None = None
) -> list[tuple[Stage, Callable[[Step], Any]]]:
    """``[(stage, step function)]`` of the stages from ``start`` (default: the first) to ``stop`` (default: the last), both included."""
    first = 0 if start is None else STAGES.index(stage(start))
    last = len(STAGES) - 1 if stop is None else STAGES.index(stage(stop))
    built = []
    for s in STAGES[first : last + 1]:
        assert s.factory is not None  # every stage of STAGES has one (the source and the plant are not built here)
        built.append((s, s.factory(**stage_params(config, s))))
    return built


def previous_topics(nodes: Iterable[Stage]) -> tuple[str, ...]:
    """The topics ``nodes`` read from the previous step, each once."""
    return tuple(dict.fromkeys(t for s in nodes for t in s.reads_previous))


def graph_lines() -> list[str]:
    """The graph as ``microservo stages`` prints it (and the README shows it): each node, what it reads and writes."""
    lines = []
    for s in GRAPH:
        lines.append(f"{s.name:<12} {s.summary}")
        if s.reads:
            lines.append(f"{'':<12}   reads     {', '.join(s.reads)}")
        if s.reads_previous:
            lines.append(f"{'':<12}   previous  {', '.join(s.reads_previous)}  (of the step before)")
        lines.append(f"{'':<12}   writes    {', '.join(s.writes)}")
        if s.params is not None:
            lines.append(f"{'':<12}   params    config[{s.name!r}]: {s.params.replace(':', '.')}")
    return lines


def run(
    source: Iterable[Step],
    stages: Sequence[tuple[Stage, Callable[[Step], Any]]],
    sink: Callable[[Step], None],
    timings: dict[str, float] | None = None,
) -> int:
    """Run the stages on every step of ``source`` and hand each completed step to ``sink``.

    A step whose :attr:`Step.previous` is None gets the messages of the step
    completed before it on the topics the stages read from the previous step
    (a closed loop); a source that gives them itself (a log: a re-run, open
    loop) keeps its own.

    Parameters
    ----------
    timings : dict, optional
        If given, the seconds spent in the source, each stage (by name) and
        the sink are added up in it (``microservo bench`` reports them).

    Returns
    -------
    int
        The number of steps processed.

    Notes
    -----
    Once the first step is done, every object then alive (the modules, the
    calibration, the kernels the first step loaded, the stages) is moved out
    of the cyclic garbage collector's way (:func:`gc.freeze`) until the loop
    ends (:func:`gc.unfreeze`, which also returns any the caller froze): a
    full collection in the loop scans only what the loop made, instead of
    pausing a rendered servo run for 15-65 ms two or three times in its first
    200 steps (docs/speed.md).
    """
    count = 0
    clock = time.perf_counter
    steps = iter(source)
    wanted = previous_topics(s for s, _ in stages)
    previous: dict[str, Any] = {}
    try:
        while True:
            t0 = clock()
            step = next(steps, None)
            if step is None:
                break
            if step.previous is None:
                step = Step(step.frame, step.t_ns, step.messages, previous)
            if timings is not None:
                timings["source"] = timings.get("source", 0.0) + clock() - t0
            for s, fn in stages:
                if not step.messages.keys().isdisjoint(s.reads):
                    t0 = clock()
                    step = step.with_outputs(s, fn(step))
                    if timings is not None:
                        timings[s.name] = timings.get(s.name, 0.0) + clock() - t0
            previous = {t: step.messages[t] for t in wanted if t in step.messages}
            t0 = clock()
            sink(step)
            if timings is not None:
                timings["sink"] = timings.get("sink", 0.0) + clock() - t0
            count += 1
            if count == 1:
                gc.freeze()
    finally:
        if count:
            gc.unfreeze()
    return count
