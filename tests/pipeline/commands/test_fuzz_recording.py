"""Fuzzing the recording folder a user hands to ``process``, ``import`` and ``calibrate``: frames.csv, meta.json, calibration.json, images.

Every run passes :func:`fuzzing.outcome` (exit 0, or exit 2 with one line
naming the file; never a traceback), and the frames the mutation left alone
must all be in what the command wrote: the run log's ``/cam_i/image``
messages (``process``), the new frames.csv (``import``).
"""

import csv
import json
import shutil
import tempfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from pipeline.log import open_run

from .fuzzing import IMAGE_DAMAGE, TRIED, USABLE, bit_flipped, damage_image, outcome, random_bytes, set_at, truncated

ROOT = Path(__file__).resolve().parents[3]
SAMPLE = ROOT / "data" / "sample-recording"
FRAMES = 6  # enough for the filter; each process run stays near a second
FUZZ = settings(max_examples=25, derandomize=True, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
JSON = st.recursive(st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=8),
                    lambda inner: st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=5), inner, max_size=3), max_leaves=6)


@pytest.fixture(scope="session")
def pristine(tmp_path_factory):
    """The shipped sample recording cut to its first :data:`FRAMES` frames."""
    rec = tmp_path_factory.mktemp("pristine") / "rec"
    shutil.copytree(SAMPLE, rec)
    rows = list(csv.reader(open(rec / "frames.csv", newline="")))
    write_rows(rec / "frames.csv", rows[: FRAMES + 1])
    return rec


def write_rows(path, rows):
    with open(path, "w", newline="", encoding="utf-8") as f:
        csv.writer(f).writerows(rows)


def times_of(rec) -> list[int]:
    return [int(r["t_ns"]) for r in csv.DictReader(open(rec / "frames.csv", newline=""))]


class Copy:
    """A fresh copy of the pristine recording in a temporary folder (hypothesis examples cannot share pytest's tmp_path)."""

    def __init__(self, pristine):
        self._tmp = tempfile.TemporaryDirectory()
        self.dir = Path(self._tmp.name)
        self.rec = self.dir / "rec"
        shutil.copytree(pristine, self.rec)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self._tmp.cleanup()


def process(run_cli, copy, kind, *names, options=()):
    """``process`` on the copy: (exit code, t_ns of the logged frame images)."""
    out = copy.dir / "run.mcap"
    code = outcome("process", kind, run_cli("process", copy.rec, *options, "--out", out, "--quiet"), copy.rec, *names)
    logged = set()
    if code == 0:
        logged = {m.t_ns for m in open_run(out).messages(["/cam_i/image"])}
    return code, logged


# -- frames.csv --------------------------------------------------------------------------------------------------------

NOT_INT = st.text(max_size=12).filter(lambda s: not _is_int(s))
ROW_DAMAGE = st.one_of(
    st.none(),
    st.tuples(st.just("drop")),
    st.tuples(st.just("few_fields"), st.integers(0, 2)),
    st.tuples(st.just("bad_t"), NOT_INT),
    st.tuples(st.just("missing_cam"), st.sampled_from(["cam_i", "cam_j"]), st.text(max_size=12)),
    st.tuples(st.just("junk_row_after"), st.lists(st.text(max_size=10), max_size=6).filter(lambda r: not r or not _is_int(r[0]))),
)


def _is_int(text: str) -> bool:
    try:
        int(text.strip())
        return True
    except ValueError:
        return False


@pytest.mark.slow
@FUZZ
@given(damage=st.lists(ROW_DAMAGE, min_size=FRAMES, max_size=FRAMES))
def test_damaged_rows_of_frames_csv_lose_only_themselves(run_cli, pristine, damage):
    with Copy(pristine) as copy:
        rows = list(csv.reader(open(copy.rec / "frames.csv", newline="")))
        header, data = rows[0], rows[1:]
        out, kept = [header], []
        for row, d in zip(data, damage):
            if d is None:
                out.append(row)
                kept.append(int(row[0]))
            elif d[0] == "few_fields":
                out.append(row[: d[1]])
            elif d[0] == "bad_t":
                out.append([d[1], *row[1:]])
            elif d[0] == "missing_cam":
                # a name that is no file of the folder (text made of a real image's name would be one)
                name = d[2] if not (copy.rec / d[2].strip()).is_file() else d[2] + ".gone"
                out.append([row[0], name, row[2]] if d[1] == "cam_i" else [row[0], row[1], name])
            elif d[0] == "junk_row_after":
                out += [row, d[1]]
                kept.append(int(row[0]))
        write_rows(copy.rec / "frames.csv", out)
        code, logged = process(run_cli, copy, "frames.csv rows", "frames.csv")
        assert code == (0 if kept else 2)
        assert logged == set(kept)


