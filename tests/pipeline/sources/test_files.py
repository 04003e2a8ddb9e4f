"""A folder plus one path per camera: image folders, globs, TIFF stacks and their tags, videos; their bad inputs.

Inputs are written with cv2.imwrite, tifffile and cv2.VideoWriter only.
"""

import json

import cv2
import numpy as np
import pytest
import tifffile

from calibration import load_calibration
from microservo.errors import SourceError
from pipeline.sources import FilesSource, open_source

from .writers import write_folders, write_video


def test_image_folders_are_paired_in_natural_order(tmp_path, rendered):
    root = write_folders(tmp_path, rendered)  # img_1 .. img_8: a plain sort would put img_10 after img_1
    for k in range(8, 11):
        cv2.imwrite(str(root / "left" / f"img_{k + 1}.png"), rendered.images["i"][k % 8])
        cv2.imwrite(str(root / "right" / f"img_{k + 1}.png"), rendered.images["j"][k % 8])
    with FilesSource(root, "left", "right", fps=20.0) as source:
        d = source.describe()
        assert d.pairs == 11 and d.cameras["i"].origin == "left/ (11 PNG files)" and d.frame_interval_s == pytest.approx(0.05)
        frames = list(source.frames())
    assert [f.t_ns for f in frames] == [k * 50_000_000 for k in range(11)]
    assert all(np.array_equal(f.image_i, rendered.images["i"][k % 8]) for k, f in enumerate(frames))
    assert frames[9].png_i is not None  # a PNG frame keeps its bytes for the log


def test_a_glob_of_tiff_files_with_micromanager_times(tmp_path, rendered):
    for cam in ("i", "j"):
        for k, image in enumerate(rendered.images[cam]):
            meta = json.dumps({"ElapsedTime-ms": 1000.0 + 50.0 * k + (0.4 if cam == "j" else 0.0), "BitDepth": 8})
            tifffile.imwrite(tmp_path / f"cam{cam}_{k}.tif", image, extratags=[(51123, "s", 0, meta, True)])
    with open_source(tmp_path, cam_i="cami_*.tif", cam_j="camj_*.tif") as source:
        d = source.describe()
        assert d.time_base == "camera i's MicroManager ElapsedTime-ms" and d.cameras["j"].bit_depth == 8
        frames = list(source.frames())
    assert [f.t_ns for f in frames] == [1_000_000_000 + 50_000_000 * k for k in range(8)]  # camera i's clock
    assert np.array_equal(frames[3].image_j, rendered.images["j"][3])


@pytest.mark.parametrize("kind", ["imagej", "ome-delta", "ome-increment", "micromanager"])
def test_tiff_stacks_and_the_times_their_tags_carry(tmp_path, rendered, kind):
    for cam in ("i", "j"):
        stack = np.stack(rendered.images[cam]).astype(np.uint16) * 16  # a 12-bit camera in 16-bit pages
        path = tmp_path / f"{cam}.tif"
        if kind == "imagej":
            tifffile.imwrite(path, stack, imagej=True, metadata={"axes": "TYX", "finterval": 0.05})
        elif kind == "ome-delta":
            tifffile.imwrite(path, stack, ome=True, metadata={"axes": "TYX", "SignificantBits": 12,
                             "Plane": {"DeltaT": [25.0 * k for k in range(8)], "DeltaTUnit": ["ms"] * 8}})
        elif kind == "ome-increment":
            tifffile.imwrite(path, stack, ome=True, metadata={"axes": "TYX", "TimeIncrement": 0.025, "TimeIncrementUnit": "s"})
        else:
            with tifffile.TiffWriter(path) as w:
                for k, page in enumerate(stack):
                    w.write(page, extratags=[(51123, "s", 0, json.dumps({"ElapsedTime-ms": 25.0 * k, "BitDepth": 12}), True)])
    with open_source(tmp_path, cam_i="i.tif", cam_j="j.tif") as source:
        d = source.describe()
        frames = list(source.frames())
    step = 50_000_000 if kind == "imagej" else 25_000_000
    assert [f.t_ns for f in frames] == [k * step for k in range(8)]
    assert d.cameras["i"].origin == "i.tif (TIFF, 8 pages)"
    assert d.cameras["i"].bit_depth == (16 if kind in ("imagej", "ome-increment") else 12)
    assert frames[5].image_i.dtype == np.uint16 and np.array_equal(frames[5].image_i, rendered.images["i"][5].astype(np.uint16) * 16)


