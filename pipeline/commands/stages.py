"""``microservo stages``: the pipeline's graph — each node, the topics it reads (this step and the previous one) and writes.

The lines come from the one declaration of the graph
(:data:`pipeline.loop.GRAPH`, :func:`pipeline.loop.graph_lines`), which the
loop, ``replay --rerun-from`` and the logged configuration use too; the
README's diagram is this command's output.
"""

from __future__ import annotations

HELP = "print the pipeline's graph: each stage's topics (read this step, read from the previous step, written) and parameters"


def add_arguments(parser) -> None:
    del parser  # no options


def run(args) -> int:
    from pipeline.loop import graph_lines

    print("\n".join(graph_lines()))
    return 0
