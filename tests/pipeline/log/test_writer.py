"""The run log writer, read back with the plain ``mcap`` reader (+ mcap-protobuf-support)."""

import json

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from pipeline.log import RunWriter, open_run
from pipeline.loop import Step
from pipeline.messages import MESSAGE_TYPES, PosesMessage
from tests.pipeline.log.conftest import T0_NS

# DESIGN.md's topic table: topic -> (schema name, schema encoding, message encoding)
DESIGN_TABLE = {
    "/cam_i/image": ("foxglove.RawImage", "protobuf", "protobuf"),
    "/cam_j/image": ("foxglove.RawImage", "protobuf", "protobuf"),
    "/cam_i/annotations": ("foxglove.ImageAnnotations", "protobuf", "protobuf"),
    "/cam_j/annotations": ("foxglove.ImageAnnotations", "protobuf", "protobuf"),
    "/cam_i/features": ("microservo.FeaturesMessage", "jsonschema", "json"),
    "/cam_j/features": ("microservo.FeaturesMessage", "jsonschema", "json"),
    "/pose/raw": ("microservo.PosesMessage", "jsonschema", "json"),
    "/pose/filtered": ("microservo.PosesMessage", "jsonschema", "json"),
    "/collision": ("microservo.CollisionMessage", "jsonschema", "json"),
    "/control": ("microservo.ControlMessage", "jsonschema", "json"),
    "/stage": ("microservo.StageMessage", "jsonschema", "json"),
    "/truth": ("microservo.PosesMessage", "jsonschema", "json"),
    "/scene": ("foxglove.SceneUpdate", "protobuf", "protobuf"),
}
# the frames the scene uses, once at the start (issue 10: the 3-D panel must know frame world from the first message)
TF = {"/tf": ("foxglove.FrameTransforms", "protobuf", "protobuf")}


def read_all(path):
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        protobuf = DecoderFactory()
        decoded = [(c.topic, m.log_time, m.data, protobuf.decoder_for(c.message_encoding, s)(m.data) if c.message_encoding == "protobuf" else None)
                   for s, c, m in reader.iter_messages()]
        metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        attachments = {a.name: (a.media_type, a.data) for a in reader.iter_attachments()}
    return summary, decoded, metadata, attachments


def test_every_topic_schema_and_encoding_as_design_says(full_log):
    path, steps = full_log
    summary, decoded, _, _ = read_all(path)
    found = {c.topic: (summary.schemas[c.schema_id].name, summary.schemas[c.schema_id].encoding, c.message_encoding)
             for c in summary.channels.values()}
    assert found == DESIGN_TABLE | TF
    counts = {c.topic: summary.statistics.channel_message_counts[c.id] for c in summary.channels.values()}
    assert counts == dict.fromkeys(DESIGN_TABLE, len(steps)) | {"/tf": 1}
    assert {ci.compression for ci in summary.chunk_indexes} == {"zstd"}


def test_log_time_is_the_steps_t_ns_and_json_carries_t_ns_and_frame(full_log):
    path, steps = full_log
    _, decoded, _, _ = read_all(path)
    times = {s.t_ns: s for s in steps}
    for topic, log_time, data, _ in decoded:
        assert log_time in times  # the steps are in Unix time already: time base 0
        if topic in DESIGN_TABLE and DESIGN_TABLE[topic][2] == "json":
            d = json.loads(data)
            assert (d["t_ns"], d["frame"]) == (log_time, times[log_time].frame)
            assert MESSAGE_TYPES[DESIGN_TABLE[topic][0]].from_json(d) == times[log_time].messages[topic]


def test_images_round_trip_bit_exactly(full_log):
    path, steps = full_log
    _, decoded, _, _ = read_all(path)
    by_time = {s.t_ns: s for s in steps}
    images = [(t, lt, d) for t, lt, _, d in decoded if t.endswith("/image")]
    assert len(images) == 2 * len(steps)
    for topic, log_time, msg in images:
        expected = by_time[log_time].messages[topic]
        dtype = {"mono8": "<u1", "mono16": "<u2"}[msg.encoding]
        assert (msg.width, msg.height, msg.step) == (expected.shape[1], expected.shape[0], expected.shape[1] * expected.itemsize)
        assert (msg.timestamp.seconds * 10**9 + msg.timestamp.nanos) == log_time
        np.testing.assert_array_equal(np.frombuffer(msg.data, dtype).reshape(expected.shape), expected)
    # and through our reader: arrays of the same dtype and bits
    for step, back in zip(steps, open_run(path).steps(["/cam_i/image", "/cam_j/image"])):
        for topic in ("/cam_i/image", "/cam_j/image"):
            assert back.messages[topic].dtype == step.messages[topic].dtype
            np.testing.assert_array_equal(back.messages[topic], step.messages[topic])


