"""ROS 2 bags (both storages) and plain MCAP files (ROS 2, Foxglove protobuf and JSON messages); their bad inputs.

Inputs are written with rosbags' Writer, mcap-ros2-support's writer, foxglove-sdk and the plain mcap Writer only.
"""

import base64
import json

import cv2
import numpy as np
import pytest
from rosbags.rosbag2 import StoragePlugin

from microservo.errors import SourceError
from pipeline.sources import BagSource, McapSource, open_source

from .writers import TYPES, CompressedImage, Image, String, ros_compressed, ros_image, stamps, write_bag


@pytest.mark.parametrize("storage", [StoragePlugin.SQLITE3, StoragePlugin.MCAP])
def test_a_rosbag2_in_either_storage_pairs_by_header_stamp(tmp_path, rendered, storage):
    t = stamps(rendered)
    left = [(s + 7_000_000, ros_image(img, s, "mono16")) for s, img in zip(t, rendered.images["i"])]
    # camera j's stamps lag by 2 ms and it dropped frame 3; the recorder got them in another order than their stamps
    right = [
        (s + 30_000_000 - k * 1_000_000, ros_compressed(img, s + 2_000_000)) for k, (s, img) in enumerate(zip(t, rendered.images["j"])) if k != 3
    ]
    right.reverse()
    bag = write_bag(
        tmp_path / "bag", storage, {"/left/image_raw": (Image.__msgtype__, left), "/right/image_raw/compressed": (CompressedImage.__msgtype__, right)}
    )
    with open_source(bag, topic_i="/left/image_raw", topic_j="/right/image_raw/compressed") as source:
        assert isinstance(source, BagSource)
        d = source.describe()
        frames = list(source.frames())
    assert d.kind == "rosbag2" and d.time_base == "header stamps" and d.frame_interval_s == pytest.approx(0.05)
    assert d.cameras["i"].origin == "/left/image_raw (sensor_msgs/msg/Image, 8 messages)" and d.cameras["i"].bit_depth == 16
    assert d.pairs == 7 and d.unpaired == {"i": 1, "j": 0}
    assert [f.t_ns for f in frames] == t  # header stamps (camera i's), not the receive times
    assert [f.status for f in frames] == ["ok"] * 3 + ["unpaired"] + ["ok"] * 4
    for k, f in enumerate(frames):
        if f.status == "ok":
            assert np.array_equal(f.image_i, rendered.images["i"][k]) and np.array_equal(f.image_j, rendered.images["j"][k])


@pytest.mark.parametrize("encoding", ["mono8", "bgr8", "rgb8", "bayer_rggb8"])
def test_raw_image_encodings_in_a_bag(tmp_path, rendered, encoding):
    t = stamps(rendered)[:3]
    streams = {f"/{cam}": (Image.__msgtype__, [(s, ros_image(img, s, encoding)) for s, img in zip(t, rendered.images[cam])]) for cam in "ij"}
    with BagSource(write_bag(tmp_path / "bag", StoragePlugin.SQLITE3, streams), "/i", "/j") as source:
        frames = list(source.frames())
    assert [f.status for f in frames] == ["ok"] * 3
    # colour of a grey image is grey again; a grey scene's Bayer mosaic demosaics to itself but across the edges
    tolerance = 0 if encoding == "mono8" else 1
    assert np.abs(frames[1].image_j.astype(int) - rendered.images["j"][1]).max() <= (tolerance if "bayer" not in encoding else 255)
    assert np.median(np.abs(frames[1].image_j.astype(int) - rendered.images["j"][1])) <= tolerance


def test_unknown_encodings_and_unnamed_bayer_patterns_are_frame_statuses(tmp_path, rendered):
    t = stamps(rendered)[:4]
    encodings = ["mono8", "yuv422", "bayer", "mono8"]
    left = [(s, ros_image(img, s, enc)) for s, img, enc in zip(t, rendered.images["i"], encodings)]
    right = [(s, ros_image(img, s)) for s, img in zip(t, rendered.images["j"])]
    bag = write_bag(tmp_path / "bag", StoragePlugin.MCAP, {"/l": (Image.__msgtype__, left), "/r": (Image.__msgtype__, right)})
    with BagSource(bag, "/l", "/r") as source:
        frames = list(source.frames())
    assert [f.status for f in frames] == ["ok", "unreadable_image", "unreadable_image", "ok"]
    assert "/l message 1: unknown image encoding 'yuv422'" in frames[1].detail
    assert "/l message 2: encoding 'bayer': Bayer pattern not named" in frames[2].detail


