"""The live-camera source (OpenCV VideoCapture), with video files standing in for the two cameras."""

import numpy as np
import pytest

from microservo.errors import SourceError
from pipeline.sources import CaptureSource, FrameSource

from .writers import write_video


def test_two_captures_give_grabbed_pairs_until_one_stops(tmp_path, rendered):
    write_video(tmp_path / "i.avi", rendered.images["i"])
    write_video(tmp_path / "j.avi", rendered.images["j"][:6])
    with CaptureSource(str(tmp_path / "i.avi"), str(tmp_path / "j.avi")) as source:
        assert isinstance(source, FrameSource)
        d = source.describe()
        frames = list(source.frames())
    assert d.kind == "capture" and d.time_base == "video timestamps" and d.cameras["i"].origin.endswith("(OpenCV VideoCapture at 20 fps)")
    assert [f.t_ns for f in frames] == [k * 50_000_000 for k in range(6)]
    assert all(
        np.array_equal(f.image_i, rendered.images["i"][k]) and np.array_equal(f.image_j, rendered.images["j"][k]) for k, f in enumerate(frames)
    )
    assert source.stopped == "camera j delivered no frame after 6"


def test_a_camera_that_does_not_open_is_named(tmp_path):
    with pytest.raises(SourceError, match=r"camera i \('.*nothing.avi'\): OpenCV cannot open it as a video"):
        CaptureSource(str(tmp_path / "nothing.avi"), str(tmp_path / "nothing.avi"))