@pytest.mark.slow
@FUZZ
@given(seed=st.integers(0, 2**32 - 1), how=st.sampled_from(["truncate", "flip", "flip 8", "random bytes", "header"]))
def test_any_frames_csv_bytes(run_cli, pristine, seed, how):
    rng = np.random.default_rng(seed)
    with Copy(pristine) as copy:
        path = copy.rec / "frames.csv"
        data = path.read_bytes()
        if how == "truncate":
            data = truncated(data, rng)
        elif how.startswith("flip"):
            data = bit_flipped(data, rng, flips=int(how.split()[-1]) if " " in how else 1)
        elif how == "random bytes":
            data = random_bytes(rng)
        else:
            data = random_bytes(rng, 40) + data[data.index(b"\n"):]
        path.write_bytes(data)
        process(run_cli, copy, f"frames.csv bytes: {how}", "frames.csv")


# -- meta.json ---------------------------------------------------------------------------------------------------------

META_DAMAGE = st.one_of(
    st.tuples(st.just("objects.a.diameter_um"), JSON | st.sampled_from([0, -985.0, 1e-300, 1e300, "985"])),
    st.tuples(st.just("objects.b"), JSON),
    st.tuples(st.just("objects"), JSON),
    st.tuples(st.just("bit_depth"), JSON),
    st.tuples(st.just("."), JSON),
    st.tuples(st.just("bytes"), st.binary(max_size=64) | st.sampled_from([b"[" * 100_000, b'{"objects": "\xcf"}'])),
)


@pytest.mark.slow
@FUZZ
@given(damage=META_DAMAGE)
def test_any_meta_json_keeps_every_frame(run_cli, pristine, damage):
    with Copy(pristine) as copy:
        path = copy.rec / "meta.json"
        where, value = damage
        if where == "bytes":
            path.write_bytes(value)
        else:
            path.write_text(json.dumps(set_at(json.loads(path.read_text()), where, value)))
        code, logged = process(run_cli, copy, "meta.json", "meta.json")
        assert code == 0  # meta.json is optional: a bad one is a warning
        assert logged == set(times_of(copy.rec))


# -- calibration.json --------------------------------------------------------------------------------------------------

CAL_PATHS = ["units", "cameras", "cameras.i", "cameras.j.jacobian_px_per_um", "cameras.i.origin_px", "cameras.j.image_size_px",
             "cameras.i.jacobian_px_per_um.0", "cameras.j.origin_px.1", "cameras.i.image_size_px.0"]
NUMBERS = st.sampled_from([0, -1, 1e-300, 1e300, float("nan"), float("inf"), 2**70, True, 640.5, "640"])


@pytest.mark.slow
@FUZZ
@given(where=st.sampled_from(CAL_PATHS), value=JSON | NUMBERS, delete=st.booleans())
def test_any_calibration_json(run_cli, pristine, where, value, delete):
    with Copy(pristine) as copy:
        path = copy.rec / "calibration.json"
        path.write_text(json.dumps(set_at(json.loads(path.read_text()), where, value, delete)))  # NaN and Infinity as Python's json writes them
        code, logged = process(run_cli, copy, "calibration.json values", "calibration.json", "wrong_size", "no frame gave a pose")
        if code == 0:
            assert logged  # a calibration that still fits the images measures them


@pytest.mark.slow
@FUZZ
@given(seed=st.integers(0, 2**32 - 1), how=st.sampled_from(["truncate", "flip", "random bytes", "zero bytes", "not utf-8", "nested"]))
def test_any_calibration_json_bytes(run_cli, pristine, seed, how):
    rng = np.random.default_rng(seed)
    with Copy(pristine) as copy:
        path = copy.rec / "calibration.json"
        data = path.read_bytes()
        data = {"truncate": lambda: truncated(data, rng), "flip": lambda: bit_flipped(data, rng), "random bytes": lambda: random_bytes(rng),
                "zero bytes": lambda: b"", "not utf-8": lambda: b"\xff\xfe" + data, "nested": lambda: b"[" * 100_000}[how]()
        path.write_bytes(data)
        code, logged = process(run_cli, copy, f"calibration.json bytes: {how}", "calibration.json", "wrong_size", "no frame gave a pose")
        if code == 0:
            assert logged


