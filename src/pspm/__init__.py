"""pspm: passive set-position modulation for teleoperation and haptics over imperfect networks.

The public Python API (``pspm.api``), loaded on first use so that ``import pspm``, ``pspm
--version`` and ``pspm list`` stay cheap::

    import pspm
    cfg = pspm.load_config("contact", seed=3, overrides={"network.delay.max": 1.5})
    result = pspm.simulate(cfg)                  # a Result, arrays in SI units
    result.metrics["passivity_margin"]           # the metrics of summary.json [J]
    result.save("runs/contact")                  # the run directory of `pspm run`
    pspm.compare("stabilize", methods=["pspm", "tdpa"]).rows

Layers (lower never import higher; ``tests/test_layers.py`` checks it, cycles included):
``core`` (Algorithm 1), ``schema``, ``extras``, ``parse``, ``_version`` -> ``dynamics``,
``network`` -> ``haptics`` -> ``coupling`` (the methods and their one registry,
``coupling.METHODS``) -> ``scenarios`` (configs) -> ``sim`` (the simulator's drivers) ->
``analysis`` -> ``sweep`` (many runs on Dask) -> ``plotting`` -> ``runtime`` (the real-time driver
over UDP) -> ``dashboard`` -> ``apps`` (the runtime's commands), ``interop`` (MCAP export, the live
Foxglove bridge), ``api`` (the public API), ``runner`` (one run to a directory), ``comparison``,
``reproduce``, ``bench`` -> ``cli`` and this facade on top.  May import (lazily, in
``__getattr__``) ``pspm.api`` and ``pspm._version``; no layer imports it (``pspm._version``
holds the version for them).
"""
from pspm._version import __version__  # noqa: F401 (the package's version)

#: the public names, each loaded from ``pspm.api`` on first use
__all__ = ["Comparison", "ConfigError", "MissingExtra", "Result", "RunDirectory", "Side", "ZWidth", "compare",
           "load_config", "method_names", "read_run", "scenario_names", "simulate", "zwidth"]


def __getattr__(name):
    if name in __all__:
        from pspm import api

        return getattr(api, name)
    raise AttributeError(f"module 'pspm' has no attribute {name!r}")


def __dir__():
    return sorted({*globals(), *__all__})
