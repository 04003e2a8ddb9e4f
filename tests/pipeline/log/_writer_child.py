"""A run that logs steps until it is stopped; prints each step's frame once write_step returned.

Run as ``python _writer_child.py OUT.mcap``; used by test_crash.py.  Exits
with 128 + the signal number when SIGINT / SIGTERM close the log.
"""

import sys

import numpy as np

from microservo.errors import RunInterrupted
from pipeline.log import RunWriter
from pipeline.loop import Step
from pipeline.messages import ObjectPose, PosesMessage

PERIOD_NS = 20_000_000


def image(k, shape=(240, 320)):
    """Step k's image: a gradient shifted by k (the test recomputes it to check the bits)."""
    return ((np.arange(shape[0] * shape[1]).reshape(shape) * 7 + k) % 256).astype(np.uint8)


def main(out):
    a = ObjectPose((0.0, 0.0, 0.0), (0.0, 0.0, -1.0), 4000.0, "ok")
    try:
        with RunWriter(out, config={"child": True}) as log:
            for k in range(1_000_000):
                b = ObjectPose((5000.0, 0.0, float(k)), (0.0, 0.0, 1.0), 5000.0, "ok")
                log.write_step(Step(k, k * PERIOD_NS, {"/truth": PosesMessage(k * PERIOD_NS, k, {"a": a, "b": b}),
                                                       "/cam_i/image": image(k), "/cam_j/image": image(k + 1)}))
                print(k, flush=True)
    except RunInterrupted as exc:
        sys.exit(128 + exc.signum)


if __name__ == "__main__":
    main(sys.argv[1])
