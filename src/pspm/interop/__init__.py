"""Formats and tools of the robotics world around pspm's own outputs.

``mcap_export``: a run directory (``pspm run``, ``pspm side``, ``pspm teleop``) as one MCAP
file that Foxglove opens (``pspm export``); it reads run directories only through their files.
``foxglove_live``: the live stream to Foxglove (``--foxglove``), a bridge process in the
dashboard's place on the sides' link (as ``pspm.dashboard``, it is started lazily by
``pspm.apps.teleop`` and the command line, and imports ``pspm.runtime.dashlink``'s protocol).
A layer beside ``pspm.apps``, below ``pspm.cli`` alone (``tests/test_layers.py``).
May import numpy, ``pspm.extras`` (``MissingExtra``), ``pspm.scenarios`` (``ConfigError``,
``resolve``) and ``pspm.runtime.dashlink``; never ``pspm.apps`` or the CLI; ``mcap`` and
``foxglove-sdk`` are optional extras, imported lazily (a missing one raises a ``MissingExtra``).
"""
