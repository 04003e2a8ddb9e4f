"""``microservo bench extract``: the extract stage on one 2448x2048 frame pair, tracking and first detection, vs OpenCV Canny.

For each scenario, consecutive frames are rendered (from the middle of the
sequence).  **Tracking**: the vision stages (extract, reconstruct, track)
run through them as the loop runs them, the extract stage predicting from
the previous frame's filtered poses (the first few frames are the warm-up:
detection, then tracking), and the extract stage of each later frame pair is
timed on its own.  **First detection**: a fresh stage (no prediction) is
timed on one frame pair, again and again.  The peer is a plain full-frame
``cv2.Canny(image, 50, 150)`` of both images of the same frames, timed in the
same run.  Both cameras and both objects are measured (four objects-views).
"""

from __future__ import annotations

import os
import time

import numpy as np

from pipeline import SCENARIOS_DIR

HELP = "extract stage: one 2448x2048 frame pair while tracking and for a first detection, vs cv2.Canny of both frames"

TARGET_TRACKING_MS = 5.0
TARGET_DETECTION_MS = 50.0
_WARMUP = 5


def add_arguments(parser) -> None:
    parser.add_argument("--scenario", action="append", help="scenario file(s) (repeatable; default: clean.toml and noisy-defocus.toml)")
    parser.add_argument("--frames", type=int, default=30, help="timed tracking frames per scenario (default 30)")
    parser.add_argument("--repeat", type=int, default=10, help="timed first detections per scenario (default 10)")


def _stages(sc):
    """The vision stages (extract, reconstruct, track) on the scenario's rig, its parts' diameters known."""
    from calibration import calibration_to_dict
    from pipeline.loop import build_stages, effective_config

    cal = calibration_to_dict(sc.calibration)
    known = {"diameter_a_um": sc.a.diameter_um, "diameter_b_um": sc.b.diameter_um}
    cfg = effective_config({"extract": {"calibration": cal, **known}, "reconstruct": {"calibration": cal, **known},
                            "track": {"dt_s": 1.0 / sc.run.frame_rate_hz}})
    return build_stages(cfg, stop="track")


def _ms(fn) -> float:
    t0 = time.perf_counter()
    fn()
    return (time.perf_counter() - t0) * 1e3


def run(args) -> int:
    import cv2

    from pipeline.bench._timing import print_table
    from pipeline.loop import Step, previous_topics
    from synth_images import load_scenario, render_pair

    if args.frames < 1 or args.repeat < 1:
        raise ValueError(f"--frames and --repeat: expected counts >= 1, got {args.frames} and {args.repeat}")
    paths = args.scenario or [SCENARIOS_DIR / "clean.toml", SCENARIOS_DIR / "noisy-defocus.toml"]
    rows = []
    for path in paths:
        sc = load_scenario(path)
        n = _WARMUP + args.frames
        k0 = max(0, min(sc.run.n_frames // 2 - n // 2, sc.run.n_frames - n))
        steps = []
        for k in range(k0, min(k0 + n, sc.run.n_frames)):
            scene, _ = sc.scene(k)
            pair = render_pair(scene, sc.frame_rng(k, "noise"))
            steps.append(Step(k, int(sc.run.frame_times_ns()[k]), {"/cam_i/image": pair.image_i, "/cam_j/image": pair.image_j}))
        stages = _stages(sc)
        (extract_spec, extract), after = stages[0], stages[1:]
        tracking, previous, features = [], {}, ()
        for k, step in enumerate(steps):
            step = Step(step.frame, step.t_ns, step.messages, previous)
            t0 = time.perf_counter()
            features = extract(step)
            if k >= _WARMUP:
                tracking.append((time.perf_counter() - t0) * 1e3)
            step = step.with_outputs(extract_spec, features)
            for spec, fn in after:
                step = step.with_outputs(spec, fn(step))
            previous = {t: step.messages[t] for t in previous_topics(s for s, _ in stages) if t in step.messages}
        statuses = sorted({f.status for m in features for f in m.objects.values()})
        detection = []
        for r in range(args.repeat):
            fresh = _stages(sc)[0][1]
            step = steps[r % len(steps)]
            detection.append(_ms(lambda f=fresh, s=step: f(s)))
        canny = [_ms(lambda s=step: (cv2.Canny(s.messages["/cam_i/image"], 50, 150), cv2.Canny(s.messages["/cam_j/image"], 50, 150)))
                 for step in steps]
        peer = float(np.median(canny))
        name = f"{sc.run.name} frames {steps[0].frame}-{steps[-1].frame}"
        rows.append([f"{name}: tracking ({', '.join(statuses)})", min(tracking), float(np.median(tracking)), peer,
                     float(np.median(tracking)) / peer, f"<= {TARGET_TRACKING_MS:g} ms"])
        rows.append([f"{name}: first detection", min(detection), float(np.median(detection)), peer,
                     float(np.median(detection)) / peer, f"<= {TARGET_DETECTION_MS:g} ms"])
    print(f"extract stage on one frame pair (both cameras, both objects) vs cv2.Canny(50, 150) of both full frames, ms; "
          f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores (other work may share them: the minimum shows the unloaded cost)")
    print_table("extraction: one 2448x2048 frame pair", ["case", "ours min", "ours median", "peer median", "ratio", "target (ours)"], rows)
    return 0
