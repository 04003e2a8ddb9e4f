"""``microservo stages``: the graph from its one declaration, and the README's diagram is its output."""

import re
from pathlib import Path

from pipeline.loop import GRAPH, STAGES

README = Path(__file__).resolve().parents[3] / "README.md"


def test_the_readme_diagram_is_the_command_output(run_cli):
    code, out, _ = run_cli("stages")
    assert code == 0
    blocks = re.findall(r"```\n(source .*?)```\n", README.read_text(encoding="utf-8"), re.S)
    assert blocks == [out]


def test_every_node_is_printed_with_its_topics(run_cli):
    _, out, _ = run_cli("stages")
    names = [line.split()[0] for line in out.splitlines() if not line.startswith(" ")]
    assert names == ["source", "extract", "reconstruct", "track", "collision", "control", "plant"]
    assert "previous  /pose/filtered, /cam_i/features, /cam_j/features" in out  # the extract stage's prediction
    assert "reads     /pose/filtered, /collision" in out  # the control stage reads the collision report


def test_every_topic_read_is_written_by_a_node_of_the_graph():
    written = {t for node in GRAPH for t in node.writes}
    for node in GRAPH:
        assert set(node.reads) <= written | {"/pose/raw"}, node.name  # /pose/raw: also a geometry-only source's
        assert set(node.reads_previous) <= written, node.name
    # this-step reads come from nodes earlier in the step (the plant's /stage: a recording's positions, from the source)
    seen = set(GRAPH[0].writes) | {"/pose/raw", "/stage"}
    for node in STAGES:
        assert set(node.reads) & seen, node.name
        seen |= set(node.writes)
