"""``microservo bench log`` runs end to end (figures are not asserted: tests never judge wall time)."""

import numpy as np

from pipeline.bench.log import HEIGHT, WIDTH, rig_images
from pipeline.cli import main


def test_rig_images_look_like_the_rig():
    first, second = rig_images(2)
    assert first.shape == (HEIGHT, WIDTH) and first.dtype == np.uint8
    background, silhouette = first[100, 100], first[1900, 1000]  # top-left corner; inside a's silhouette
    assert background > 150 and silhouette < 60
    assert 1.0 < np.std(first[50:150, 50:150].astype(float)) < 4.0  # sensor noise of sigma 2 over a smooth vignette
    assert not np.array_equal(first, second)  # b moves and the noise is new


def test_bench_log_prints_both_tables(capsys, tmp_path):
    assert main(["bench", "log", "--steps", "1", "--repeat", "1", "--small-steps", "5", "--dir", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    for row in ("RunWriter, zstd level 1 (default)", "peer: raw write + flush per step", "peer: zstandard level 1, in memory",
                "foxglove-sdk writer, level 1, one zstd thread", "peer: zstandard level 1, one thread, in memory",
                "peer: zstandard fast, one thread, in memory", "peer: RawImage record, CRC, zstd, write: fast, a thread each",
                "foxglove-sdk writer, level 1, flush per step", "a Python thread runs at",
                "RunWriter, uncompressed (level 0, servo --geometry-only)", "foxglove-sdk writer, uncompressed, flush after every step",
                "foxglove-sdk writer, zstd 1, no flush (1 MiB chunks)"):
        assert row in out
    assert "target >= 501 MB/s" in out
    assert list(tmp_path.iterdir()) == []  # the bench file is removed
