"""microservo's pipeline: the stages from frames to stage commands, the loop
that wires them, MCAP logging and replay, and the command line.

See ``README.md`` for the data flow and ``pipeline.collision`` for the
projection collision detector.
"""

from microservo import __version__
from microservo_data import SCENARIOS_DIR

__all__ = ["SCENARIOS_DIR", "__version__"]  # re-exported: the project's version, the shipped scenarios
