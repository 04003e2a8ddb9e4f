"""microservo's shared base: what every package of the project imports, and nothing of theirs.

``calibration``, ``synth_images`` and ``pipeline`` all build on it, so it
imports none of them (packages depend one way):

* :mod:`microservo.errors` -- the error hierarchy (``MicroservoError`` and its
  subclasses, each a ``ValueError`` where the input was at fault);
* :mod:`microservo._validation` -- the argument checks that raise them;
* :mod:`microservo.recording_format` -- the recording folder's column names;
* :mod:`microservo._numba_cache` -- dropping a package's stale numba cache.
"""

__version__ = "0.1.0"