def test_a_tiff_without_times_needs_fps_and_datetime_is_not_a_frame_time(tmp_path, rendered):
    for cam in ("i", "j"):
        tifffile.imwrite(tmp_path / f"{cam}.tif", np.stack(rendered.images[cam]), photometric="minisblack", datetime="2026:01:02 03:04:05")
    with pytest.raises(SourceError, match="the frames carry no times .*pass --fps HZ"):
        FilesSource(tmp_path, "i.tif", "j.tif")
    with FilesSource(tmp_path, "i.tif", "j.tif", fps=40.0) as source:
        assert [f.t_ns for f in source.frames()][:3] == [0, 25_000_000, 50_000_000]


def test_a_tiff_that_is_not_one_image_per_page_is_refused(tmp_path, rendered):
    pages = np.stack(rendered.images["i"][:2])
    tifffile.imwrite(tmp_path / "big.tif", pages, photometric="minisblack", description="ImageJ=1.11a\nimages=8\nframes=8\n")
    with pytest.raises(SourceError, match="an ImageJ stack of 8 images in 2 page"):
        FilesSource(tmp_path, "big.tif", "big.tif", fps=1.0)
    tifffile.imwrite(tmp_path / "hyper.tif", np.stack([pages] * 2, axis=1), imagej=True, metadata={"axes": "TCYX"})
    with pytest.raises(SourceError, match="a hyperstack with 2 channels x focal planes per time point"):
        FilesSource(tmp_path, "hyper.tif", "hyper.tif", fps=1.0)
    tifffile.imwrite(tmp_path / "zt.tif", np.stack([pages] * 2, axis=1), imagej=True, metadata={"axes": "TZYX"})
    with pytest.raises(SourceError, match="a hyperstack with 2 channels x focal planes per time point"):
        FilesSource(tmp_path, "zt.tif", "zt.tif", fps=1.0)


def test_a_plain_imagej_stack_is_one_frame_per_page(tmp_path, rendered):
    # tifffile writes a 3-D stack without axes as `channels` (ImageJ itself as `slices`): with no `frames` beside them
    # they are the frames of a time series, as a camera program that knows no axes saves one
    for cam in ("i", "j"):
        tifffile.imwrite(tmp_path / f"{cam}.tif", np.stack(rendered.images[cam]), imagej=True, metadata={"finterval": 0.05})
    description = tifffile.TiffFile(tmp_path / "i.tif").pages[0].description
    assert "channels=8" in description and "frames" not in description
    with open_source(tmp_path, cam_i="i.tif", cam_j="j.tif") as source:
        frames = list(source.frames())
    assert [f.t_ns for f in frames] == [k * 50_000_000 for k in range(8)]
    assert np.array_equal(frames[6].image_j, rendered.images["j"][6])


def test_colour_and_bayer_tiffs(tmp_path, rendered):
    grey = rendered.images["i"][0]
    tifffile.imwrite(tmp_path / "rgb.tif", np.dstack([grey] * 3))  # RGB of a grey image: grey again
    cfa = [(33421, "H", 2, (2, 2), True), (33422, "B", 4, bytes([0, 1, 1, 2]), True)]  # CFARepeatPatternDim, CFAPattern RGGB
    tifffile.imwrite(tmp_path / "cfa.tif", grey, photometric=32803, extratags=cfa)
    tifffile.imwrite(tmp_path / "cfa-unnamed.tif", grey, photometric=32803)
    with FilesSource(tmp_path, "rgb.tif", "cfa.tif", fps=1.0) as source:
        frame = next(source.frames())
    assert frame.status == "ok" and np.abs(frame.image_i.astype(int) - grey).max() <= 1
    # a grey scene's mosaic demosaics to itself up to the interpolation across the edges (a few grey levels there)
    assert np.median(np.abs(frame.image_j.astype(int) - grey)) <= 1
    with FilesSource(tmp_path, "rgb.tif", "cfa-unnamed.tif", fps=1.0) as source:
        frame = next(source.frames())
    assert frame.status == "unreadable_image" and "Bayer (CFA) page whose pattern is not named" in frame.detail


