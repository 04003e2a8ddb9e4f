"""Run logs for the tests, written by the real writer from synthetic images and hand-made messages."""

import numpy as np
import pytest

from pipeline.log import RunWriter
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

T0_NS = 1_700_000_000_000_000_000  # an epoch-like start, beyond float precision on purpose
PERIOD_NS = 20_000_000  # 50 Hz
CONFIG = {"collision": {"inflate_diameter_a_um": 0.0}, "scenario": "test"}
CALIBRATION = {"units": "um", "cameras": {"i": {"jacobian_px_per_um": [[0.5, 0.0, 0.01], [0.0, 0.0, -0.5]], "origin_px": [100, 80],
                                                "image_size_px": [96, 64]}}}


def rig_image(shape, dtype, seed):
    """A bright background with a dark rectangle and Gaussian noise, seeded."""
    rng = np.random.default_rng(seed)
    top = np.iinfo(dtype).max
    image = np.full(shape, 0.8 * top)
    image[shape[0] // 2 :, shape[1] // 4 : shape[1] // 2] = 0.15 * top
    image += rng.normal(0.0, 0.01 * top, shape)
    return np.clip(np.rint(image), 0, top).astype(dtype)


def full_step(k):
    """Step k with a message on every topic a stage writes."""
    t, gap = T0_NS + k * PERIOD_NS, 300.0 - 100.0 * k
    a = ObjectPose((0.0, 0.0, 0.0), (0.0, 0.0, -1.0), 4000.0, "ok")
    b = ObjectPose((4500.0 + gap, 0.0, -1000.0), (0.0, 0.0, 1.0), 5000.0, "ok", tuple(float(i == j) for i in range(6) for j in range(6)))
    poses = PosesMessage(t, k, {"a": a, "b": b})
    raw = PosesMessage(t, k, {"a": a, "b": b if k != 1 else ObjectPose(None, None, None, "occluded")})
    edges = (Edge((10.0, 5.0), (10.0, 60.0), 0.2), Edge((30.0, 5.0), (30.0, 60.0), 0.3))
    feats = FeaturesMessage(t, k, {"a": ObjectFeatures("ok", edges, 0.0, (20.0, 5.0), 20.0), "b": ObjectFeatures("missing", (), None, None, None)})
    contact = gap <= 0
    collision = CollisionMessage(t, k, "ok", 3, contact, gap, (2000.0, 0.0, -500.0) if contact else None, (1.0, 0.0, 0.0),
                                 (2000.0, 0.0, -500.0), (2000.0 + gap, 0.0, -500.0), "lateral", "lateral",
                                 {n: (gap if n == "delta4" else None) for n in PARAM_NAMES})
    state = BodyState(b.end_center_um, b.axis)
    control = ControlMessage(t, k, "detach" if contact else "attract", state, BodyState((6000.0, 0.0, -1000.0), (0.0, 0.0, 1.0)),
                             BodyState((gap - 1200.0, 0.0, 0.0), (0.0, 0.0, 0.0)), (120.0, 0.0, 0.0), (300.0 if contact else 0.0, 0.0, 0.0),
                             (420.0 if contact else 120.0, 0.0, 0.0), contact)
    stage = StageMessage(
        t, k, "ok", StageState((4500.0 + gap, 0.0, -1000.0), (120.0, 0.0, 0.0)), StageState((4500.0 + gap, 0.0, -1000.0), (118.0, 0.0, 0.0))
    )
    return Step(
        k,
        t,
        {
            "/cam_i/image": rig_image((64, 96), np.uint8, k),
            "/cam_j/image": rig_image((64, 96), np.uint16, 100 + k),
            "/cam_i/features": feats,
            "/cam_j/features": feats,
            "/pose/raw": raw,
            "/pose/filtered": poses,
            "/truth": poses,
            "/collision": collision,
            "/control": control,
            "/stage": stage,
        },
    )


@pytest.fixture
def write_log(tmp_path):
    """``write_log(steps, name="run.mcap") -> path``: a complete log of the given steps."""

    def write(steps, name="run.mcap"):
        path = tmp_path / name
        with RunWriter(
            path, config=CONFIG, calibration=CALIBRATION, attachments={"calibration.json": b'{"units": "um"}\n', "scenario.toml": b'name = "test"\n'}
        ) as log:
            for step in steps:
                log.write_step(step)
        return path

    return write


@pytest.fixture
def full_log(write_log):
    """``(path, steps)`` of a 5-step log holding every topic."""
    steps = [full_step(k) for k in range(5)]
    return write_log(steps), steps
