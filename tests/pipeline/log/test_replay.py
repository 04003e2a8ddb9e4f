"""``microservo replay`` and ``microservo export`` on real logs."""

import base64
import csv
import io
import json
import os
import re
import signal
import socket
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from pipeline.log import RunWriter, open_run
from pipeline.loop import Step, build_stages, effective_config, run
from pipeline.messages import ObjectPose, PosesMessage

ROOT = Path(__file__).resolve().parents[3]
GAPS_UM = [500.0 - 100.0 * k for k in range(10)]  # b approaches a: 500 um apart ... 400 um overlap


@pytest.fixture
def approach_log(tmp_path):
    """A log made by the real loop: /truth of b passing beside a, /collision from the collision stage."""
    a = ObjectPose((0.0, 0.0, 0.0), (0.0, 0.0, -1.0), 4000.0, "ok")

    def source():
        for k, gap in enumerate(GAPS_UM):
            b = ObjectPose((4500.0 + gap, 0.0, -1000.0), (0.0, 0.0, 1.0), 5000.0, "ok")
            image = np.full((32, 48), 200 - k, np.uint8)
            yield Step(k, k * 20_000_000, {"/truth": PosesMessage(k * 20_000_000, k, {"a": a, "b": b}), "/cam_i/image": image})

    path = tmp_path / "approach.mcap"
    config = effective_config({"scenario": "approach"})
    with RunWriter(path, config=config, calibration={"units": "um"}, attachments={"scenario.toml": b"gap = 500\n"}) as log:
        run(source(), build_stages(config), log.write_step)
    return path




def test_summary_lists_topics_contact_frames_and_statuses(run_cli, full_log):
    path, steps = full_log
    code, out, _ = run_cli("replay", path)
    assert code == 0
    assert "complete" in out.splitlines()[0]
    for topic in steps[0].messages:
        line = next(text for text in out.splitlines() if text.strip().startswith(topic + " "))
        assert line.split()[-1] == "5"
    lines = [" ".join(line.split()) for line in out.splitlines()]
    assert "/collision microservo.CollisionMessage json 5" in lines
    assert "/scene foxglove.SceneUpdate protobuf 5" in lines
    assert "frames: 5 (0 .. 4)" in lines
    assert "frames in contact (/collision): 2: 3-4" in lines  # gaps 300, 200, 100, 0, -100 um
    assert "/pose/raw b ok 4, occluded 1" in lines
    assert "/control mode attract 3, detach 2" in lines


def test_summary_of_some_topics_warns_about_missing_ones(run_cli, full_log):
    path, _ = full_log
    code, out, err = run_cli("replay", path, "--topics", "/stage", "/nope")
    assert code == 0
    assert "no topic '/nope'" in err
    assert "/stage" in out and "/truth" not in out
    code, _, err = run_cli("replay", path, "--topics", "/nope")
    assert code == 2 and "error:" in err and "no topic '/nope'" in err


def test_step_prints_every_frame_without_a_terminal(run_cli, monkeypatch, full_log):
    path, steps = full_log
    monkeypatch.setattr(sys, "stdin", io.StringIO(""))
    code, out, _ = run_cli("replay", path, "--step", "--topics", "/collision", "/cam_j/image")
    assert code == 0
    assert re.findall(r"frame (\d+)  t = ", out) == ["0", "1", "2", "3", "4"]
    lines = [text for text in out.splitlines() if text.strip().startswith("/collision")]
    assert json.loads(lines[3].split(None, 1)[1]) == steps[3].messages["/collision"].to_json()
    assert "image 96x64 uint16" in out


class _Terminal(io.StringIO):
    def isatty(self):
        return True


def test_step_waits_for_enter_and_quits_on_q(run_cli, monkeypatch, full_log):
    path, _ = full_log
    monkeypatch.setattr(sys, "stdin", _Terminal("\nq\n"))
    code, out, _ = run_cli("replay", path, "--step", "--topics", "/truth")
    assert code == 0
    assert re.findall(r"frame (\d+)  t = ", out) == ["0", "1"]


def test_start_and_end_are_seconds_from_the_first_message(run_cli, monkeypatch, full_log):
    path, _ = full_log
    monkeypatch.setattr(sys, "stdin", io.StringIO(""))
    code, out, _ = run_cli("replay", path, "--step", "--topics", "/truth", "--start", "0.02", "--end", "0.04")
    assert re.findall(r"frame (\d+)  t = ", out) == ["1", "2"]  # 20 ms steps, end inclusive


def test_rerun_of_an_unchanged_pipeline_has_an_empty_diff(run_cli, approach_log):
    code, out, _ = run_cli("replay", approach_log, "--rerun-from", "collision", "--diff")
    assert code == 0
    assert "no differences" in out