def test_videos_carry_their_own_times(tmp_path, rendered):
    for cam in ("i", "j"):
        write_video(tmp_path / f"{cam}.avi", rendered.images[cam], fps=25.0)
    with open_source(tmp_path, cam_i="i.avi", cam_j="j.avi") as source:
        d = source.describe()
        assert d.time_base == "camera i's video timestamps" and d.frame_interval_s == pytest.approx(0.04) and d.pairs == 8
        frames = list(source.frames())
        again = list(source.frames())  # a recording reads again from the start
    assert [f.t_ns for f in frames] == [k * 40_000_000 for k in range(8)]
    assert all(np.array_equal(f.image_j, rendered.images["j"][k]) for k, f in enumerate(frames))  # FFV1 is lossless
    assert len(again) == 8 and np.array_equal(again[0].image_i, frames[0].image_i)


def test_stacks_of_different_lengths_keep_every_pair_and_count_the_rest(tmp_path, rendered):
    tifffile.imwrite(tmp_path / "i.tif", np.stack(rendered.images["i"]), photometric="minisblack")
    tifffile.imwrite(tmp_path / "j.tif", np.stack(rendered.images["j"][:5]), photometric="minisblack")
    with FilesSource(tmp_path, "i.tif", "j.tif", fps=20.0) as source:
        d = source.describe()
        frames = list(source.frames())
    assert d.pairs == 5 and d.unpaired == {"i": 3, "j": 0} and "unpaired frames: camera i 3" in d.lines()
    assert [f.status for f in frames] == ["ok"] * 5 + ["unpaired"] * 3
    assert "camera i's frame 5 has no frame of the other camera" in frames[5].detail


def test_a_truncated_video_keeps_its_frames_and_the_other_camera_s_rest_is_unpaired(tmp_path, rendered):
    write_video(tmp_path / "i.mkv", rendered.images["i"])
    full = write_video(tmp_path / "j.mkv", rendered.images["j"]).read_bytes()
    (tmp_path / "j.mkv").write_bytes(full[: int(len(full) * 0.55)])  # cut off: a recording interrupted mid-file
    with FilesSource(tmp_path, "i.mkv", "j.mkv") as source:
        frames = list(source.frames())
    good = [f for f in frames if f.status == "ok"]
    assert 1 <= len(good) < 8 and all(np.array_equal(f.image_j, rendered.images["j"][f.index]) for f in good)
    assert frames[-1].status == "unpaired" and "the video ends after" in frames[-1].detail and "truncated" in frames[-1].detail
    assert len(frames) == 8  # every frame of camera i is accounted for


def test_unreadable_videos_and_missing_paths_are_one_clear_error(tmp_path, rendered):
    (tmp_path / "i.avi").write_bytes(b"RIFF" + bytes(np.random.default_rng(1).integers(0, 256, 4000, dtype=np.uint8)))
    write_video(tmp_path / "j.avi", rendered.images["j"])
    with pytest.raises(SourceError, match=r"--cam-i i.avi: OpenCV cannot open it as a video"):
        FilesSource(tmp_path, "i.avi", "j.avi")
    with pytest.raises(SourceError, match=r"--cam-i left: no such file or folder; the folder holds:\n  i.avi \(video\)\n  j.avi \(video\)"):
        FilesSource(tmp_path, "left", "j.avi")


def test_frames_of_changing_size_and_corrupt_files_get_statuses(tmp_path, rendered):
    root = write_folders(tmp_path, rendered)
    cv2.imwrite(str(root / "left" / "img_3.png"), rendered.images["i"][2][:-8])
    (root / "right" / "img_5.png").write_bytes(b"\x89PNG\r\n\x1a\nbroken")
    with FilesSource(root, "left", "right", fps=20.0) as source:  # no calibration: the first frame's size rules
        statuses = [(f.status, f.detail) for f in source.frames()]
    assert statuses[2] == ("wrong_size", f"{root / 'left' / 'img_3.png'}: 640x504 px, the first frame's is 640x512 for camera i")
    assert statuses[4][0] == "unreadable_image" and "OpenCV cannot decode it" in statuses[4][1]
    assert [s for s, _ in statuses].count("ok") == 6
    cal = load_calibration(rendered.calibration)
    cv2.imwrite(str(root / "left" / "img_1.png"), rendered.images["i"][0][:, :-4])  # the first frame itself is off
    with FilesSource(root, "left", "right", fps=20.0, calibration=cal) as source:
        first = next(source.frames())
    assert first.status == "wrong_size" and "636x512 px, calibration says 640x512 for camera i" in first.detail