def test_metadata_and_attachments(full_log):
    path, _ = full_log
    _, _, metadata, attachments = read_all(path)
    record = metadata["microservo"]
    assert json.loads(record["config"]) == {"collision": {"inflate_diameter_a_um": 0.0}, "scenario": "test"}
    assert json.loads(record["calibration"])["units"] == "um"
    for package in ("microservo", "numpy", "foxglove-sdk", "mcap", "opencv-python-headless", "python"):
        assert record[f"version.{package}"]
    layout = attachments.pop("microservo.foxglove-layout.json")
    assert layout[0] == "application/json"
    assert {"configById", "layout", "globalVariables", "userNodes", "playbackConfig"} <= set(json.loads(layout[1]))
    assert attachments == {"calibration.json": ("application/json", b'{"units": "um"}\n'),
                           "scenario.toml": ("application/toml", b'name = "test"\n')}


def test_images_and_small_messages_are_in_separate_chunks(full_log):
    path, steps = full_log
    summary, _, _, _ = read_all(path)
    image_ids = {c.id for c in summary.channels.values() if c.topic.endswith("/image")}
    kinds = [set(ci.message_index_offsets) <= image_ids or not (set(ci.message_index_offsets) & image_ids) for ci in summary.chunk_indexes]
    assert all(kinds)
    assert len(summary.chunk_indexes) == 3 * len(steps)  # one small chunk and one chunk per image, per step


def test_annotations_draw_the_features(full_log):
    path, steps = full_log
    _, decoded, _, _ = read_all(path)
    (first,) = [d for t, lt, _, d in decoded if t == "/cam_i/annotations" and lt == steps[0].t_ns]
    edges, axis = first.points  # object a: its two edges, then its axis; b has no edges
    assert [(p.x, p.y) for p in edges.points] == [(10.0, 5.0), (10.0, 60.0), (30.0, 5.0), (30.0, 60.0)]
    assert [(p.x, p.y) for p in axis.points] == [(20.0, 5.0), (20.0, 60.0)]  # the mean of the two edges
    assert [(c.position.x, c.position.y) for c in first.circles] == [(20.0, 5.0)]
    assert [t.text for t in first.texts] == ["a: ok", "b: missing"]


def _rotate(q, v):
    x, y, z, w = q.x, q.y, q.z, q.w
    u = np.array([x, y, z])
    return 2 * (u @ v) * u + (w * w - u @ u) * np.asarray(v) + 2 * w * np.cross(u, v)


def test_scene_cylinders_contact_and_arrows(full_log):
    path, steps = full_log
    _, decoded, _, _ = read_all(path)
    k = 4  # gap -100 um: in contact
    (scene,) = [d for t, lt, _, d in decoded if t == "/scene" and lt == steps[k].t_ns]
    entities = {e.id: e for e in scene.entities}
    assert set(entities) == {"a", "b", "contact", "commands"}
    assert scene.deletions[0].type == 1  # ALL: each update replaces the previous scene
    poses = steps[k].messages["/pose/filtered"]
    for name in ("a", "b"):
        p = poses.objects[name]
        (cyl,) = entities[name].cylinders
        assert entities[name].frame_id == "world"
        # local z along the axis, centred half the drawn length (3 diameters) from the end disk; mm units
        np.testing.assert_allclose(_rotate(cyl.pose.orientation, [0, 0, 1]), p.axis, atol=1e-12)  # rounding of a unit quaternion
        centre_mm = (np.array(p.end_center_um) + 1.5 * p.diameter_um * np.array(p.axis)) / 1000
        np.testing.assert_allclose([cyl.pose.position.x, cyl.pose.position.y, cyl.pose.position.z], centre_mm, atol=1e-12)
        assert (cyl.size.x, cyl.size.z) == (p.diameter_um / 1000, 3 * p.diameter_um / 1000)
    (sphere,) = entities["contact"].spheres
    # contact point (2000, 0, -500) relative to a's end centre (the origin)
    assert (sphere.pose.position.x, sphere.pose.position.y, sphere.pose.position.z) == (2.0, 0.0, -0.5)
    u_a, u_d = entities["commands"].arrows
    np.testing.assert_allclose(_rotate(u_a.pose.orientation, [1, 0, 0]), [1, 0, 0], atol=1e-12)
    assert u_a.shaft_length + u_a.head_length == pytest.approx(0.120)  # 120 um/s for 1 s, in mm
    assert u_d.shaft_length + u_d.head_length == pytest.approx(0.300)