def test_rerun_with_a_changed_parameter_names_the_stage_and_frames(run_cli, approach_log, tmp_path):
    new = tmp_path / "inflated.mcap"
    code, out, _ = run_cli("replay", approach_log, "--rerun-from", "collision", "--diff",
                              "--set", "collision.inflate_diameter_a_um=400", "--out", new)
    assert code == 1
    # a's radius grows by 200 um: every clearance drops by 200 um, so every frame differs
    assert "stage collision (/collision): 10 frames differ: 0-9" in out
    lines = {int(text.split()[1]): text for text in out.splitlines() if text.strip().startswith("frame ")}
    for k, gap in enumerate(GAPS_UM):
        before, after = map(float, re.search(r"clearance_um (\S+) -> (\S+);", lines[k]).groups())
        assert before == gap and after == pytest.approx(gap - 200.0, abs=1e-9)  # exact distance of parallel shells
        flips = 0 < gap <= 200.0  # apart before, touching or overlapping after
        assert ("contact false -> true" in lines[k]) == flips
    # the new log: inputs copied, collision recomputed, configuration and provenance recorded
    rerun = open_run(new)
    assert rerun.config["collision"] == {"inflate_diameter_a_um": 400.0}
    assert rerun.attachments == open_run(approach_log).attachments  # scenario and layout, copied
    assert rerun.attachments["scenario.toml"] == b"gap = 500\n"
    # the stage re-run and those downstream of it that the run had (a log without /control had no controller)
    assert rerun.metadata["microservo.rerun"]["stages"] == "collision"
    assert rerun.metadata["microservo.rerun"]["source"] == str(approach_log)
    old_steps, new_steps = list(open_run(approach_log).steps()), list(rerun.steps())
    for old, new_step in zip(old_steps, new_steps, strict=True):
        assert new_step.messages["/truth"] == old.messages["/truth"]
        np.testing.assert_array_equal(new_step.messages["/cam_i/image"], old.messages["/cam_i/image"])
        assert new_step.messages["/collision"].clearance_um == pytest.approx(old.messages["/collision"].clearance_um - 200.0, abs=1e-9)
    # and re-running the new log with its own configuration reproduces it
    code, out, _ = run_cli("replay", new, "--rerun-from", "collision", "--diff")
    assert code == 0 and "no differences" in out


def test_rerun_needs_out_or_diff_and_a_known_stage(run_cli, approach_log):
    code, _, err = run_cli("replay", approach_log, "--rerun-from", "collision")
    assert code == 2 and "expected --out NEW.mcap and/or --diff" in err
    code, _, err = run_cli("replay", approach_log, "--rerun-from", "focus", "--diff")
    assert code == 2 and "stage: expected one of extract, reconstruct, track, collision, control, got 'focus'" in err
    code, _, err = run_cli("replay", approach_log, "--rerun-from", "collision", "--diff", "--set", "collision.size=2")
    assert code == 2 and "unknown parameter 'size'" in err
    code, _, err = run_cli("replay", approach_log, "--rate", "2")
    assert code == 2 and "--rate: only with --serve" in err


def test_bad_files_give_one_clear_line_and_salvaged_ones_work(run_cli, tmp_path, full_log):
    text = tmp_path / "frames.csv"
    text.write_text("t_ns,cam_i,cam_j\n")
    code, _, err = run_cli("replay", text)
    assert code == 2 and err.strip() == f"microservo replay: error: {text}: not an MCAP file: starts with b't_ns,cam', expected b'\\x89MCAP0\\r\\n'"
    data = full_log[0].read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) * 2 // 3])
    code, out, err = run_cli("replay", cut)
    assert code == 0
    assert "warning:" in err and "salvaged" in err and "stopped at byte" in err
    assert "salvaged (no valid footer)" in out


def test_export_poses_csv(run_cli, tmp_path, full_log):
    path, steps = full_log
    out = tmp_path / "poses.csv"
    code, _, _ = run_cli("export", path, "--csv", out)
    assert code == 0
    rows = list(csv.reader(out.open()))
    header = "t_ns,object,x_um,y_um,z_um,axis_x,axis_y,axis_z,diameter_um,raw_x_um,raw_y_um,raw_z_um,raw_axis_x,raw_axis_y,raw_axis_z,status"
    assert rows[0] == header.split(",")
    assert len(rows) == 1 + 2 * len(steps)
    by_key = {(int(r[0]), r[1]): r for r in rows[1:]}
    b1 = by_key[(steps[1].t_ns, "b")]  # frame 1: the raw reconstruction of b is missing (occluded)
    assert b1[2:9] == ["4700.0", "0.0", "-1000.0", "0.0", "0.0", "1.0", "5000.0"]
    assert b1[9:15] == [""] * 6 and b1[15] == "occluded"
    a0 = by_key[(steps[0].t_ns, "a")]
    assert a0[9:16] == ["0.0", "0.0", "0.0", "0.0", "0.0", "-1.0", "ok"]


