"""The commands of the real-time runtime, above both ``pspm.runtime`` and ``pspm.dashboard``.

``side`` (``pspm side``: one side's process: sockets, key, signals, the dashboard link, the logs
written in a ``finally``), ``teleop`` (``pspm teleop``: slave, relay and master launched on
loopback, their directories merged), ``relay`` (``pspm relay``).  Each takes the parsed arguments
of ``pspm.cli``'s one parser tree.  The runtime's classes (``Side``, ``Relay``) know nothing of
the dashboard; here the two are wired together.
May import every layer below the CLI (pspm.runtime, pspm.dashboard, pspm.analysis, pspm.plotting,
pspm.scenarios, pspm.sim, pspm.parse) and pspm.interop beside it (the live Foxglove bridge, lazily);
never pspm.cli.
"""
