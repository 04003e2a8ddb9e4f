"""Fuzzing the other layouts ``process`` and ``import`` read: image folders and globs, TIFF stacks, videos, ROS 2 bags, MCAP files.

Each layout is written once by a third-party writer (tests/pipeline/sources/writers.py)
and copied per case; one file of the copy is damaged with a seeded
mutation.  For folders and globs the frames of the other files must all be
processed; for single-file layouts (a stack, a video, a bag) what is read
before the damage is kept or the file is refused in one line.
"""

import shutil
import tempfile
from pathlib import Path

import numpy as np
import pytest

from pipeline.log import open_run

from ..sources.writers import FRAMES, LAYOUTS, write_layout
from .fuzzing import IMAGE_DAMAGE, USABLE, bit_flipped, damage_image, outcome, random_bytes, truncated

#: layout -> the files of camera i that a damage hits (relative to the layout's root)
FILE_DAMAGE = ["zero bytes", "truncated", "bit flips", "random bytes", "header flips"]


@pytest.fixture(scope="session")
def layouts(tmp_path_factory, rendered):
    """layout -> (root folder, SOURCE relative to it, options)."""
    out = {}
    for kind in LAYOUTS:
        root = tmp_path_factory.mktemp(kind)
        source, options, _ = write_layout(kind, root / "data", rendered)
        out[kind] = (root, source.relative_to(root), options)
    return out


def damaged_copy(layouts, kind, tmp: Path) -> tuple[Path, list]:
    root, source, options = layouts[kind]
    shutil.copytree(root, tmp / "copy")
    return tmp / "copy" / source, options


def damage_file(path: Path, how: str, rng) -> None:
    data = path.read_bytes()
    path.write_bytes({"zero bytes": lambda: b"", "truncated": lambda: truncated(data, rng), "random bytes": lambda: random_bytes(rng, 5000),
                      "bit flips": lambda: bit_flipped(data, rng, flips=int(rng.integers(1, 30))),
                      "header flips": lambda: bit_flipped(data, rng, flips=3, end=min(len(data), 512))}[how]())


def process(run_cli, rendered, source, options, tmp, kind, *names):
    out = tmp / "run.mcap"
    result = run_cli("process", source, *options, "--calibration", rendered.calibration, "--out", out, "--quiet")
    code = outcome("process", kind, result, source.name, *names)
    return {m.t_ns for m in open_run(out).messages(["/cam_i/image"])} if code == 0 else set()


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["png-folders", "tiff-glob"])
@pytest.mark.parametrize("how", IMAGE_DAMAGE)
def test_a_damaged_file_of_a_folder_loses_only_its_frame(run_cli, rendered, layouts, kind, how):
    rng = np.random.default_rng(len(how))
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        source, options = damaged_copy(layouts, kind, tmp)
        files = sorted((source / "left").iterdir()) if kind == "png-folders" else sorted(source.glob("i-*.tif"))
        target = files[3]  # natural order: img_1 .. img_8; i-1 .. i-8
        damage_image(target, how, rng)
        logged = process(run_cli, rendered, source, options, tmp, f"{kind}: image files", target.name)
        times = [int(round(k * 1e9 / rendered.fps)) for k in range(FRAMES)]  # --fps: frame k at k / fps
        usable = USABLE - {"JPEG named .png"} if kind == "tiff-glob" else USABLE  # a .tif file is read as TIFF, a JPEG in it refused
        assert set(times) - ({times[3]} if how not in usable else set()) <= logged <= set(times)


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["tiff-stacks-12-bit", "video", "mcap-foxglove", "rosbag2-sqlite3", "rosbag2-mcap"])
@pytest.mark.parametrize("how", FILE_DAMAGE)
def test_a_damaged_stack_video_or_bag(run_cli, rendered, layouts, kind, how):
    rng = np.random.default_rng(sum(map(ord, kind + how)))
    for _ in range(4):
        with tempfile.TemporaryDirectory() as tmp:
            tmp = Path(tmp)
            source, options = damaged_copy(layouts, kind, tmp)
            if kind.startswith("rosbag2"):
                target = next(p for p in source.iterdir() if p.suffix in (".db3", ".mcap"))
            elif kind == "mcap-foxglove":
                target = source
            else:
                target = source / options[1]  # --cam-i's file
            damage_file(target, how, rng)
            logged = process(run_cli, rendered, source, options, tmp, f"{kind}: {how}", target.name)
            assert len(logged) <= FRAMES
            out = tmp / "imported"
            outcome("import", f"{kind}: {how}", run_cli("import", source, *options, "--out", out, "--quiet"), source.name, target.name)


@pytest.mark.slow
@pytest.mark.parametrize("seed", range(12))
def test_a_damaged_bag_metadata_yaml(run_cli, rendered, layouts, seed):
    rng = np.random.default_rng(seed)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        source, options = damaged_copy(layouts, "rosbag2-sqlite3", tmp)
        target = source / "metadata.yaml"
        text = target.read_text()
        lines = text.splitlines()
        k = int(rng.integers(0, len(lines)))
        how = ["drop a line", "junk value", "bytes"][seed % 3]
        if how == "drop a line":
            del lines[k]
        elif how == "junk value":
            key = lines[k].split(":")[0]
            lines[k] = f"{key}: {['-1', '[', 'null', '{a: b}', '1e999', 'x' * 20][int(rng.integers(0, 6))]}"
        text = "\n".join(lines)
        target.write_bytes(bit_flipped(text.encode(), rng, flips=5) if how == "bytes" else text.encode())
        process(run_cli, rendered, source, options, tmp, f"rosbag2 metadata.yaml: {how}", "metadata.yaml")
