"""The error hierarchy of microservo.

Every error the package raises on purpose derives from :class:`MicroservoError`;
errors about a bad argument or bad input data also derive from
:class:`ValueError`, so ``except ValueError`` keeps working for callers that
only validate arguments.  Messages say what was expected and what was found,
and name the file, key or argument concerned.  The command line turns any of
these into one line on stderr and exit code 2.
"""

from __future__ import annotations

__all__ = [
    "MicroservoError",
    "InputError",
    "MessageError",
    "LogError",
    "NotMcapError",
    "EmptyLogError",
    "TruncatedLogError",
    "UnknownSchemaError",
    "MissingTopicError",
    "RunInterrupted",
    "CalibrationError",
    "ScenarioError",
    "SourceError",
    "RecordingError",
]


class MicroservoError(Exception):
    """Base class of every error raised on purpose by microservo."""


class InputError(MicroservoError, ValueError):
    """Input data (a file, a key, an argument) is not what it must be."""


class MessageError(InputError):
    """A message does not match its record type.

    Raised by ``from_json`` and the message constructors in
    :mod:`pipeline.messages`; the message names the field (e.g.
    ``PosesMessage.objects.a.axis``) and says what was expected and found.
    """


class LogError(InputError):
    """An MCAP log cannot be read as asked.

    The message starts with the file's path and says what is wrong; the
    path is also kept as :attr:`path`.
    """

    def __init__(self, path, what: str):
        self.path = str(path)
        super().__init__(f"{path}: {what}")


class NotMcapError(LogError):
    """The file does not start with the MCAP magic bytes."""


class EmptyLogError(LogError):
    """The file is empty (0 bytes) or holds no message at all."""


class TruncatedLogError(LogError):
    """The file ends before its footer and not a single message could be salvaged."""


class UnknownSchemaError(LogError):
    """A topic's schema (name or encoding) is not one microservo decodes."""


class MissingTopicError(LogError):
    """A topic asked for is not in the log."""


class RunInterrupted(KeyboardInterrupt):
    """SIGINT or SIGTERM arrived while a :class:`pipeline.log.RunWriter` was open.

    Raised from the writer's signal handler so that the ``with`` block
    unwinds and the log is closed properly (summary and footer written).  It
    derives from :class:`KeyboardInterrupt`, not :class:`MicroservoError`,
    because it is not an error: the command line reports it as an
    interruption.  :attr:`signum` is the signal's number.
    """

    def __init__(self, signum: int):
        import signal

        self.signum = signum
        super().__init__(f"{signal.Signals(signum).name} received; the log was closed")


class CalibrationError(InputError):
    """A calibration (``calibration.json`` or its fields) is invalid.

    The message names the file and the key, e.g.
    ``calib.json: cameras.i.origin_px: expected shape (2,), got shape (3,)``.
    """


class ScenarioError(InputError):
    """A scenario file (TOML) is invalid.

    The message names the file and the field with its expected type or
    range, e.g. ``clean.toml: sensor.bit_depth: expected 8, 12 or 16, got 10``.
    """


class SourceError(InputError):
    """A frame source (a folder of images, a TIFF stack, a video, a bag, a camera) cannot be used at all.

    The message names the source and says what is wrong, e.g.
    ``rig.bag: no topic /left/image_raw; the bag holds: ...``; problems of
    single frames become per-frame statuses instead
    (:data:`pipeline.sources.STATUSES`).
    """


class RecordingError(SourceError):
    """A recording folder cannot be used at all.

    Raised for a folder that is missing, lacks ``calibration.json`` or
    ``frames.csv``, or whose ``frames.csv`` has no usable header; problems
    of single frames become per-frame statuses instead.
    """