def test_missing_topics_list_what_the_bag_holds(tmp_path, rendered):
    t = stamps(rendered)[:2]
    bag = write_bag(
        tmp_path / "bag",
        StoragePlugin.SQLITE3,
        {
            "/left/image_raw": (Image.__msgtype__, [(s, ros_image(img, s)) for s, img in zip(t, rendered.images["i"])]),
            "/rosout_text": (String.__msgtype__, [(t[0], String(data="hello"))]),
        },
    )
    with pytest.raises(SourceError) as info:
        BagSource(bag, None, None)
    assert str(info.value).splitlines() == [
        f"{bag}: name each camera's image topic with --topic-i and --topic-j; it holds:",
        "  /left/image_raw  sensor_msgs/msg/Image [cdr]  2 messages",
        "  /rosout_text     std_msgs/msg/String [cdr]  1 messages   (not an image type)",
    ]
    with pytest.raises(SourceError, match="--topic-j /right/image_raw: no such topic; it holds:\n  /left/image_raw"):
        BagSource(bag, "/left/image_raw", "/right/image_raw")
    with pytest.raises(SourceError, match="--topic-j /rosout_text: type std_msgs/msg/String, expected one of sensor_msgs/msg/Image"):
        BagSource(bag, "/left/image_raw", "/rosout_text")
    with pytest.raises(SourceError, match="a ROS 2 bag holds topics; name the cameras with --topic-i"):
        open_source(bag, cam_i="left", cam_j="right")