def test_bad_steps_are_refused_with_the_reason(tmp_path, full_log):
    _, steps = full_log
    with RunWriter(tmp_path / "bad.mcap", config={}) as log:
        log.write_step(steps[0])
        with pytest.raises(ValueError, match="expected a time after the previous step's"):
            log.write_step(steps[0])
        with pytest.raises(ValueError, match="topic '/scene' is not one a stage writes"):
            log.write_step(Step(1, steps[1].t_ns, {"/scene": object()}))
        with pytest.raises(ValueError, match=r"step.messages\['/truth'\]: expected a PosesMessage, got CollisionMessage"):
            log.write_step(Step(1, steps[1].t_ns, {"/truth": steps[1].messages["/collision"]}))
        with pytest.raises(ValueError, match=r"expected t_ns=.*, frame=7 as its step"):
            log.write_step(Step(7, steps[1].t_ns, {"/truth": steps[1].messages["/truth"]}))
        with pytest.raises(ValueError, match=r"expected a 2-D uint8 or uint16 array, got float64 array of shape \(2, 2\)"):
            log.write_step(Step(1, steps[1].t_ns, {"/cam_i/image": np.zeros((2, 2))}))
    with pytest.raises(FileExistsError, match="exists"):
        RunWriter(tmp_path / "bad.mcap", config={})
    assert open_run(tmp_path / "bad.mcap").topics["/truth"].count == 1  # the good step is kept


def test_non_contiguous_image_is_written_as_its_pixels(tmp_path):
    image = np.arange(20 * 30, dtype=np.uint16).reshape(20, 30)[::2, ::3]
    truth = PosesMessage(0, 0, {n: {"end_center_um": None, "axis": None, "diameter_um": None, "status": "missing"} for n in "ab"})
    with RunWriter(tmp_path / "v.mcap", config={}) as log:
        log.write_step(Step(0, 0, {"/cam_i/image": image, "/truth": truth}))
    (step,) = open_run(tmp_path / "v.mcap").steps()
    np.testing.assert_array_equal(step.messages["/cam_i/image"], image)


def test_png_frames_keep_their_own_bytes_and_decode_bit_exactly(tmp_path):
    import cv2

    from pipeline.log import EncodedImage, open_run
    from pipeline.loop import Step

    rng = np.random.default_rng(3)
    frames = [rng.integers(0, 256, (64, 80), dtype=np.uint8) for _ in range(3)]
    pngs = [cv2.imencode(".png", f)[1].tobytes() for f in frames]
    path = tmp_path / "png.mcap"
    with RunWriter(path, config={}) as writer:
        writer.write_step(Step(0, 0, {"/cam_i/image": EncodedImage(frames[0], pngs[0])}))
        writer.write_step(Step(1, 10, {"/cam_i/image": EncodedImage(frames[1], pngs[1])}))
        writer.write_step(Step(2, 20, {"/cam_i/image": frames[2]}))  # no PNG at hand: encoded losslessly
    with open(path, "rb") as fh:
        reader = make_reader(fh)
        schemas = {c.topic: reader.get_summary().schemas[c.schema_id].name for c in reader.get_summary().channels.values()}
        first = next(reader.iter_messages(topics=["/cam_i/image"]))[2].data
    assert schemas["/cam_i/image"] == "foxglove.CompressedImage"
    assert pngs[0] in first  # the file's bytes, not re-encoded
    for frame, logged in zip(frames, open_run(path).messages(["/cam_i/image"]), strict=True):
        np.testing.assert_array_equal(logged.message, frame)


def test_overlays_are_logged_only_with_their_image(tmp_path, full_log):
    # features at every step, images every 3rd step (as servo logs them): an overlay must not outlive its image
    _, steps = full_log
    path = tmp_path / "sparse.mcap"
    with RunWriter(path, config={}) as log:
        for k, step in enumerate(steps):
            log.write_step(step if k % 3 == 0 else step.without(("/cam_i/image", "/cam_j/image")))
    _, decoded, _, _ = read_all(path)
    times = {topic: [lt for t, lt, _, _ in decoded if t == topic] for topic in ("/cam_i/image", "/cam_i/annotations",
                                                                                 "/cam_j/image", "/cam_j/annotations",
                                                                                 "/cam_i/features")}
    assert times["/cam_i/annotations"] == times["/cam_i/image"] == [steps[0].t_ns, steps[3].t_ns]
    assert times["/cam_j/annotations"] == times["/cam_j/image"]
    assert len(times["/cam_i/features"]) == len(steps)  # the measurements themselves stay at every step
    for topic, log_time, _, msg in decoded:
        if topic.endswith("/annotations"):
            stamps = {(p.timestamp.seconds * 10**9 + p.timestamp.nanos) for p in msg.points}
            assert stamps == {log_time}  # stamped as the image they are drawn on


