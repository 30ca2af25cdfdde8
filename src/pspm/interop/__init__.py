"""Formats and tools of the robotics world around pspm's own outputs.

``mcap_export``: a run directory (``pspm run``, ``pspm side``, ``pspm teleop``) as one MCAP
file that Foxglove opens (``pspm export``).  Reads run directories only through their files;
may import numpy and ``pspm.scenarios`` (for ``ConfigError``); the ``mcap`` library is an
optional extra, imported lazily.
"""
