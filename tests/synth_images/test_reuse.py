"""What the renderer reuses (replayed shapes, rows shared by two threads) draws the same images, bit for bit."""

from pathlib import Path

import numpy as np
import pytest

from synth_images import Dust, load_scenario, render_pair
from synth_images import _kernels as K
from synth_images import _render as R
from synth_images._noise import NOISE_SCALE, draw_noise_offsets, noise_field, vignetting_profiles

DATA = Path(__file__).resolve().parents[2] / "data" / "scenarios"


def _live_view(scene, camera, rng):
    """One view with every shape drawn (none replayed), all rows in one pass on this thread."""
    sensor = scene.sensor
    cam = scene.calibration.cameras[camera]
    w, h = cam.image_size_px
    src_rows, col_offs, flips = draw_noise_offsets(rng, h)
    vu, vv = vignetting_profiles(w, h, scene.optics.vignetting)
    _, bodies, dust = R._view_shapes(scene, camera)
    out = np.empty((h, w), dtype=sensor.dtype)
    none = R._NO_LAYERS.arrays
    K.render_view(out, none, np.concatenate([bodies, dust]), none, np.array([False, False]), R._TABLES, noise_field(w, h, camera),
                  src_rows, col_offs, flips, vu, vv, sensor.black_level * sensor.max_dn,
                  (scene.optics.background - sensor.black_level) * sensor.max_dn,
                  (sensor.read_noise_e * sensor.gain_dn_per_e) ** 2 * NOISE_SCALE**2, sensor.gain_dn_per_e * NOISE_SCALE**2,
                  float(sensor.max_dn), 0, 1)
    return out


@pytest.mark.parametrize("name", ["noisy-defocus", "clean"])
def test_render_pair_draws_what_drawing_every_shape_draws(name):
    # consecutive frames: the platform (drawn first, still) is recorded in the second and replayed from the third on,
    # the dust recorded in the first
    sc = load_scenario(DATA / f"{name}.toml")
    R._RECENT_HEADS.clear()
    hits = R._layers.cache_info().hits
    for k in (10, 11, 12):
        scene, _ = sc.scene(k)
        pair = render_pair(scene, np.random.default_rng(k))
        rng = np.random.default_rng(k)
        for camera in R.CAMERAS:
            live = _live_view(scene, camera, rng)
            assert pair.image(camera).tobytes() == live.tobytes(), (name, k, camera)
    assert R._layers.cache_info().hits > hits  # the replay was exercised


def test_replayed_layers_are_the_shapes_drawn():
    # each shape alone, recorded and replayed on a row of ones, against drawing it; a speck's factors also replayed on
    # a row that is not (random, with zeros), as the dust is drawn after the bodies (float32 rows compared)
    sc = load_scenario(DATA / "noisy-defocus.toml")
    scene, _ = sc.scene(20)
    _, bodies, _ = R._view_shapes(scene, "j")
    w, h = scene.calibration.cameras["j"].image_size_px
    # the bodies of a scene, the same made half transparent (a deep interior that is not black) and large specks
    specks = R._dust_shapes(Dust(count=6, radius_px=(20.0, 40.0), opacity=(0.2, 0.6), sigma_px=1.0, seed=3), "j", (w, h))
    translucent = bodies.copy()
    translucent[:, K.OPA] = 0.5
    shapes = np.concatenate([bodies, translucent, specks])
    full = K.layer_spans(shapes, w, h)
    none = np.zeros((0, K.NSTRIPE))
    nofac = np.zeros(0)
    hint = np.zeros(6)
    rng = np.random.default_rng(4)
    for k in range(len(shapes)):
        one = (shapes[k : k + 1], full[1][k : k + 1], full[2], full[3], full[4][k : k + 1])
        for r in range(max(int(shapes[k, K.ROW0]), 0), min(int(shapes[k, K.ROW1]), h - 1) + 1, 7):
            ones = np.ones(w, np.float32)
            drawn = np.ones(w, np.float32)
            replayed = np.ones(w, np.float32)
            K._draw_row(drawn, shapes[k : k + 1], none, r, w, R._TABLES, hint, nofac)
            K._layer_row(replayed, ones, one, True, r, R._TABLES, hint, w, -1)
            assert drawn.tobytes() == replayed.tobytes(), (k, r)
            assert np.all(ones == 1.0)
            if k >= 2 * len(bodies):
                row = rng.uniform(0.0, 1.0, w).astype(np.float32)
                row[::5] = 0.0
                drawn, replayed = row.copy(), row.copy()
                K._draw_row(drawn, shapes[k : k + 1], none, r, w, R._TABLES, hint, nofac)
                K._layer_row(replayed, ones, one, False, r, R._TABLES, hint, w, -1)
                assert drawn.tobytes() == replayed.tobytes(), (k, r)


