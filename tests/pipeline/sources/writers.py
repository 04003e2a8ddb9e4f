"""Inputs for the source tests: the shipped sample's scene rendered small and few, and writers of each layout.

Every layout is written with a third-party writer (cv2, tifffile,
cv2.VideoWriter, rosbags, mcap, foxglove-sdk), never with microservo's own
recording writer, and read back through microservo.
"""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from rosbags.rosbag2 import Writer
from rosbags.typesys import Stores, get_typestore

from calibration import save_calibration
from synth_images import load_scenario, render_pair

ROOT = Path(__file__).resolve().parents[3]
FRAMES = 8  # enough for the diameter median and the filter; 640x512 px keeps each test to seconds


@dataclass(frozen=True)
class Rendered:
    """The sample scene's first frames: both cameras' images, their times, the exact poses and the calibration file."""

    images: dict  # camera -> list of (H, W) uint8
    times_ns: list
    truth: dict  # (t_ns, object) -> end centre (3,) µm
    diameter_um: float
    calibration: Path
    fps: float


def render_sample(folder: Path) -> Rendered:
    """The sample scene's first :data:`FRAMES` frames; the calibration is saved in ``folder``."""
    sc = load_scenario(ROOT / "data" / "scenarios" / "sample.toml")
    images = {"i": [], "j": []}
    truth = {}
    times = [int(t) for t in sc.run.frame_times_ns()[:FRAMES]]
    for k, t in enumerate(times):
        scene, _ = sc.scene(k)
        pair = render_pair(scene, sc.frame_rng(k, "noise"))
        for cam in images:
            images[cam].append(pair.image(cam))
        truth[(t, "a")], truth[(t, "b")] = scene.a.end_center_um, scene.b.end_center_um
    cal = folder / "rig.json"  # kept away from the images on purpose
    save_calibration(sc.calibration, cal)
    assert sc.a.diameter_um == sc.b.diameter_um
    return Rendered(images, times, truth, sc.b.diameter_um, cal, sc.run.frame_rate_hz)


def raw_errors_um(poses_csv, rendered: Rendered) -> dict:
    """(t_ns, object) -> distance of poses.csv's raw end centre from the exact one, µm (frames with a raw pose)."""
    out = {}
    with open(poses_csv, newline="") as f:
        for row in csv.DictReader(f):
            if row["raw_x_um"]:
                got = np.array([float(row[f"raw_{c}_um"]) for c in "xyz"])
                out[(int(row["t_ns"]), row["object"])] = float(np.linalg.norm(got - rendered.truth[(int(row["t_ns"]), row["object"])]))
    return out


def write_folders(root, rendered, name=lambda k: f"img_{k + 1}.png", frames=None):
    for cam, sub in (("i", "left"), ("j", "right")):
        (root / sub).mkdir(parents=True, exist_ok=True)
        for k, image in enumerate(rendered.images[cam][:frames]):
            assert cv2.imwrite(str(root / sub / name(k)), image)
    return root


def write_video(path, images, fourcc="FFV1", fps=20.0):
    h, w = images[0].shape
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*fourcc), fps, (w, h), isColor=False)
    assert writer.isOpened()
    for image in images:
        writer.write(image)
    writer.release()
    return path


TYPES = get_typestore(Stores.ROS2_HUMBLE)
Image = TYPES.types["sensor_msgs/msg/Image"]
CompressedImage = TYPES.types["sensor_msgs/msg/CompressedImage"]
Header = TYPES.types["std_msgs/msg/Header"]
Time = TYPES.types["builtin_interfaces/msg/Time"]
String = TYPES.types["std_msgs/msg/String"]
T0 = 1_760_000_000_000_000_000  # stamps of a real clock: 2025


