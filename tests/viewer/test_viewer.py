"""Run logs as viewers read them: the TypeScript MCAP reader and the Foxglove Studio 1.48 web app.

``read_log.mjs`` reads each log with ``@mcap/core`` (the reader of the Foxglove and Lichtblick apps) and checks
every message against its channel's JSON Schema or, for Foxglove types, the official schemas of
``@foxglove/schemas``; ``studio.mjs`` opens logs in the Studio 1.48 web app (``@foxglove/studio-base``'s prebuilt
bundle) under headless Chromium, imports the shipped layout through the app's own button and reports what the app
shows.  ``setup.sh`` (the first part of the README's test command) installs Chromium (Debian's) and the harness
(``npm ci`` in this folder).
"""

import datetime as dt
import json
import os
import re
import shutil
import subprocess
from pathlib import Path

import cv2
import numpy as np
import pytest
from mcap.reader import make_reader

from pipeline.log import LAYOUT_NAME, open_run, recover

HERE = Path(__file__).parent
LAYOUT = HERE.parents[1] / "pipeline" / "log" / LAYOUT_NAME
PANELS = ["camera i", "camera j", "scene (mm)", "clearance", "commands on b"]


def _node(script, *args, timeout):
    if not (HERE / "node_modules").is_dir():
        pytest.fail(f"{HERE}/node_modules is missing: run {HERE}/setup.sh (the README's test command does)")
    node = shutil.which("node")
    assert node, "node is not installed (setup.sh installs Debian's nodejs)"
    done = subprocess.run([node, str(HERE / script), *map(str, args)], capture_output=True, text=True, timeout=timeout,
                          env={**os.environ, "TZ": "UTC"})
    assert done.returncode == 0, f"{script} failed:\n{done.stderr[-3000:]}"
    return json.loads(done.stdout)


def _counts(path):
    """Messages per topic, by the Python ``mcap`` reader."""
    counts = {}
    with open(path, "rb") as f:
        for _, channel, _ in make_reader(f).iter_messages():
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
    return counts


@pytest.mark.parametrize("kind", ["servo", "geometry", "process"])
def test_the_typescript_reader_decodes_every_message_and_each_matches_its_schema(run_logs, kind):
    path = run_logs(kind)
    report = _node("read_log.mjs", path, timeout=300)
    topics = report["topics"]
    assert {t: info["count"] for t, info in topics.items()} == _counts(path)  # every message, as Python's reader finds
    for topic, info in topics.items():
        assert info["valid"] == info["count"], f"{topic}: {info['errors']}"
        assert info["descriptorProblems"] == [], topic
    foxglove = {t for t, info in topics.items() if info["schema"].startswith("foxglove.")}
    assert {"/tf", "/scene"} <= foxglove  # the official-schema check ran on the Foxglove types
    assert {t for t, info in topics.items() if info["messageEncoding"] == "json"} == set(topics) - foxglove
    base = open_run(path).time_base_ns
    assert report["timeBase"] == str(base) and int(report["firstLogTime"]) == base  # the first step is t_ns 0
    assert LAYOUT_NAME in report["attachments"]


def _saturated(png, skip_top=30):
    """Pixels of a panel's screenshot (below its toolbar) that are strongly coloured, and the grey spread of the rest."""
    rgb = cv2.imread(str(png))[skip_top:, :, ::-1].astype(int)
    saturated = (rgb.max(axis=2) - rgb.min(axis=2)) > 60
    return int(saturated.sum()), float(rgb[~saturated].std())


def _orange(png, skip_top=30):
    """Pixels of b's cylinder colour (orange, see-through over the light background); neither the grid nor a has them."""
    r, g, b = np.moveaxis(cv2.imread(str(png))[skip_top:, :, ::-1].astype(int), 2, 0)
    return int(((r > 180) & (g > 110) & (g < 215) & (b < 160) & (r - b > 70)).sum())


@pytest.mark.slow
def test_foxglove_studio_opens_the_logs_without_problems_and_draws_every_panel(run_logs, tmp_path):
    servo, process = run_logs("servo"), run_logs("process")
    data = servo.read_bytes()
    killed = tmp_path / "killed.mcap"  # what SIGKILL leaves: no index, a cut chunk; recovered for the viewer
    killed.write_bytes(data[: len(data) * 6 // 10])
    recovered = tmp_path / "recovered.mcap"
    recover(killed, recovered)
    logs = [servo, process, recovered]
    report = _node("studio.mjs", "--out", tmp_path / "shots", "--layout", LAYOUT, *logs, timeout=900)
    assert report["studio"] == "1.48.0"
    for path, result in zip(logs, report["results"], strict=True):
        name = path.name
        assert result["problemsText"].strip() == "No problems found", f"{name}: {result['problemsText']}"
        assert [p["title"] for p in result["panels"]] == PANELS, name  # the imported layout
        errors = [e for e in result["consoleErrors"] if "favicon" not in e and "404" not in e]
        assert errors == [], f"{name}: {errors}"
        assert [r for r in result["failedRequests"] if not r.endswith("/favicon.ico")] == [], name
        noted = [label for label in result["labels"] if label and re.search(r"not found|missing transform|error", label, re.I)]
        assert noted == [] and 'Frame "world" not found' not in result["settingsText"], f"{name}: {noted}"
        assert "Transforms (3)" in result["settingsText"]  # world, cam_i, cam_j from /tf
        # the viewer's clock shows the day of the run, not 1 January 1970
        start = re.search(r"START TIME\s+(\d{4}-\d{2}-\d{2})", result["sourceText"])
        day = dt.datetime.fromtimestamp(open_run(path).time_base_ns / 1e9, dt.UTC).date().isoformat()
        assert start and start.group(1) == day, f"{name}: {result['sourceText'][:300]}"
        panels = {p["title"]: p["png"] for p in result["panels"]}
        for camera in ("camera i", "camera j"):
            coloured, grey_spread = _saturated(panels[camera])
            assert grey_spread > 20, f"{name} {camera}: no image drawn"  # silhouettes on a bright background
            assert coloured > 30, f"{name} {camera}: no overlay drawn ({coloured} coloured pixels)"  # edges, axis, end
        assert _orange(panels["scene (mm)"]) > 1000, f"{name}: b's cylinder not drawn in the 3-D panel"
