r"""Re-running stages on a log and comparing their outputs with the logged ones.

:func:`rerun` feeds a log's messages into today's stages from a chosen stage
on (:func:`pipeline.loop.build_stages`): at each step, the logged outputs of
the stages that can run (the log holds a topic they read, or an earlier
re-run stage writes one) are removed, the stages recompute them, and the
completed steps go to a new log and/or are compared with the logged
outputs.  A stage that cannot run at a step (the extract stage at a frame
whose images the log does not hold) keeps its logged outputs there, and
the result counts those steps.  The re-run is open loop: the logged images
and upstream messages are what they were, and what a stage reads from the
previous step (:attr:`pipeline.loop.Stage.reads_previous`) is the previous
step *as logged*, whatever the re-run computed for it.  So an unchanged,
deterministic pipeline reproduces the log exactly.

Tolerances of the comparison (:func:`diff_messages`)
----------------------------------------------------
Numbers agree when :math:`|x_{new} - x_{old}| \le` :data:`ATOL` ``+``
:data:`RTOL` :math:`\cdot |x_{old}|`; integers, booleans, strings and nulls
must be equal.  JSON keeps every float exactly (shortest round-trip repr),
so an unchanged, deterministic stage reproduces its output bit for bit on the
same machine; the tolerance, 1e-9 absolute (in the field's unit: µm, px,
rad, or 1) plus 1e-9 relative, only absorbs floating-point differences
between builds and machines (fused multiply-adds, SIMD, libm), which the
exact collision kernel keeps below 1e-9 relative.  A sub-nanometre
difference has no physical meaning here.
"""

from __future__ import annotations

import contextlib
import json
from collections import Counter
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

from tqdm import tqdm

from pipeline.log._reader import Run
from pipeline.log._topics import DERIVED_TOPICS
from pipeline.log._writer import METADATA_NAME, RunWriter
from pipeline.loop import Step, build_stages, previous_topics
from pipeline.loop import run as run_loop

__all__ = ["ABSENT", "ATOL", "RTOL", "FieldDiff", "FrameDiff", "Rerun", "diff_messages", "rerun"]

#: Absolute tolerance of a number, in the field's own unit.
ATOL = 1e-9
#: Relative tolerance of a number.
RTOL = 1e-9


@dataclass(frozen=True)
class FieldDiff:
    """One field whose logged and re-run values differ (``None`` = absent or null)."""

    path: str
    logged: object
    rerun: object


@dataclass(frozen=True)
class FrameDiff:
    """The differences of one stage's output at one frame."""

    stage: str
    topic: str
    frame: int
    t_ns: int
    fields: tuple[FieldDiff, ...]


@dataclass
class Rerun:
    """What :func:`rerun` did.

    Attributes
    ----------
    steps : int
        Steps re-run.
    differences : list of FrameDiff
        The outputs that differ from the logged ones (empty without comparing).
    not_rerun : Counter
        Stage name -> steps at which it could not run (none of its inputs in
        the step) while the log holds its output there (kept as logged).
    """

    steps: int = 0
    differences: list[FrameDiff] = field(default_factory=list)
    not_rerun: Counter = field(default_factory=Counter)


#: The value a :class:`FieldDiff` holds for a field (or message) one side does not have.
ABSENT = "<absent>"


def diff_messages(logged, rerun) -> list[FieldDiff]:
    """The fields in which two messages (or ``None`` for no message) differ, within :data:`ATOL` / :data:`RTOL`.

    Objects are compared key by key and equally long arrays element by
    element, with Foxglove-style paths (``objects.a.axis[2]``); anything else
    (a null against an array, arrays of different lengths) is one difference
    holding both values.
    """
    if logged is None or rerun is None:
        if logged is rerun:
            return []
        return [FieldDiff("(message)", ABSENT if logged is None else "logged", ABSENT if rerun is None else "re-run")]
    out: list[FieldDiff] = []
    _diff(logged.to_json(), rerun.to_json(), "", out)
    return out


def _diff(a, b, path: str, out: list[FieldDiff]) -> None:
    if isinstance(a, dict) and isinstance(b, dict):
        for key in dict.fromkeys([*a, *b]):
            _diff(a.get(key, ABSENT), b.get(key, ABSENT), f"{path}.{key}" if path else key, out)
    elif isinstance(a, list) and isinstance(b, list) and len(a) == len(b):
        for i, (x, y) in enumerate(zip(a, b)):
            _diff(x, y, f"{path}[{i}]", out)
    elif not _same(a, b):
        out.append(FieldDiff(path, a, b))