def test_a_plain_mcap_file_of_ros_2_messages(tmp_path, rendered):
    from mcap_ros2.writer import Writer as Ros2Writer

    path = tmp_path / "rig.mcap"
    msgdef, _ = TYPES.generate_msgdef(Image.__msgtype__, ros_version=2)
    with open(path, "wb") as f:
        w = Ros2Writer(f)
        schema = w.register_msgdef(Image.__msgtype__, msgdef)
        for s, a, b in zip(stamps(rendered), rendered.images["i"], rendered.images["j"]):
            for topic, img in (("/cam_i", a), ("/cam_j", b)):
                w.write_message(
                    topic,
                    schema,
                    {
                        "header": {"stamp": {"sec": s // 10**9, "nanosec": s % 10**9}, "frame_id": topic},
                        "height": img.shape[0],
                        "width": img.shape[1],
                        "encoding": "mono8",
                        "is_bigendian": 0,
                        "step": img.shape[1],
                        "data": img.tobytes(),
                    },
                    log_time=s,
                    publish_time=s,
                )
        w.finish()
    with open_source(path, topic_i="/cam_i", topic_j="/cam_j") as source:
        assert isinstance(source, McapSource) and source.describe().pairs == 8
        frames = list(source.frames())
    assert all(np.array_equal(f.image_i, rendered.images["i"][k]) for k, f in enumerate(frames))


def test_a_plain_mcap_file_of_foxglove_protobuf_and_json_images(tmp_path, rendered):
    import foxglove
    from foxglove.channels import CompressedImageChannel, RawImageChannel
    from foxglove.messages import CompressedImage as FoxCompressed
    from foxglove.messages import RawImage, Timestamp

    t = stamps(rendered)
    path = tmp_path / "fox.mcap"
    with foxglove.open_mcap(str(path)):
        raw, compressed = RawImageChannel("/cam_i/raw"), CompressedImageChannel("/cam_j/png")
        for s, a, b in zip(t, rendered.images["i"], rendered.images["j"]):
            stamp = Timestamp(sec=s // 10**9, nsec=s % 10**9)
            raw.log(
                RawImage(timestamp=stamp, frame_id="i", width=a.shape[1], height=a.shape[0], encoding="mono8", step=a.shape[1], data=a.tobytes()),
                log_time=s + 1000,
            )
            compressed.log(FoxCompressed(timestamp=stamp, frame_id="j", data=cv2.imencode(".png", b)[1].tobytes(), format="png"), log_time=s + 2000)
    with McapSource(path, "/cam_i/raw", "/cam_j/png") as source:
        d = source.describe()
        frames = list(source.frames())
    assert d.cameras["j"].origin == "/cam_j/png (foxglove.CompressedImage, 8 messages)" and [f.t_ns for f in frames] == t
    assert all(np.array_equal(f.image_j, rendered.images["j"][k]) and f.png_j is not None for k, f in enumerate(frames))

    from mcap.writer import Writer as McapWriter

    # Foxglove's JSON encoding of the same schemas: bytes as base64, time as {sec, nsec}
    path = tmp_path / "fox-json.mcap"
    with open(path, "wb") as f:
        w = McapWriter(f)
        w.start()
        ids = {}
        for topic, name in (("/cam_i", "foxglove.RawImage"), ("/cam_j", "foxglove.CompressedImage")):
            schema = w.register_schema(name, "jsonschema", json.dumps({"type": "object", "title": name}).encode())
            ids[topic] = w.register_channel(topic, "json", schema)
        for s, a, b in zip(t, rendered.images["i"], rendered.images["j"]):
            stamp = {"sec": s // 10**9, "nsec": s % 10**9}
            messages = {
                "/cam_i": {
                    "timestamp": stamp,
                    "frame_id": "i",
                    "width": a.shape[1],
                    "height": a.shape[0],
                    "encoding": "mono8",
                    "step": a.shape[1],
                    "data": base64.b64encode(a.tobytes()).decode(),
                },
                "/cam_j": {
                    "timestamp": stamp,
                    "frame_id": "j",
                    "format": "png",
                    "data": base64.b64encode(cv2.imencode(".png", b)[1].tobytes()).decode(),
                },
            }
            for topic, msg in messages.items():
                w.add_message(ids[topic], log_time=s, data=json.dumps(msg).encode(), publish_time=s)
        w.finish()
    with McapSource(path, "/cam_i", "/cam_j") as source:
        frames = list(source.frames())
    assert [f.status for f in frames] == ["ok"] * 8 and np.array_equal(frames[7].image_i, rendered.images["i"][7])


def test_a_truncated_or_foreign_mcap_file(tmp_path, rendered):
    (tmp_path / "notes.mcap").write_bytes(b"t_ns,cam_i,cam_j\n")
    with pytest.raises(SourceError, match="notes.mcap: not a readable MCAP file"):
        McapSource(tmp_path / "notes.mcap", "/a", "/b")
    from mcap_ros2.writer import Writer as Ros2Writer

    path = tmp_path / "cut.mcap"
    msgdef, _ = TYPES.generate_msgdef(Image.__msgtype__, ros_version=2)
    with open(path, "wb") as f:
        w = Ros2Writer(f, chunk_size=1024)  # a chunk per message: a cut file still holds whole ones
        schema = w.register_msgdef(Image.__msgtype__, msgdef)
        for s, a, b in zip(stamps(rendered), rendered.images["i"], rendered.images["j"]):
            for topic, img in (("/i", a), ("/j", b)):
                w.write_message(
                    topic,
                    schema,
                    {
                        "header": {"stamp": {"sec": s // 10**9, "nanosec": s % 10**9}, "frame_id": ""},
                        "height": 512,
                        "width": 640,
                        "encoding": "mono8",
                        "is_bigendian": 0,
                        "step": 640,
                        "data": img.tobytes(),
                    },
                    log_time=s,
                )
        w.finish()
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])  # the recorder was killed: no summary, no footer
    with McapSource(path, "/i", "/j") as source:
        frames = list(source.frames())
    good = [f for f in frames if f.status == "ok"]
    assert 2 <= len(good) < 8 and all(np.array_equal(f.image_i, rendered.images["i"][k]) for k, f in enumerate(good))


def test_a_damaged_zstd_chunk_of_a_plain_mcap_file_ends_the_frames_before_it(tmp_path, rendered):
    from .writers import write_layout

    path, options, _ = write_layout("mcap-foxglove", tmp_path, rendered)
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0xFF  # inside the zstd-compressed chunk of the images
    path.write_bytes(bytes(data))
    with McapSource(path, options[1], options[3]) as source:  # was: zstandard's ZstdError out of frames()
        frames = list(source.frames())
    assert len([f for f in frames if f.status == "ok"]) < 8


def test_a_damaged_metadata_yaml_is_one_line(tmp_path, rendered):
    t = stamps(rendered)
    bag = write_bag(
        tmp_path / "bag",
        StoragePlugin.SQLITE3,
        {topic: (Image.__msgtype__, [(s, ros_image(rendered.images[cam][0], s)) for s in t[:2]]) for cam, topic in (("i", "/i"), ("j", "/j"))},
    )
    meta = bag / "metadata.yaml"
    good = meta.read_text()
    meta.write_text(good.replace("message_count: 2", "message_count: two"))  # rosbags sums the counts: a TypeError in it
    with pytest.raises(SourceError, match=r"bag: rosbags cannot list the bag's topics \(metadata.yaml damaged\?\)"):
        BagSource(bag, "/i", "/j")
    meta.write_text(good + "\n  : [\n")
    with pytest.raises(SourceError, match=r"bag: rosbags cannot open the bag: Could not load YAML") as info:
        BagSource(bag, "/i", "/j")
    assert "\n" not in str(info.value)


def test_a_stamp_before_1970_or_beyond_int64_ns_is_a_frame_status_and_the_other_pairs_are_kept(tmp_path, rendered):
    # a bag's stamp of sec = -1 ended process at its first step (the log holds no time before 0) with no frame kept;
    # Foxglove JSON's sec = 10^12 (after 2262) an OverflowError traceback in the pairing's int64 arrays
    t = stamps(rendered)
    left = [(s, ros_image(img, s if k else -1_000_000_000)) for k, (s, img) in enumerate(zip(t, rendered.images["i"]))]
    right = [(s, ros_image(img, s)) for s, img in zip(t, rendered.images["j"])]
    bag = write_bag(tmp_path / "bag", StoragePlugin.SQLITE3, {"/i": (Image.__msgtype__, left), "/j": (Image.__msgtype__, right)})

    from mcap.writer import Writer as McapWriter

    path = tmp_path / "fox-json.mcap"
    with open(path, "wb") as f:
        w = McapWriter(f)
        w.start()
        schema = w.register_schema("foxglove.RawImage", "jsonschema", json.dumps({"type": "object"}).encode())
        ids = {cam: w.register_channel(f"/{cam}", "json", schema) for cam in "ij"}
        for k, s in enumerate(t):
            for cam in "ij":
                a = rendered.images[cam][k]
                sec = 10**12 if (cam, k) == ("i", 5) else s // 10**9
                msg = {"timestamp": {"sec": sec, "nsec": s % 10**9}, "width": a.shape[1], "height": a.shape[0], "encoding": "mono8",
                       "step": a.shape[1], "data": base64.b64encode(a.tobytes()).decode()}
                w.add_message(ids[cam], log_time=s, data=json.dumps(msg).encode(), publish_time=s)
        w.finish()
    for source, bad in ((BagSource(bag, "/i", "/j"), 0), (McapSource(path, "/i", "/j"), 5)):
        with source:
            frames = list(source.frames())
        ok = [f for f in frames if f.status == "ok"]
        assert [f.t_ns for f in ok] == [s for k, s in enumerate(t) if k != bad]  # every other pair, camera j's partner unpaired
        assert f"/i message {bad}: no readable stamp from 0 to 2^63 - 1 ns" in [f.detail for f in frames if f.status == "unreadable_image"]


def test_an_mcap_file_cut_right_after_its_magic_is_named(tmp_path):
    # the file ends in the magic as a complete one does: mcap's summary reader seeked before its start ("[Errno 22]
    # Invalid argument", naming nothing)
    from mcap.writer import Writer as McapWriter

    path = tmp_path / "rig.mcap"
    with open(path, "wb") as f:
        w = McapWriter(f)
        w.start()
        w.finish()
    path.write_bytes(path.read_bytes()[:8])
    with pytest.raises(SourceError, match=r"rig.mcap: not a readable MCAP file: no message could be read"):
        McapSource(path, "/i", "/j")