@pytest.mark.parametrize("name", ["paper-sim", "noisy-defocus", "harsh", "blocking"])
def test_inner_columns_are_pixels_coverage_at_finds_covered_without_the_arcs(name):
    # every column named is one coverage_at returns exactly 1.0 for, and leaves the arcs' hint as it was
    sc = load_scenario(DATA / f"{name}.toml")
    found = 0
    for k in (0, sc.run.n_frames // 2):
        scene, _ = sc.scene(k)
        for camera in R.CAMERAS:
            w, h = scene.calibration.cameras[camera].image_size_px
            for sh in R._view_shapes(scene, camera)[1]:
                for r in range(max(int(sh[K.ROW0]), 0), min(int(sh[K.ROW1]), h - 1) + 1, 3):
                    for end in (0, 1):
                        lo, hi = K._inner_columns(sh, float(r), end)
                        for x in range(max(lo, 0), min(hi, w - 1) + 1):
                            hint = np.array([0.6, 0.8, 1.0, 0.6, 0.8, 1.0])
                            assert K.coverage_at(sh, float(x), float(r), R._TABLES, hint) == 1.0, (k, camera, r, x)
                            assert hint.tolist() == [0.6, 0.8, 1.0, 0.6, 0.8, 1.0], (k, camera, r, x)
                            found += 1
    if name == "paper-sim":
        assert found > 1000  # its b, seen obliquely, has a wide end ellipse


@pytest.mark.parametrize("name", ["noisy-defocus", "paper-sim"])
def test_a_frame_drawn_again_replays_every_body_as_drawing_it_draws(name):
    # the same frame three times: drawn, then every body recorded and replayed in its place among the others (each run
    # of a body that covers black pixels of those before it drawn instead), against drawing every shape
    sc = load_scenario(DATA / f"{name}.toml")
    R._RECENT_HEADS.clear()
    scene, _ = sc.scene(sc.run.n_frames // 3)
    _, bodies, _ = R._view_shapes(scene, "i")
    for k in range(3):
        assert len(R._split_head(bodies, scene.calibration.cameras["i"].image_size_px)[1]) == (len(bodies) if k == 0 else 0)
    R._RECENT_HEADS.clear()
    for k in range(3):
        pair = render_pair(scene, np.random.default_rng(k))
        rng = np.random.default_rng(k)
        for camera in R.CAMERAS:
            assert pair.image(camera).tobytes() == _live_view(scene, camera, rng).tobytes(), (name, k, camera)


def test_a_replayed_run_with_black_pixels_is_drawn():
    # every body of a view replayed on rows that are partly black (random zeros in its band), against drawing it there:
    # a black pixel is skipped by the drawing, which changes the hint and the limbs' shared Psi values after it
    sc = load_scenario(DATA / "noisy-defocus.toml")
    scene, _ = sc.scene(40)
    _, bodies, _ = R._view_shapes(scene, "j")
    w, h = scene.calibration.cameras["j"].image_size_px
    layers = K.layer_spans(bodies, w, h)
    nofac = np.zeros(0)
    hint = np.zeros(6)
    rng = np.random.default_rng(7)
    black_runs = 0
    for k in range(len(bodies)):
        for r in range(max(int(bodies[k, K.ROW0]), 0), min(int(bodies[k, K.ROW1]), h - 1) + 1, 5):
            ones = np.ones(w, np.float32)
            row = rng.uniform(0.2, 1.0, w).astype(np.float32)
            row[rng.integers(0, w, 40)] = 0.0
            drawn, replayed = row.copy(), row.copy()
            lo, hi = K._draw_shape(drawn, bodies[k], r, w, R._TABLES, hint, nofac)
            assert K._replay_shape(replayed, ones, layers, k, True, r, R._TABLES, hint, w, -1) == (lo, hi), (k, r)
            assert drawn.tobytes() == replayed.tobytes(), (k, r)
            assert np.all(ones == 1.0)
            black_runs += hi >= lo and not np.all(row[max(lo, 0) : hi + 1] != 0.0)
    assert black_runs > 100
