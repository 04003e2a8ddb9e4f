"""``microservo bench log``: sustained MCAP logging of two 2448x2048 mono8 cameras.

Each step logs two 2448x2048 mono8 images (two cameras at the paper's
50 Hz need 2 x 5.0 MB x 50 = 501 MB/s) and a ``/truth`` message through
:class:`pipeline.log.RunWriter` (zstd, a flush per step), to a file in
``--dir``.  The images look like the rig's: a bright back-lit background
with a slight vignette, two dark cylinder silhouettes with blurred edges,
and Gaussian sensor noise (sigma 2 grey levels); compression ratios of pure
noise or constant images would mean nothing.

Measured in the same run, on the same bytes; the first row is the one judged
against the target:

* ``RunWriter`` at zstd level 1 (the default), level 3 (zstd's default) and
  uncompressed (level 0, as ``process`` writes a recording's PNG frames);
* peers: foxglove-sdk's MCAP writer at level 1 with a flush per step (what
  RunWriter was built on before), without the flush (the cost of crash
  safety), and with it but zstd on one thread (``compression_threads=0``; by
  default the SDK's zstd runs one worker per physical core);
  a plain ``write`` of the raw bytes with a flush per step;
  ``zstandard`` compressing them in memory at level 1 on all cores and on one
  thread, and on one thread with :data:`FAST_ZSTD_PARAMS`; and the least work
  a writer of its own image chunks does: each image's ``RawImage``
  encoded into an MCAP message record, the record's CRC32 and its
  compression by ``zstandard`` (level 1 or :data:`FAST_ZSTD_PARAMS`; on the
  caller's thread, or on one worker thread per camera: both release the
  GIL), written with a flush per step (no MCAP file: a floor of the cost,
  not a writer).

A last line shows whether the SDK releases the GIL while it compresses: how
far a Python thread counting in a loop gets while the main thread logs and
flushes eight frames as one image through the SDK, and while ``zstandard``
compresses the same bytes, as a share of its count while the main thread
sleeps.

MB/s counts raw image bytes (10^6 bytes) per second of wall time, close
included; the ratio is raw image bytes over file (or compressed) bytes.
Files are written to the page cache like a real run (no fsync).  The rows
and the yardstick are timed in rounds, each once per round
(:func:`~pipeline.bench._timing.interleaved_medians`), so that load coming
and going over the minute the bench takes falls on all of them alike.

A second table prices the small messages of a step, the sink of a log
without images (``servo --geometry-only``): steps with every topic but the
images (eight JSON topics, from which the writer draws two overlays and the
scene) written by ``RunWriter`` uncompressed (level 0, as ``servo
--geometry-only`` writes them) and at level 1, and by foxglove-sdk's writer
(the same drawing and encoding, then the SDK's channels, but not RunWriter's
checks of the step) uncompressed and at level 1 with a flush (a chunk) after
every step, and at level 1 without: time and file bytes per step.
"""

from __future__ import annotations

import statistics
import tempfile
import threading
import time
import zlib
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

from pipeline.bench._timing import QUIET_CANNY_MS, interleaved_medians, print_table, scaled_target, yardstick_ms

HELP = "MCAP logging of two 2448x2048 mono8 images per step: MB/s and compression ratio"

WIDTH, HEIGHT = 2448, 2048
TARGET_MB_S = 2 * WIDTH * HEIGHT * 50 / 1e6
#: zstd's fast strategy (level 1's) with a 2^10-entry hash table and 7-byte matches: on the rig's noisy images the
#: match search finds next to nothing, the literals' Huffman coding does the compressing, and a table that stays in
#: the L1 cache makes it faster at the same ratio (set as parameters: foxglove-sdk takes only a level).
FAST_ZSTD_PARAMS = {"window_log": 17, "hash_log": 10, "chain_log": 10, "search_log": 1, "min_match": 7, "target_length": 0}
OWN_CHUNKS = "peer: RawImage record, CRC, zstd, write: "


def add_arguments(parser) -> None:
    parser.add_argument("--steps", type=int, default=30, help="steps (image pairs) per timed run (default 30)")
    parser.add_argument("--repeat", type=int, default=3, help="timed rounds (each row once, then the yardstick); the medians are shown (default 3)")
    parser.add_argument("--small-steps", type=int, default=2000, help="steps of the small-message table (default 2000)")
    parser.add_argument("--dir", default=None, help="directory for the files (default: the system's temporary directory)")