# -- image files -------------------------------------------------------------------------------------------------------

@pytest.mark.slow
@FUZZ
@given(damage=st.lists(st.tuples(st.integers(0, FRAMES - 1), st.sampled_from("ij"), st.sampled_from(IMAGE_DAMAGE)), min_size=1, max_size=4),
       seed=st.integers(0, 2**32 - 1))
def test_damaged_images_lose_only_their_frame(run_cli, pristine, damage, seed):
    rng = np.random.default_rng(seed)
    with Copy(pristine) as copy:
        times = times_of(copy.rec)
        lost = set()
        done = set()
        for frame, cam, how in damage:
            if (frame, cam) in done:
                continue
            done.add((frame, cam))
            damage_image(copy.rec / f"cam_{cam}" / f"{frame:06d}.png", how, rng)
            if how not in USABLE:
                lost.add(times[frame])
        kinds = sorted({how for _, _, how in damage})
        code, logged = process(run_cli, copy, "image files", "png")
        assert code == 0
        # a bit flip may hit a byte that does not matter (PNG's ancillary data) or a truncation keep a decodable prefix... no:
        # PNG's CRCs make OpenCV refuse every flipped or cut IDAT; the frames with a usable image must all be there
        assert set(times) - lost <= logged, kinds
        assert not logged & {times[f] for f, _, how in damage if how in ("zero bytes", "random bytes", "wrong size", "1x1", "directory")}


@pytest.mark.parametrize("how", IMAGE_DAMAGE)
def test_import_keeps_the_frames_around_a_damaged_image(run_cli, pristine, how):
    rng = np.random.default_rng(len(how))
    with Copy(pristine) as copy:
        times = times_of(copy.rec)
        damage_image(copy.rec / "cam_j" / "000002.png", how, rng)
        out = copy.dir / "imported"
        code = outcome("import", "image files", run_cli("import", copy.rec, "--out", out, "--quiet"), copy.rec)
        assert code == 0
        got = times_of(out)
        assert set(times) - {times[2]} <= set(got)
        assert (times[2] in got) == (how in USABLE)


@pytest.mark.slow
def test_end_to_end_processes_give_one_line_or_statuses(run_cli_process, pristine, tmp_path):
    """The real interpreter (what the in-process runs cannot show: its own traceback printing, the exit code of a crash)."""
    with Copy(pristine) as copy:
        damage_image(copy.rec / "cam_i" / "000001.png", "truncated", np.random.default_rng(1))
        damage_image(copy.rec / "cam_j" / "000004.png", "float32 TIFF", np.random.default_rng(2))
        result = run_cli_process("process", copy.rec, "--out", copy.dir / "run.mcap", "--quiet")
        assert outcome("process", "end to end: image files", (result.returncode, result.stdout, result.stderr), copy.rec) == 0
        assert "frames with a problem: 2" in result.stdout and "frame 4: corrupt_frame: " in result.stdout
        # OpenCV's libpng prints its own complaint about the cut PNG ("libpng error: ...") on stderr: not ours to silence
        (copy.rec / "calibration.json").write_bytes(b"\xcf" + (copy.rec / "calibration.json").read_bytes())
        result = run_cli_process("process", copy.rec, "--out", copy.dir / "run2.mcap", "--quiet")
        assert outcome("process", "end to end: calibration.json bytes", (result.returncode, result.stdout, result.stderr), "calibration.json") == 2
        assert result.stderr.count("\n") == 1