def test_a_folder_without_camera_paths_lists_what_it_holds(tmp_path, rendered):
    write_folders(tmp_path, rendered)
    write_video(tmp_path / "overview.avi", rendered.images["i"][:2])
    with pytest.raises(SourceError) as info:
        open_source(tmp_path)
    message = str(info.value)
    assert "not a recording folder (no frames.csv): name each camera's images with --cam-i PATH --cam-j PATH" in message
    assert "  left/ (8 image files: PNG)\n  overview.avi (video)\n  right/ (8 image files: PNG)" in message
    with pytest.raises(SourceError, match="name both cameras"):
        open_source(tmp_path, cam_i="left")
    with pytest.raises(SourceError, match="--topic-i name the topics of a ROS 2 bag"):
        open_source(tmp_path, topic_i="/left")


@pytest.mark.parametrize("spec", ["left", "left/*.png"])
def test_an_entry_with_an_image_name_that_is_no_image_keeps_the_pairs_aligned(tmp_path, rendered, spec):
    root = write_folders(tmp_path, rendered)
    (root / "left" / "img_4.png").unlink()
    (root / "left" / "img_4.png").mkdir()  # a folder where a frame should be: still camera i's frame 3
    with FilesSource(root, spec, "right", fps=20.0) as source:
        frames = list(source.frames())
    assert [f.status for f in frames] == ["ok"] * 3 + ["unreadable_image"] + ["ok"] * 4
    assert "img_4.png" in frames[3].detail
    assert all(np.array_equal(f.image_i, rendered.images["i"][k]) for k, f in enumerate(frames) if f.status == "ok")


@pytest.mark.parametrize("tag", ["micromanager-nan", "micromanager-inf", "micromanager-true", "imagej-huge", "ome-increment-inf", "ome-delta-nan"])
def test_a_time_tag_that_holds_no_time_is_named_and_fps_still_reads_the_stack(tmp_path, rendered, tag):
    # tifffile writes the tags as a camera program with a broken clock would: NaN, inf, true, 1e300 s apart
    for cam in ("i", "j"):
        stack, path = np.stack(rendered.images[cam]), tmp_path / f"{cam}.tif"
        if tag.startswith("micromanager"):
            value = {"nan": float("nan"), "inf": float("inf"), "true": True}[tag.split("-")[1]]
            with tifffile.TiffWriter(path) as w:
                for page in stack:
                    w.write(page, extratags=[(51123, "s", 0, json.dumps({"ElapsedTime-ms": value, "BitDepth": [12]}), True)])
        elif tag == "imagej-huge":
            tifffile.imwrite(path, stack, imagej=True, metadata={"axes": "TYX", "finterval": 1e300})
        elif tag == "ome-increment-inf":
            tifffile.imwrite(path, stack, ome=True, metadata={"axes": "TYX", "TimeIncrement": float("inf"), "SignificantBits": "twelve"})
        else:
            tifffile.imwrite(path, stack, ome=True, metadata={"axes": "TYX", "Plane": {"DeltaT": [float("nan")] * 8}})
    with pytest.raises(SourceError, match=r"no times \(.*--cam-i i\.tif: page \d's .* is no time .*pass --fps HZ"):
        FilesSource(tmp_path, "i.tif", "j.tif")
    with FilesSource(tmp_path, "i.tif", "j.tif", fps=20.0) as source:
        assert source.describe().cameras["i"].bit_depth == 8  # a bit depth tag that is no count of bits: the container's
        frames = list(source.frames())
    assert [f.status for f in frames] == ["ok"] * 8 and np.array_equal(frames[7].image_j, rendered.images["j"][7])