def rig_images(count: int, seed: int = 0) -> list[np.ndarray]:
    """``count`` 2448x2048 mono8 frames of two dark cylinders on a bright, noisy background.

    Object a stands on the lower half, b hangs from the top tilted by a few
    degrees and moves a little from frame to frame.
    """
    rng = np.random.default_rng(seed)
    v, u = np.mgrid[0:HEIGHT, 0:WIDTH].astype(np.float32)
    r2 = ((u - WIDTH / 2) / WIDTH) ** 2 + ((v - HEIGHT / 2) / HEIGHT) ** 2
    background = 215.0 - 40.0 * r2
    frames = []
    for k in range(count):
        shift = 6.0 * k
        # signed distance (px) to each silhouette's boundary, > 0 inside; edges blurred over ~3 px
        inside_a = np.minimum(380.0 - np.abs(u - 1000.0 - shift), v - 1150.0)
        tilt = np.tan(np.radians(4.0))
        inside_b = np.minimum(470.0 - np.abs(u - 1450.0 + shift - tilt * (v - 900.0)), 900.0 - v)
        dark = 0.5 + 0.5 * np.tanh(np.maximum(inside_a, inside_b) / 3.0)
        image = background * (1.0 - 0.82 * dark) + rng.normal(0.0, 2.0, (HEIGHT, WIDTH)).astype(np.float32)
        frames.append(np.clip(np.rint(image), 0, 255).astype(np.uint8))
    return frames


def _raw_image(topic: str, pixels: np.ndarray, log_time_ns: int):
    """A mono8 frame as the ``foxglove.RawImage`` RunWriter logs, built whole (as foxglove-sdk's channels take it)."""
    from foxglove.messages import RawImage

    from pipeline.log import IMAGE_TOPICS
    from pipeline.log._scene import timestamp

    height, width = pixels.shape
    return RawImage(timestamp=timestamp(log_time_ns), frame_id=f"cam_{IMAGE_TOPICS[topic]}", width=width, height=height, encoding="mono8",
                    step=width, data=pixels.tobytes())


