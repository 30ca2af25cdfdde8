"""The coupling methods a sweep compares, by name: one registry (``METHODS``), the methods of
``pspm compare`` (``pspm.coupling.METHODS``).

A method is a set of config overrides applied on top of a point's config (after the SPEC's
``[set]`` and the axes), its own config table (``tdpa``, ``wave``, ``tank``: a SPEC's keys of
that table reach its runs only), the simulator that runs the resolved config (with logs, or
folded into the row metrics without them) and the metrics of a logged run.  ``pspm sweep``
validates SPEC names against this dict.
"""
from dataclasses import dataclass

from pspm.coupling import METHODS as COUPLINGS

#: methods whose stored energy is PSPM's (``analysis.metrics``); the others' is ``analysis.compare``'s
SPRING_STORAGE = ("pspm", "pd")


@dataclass(frozen=True)
class Method:
    """A coupling method of a sweep.

    Attributes
    ----------
    name : str
        Its name in a SPEC's ``methods`` and in the rows' ``method`` column.
    doc : str
        One line: what it is.
    overrides : tuple of (str, object)
        Config keys (dotted) and values it sets; a SPEC may not vary or set these keys.
    table : str or None
        Its own config table (``tdpa``, ``wave``, ``tank``), or None.
    """

    name: str
    doc: str
    overrides: tuple = ()
    table: str | None = None

    def resolve_as(self):
        """The ``method`` argument of ``scenarios.resolve`` for its runs (None: a plain run)."""
        return None if self.name in SPRING_STORAGE else self.name

    def simulate(self, cfg):
        """``pspm.sim.Result`` of a resolved config, with the logs."""
        from pspm.sim import simulate

        return simulate(cfg, None if self.name in SPRING_STORAGE else self.name)

    def measure(self, cfg):
        """``pspm.sim.Folded`` of a resolved teleoperation config: no logs, the row metrics folded."""
        from pspm.sim.run import measure

        return measure(cfg, self.name)

    def metrics(self, res):
        """The metrics of a logged run: ``compute_metrics``; for the methods other than pspm and pd,
        the passivity and energy in flight are ``pspm compare``'s (the method's own storage S)."""
        import numpy as np

        from pspm.analysis import compute_metrics

        m = compute_metrics(res)
        if self.name not in SPRING_STORAGE:
            from pspm.analysis.compare import in_flight, passivity, windowed_margin

            V, W = passivity(res)
            F = in_flight(res)
            m.update(passivity_margin=float(np.min(V[0] + W - V)), passivity_margin_windowed=windowed_margin(res, V, W), passivity_excess_max=float(np.max(V - V[0] - W)),
                     stored_energy_max=float(np.max(V)), energy_in_flight_max=float(np.max(F, initial=0.0)),
                     energy_in_flight_final=float(F[-1]))
        return m


METHODS = {name: Method(name, c.doc, overrides=tuple(c.overrides), table=c.table) for name, c in COUPLINGS.items()}
