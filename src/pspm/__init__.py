"""pspm: passive set-position modulation for teleoperation and haptics over imperfect networks.

Layers (lower never import higher; ``tests/test_layers.py`` checks it, cycles included):
``core`` (Algorithm 1), ``schema``, ``extras``, ``parse`` -> ``dynamics``, ``network`` ->
``haptics`` -> ``coupling`` (the methods and their one registry, ``coupling.METHODS``) ->
``scenarios`` (configs) -> ``sim`` (the simulator's drivers) -> ``analysis`` -> ``sweep`` (many
runs on Dask) -> ``plotting`` -> ``runtime`` (the real-time driver over UDP) -> ``dashboard`` ->
``apps`` (the runtime's commands), ``interop`` (MCAP export, the live Foxglove bridge),
``runner`` (one run to a directory), ``compare``, ``reproduce``, ``bench`` -> ``cli`` on top.
May import nothing of pspm (this file).
"""
__version__ = "0.1.0"