def run(args) -> int:
    import foxglove
    import zstandard
    from foxglove.channels import RawImageChannel
    from foxglove.mcap import MCAPCompression, MCAPWriteOptions

    from pipeline.log import IMAGE_TOPICS, RunWriter
    from pipeline.loop import Step
    from pipeline.messages import ObjectPose, PosesMessage

    if args.steps < 1 or args.repeat < 1:
        raise ValueError(f"--steps, --repeat: expected integers >= 1, got {args.steps}, {args.repeat}")
    frames = rig_images(4)
    pairs = [(frames[k % 4], frames[(k + 1) % 4]) for k in range(args.steps)]
    raw_bytes = 2 * WIDTH * HEIGHT * args.steps
    directory = Path(args.dir or tempfile.gettempdir())
    path = directory / "microservo-bench-log.mcap"
    sizes: dict[str, int] = {}

    def steps():
        for k, (img_i, img_j) in enumerate(pairs):
            t_ns = k * 20_000_000
            pose = ObjectPose((0.0, 0.0, 0.0), (0.0, 0.0, -1.0), 4000.0, "ok")
            truth = PosesMessage(t_ns, k, {"a": pose, "b": ObjectPose((3000.0, 0.0, 1000.0), (0.0, 0.0, 1.0), 5000.0, "ok")})
            yield Step(k, t_ns, {"/truth": truth, "/cam_i/image": img_i, "/cam_j/image": img_j})

    def run_writer(level: int, name: str):
        def write():
            with RunWriter(path, config={}, overwrite=True, compression_level=level) as log:
                for step in steps():
                    log.write_step(step)
            sizes[name] = path.stat().st_size

        return write

    def sdk(name: str, *, flush: bool, **options):
        def write():
            context = foxglove.Context()
            writer_options = MCAPWriteOptions(compression=MCAPCompression.Zstd, compression_level=1, **options)
            with foxglove.open_mcap(path, allow_overwrite=True, context=context, writer_options=writer_options) as mcap:
                channels = {topic: RawImageChannel(topic, context=context) for topic in IMAGE_TOPICS}
                for k, pair in enumerate(pairs):
                    for (topic, channel), img in zip(channels.items(), pair):
                        channel.log(_raw_image(topic, img, k * 20_000_000), log_time=k * 20_000_000)
                    if flush:
                        mcap.flush()
            sizes[name] = path.stat().st_size

        return write

    def raw_write():
        with open(path, "wb") as f:
            for pair in pairs:
                for img in pair:
                    f.write(img.data)
                f.flush()

    def zstd_only(name: str, **compression):
        compressor = zstandard.ZstdCompressor(**compression)

        def compress():
            sizes[name] = sum(len(compressor.compress(img.data)) for pair in pairs for img in pair)

        return compress

    def own_chunks(name: str, threads: int, **compression):
        compressors = [zstandard.ZstdCompressor(**compression) for _ in IMAGE_TOPICS]

        def chunk(compressor, topic, img, k):
            # a message record (MCAP spec: opcode, length, channel id, sequence, log and publish time, data) of the RawImage
            data = _raw_image(topic, img, k * 20_000_000).encode()
            record = b"\x05" + (22 + len(data)).to_bytes(8, "little") + bytes(2) + k.to_bytes(4, "little") + bytes(16) + data
            return zlib.crc32(record).to_bytes(4, "little") + compressor.compress(record)

        def write():
            with open(path, "wb") as f, ThreadPoolExecutor(threads) as pool:
                for k, pair in enumerate(pairs):
                    for data in pool.map(chunk, compressors, IMAGE_TOPICS, pair, (k, k)):
                        f.write(data)
                    f.flush()
            sizes[name] = path.stat().st_size

        return write

    level_1 = {"level": 1}
    fast = {"compression_params": zstandard.ZstdCompressionParameters(strategy=zstandard.STRATEGY_FAST, **FAST_ZSTD_PARAMS)}
    rows_spec = [
        ("RunWriter, zstd level 1 (default)", run_writer(1, "l1"), "l1"),
        ("RunWriter, zstd level 3", run_writer(3, "l3"), "l3"),
        ("RunWriter, uncompressed (level 0)", run_writer(0, "l0"), "l0"),
        ("foxglove-sdk writer, level 1, flush per step", sdk("sdkf", flush=True), "sdkf"),
        ("foxglove-sdk writer, level 1, no flush", sdk("sdk", flush=False), "sdk"),
        ("foxglove-sdk writer, level 1, one zstd thread", sdk("sdk1", flush=True, compression_threads=0), "sdk1"),
        ("peer: raw write + flush per step", raw_write, None),
        ("peer: zstandard level 1, in memory", zstd_only("zstd", level=1, threads=-1), "zstd"),
        ("peer: zstandard level 1, one thread, in memory", zstd_only("zstd1", **level_1), "zstd1"),
        ("peer: zstandard fast, one thread, in memory", zstd_only("fast", **fast), "fast"),
        (OWN_CHUNKS + "level 1, one thread", own_chunks("own1", 1, **level_1), "own1"),
        (OWN_CHUNKS + "level 1, a thread each", own_chunks("own2", 2, **level_1), "own2"),
        (OWN_CHUNKS + "fast, one thread", own_chunks("fast1", 1, **fast), "fast1"),
        (OWN_CHUNKS + "fast, a thread each", own_chunks("fast2", 2, **fast), "fast2"),
    ]
    print(f"{args.steps} steps x 2 images {WIDTH}x{HEIGHT} mono8 = {raw_bytes / 1e6:.0f} MB per run, median of {args.repeat} rounds "
          f"(file: {path}); other work may share the CPU")
    yardsticks = []
    t0 = time.perf_counter()
    try:
        seconds = interleaved_medians([fn for _, fn, _ in rows_spec] + [lambda: yardsticks.append(yardstick_ms())], repeat=args.repeat)
    finally:
        path.unlink(missing_ok=True)
    canny_ms = statistics.median(yardsticks[1:])  # the rounds' (the first was the warm-up)
    target = scaled_target(TARGET_MB_S, canny_ms, rate=True)
    rows = []
    for (name, _, key), s in zip(rows_spec, seconds):
        rate = raw_bytes / s / 1e6
        ratio = raw_bytes / sizes[key] if key else 1.0
        rows.append([name, rate, ratio, rate / target, "met" if rate >= target else "NOT MET"])
    ours = rows[0][1]
    print_table(f"MCAP logging, target >= {TARGET_MB_S:.0f} MB/s (two cameras at 50 Hz) at a {QUIET_CANNY_MS:g} ms Canny pair: "
                f"{target:.0f} MB/s scaled by this run's yardstick", ["writer", "MB/s", "ratio", "x target", ""], rows)
    peers = {name: rate for name, rate, *_ in rows}
    print(f"RunWriter level 1: {ours:.0f} MB/s = {ours / peers['foxglove-sdk writer, level 1, flush per step']:.2f} x foxglove-sdk's writer, "
          f"{ours / peers['peer: raw write + flush per step']:.2f} x raw write, "
          f"{ours / peers['peer: zstandard level 1, in memory']:.2f} x in-memory zstd, "
          f"{ours / peers[OWN_CHUNKS + 'fast, one thread']:.2f} x image chunks of our own at zstd fast on one thread")
    sdk_share, zstd_share = _gil_shares(frames)
    print(f"a Python thread runs at {sdk_share:.0%} of its pace while the SDK logs and flushes an image, "
          f"{zstd_share:.0%} while zstandard compresses it (the SDK {'holds' if sdk_share < 0.5 else 'releases'} the GIL)")
    print(f"yardstick: cv2.Canny(50, 150) of both frames of a 2448x2048 pair, median {canny_ms:.2f} ms over the rounds "
          f"({min(yardsticks[1:]):.2f}-{max(yardsticks[1:]):.2f}); bench time {time.perf_counter() - t0:.0f} s")
    _flush_cost(args, path)
    return 0


