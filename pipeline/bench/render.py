"""``microservo bench render``: one full frame pair against plain OpenCV blur + noise over both frames, and a
recording written to disk against ``cv2.imencode`` of the same frames."""

from __future__ import annotations

import dataclasses
import tempfile
import time
from pathlib import Path

import numpy as np

from pipeline import SCENARIOS_DIR
from pipeline.bench._timing import QUIET_CANNY_MS, print_table, scaled_target, yardstick_ms

HELP = "renderer: one 2448x2048 frame pair (both cameras) vs cv2.GaussianBlur + cv2.randn over both full frames"

TARGET_MS = 10.0  # the paper's 50 Hz loop leaves 20 ms per frame pair; rendering may take half
TARGET_PAIRS_S = 10.0  # a recording at 10 pairs/s: a 20 s scenario at 50 Hz in under 2 minutes


def add_arguments(parser) -> None:
    parser.add_argument(
        "--scenario",
        action="append",
        help="scenario file(s) to time (repeatable; default: data/scenarios/clean.toml and noisy-defocus.toml)",
    )
    parser.add_argument("--frame", type=int, default=None,
                        help="first frame of each scenario to render, then the next ones (default: the middle one)")
    parser.add_argument("--repeat", type=int, default=30, help="timed repetitions of each measurement (default 30)")
    parser.add_argument("--disk-frames", type=int, default=20,
                        help="frame pairs of the to-disk rows (default 20; 0 skips them)")
    parser.add_argument("--disk-scenario", action="append",
                        help="scenario(s) of the to-disk rows (default: data/scenarios/paper-sim.toml and noisy-defocus.toml)")


def _times(fn, repeat: int) -> np.ndarray:
    fn()  # warm-up: compiled kernels, caches, worker thread
    out = np.empty(repeat)
    for k in range(repeat):
        t0 = time.perf_counter()
        fn()
        out[k] = time.perf_counter() - t0
    return out * 1e3


def run(args) -> int:
    import cv2

    from synth_images import load_scenario, render_pair

    if args.repeat < 1:
        raise ValueError(f"--repeat: expected a count >= 1, got {args.repeat}")
    if args.disk_frames < 0:
        raise ValueError(f"--disk-frames: expected a count >= 0, got {args.disk_frames}")
    canny_ms = yardstick_ms()
    target_ms = scaled_target(TARGET_MS, canny_ms, rate=False)
    paths = args.scenario or [SCENARIOS_DIR / "clean.toml", SCENARIOS_DIR / "noisy-defocus.toml"]
    rows = []
    for path in paths:
        sc = load_scenario(path)
        k = sc.run.n_frames // 2 if args.frame is None else args.frame
        if not 0 <= k < sc.run.n_frames:
            raise ValueError(f"--frame: expected 0..{sc.run.n_frames - 1} for {path}, got {k}")
        # the frames from k on, each after the one before it (the warm-up renders frame k - 1), as a recording or the
        # servo loop renders them: the renderer replays only the bodies that did not move since the last frame
        n = sc.run.n_frames
        scenes = iter([sc.scene((k - 1 + i) % n)[0] for i in range(args.repeat + 1)])
        rng = np.random.default_rng(0)
        ours = _times(lambda scenes=scenes, rng=rng: render_pair(next(scenes), rng), args.repeat)
        scene, _ = sc.scene(k)
        pair = render_pair(scene, rng)
        sigma = max(scene.optics.sigma0_px, 0.5)
        noise = [np.empty(img.shape, np.float32) for img in (pair.image_i, pair.image_j)]

        def peer(pair=pair, noise=noise, sigma=sigma):
            for img, z in zip((pair.image_i, pair.image_j), noise):
                cv2.GaussianBlur(img, (0, 0), sigma)
                cv2.randn(z, 0.0, 1.0)

        theirs = _times(peer, args.repeat)
        w, h = sc.run.image_size_px
        last = (k + args.repeat - 1) % n
        rows.append([f"{sc.run.name} frames {k}-{last} ({w}x{h}, {scene.sensor.bit_depth}-bit)", np.min(ours), np.median(ours),
                     np.median(theirs), np.median(ours) / np.median(theirs), f"<= {target_ms:.3g}",
                     "met" if np.median(ours) <= target_ms else "NOT MET"])
    print(
        f"render_pair of both views (two threads), {args.repeat} consecutive frames, vs, over both full frames of the first, "
        f"cv2.GaussianBlur (sigma = sigma0) + cv2.randn (float32); ms. The machine's 2 cores may be shared: the minimum "
        f"shows the unloaded cost."
    )
    print_table(
        "renderer: one frame pair",
        ["scene", "ours min", "ours median", "peer median", "ratio", "target (scaled)", ""],
        rows,
    )
    print(f"target: <= {TARGET_MS:g} ms at a {QUIET_CANNY_MS:g} ms Canny pair, scaled by this run's yardstick")
    if args.disk_frames:
        _to_disk(args, canny_ms)
    print(f"yardstick: cv2.Canny(50, 150) of both frames of a 2448x2048 pair, median {canny_ms:.2f} ms")
    return 0


def _to_disk(args, canny_ms: float) -> None:
    """``write_recording`` of the first ``--disk-frames`` pairs (render, PNG, CSV rows) against ``cv2.imencode`` of
    the same frames at OpenCV's PNG defaults, one after the other (pairs per second of wall time)."""
    import cv2

    from synth_images import load_scenario, render_pair, write_recording

    target = scaled_target(TARGET_PAIRS_S, canny_ms, rate=True)
    rows = []
    for path in args.disk_scenario or [SCENARIOS_DIR / "paper-sim.toml", SCENARIOS_DIR / "noisy-defocus.toml"]:
        sc = load_scenario(path)
        n = min(args.disk_frames, sc.run.n_frames)
        sc = dataclasses.replace(sc, run=dataclasses.replace(sc.run, duration_s=n / sc.run.frame_rate_hz))
        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.perf_counter()
            write_recording(sc, Path(tmp) / "rec", progress=False)
            ours_s = time.perf_counter() - t0
            size_mb = sum(f.stat().st_size for f in Path(tmp).rglob("*.png")) / 1e6
        frames = [render_pair(sc.scene(k)[0], sc.frame_rng(k, "noise")) for k in range(n)]
        t0 = time.perf_counter()
        peer_mb = sum(len(cv2.imencode(".png", img)[1]) for pair in frames for img in (pair.image_i, pair.image_j)) / 1e6
        peer_s = time.perf_counter() - t0
        ours, peer = n / ours_s, n / peer_s
        rows.append([f"{sc.run.name}, {n} pairs", ours, size_mb / n, peer, peer_mb / n, ours / peer, f">= {target:.3g}",
                     "met" if ours >= target else "NOT MET"])
    print_table(
        "to disk: microservo render (render + PNG + CSV, pairs/s) vs cv2.imencode('.png') of the same frames (encode only)",
        ["scenario", "ours pairs/s", "MB/pair", "peer pairs/s", "peer MB/pair", "ratio", "target (scaled)", ""],
        rows,
    )
    print(f"target: >= {TARGET_PAIRS_S:g} pairs/s at a {QUIET_CANNY_MS:g} ms Canny pair, scaled by this run's yardstick")