def header(t_ns, frame_id):
    return Header(stamp=Time(sec=t_ns // 10**9, nanosec=t_ns % 10**9), frame_id=frame_id)


def ros_image(image, t_ns, encoding="mono8"):
    data = image
    if encoding == "mono16":
        data = image.astype("<u2").view(np.uint8)
    elif encoding in ("bgr8", "rgb8"):
        data = np.dstack([image] * 3)
    elif encoding.startswith("bayer") or encoding == "yuv422":
        data = image  # a grey scene's mosaic is the grey image itself (R = G = B everywhere)
    h, w = image.shape
    step = data.size // h
    return Image(header=header(t_ns, "cam"), height=h, width=w, encoding=encoding, is_bigendian=0, step=step, data=np.ascontiguousarray(data).ravel())


def ros_compressed(image, t_ns, fmt="png"):
    ok, data = cv2.imencode(".png", image)
    return CompressedImage(header=header(t_ns, "cam"), format=fmt, data=data.ravel())


def write_bag(path, storage, streams):
    """``streams``: topic -> (msgtype, [(receive time, message)])."""
    with Writer(path, version=9, storage_plugin=storage) as w:
        for topic, (msgtype, messages) in streams.items():
            connection = w.add_connection(topic, msgtype, typestore=TYPES)
            for t, msg in messages:
                w.write(connection, t, TYPES.serialize_cdr(msg, msgtype))
    return path


def stamps(rendered):
    return [T0 + t for t in rendered.times_ns]


def write_layout(kind: str, root: Path, rendered: Rendered) -> tuple[Path, list[str], int]:
    """Write the rendered frames in layout ``kind``: (SOURCE, the options naming its cameras, the offset of its times in ns)."""
    import tifffile

    root.mkdir(parents=True, exist_ok=True)
    if kind == "png-folders":
        write_folders(root, rendered)
        return root, ["--cam-i", "left", "--cam-j", "right", "--fps", str(rendered.fps)], 0
    if kind == "tiff-glob":
        for cam in ("i", "j"):
            for k, image in enumerate(rendered.images[cam]):
                tifffile.imwrite(root / f"{cam}-{k + 1}.tif", image)
        return root, ["--cam-i", "i-*.tif", "--cam-j", "j-*.tif", "--fps", str(rendered.fps)], 0
    if kind == "tiff-stacks-12-bit":
        for cam in ("i", "j"):  # a 12-bit camera in 16-bit pages, times from ImageJ's frame interval
            stack = np.stack(rendered.images[cam]).astype(np.uint16) * 16
            tifffile.imwrite(root / f"cam_{cam}.tif", stack, imagej=True, metadata={"axes": "TYX", "finterval": 1.0 / rendered.fps})
        return root, ["--cam-i", "cam_i.tif", "--cam-j", "cam_j.tif"], 0
    if kind == "video":
        for cam in ("i", "j"):
            write_video(root / f"{cam}.avi", rendered.images[cam], fps=rendered.fps)
        return root, ["--cam-i", "i.avi", "--cam-j", "j.avi"], 0
    if kind.startswith("rosbag2"):
        from rosbags.rosbag2 import StoragePlugin

        storage = StoragePlugin.SQLITE3 if kind.endswith("sqlite3") else StoragePlugin.MCAP
        t = stamps(rendered)
        streams = {
            "/left/image_raw": (Image.__msgtype__, [(s + 4_000_000, ros_image(img, s, "mono16")) for s, img in zip(t, rendered.images["i"])]),
            "/right/image_raw/compressed": (
                CompressedImage.__msgtype__,
                [(s + 6_000_000, ros_compressed(img, s)) for s, img in zip(t, rendered.images["j"])],
            ),
        }
        bag = write_bag(root / "bag", storage, streams)
        return bag, ["--topic-i", "/left/image_raw", "--topic-j", "/right/image_raw/compressed"], T0
    if kind == "mcap-foxglove":
        import foxglove
        from foxglove.channels import CompressedImageChannel, RawImageChannel
        from foxglove.messages import CompressedImage as FoxCompressed
        from foxglove.messages import RawImage, Timestamp

        path = root / "rig.mcap"
        with foxglove.open_mcap(str(path)):
            raw, compressed = RawImageChannel("/cam_i"), CompressedImageChannel("/cam_j")
            for s, a, b in zip(stamps(rendered), rendered.images["i"], rendered.images["j"]):
                stamp = Timestamp(sec=s // 10**9, nsec=s % 10**9)
                raw.log(
                    RawImage(timestamp=stamp, frame_id="i", width=a.shape[1], height=a.shape[0], encoding="mono8", step=a.shape[1], data=a.tobytes()),
                    log_time=s,
                )
                compressed.log(FoxCompressed(timestamp=stamp, frame_id="j", data=cv2.imencode(".png", b)[1].tobytes(), format="png"), log_time=s)
        return path, ["--topic-i", "/cam_i", "--topic-j", "/cam_j"], T0
    raise ValueError(kind)


LAYOUTS = ("png-folders", "tiff-glob", "tiff-stacks-12-bit", "video", "rosbag2-sqlite3", "rosbag2-mcap", "mcap-foxglove")
