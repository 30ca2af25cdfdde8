"""What a coupling method declares about itself: ``Method`` (its name, config table and checks,
whether it runs in haptic mode, its ``results`` adapter) and ``MethodResults`` (what that
adapter returns, one shape for every method).

Each method's module declares ``DECLARED``, a tuple of ``Method``; ``pspm.coupling.METHODS`` is
built from them and is the one registry the rest of pspm reads.  May import numpy and
``pspm.schema``.
"""
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np


class MethodResults(NamedTuple):
    """A method's part of a simulated run's ``Result`` (see ``pspm.sim.result.Result``).

    Attributes
    ----------
    events : list of dict
        Per side, PSPM's event log (``Result.events``); empty logs for the other methods.
    sent_dE : ndarray, shape (2, n_sent)
        Energy carried by each packet sent [J].
    dissipation_sums : ndarray, shape (2, 3)
        Sums of D_min (range), D_min (samples) and D over all events [J] (zeros without events).
    accounting : ndarray, shape (2, 4)
        Held dissipation, charge paid, largest and final unpaid debt per side [J].
    method_log : dict or None
        The method's own log (``{"table": {column: array}, "totals": {...}}``), None for PSPM.
    """

    events: list
    sent_dE: np.ndarray
    dissipation_sums: np.ndarray
    accounting: np.ndarray
    method_log: dict | None


@dataclass(frozen=True)
class Method:
    """A coupling method.

    Attributes
    ----------
    name : str
        Its name (``pspm compare --methods``, summary.json ``"method"``).
    doc : str
        One line: what it is.
    module : str
        The module of its compiled interface (``pspm.coupling.<module>``).
    table : str or None
        Its own config table (``tdpa``, ``wave``, ``tank``); None: none.
    specs : dict of str to pspm.schema.Spec
        The keys of its own table (dotted, ``"tdpa.reserve"``), merged into ``pspm.scenarios.SCHEMA``.
    check : callable or None
        ``check(cfg)``: the checks across its keys of a resolved config (raises ``ConfigError``).
    haptic : bool
        Whether it runs in haptic mode (the VE proxy of Sec. IV: PSPM's, and RKH's at the device port).
    results : callable
        ``results(md, P, S, t, log) -> MethodResults``: its state after a run (``md`` the
        ``sim.model.Model``, ``P`` its ``Params``, ``S`` its ``State``, ``t`` (N,) the servo
        times [s], ``log``: the loop kept its logs).
    overrides : tuple of (str, object)
        Config keys it sets (``pd``: ``pspm.enabled = false``).
    log : str or None
        Its own per-tick log file in a run directory.
    """

    name: str
    doc: str
    module: str
    results: Callable
    table: str | None = None
    specs: dict = field(default_factory=dict, hash=False, compare=False)
    check: Callable | None = None
    haptic: bool = False
    overrides: tuple = ()
    log: str | None = None


def no_events(n):
    """One side's empty event log (the keys of ``Result.events``) for n axes."""
    z = np.zeros(0)
    out = {k: z for k in ("t", "E_prev", "dEy", "Dmin_prev", "dP", "E", "dEx", "dEd", "Dmin_range",
                          "Dmin_samples", "D", "Dmin_held", "charge", "debt", "dP_raw")}
    out.update({k: np.zeros((0, n)) for k in ("x", "y", "ybar_prev", "ybar")})
    out["k"] = np.zeros(0, np.int64)
    return out


def logged_results(sent_energy, results):
    """The ``results`` adapter of a method with its own log (TDPA, wave, tank) from its
    ``sent_energy(P, S)`` and ``results(md, P, S, t)``: no PSPM events, the debts from its totals."""
    def adapter(md, P, S, t, log):
        n = md.K.shape[1]
        mlog = results(md, P, S, t)
        acct = np.zeros((2, 4))
        acct[:, 2], acct[:, 3] = mlog["totals"]["debt_max"], mlog["totals"]["debt_final"]
        return MethodResults([no_events(n) for _ in range(2)], sent_energy(P, S), np.zeros((2, 3)), acct, mlog)
    return adapter