def test_frame_transforms_place_each_camera_from_its_jacobian(full_log):
    from scipy.spatial.transform import Rotation

    from tests.pipeline.log.conftest import CALIBRATION

    path, steps = full_log
    _, decoded, _, _ = read_all(path)
    ((log_time, tf),) = [(lt, d) for t, lt, _, d in decoded if t == "/tf"]
    assert log_time == steps[0].t_ns  # at the start, before the first scene
    (transform,) = tf.transforms  # the calibration has camera i only
    assert (transform.parent_frame_id, transform.child_frame_id) == ("world", "cam_i")
    camera = CALIBRATION["cameras"]["i"]
    jacobian, origin = np.array(camera["jacobian_px_per_um"]), np.array(camera["origin_px"])
    q = transform.rotation
    rotation = Rotation.from_quat([q.x, q.y, q.z, q.w]).as_matrix()
    x, y, z = rotation.T
    # the optical convention: x along the image's u, y along its v (as seen in the image), z the viewing direction
    assert np.allclose(jacobian @ z, 0.0, atol=1e-12)  # along z nothing moves in the image: telecentric
    assert (jacobian @ x)[0] > 0 and abs((jacobian @ x)[1]) < 1e-12 * np.abs(jacobian).max()
    assert (jacobian @ y)[1] > 0
    t = transform.translation
    centre_um = np.array([t.x, t.y, t.z]) * 1000.0  # scene units are mm
    np.testing.assert_allclose(origin + jacobian @ centre_um, [(96 - 1) / 2, (64 - 1) / 2], atol=1e-9)  # the image centre
    assert abs(centre_um @ z) < 1e-9  # in the plane through the world origin


def _mosaic_leaves(node):
    return [node] if isinstance(node, str) else _mosaic_leaves(node["first"]) + _mosaic_leaves(node["second"])


def test_the_layout_is_in_the_form_studio_imports_and_export_writes_it(run_cli, tmp_path, full_log):
    from pipeline.log import LAYOUT_NAME, TOPICS, foxglove_layout

    layout = json.loads(foxglove_layout())
    # Studio 1.48's LayoutData (its Import layout stores the parsed file as is), not foxglove-sdk's {version, content}
    assert set(layout) == {"configById", "layout", "globalVariables", "userNodes", "playbackConfig"}
    assert sorted(_mosaic_leaves(layout["layout"])) == sorted(layout["configById"])  # every panel placed, none dangling
    assert {pid.split("!")[0] for pid in layout["configById"]} == {"ImageViewPanel", "3D", "Plot"}  # 1.48's panel types
    named = [t for c in layout["configById"].values() for t in [c.get("cameraTopic"), *c.get("enabledMarkerTopics", []),
             *c.get("topics", {}), *(p["value"].split(".")[0] for p in c.get("paths", []))] if t]
    assert named and set(named) <= set(TOPICS)
    code, out, err = run_cli("export", full_log[0], "--layout", tmp_path / LAYOUT_NAME)
    assert code == 0 and "Import layout" in out, err
    assert (tmp_path / LAYOUT_NAME).read_bytes() == foxglove_layout()
    code, _, err = run_cli("export", full_log[0])
    assert code == 2 and "expected --csv FILE and/or --layout FILE" in err


@pytest.mark.parametrize("shape, dtype, step", [((2048, 2448), np.uint8, 1), ((40, 60), np.uint16, 3)])
def test_a_raw_image_is_written_as_foxglove_sdk_encodes_it(shape, dtype, step):
    from foxglove.messages import RawImage

    from pipeline.log._scene import timestamp
    from pipeline.log._writer import _payload, _raw_image

    pixels = np.random.default_rng(5).integers(0, np.iinfo(dtype).max, shape, dtype=dtype)[:, ::step]  # a 5 MB frame; a strided one
    whole = RawImage(timestamp=timestamp(T0_NS), frame_id="cam_j", width=pixels.shape[1], height=pixels.shape[0],
                     encoding="mono8" if dtype == np.uint8 else "mono16", step=pixels.shape[1] * pixels.itemsize,
                     data=np.ascontiguousarray(pixels, dtype=pixels.dtype.newbyteorder("<")).tobytes())
    assert b"".join(_payload(_raw_image("/cam_j/image", pixels, T0_NS))) == whole.encode()