def test_export_any_json_topic(run_cli, tmp_path, full_log):
    path, steps = full_log
    out = tmp_path / "collision.csv"
    code, _, _ = run_cli("export", path, "--topic", "/collision", "--csv", out)
    assert code == 0
    rows = list(csv.DictReader(out.open()))
    assert len(rows) == len(steps)
    assert [float(r["params.delta4"]) for r in rows] == [300.0, 200.0, 100.0, 0.0, -100.0]
    assert [r["contact"] for r in rows] == ["false", "false", "false", "true", "true"]
    assert rows[0]["contact_point_um[0]"] == "" and rows[4]["contact_point_um[2]"] == "-500.0"  # null vector: empty cells
    assert int(rows[2]["t_ns"]) == steps[2].t_ns  # integers kept exactly


def test_export_without_poses_or_of_an_image_topic_fails_clearly(run_cli, tmp_path, approach_log):
    code, _, err = run_cli("export", approach_log, "--csv", tmp_path / "p.csv")
    assert code == 2 and "no /pose/filtered or /pose/raw topic" in err
    code, _, err = run_cli("export", approach_log, "--topic", "/cam_i/image", "--csv", tmp_path / "p.csv")
    assert code == 2 and "expected a JSON topic" in err


def _ws_frames(sock):
    """Yield (opcode, payload) of unmasked server WebSocket frames."""
    f = sock.makefile("rb")
    status = f.readline()
    assert b" 101 " in status, status
    while f.readline() not in (b"\r\n", b""):
        pass
    while True:
        b0, b1 = f.read(2)
        n = b1 & 0x7F
        if n == 126:
            (n,) = struct.unpack(">H", f.read(2))
        elif n == 127:
            (n,) = struct.unpack(">Q", f.read(8))
        yield b0 & 0x0F, f.read(n)


def _ws_send_text(sock, text):
    """Send one masked client text frame."""
    payload, mask = text.encode(), os.urandom(4)
    n = len(payload)
    header = bytes([0x81, 0x80 | n]) if n < 126 else bytes([0x81, 0x80 | 126]) + struct.pack(">H", n)
    sock.sendall(header + mask + bytes(b ^ mask[i % 4] for i, b in enumerate(payload)))


def test_serve_starts_a_foxglove_server_with_playback_control(full_log):
    path, steps = full_log
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    # at 0.02 x real time the 20 ms steps come 1 s apart: time to subscribe before the log ends
    child = subprocess.Popen(
        [sys.executable, "-m", "pipeline", "replay", str(path), "--serve", "--port", "0", "--rate", "0.02"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )
    try:
        line = child.stdout.readline()
        port = int(line.split("ws://127.0.0.1:")[1].split()[0])
        with socket.create_connection(("127.0.0.1", port), timeout=10) as sock:
            key = base64.b64encode(os.urandom(16)).decode()
            sock.sendall(
                (
                    f"GET / HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
                    f"Sec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\nSec-WebSocket-Protocol: foxglove.sdk.v1\r\n\r\n"
                ).encode()
            )
            frames = _ws_frames(sock)
            info = json.loads(next(payload for op, payload in frames if op == 1))
            assert info["op"] == "serverInfo" and "playbackControl" in info["capabilities"]
            start = info["dataStartTime"]["sec"] * 10**9 + info["dataStartTime"]["nsec"]
            end = info["dataEndTime"]["sec"] * 10**9 + info["dataEndTime"]["nsec"]
            assert (start, end) == (steps[0].t_ns, steps[-1].t_ns)
            advertised = {}
            while len(advertised) < len(open_run(path).topics):
                op, payload = next(frames)
                if op == 1 and json.loads(payload)["op"] == "advertise":
                    advertised |= {c["topic"]: (c["id"], c["schemaName"]) for c in json.loads(payload)["channels"]}
            assert advertised["/cam_i/image"][1] == "foxglove.RawImage"
            assert advertised["/collision"][1] == "microservo.CollisionMessage"
            _ws_send_text(sock, json.dumps({"op": "subscribe", "subscriptions": [{"id": 7, "channelId": advertised["/truth"][0]}]}))
            for op, payload in frames:  # binary message data: opcode 1, subscription id, log time, the message as logged
                if op == 2 and payload[0] == 1:
                    subscription, log_time = struct.unpack("<IQ", payload[1:13])
                    break
            assert subscription == 7
            (step,) = [s for s in steps if s.t_ns == log_time]
            assert json.loads(payload[13:]) == step.messages["/truth"].to_json()
    finally:
        child.send_signal(signal.SIGINT)
        child.wait(timeout=10)
    assert child.returncode == 130  # the command line's code for an interruption