def _gil_shares(frames: list[np.ndarray]) -> tuple[float, float]:
    """How far a counting Python thread gets while the SDK logs + flushes eight frames as one image, and while zstandard compresses them.

    Each as a share of its count per second while the main thread sleeps; one call spans ~0.1 s, far beyond the
    interpreter's 5 ms switch interval, so a call that holds the GIL leaves the thread only the moments between calls.
    """
    import foxglove
    import zstandard
    from foxglove.channels import RawImageChannel
    from foxglove.mcap import MCAPCompression, MCAPWriteOptions

    image = np.vstack(frames * 2)
    running, count = True, [0]

    def spin():
        while running:
            count[0] += 1

    def pace(fn) -> float:
        start, t0 = count[0], time.perf_counter()
        fn()
        return (count[0] - start) / (time.perf_counter() - t0)

    with tempfile.TemporaryDirectory() as directory:
        context = foxglove.Context()
        options = MCAPWriteOptions(compression=MCAPCompression.Zstd, compression_level=1)
        with foxglove.open_mcap(Path(directory) / "gil.mcap", context=context, writer_options=options) as mcap:
            channel = RawImageChannel("/cam_i/image", context=context)
            message = _raw_image("/cam_i/image", image, 0)
            compressor = zstandard.ZstdCompressor(level=1)
            thread = threading.Thread(target=spin)
            thread.start()
            try:
                idle = pace(lambda: time.sleep(0.1))
                sdk = pace(lambda: (channel.log(message, log_time=0), mcap.flush()))
                zstd = pace(lambda: compressor.compress(image.data))
            finally:
                running = False
                thread.join()
    return sdk / idle, zstd / idle


def _small_steps(count: int) -> list:
    """``count`` steps with a message on every topic but the images, as the servo loop gives them to the writer."""
    from pipeline.loop import Step
    from pipeline.messages import (
        PARAM_NAMES,
        BodyState,
        CollisionMessage,
        ControlMessage,
        Edge,
        FeaturesMessage,
        ObjectFeatures,
        ObjectPose,
        PosesMessage,
        StageMessage,
        StageState,
    )

    steps = []
    for k in range(count):
        t = k * 20_000_000
        poses = PosesMessage(t, k, {"a": ObjectPose((0.0, 0.0, 0.0), (0.0, 0.0, -1.0), 4000.0, "ok", tuple(float(i) for i in range(36))),
                                    "b": ObjectPose((3000.0 + k, 10.0, 900.0), (0.01, 0.0, 1.0), 5000.0, "ok", tuple(float(i) for i in range(36)))})
        edges = (Edge((800.0, 1150.0), (800.0, 2040.0), 0.21), Edge((1560.0, 1150.0), (1560.0, 2040.0), 0.19))
        feats = FeaturesMessage(t, k, {n: ObjectFeatures("ok", edges, 0.001 * k, (1180.0, 1150.0), 760.0) for n in "ab"})
        collision = CollisionMessage(t, k, "ok", 3, False, 512.5 - k, None, (1.0, 0.0, 0.0), (2000.0, 0.0, 0.0), (2512.5, 0.0, 0.0),
                                     "lateral", "lateral", {n: (1.0 * i if i < 5 else None) for i, n in enumerate(PARAM_NAMES)})
        body = BodyState((3000.0 + k, 10.0, 900.0), (0.01, 0.0, 1.0))
        control = ControlMessage(t, k, "attract", body, body, body, (10.0, 0.0, 0.0), (0.0, 0.0, 0.0), (10.0, 0.0, 0.0), False)
        commanded = StageState((3000.0 + k, 10.0, 900.0), (10.0, 0.0, 0.0))
        stage = StageMessage(t, k, "ok", commanded, StageState((3000.0 + k, 10.0, 900.0), (9.9, 0.0, 0.0)))
        records = {
            "/cam_i/features": feats,
            "/cam_j/features": feats,
            "/pose/raw": poses,
            "/pose/filtered": poses,
            "/truth": poses,
            "/collision": collision,
            "/control": control,
            "/stage": stage,
        }
        steps.append(Step(k, t, records))
    return steps


