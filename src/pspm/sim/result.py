"""What a simulated run returns: ``Result`` (data, no plotting) and ``packet_table`` (the fate
of every packet sent, from the channel's schedules).

Apart from the driver (``pspm.sim.run``) so that every driver (the compiled loop's, the MuJoCo
VE's in ``pspm.sim.mujoco_ve``, the real-time pair's merge) builds one without importing
another driver.  May import numpy only.
"""
from dataclasses import dataclass, field

import numpy as np


@dataclass
class Result:
    """Outcome of one simulated run (arrays in SI units; side index 0 master, 1 slave).

    Attributes
    ----------
    config : dict
        The resolved config.
    t : ndarray, shape (N,)
        Servo tick times [s].
    servo : dict of ndarray
        ``x, v, f, tau, y, ybar`` shape (2, N, n) [m, m/s, N, N, m, m] (x, v the true state, tau
        the commanded force; y, ybar the method's received and used set-positions); ``xr, vr``
        (2, N, n): what each controller read [m, m/s]; ``E, ke`` (2, N) [J] (E the method's
        energy variable: PSPM's reservoir, TDPA's observer, the tank, the wave budget); ``W``
        (2, N): cumulative exact port work int f.v dt [J]; ``S`` (2, N): the controller's
        storage [J]; ``Nin, Nout`` (2, N): energy credited from / handed to the network [J],
        cumulative.
    events : list of dict
        Per side: ``k`` (m,), ``t`` [s], ``E_prev, dEy, Dmin_prev, dP, E, dEx, dEd`` [J],
        ``x, y, ybar_prev, ybar`` (m, n) [m], and ``Dmin_range, Dmin_samples, D`` [J] (both
        estimates and the continuous damping dissipation of each previous interval),
        ``Dmin_held`` [J] (what the held control dissipated over it, less the reading-error
        bound), ``charge`` [J] (the debt presented to the event) and ``debt`` [J] (left unpaid).
    network : dict
        Per direction ``"1->2"``, ``"2->1"``: sent, arrived, accepted, stale, duplicates, lost,
        accepted_fraction, mean_accepted_interval [s].
    saturated_ticks : list of int
        Servo ticks at which each side's actuator saturated.
    sent_dE : ndarray, shape (2, n_sent)
        dE_x carried by each packet sent [J].
    ve : dict or None
        Haptic mode: the virtual proxy per VE step (see ``ve.csv``).
    packets : dict
        One entry per packet sent: ``side`` (1, 2), ``seq``, ``t_send`` [s], ``dE`` [J],
        ``arrivals`` (copies the channel delivers, one arriving after the end included; 0: lost),
        ``t_arrival`` [s] (the first copy's, nan if none).
    accounting : ndarray, shape (2, 4)
        Per side: sum of the held control's dissipation [J], charge paid [J], largest and final
        unpaid debt [J] (PSPM and pd; zeros for the other methods).
    method : str or None
        The coupling method's name when one was asked for (``pspm compare``); None: a plain
        ``pspm run`` (PSPM or, with pspm.enabled = false, pd).
    method_log : dict or None
        The method's own per-tick log (TDPA, wave, tank), ``{column: (N,) array}``.
    """

    config: dict
    t: np.ndarray
    servo: dict
    events: list
    network: dict
    saturated_ticks: list
    sent_dE: np.ndarray
    # (2, 3): sums of D_min (range), D_min (samples) and D over all events; kept by the loop even
    # without per-tick logs, so sweeps can measure harvesting efficiency without the event log
    dissipation_sums: np.ndarray = field(default=None)
    ve: dict | None = None     # haptic mode: per VE step k, t, T, E (K,), x, v, x_next, v_next, f, ybar (K, n)
    packets: dict | None = None
    accounting: np.ndarray = field(default=None)
    method: str | None = None
    method_log: dict | None = None


def packet_table(cfg, sch, sent_dE, ve_t=None):
    """The fate of every packet sent (``packets.csv``), from the schedules of both directions.

    ``arrivals`` counts the copies the channel delivers (0: lost), a copy that arrives after the
    end of the run included: its energy is still in flight, not lost; ``t_arrival`` is the first
    copy's arrival time (send time + its delay) [s], possibly after the end.
    """
    period = cfg["network"]["period"]
    cols = {k: [] for k in ("side", "seq", "t_send", "dE", "arrivals", "t_arrival")}
    for d, sc in enumerate(sch):
        m = sc.n_sent
        seq = np.arange(m)
        t_send = np.asarray(ve_t, float)[:m] if (d == 1 and ve_t is not None) else seq * period
        cseq = np.concatenate([sc.seq, sc.late_seq]).astype(np.int64)
        cdel = np.concatenate([sc.delay, sc.late_delay])
        arrivals = np.bincount(cseq, minlength=m)[:m]
        first = np.full(m, np.inf)
        np.minimum.at(first, cseq, t_send[cseq] + cdel)
        cols["side"].append(np.full(m, d + 1))
        cols["seq"].append(seq)
        cols["t_send"].append(t_send)
        cols["dE"].append(sent_dE[d, :m])
        cols["arrivals"].append(arrivals)
        cols["t_arrival"].append(np.where(np.isfinite(first), first, np.nan))
    return {k: np.concatenate(v) for k, v in cols.items()}
