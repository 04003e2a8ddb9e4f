"""MCAP run logs: the writer, the reader (with salvage of files without a footer), recovery, replay and export.

See :class:`RunWriter` for what a log holds, its time base and how it
survives crashes, :func:`open_run` for reading one back, :func:`recover` for
rewriting a killed run's log as a complete one, :func:`rerun` for re-running
stages on a log, and :func:`write_poses_csv` / :func:`write_topic_csv` for CSV.
"""

from pipeline.log._export import POSES_COLUMNS, flatten, write_poses_csv, write_topic_csv
from pipeline.log._images import EncodedImage, pixels_of
from pipeline.log._layout import LAYOUT_NAME, foxglove_layout
from pipeline.log._reader import LoggedMessage, Run, Salvage, TopicInfo, open_run
from pipeline.log._recover import Recovery, recover
from pipeline.log._replay import ABSENT, ATOL, RTOL, FieldDiff, FrameDiff, Rerun, diff_messages, rerun
from pipeline.log._scene import image_annotations, scene_update
from pipeline.log._topics import DERIVED_TOPICS, IMAGE_TOPICS, TOPICS, Topic
from pipeline.log._writer import DEFAULT_COMPRESSION_LEVEL, METADATA_NAME, UNIX_TIME_FROM_NS, RunWriter, versions

__all__ = [
    "ABSENT",
    "ATOL",
    "DEFAULT_COMPRESSION_LEVEL",
    "DERIVED_TOPICS",
    "EncodedImage",
    "IMAGE_TOPICS",
    "LAYOUT_NAME",
    "METADATA_NAME",
    "POSES_COLUMNS",
    "RTOL",
    "Recovery",
    "TOPICS",
    "FieldDiff",
    "FrameDiff",
    "Rerun",
    "LoggedMessage",
    "Run",
    "RunWriter",
    "Salvage",
    "Topic",
    "TopicInfo",
    "UNIX_TIME_FROM_NS",
    "diff_messages",
    "flatten",
    "foxglove_layout",
    "image_annotations",
    "open_run",
    "pixels_of",
    "recover",
    "rerun",
    "scene_update",
    "versions",
    "write_poses_csv",
    "write_topic_csv",
]