def _flush_cost(args, path: Path) -> None:
    import foxglove
    import orjson
    from foxglove.channels import FrameTransformsChannel, ImageAnnotationsChannel, SceneUpdateChannel
    from foxglove.mcap import MCAPCompression, MCAPWriteOptions

    from pipeline.log import TOPICS, RunWriter
    from pipeline.log._writer import _small_messages
    from pipeline.messages import Record

    steps = _small_steps(args.small_steps)
    typed = {"foxglove.ImageAnnotations": ImageAnnotationsChannel, "foxglove.SceneUpdate": SceneUpdateChannel,
             "foxglove.FrameTransforms": FrameTransformsChannel}
    sizes = {}

    def run_writer(level: int):
        def go():
            with RunWriter(path, config={}, overwrite=True, compression_level=level) as log:
                for step in steps:
                    log.write_step(step)
            sizes[("ours", level)] = path.stat().st_size

        return go

    def sdk(level: int, flush: bool):
        def channel(topic, context):
            t = TOPICS[topic]
            if t.record is not None:
                return foxglove.Channel(topic, schema=t.record.json_schema(), message_encoding="json", context=context)
            return typed[t.schema_name](topic, context=context)

        def go():
            context = foxglove.Context()
            options = MCAPWriteOptions(compression=MCAPCompression.Zstd, compression_level=level) if level else MCAPWriteOptions(compression=None)
            with foxglove.open_mcap(path, allow_overwrite=True, context=context, writer_options=options) as mcap:
                channels = {name: channel(name, context) for name, t in TOPICS.items() if t.record is not None or t.schema_name in typed}
                for step in steps:
                    for topic, message in _small_messages(step):
                        payload = orjson.dumps(message.to_json()) if isinstance(message, Record) else message
                        channels[topic].log(payload, log_time=step.t_ns)
                    if flush:
                        mcap.flush()
            sizes[("sdk", level, flush)] = path.stat().st_size

        return go

    specs = [
        ("RunWriter, uncompressed (level 0, servo --geometry-only)", run_writer(0), ("ours", 0)),
        ("RunWriter, zstd level 1", run_writer(1), ("ours", 1)),
        ("foxglove-sdk writer, uncompressed, flush after every step", sdk(0, True), ("sdk", 0, True)),
        ("foxglove-sdk writer, zstd 1, flush after every step", sdk(1, True), ("sdk", 1, True)),
        ("foxglove-sdk writer, zstd 1, no flush (1 MiB chunks)", sdk(1, False), ("sdk", 1, False)),
    ]
    try:
        seconds = interleaved_medians([fn for _, fn, _ in specs], repeat=args.repeat)
    finally:
        path.unlink(missing_ok=True)
    rows = [[name, s / len(steps) * 1e6, sizes[key] / len(steps)] for (name, _, key), s in zip(specs, seconds)]
    print_table(
        f"the small messages of a step (the sink of a log without images): {len(steps)} steps of 8 JSON messages, "
        f"2 overlays and the scene, drawn and encoded by the writer (foxglove-sdk's rows: alike, without RunWriter's checks of the step)",
        ["writer", "us/step", "bytes/step"],
        rows,
    )
    by_name = {name: us for name, us, _ in rows}
    print(f"RunWriter per step: {by_name[specs[0][0]]:.0f} us uncompressed (foxglove-sdk's writer {by_name[specs[2][0]]:.0f}), "
          f"{by_name[specs[1][0]]:.0f} us at zstd 1 (foxglove-sdk's writer {by_name[specs[3][0]]:.0f})")
