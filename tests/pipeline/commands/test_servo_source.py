"""``microservo servo`` with a scenario's ``[source]``: the loop measures a video's frames (cv2.VideoWriter) on the synthetic stage."""

import numpy as np
import pytest

from pipeline.log import open_run
from synth_images import load_scenario, render_pair

from ..sources.writers import ROOT, write_video

STEPS = 8
SOURCE_TABLES = {
    "files": '[source]\npath = "video"\ncam_i = "i.avi"\ncam_j = "j.avi"\n',
    "capture": '[source]\ncapture_i = "video/i.avi"\ncapture_j = "video/j.avi"\n',
}


@pytest.mark.parametrize("kind", SOURCE_TABLES)
def test_the_servo_loop_measures_a_video_instead_of_renders(run_cli, tmp_path, kind):
    text = (ROOT / "data" / "scenarios" / "sample.toml").read_text().replace("duration_s = 0.6", f"duration_s = {STEPS / 20}")
    render = tmp_path / "render.toml"
    render.write_text(text)
    sc = load_scenario(render)
    scene, _ = sc.scene(0)  # the camera films b where the stage starts (the video does not follow the stage's moves)
    pairs = [render_pair(scene, sc.frame_rng(k, "noise")) for k in range(STEPS)]
    (tmp_path / "video").mkdir()
    for cam in ("i", "j"):
        write_video(tmp_path / "video" / f"{cam}.avi", [p.image(cam) for p in pairs])
    scenario = tmp_path / "servo.toml"
    scenario.write_text(text + '\n[servo]\ndesired_end_center_um = [0.0, 0.0, 200.0]\ndesired_axis = [0.04, -0.03, 1.0]\nimage_every = 1\n\n'
                        + SOURCE_TABLES[kind])
    code, out, err = run_cli("servo", "--scenario", scenario, "--out", tmp_path / "run.mcap", "--quiet")
    assert code == 0, err
    assert "frame source" in out and "camera i:" in out
    run = open_run(tmp_path / "run.mcap")
    raw = [m.message for m in run.messages(["/pose/raw"])]
    assert len(raw) == STEPS and run.topics["/control"].count == STEPS and run.topics["/stage"].count == STEPS
    for pose in raw:  # measured from the video: b where it was filmed, to the raw target (0.5 µm)
        assert pose.objects["b"].status == "ok"
        assert np.linalg.norm(np.array(pose.objects["b"].end_center_um) - scene.b.end_center_um) < 0.5
    truth = [m.message for m in run.messages(["/truth"])]
    moved = np.linalg.norm(np.array(truth[-1].objects["b"].end_center_um) - scene.b.end_center_um)
    assert moved > 1.0  # the controller drove the synthetic stage from what the video showed
    assert run.config["loop"] == "frame source"
