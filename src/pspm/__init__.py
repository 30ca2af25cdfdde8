"""pspm: passive set-position modulation for teleoperation and haptics over imperfect networks.

Layers (lower never import higher): ``core`` (Algorithm 1) -> ``dynamics``, ``network`` ->
``scenarios`` (configs) -> ``sim`` (the simulator driver) -> ``analysis`` -> ``plotting`` ->
``reproduce``, ``bench``, ``cli``.
"""
__version__ = "0.1.0"