def _same(a, b) -> bool:
    numbers = (int, float)
    if isinstance(a, float) or isinstance(b, float):
        if isinstance(a, bool) or isinstance(b, bool) or not (isinstance(a, numbers) and isinstance(b, numbers)):
            return False
        return abs(b - a) <= ATOL + RTOL * abs(a)
    return type(a) is type(b) and a == b


def rerun(
    run: Run,
    start: str,
    *,
    config: Mapping,
    out: Path | None = None,
    overwrite: bool = False,
    start_ns: int | None = None,
    end_ns: int | None = None,
    compare: bool = True,
    note: Mapping[str, str] | None = None,
) -> list[FrameDiff]:
    """Re-run the stages from ``start`` on the log's messages.

    Parameters
    ----------
    run : Run
        The log.
    start : str
        Name of the first stage to re-run (:data:`pipeline.loop.STAGES`); it
        and the later stages are re-run where the log holds their outputs (the
        stages its run had).
    config : Mapping
        The run configuration for the stages (normally the logged one, maybe edited).
    out : Path, optional
        Write the re-run as a new log: every logged topic except the
        recomputed (and the drawn) ones is copied, the recomputed outputs
        replace the logged ones; the metadata, attachments and time base are
        copied, the configuration is ``config``, and a ``microservo.rerun`` record notes
        the source log, the stages and ``note``.
    overwrite : bool
        Replace ``out`` if it exists.
    start_ns, end_ns : int, optional
        Re-run only the steps in [start_ns, end_ns).
    compare : bool
        Compare every recomputed output with the logged one.

    Returns
    -------
    Rerun
        The steps, the differences and the steps each stage could not re-run.
    """
    # the stages the run had: those whose outputs the log holds (a process log has no /control)
    stages = [(s, fn) for s, fn in build_stages(config, start=start) if any(t in run.topics for t in s.writes)]
    nodes = [s for s, _ in stages]
    outputs = [t for s in nodes for t in s.writes]
    before_topics = previous_topics(nodes)
    if out is None:
        wanted = sorted(t for t in {*(i for s in nodes for i in s.reads), *before_topics, *outputs} if t in run.topics)
    else:
        wanted = [t for t in run.decodable_topics() if t not in DERIVED_TOPICS]
    logged: dict[int, dict[str, object]] = {}
    result = Rerun()

    def source():
        before: dict[str, object] = {}
        for step in run.steps(wanted, start_ns, end_ns):
            logged[step.t_ns] = {t: step.messages.get(t) for t in outputs}
            present = {t for t in step.messages if t not in outputs}
            recomputed = []
            for s in nodes:
                if any(t in present for t in s.reads):
                    recomputed += s.writes
                    present.update(s.writes)
                else:
                    kept = [t for t in s.writes if t in step.messages]
                    present.update(kept)
                    result.not_rerun[s.name] += bool(kept)
            yield Step(step.frame, step.t_ns, step.without(recomputed).messages, before)
            before = {t: step.messages[t] for t in before_topics if t in step.messages}

    total = max((run.topics[t].count for t in wanted), default=0)
    steps = tqdm(source(), total=total, desc=f"re-run from {start}", unit="step", leave=False)
    writer = None
    if out is not None:
        metadata = {name: fields for name, fields in run.metadata.items() if name != METADATA_NAME}
        metadata["microservo.rerun"] = {
            "source": str(run.path),
            "stages": ",".join(s.name for s, _ in stages),
            "source_record": json.dumps(run.metadata.get(METADATA_NAME, {}), sort_keys=True),
            **(note or {}),
        }
        writer = RunWriter(out, config=config, calibration=run.calibration, attachments=run.attachments,
                           metadata=metadata, overwrite=overwrite, time_base_ns=run.time_base_ns)

    def sink(step: Step) -> None:
        expected = logged.pop(step.t_ns)
        if compare:
            for s in nodes:
                for topic in s.writes:
                    fields = diff_messages(expected[topic], step.messages.get(topic))
                    if fields:
                        result.differences.append(FrameDiff(s.name, topic, step.frame, step.t_ns, tuple(fields)))
        if writer is not None:
            writer.write_step(step)

    with writer or contextlib.nullcontext():
        result.steps = run_loop(steps, stages, sink)
    return result