@pytest.mark.slow
def test_batch_over_damaged_recordings_keeps_every_usable_one(ray_cluster, run_cli, pristine, tmp_path):
    """One damage per recording (seeded); batch's summary row says ok, or failed with a one-line error naming the source."""
    rng = np.random.default_rng(5)
    damages = {
        "calibration-bytes": lambda rec: (rec / "calibration.json").write_bytes(random_bytes(rng)),
        "calibration-not-utf8": lambda rec: (rec / "calibration.json").write_bytes(b"\xcf{}"),
        "frames-header": lambda rec: (rec / "frames.csv").write_text("x,y\n"),
        "frames-flipped": lambda rec: (rec / "frames.csv").write_bytes(bit_flipped((rec / "frames.csv").read_bytes(), rng, 4)),
        "meta-nested": lambda rec: (rec / "meta.json").write_text("[" * 100_000),
        "images": lambda rec: [damage_image(rec / "cam_i" / f"{k:06d}.png", IMAGE_DAMAGE[k], rng) for k in range(3)],
        "untouched": lambda rec: None,
    }
    sources = []
    for name, damage in damages.items():
        shutil.copytree(pristine, tmp_path / name)
        damage(tmp_path / name)
        sources.append(tmp_path / name)
    out = tmp_path / "out"
    code, text, err = run_cli("batch", *sources, "--out", out, "--quiet")
    assert outcome("batch", "damaged recordings", (code, text, err), "batch") == 0
    with open(out / "summary.csv", newline="") as f:
        rows = {r["name"]: r for r in csv.DictReader(f)}
    for name in ("meta-nested", "images", "untouched"):  # a bad meta.json is a warning, bad images are frame statuses
        assert rows[name]["status"] == "ok", rows[name]
    for name in ("calibration-bytes", "calibration-not-utf8", "frames-header"):
        assert rows[name]["status"] == "failed" and str(tmp_path / name) in rows[name]["error"] and "\n" not in rows[name]["error"]
    assert rows["frames-flipped"]["status"] in ("ok", "failed")
    TRIED[("batch", "damaged recordings (sources in one batch)", "per-source rows")] += len(sources)


CALIBRATE_DAMAGE = ["stage cell text", "stage row short", "t_ns text", "image zero bytes", "image wrong size", "image bit flips",
                    "calibration.json bytes", "frames.csv bit flips", "stage csv junk"]


@pytest.fixture(scope="module")
def calibration_recording(tmp_path_factory):
    from .test_calibrate import recording

    return recording(tmp_path_factory.mktemp("calibrate"))


@pytest.mark.slow
@pytest.mark.parametrize("how", CALIBRATE_DAMAGE)
@pytest.mark.parametrize("seed", range(3))
def test_calibrate_on_a_damaged_calibration_recording(run_cli, calibration_recording, how, seed):
    """Two frames damaged (seeded): the fit uses the rest (exit 0) or says in one line why it cannot."""
    rng = np.random.default_rng(seed)
    with Copy(calibration_recording) as copy:
        rows = list(csv.reader(open(copy.rec / "frames.csv", newline="")))
        hit = sorted(int(k) + 1 for k in rng.choice(len(rows) - 1, 2, replace=False))
        options = []
        for k in hit:
            if how == "stage cell text":
                rows[k][3 + int(rng.integers(0, 3))] = "12,5 um"
            elif how == "stage row short":
                rows[k] = rows[k][:4]
            elif how == "t_ns text":
                rows[k][0] = "later"
            elif how.startswith("image"):
                damage_image(copy.rec / rows[k][1], {"image zero bytes": "zero bytes", "image wrong size": "wrong size",
                                                     "image bit flips": "bit flips"}[how], rng)
        write_rows(copy.rec / "frames.csv", rows)
        if how == "calibration.json bytes":
            (copy.rec / "calibration.json").write_bytes(random_bytes(rng))
        elif how == "frames.csv bit flips":
            (copy.rec / "frames.csv").write_bytes(bit_flipped((copy.rec / "frames.csv").read_bytes(), rng, 6))
        elif how == "stage csv junk":
            (copy.dir / "stage.csv").write_bytes(random_bytes(rng) if seed else b"frame,stage_x_um\n0,1\n")
            options = ["--stage-csv", copy.dir / "stage.csv"]
        result = run_cli("calibrate", copy.rec, *options, "--out", copy.dir / "fit.json")
        code = outcome("calibrate", f"calibration recording: {how}", result, copy.rec, "calibration.json", "frames.csv", "stage.csv")
        if code == 0:
            from calibration import load_calibration

            load_calibration(copy.dir / "fit.json")  # a complete, valid calibration was written
        else:
            assert not (copy.dir / "fit.json").exists()
