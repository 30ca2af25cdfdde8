"""Coupling methods: how each side turns what it receives into the force on its robot.

Every method is a module with the same small compiled interface, called by the simulator's loop
(``pspm.sim.engine``) along the paper's timeline, for side s:

- ``make_state(md, P, n_sent, log)``: its state (a numba namedtuple of arrays);
- ``init(md, P, S, s, r)``: the first reading r;
- ``on_packet(md, P, S, s, q, accepted)``: a distinct copy of packet q of the other side arrived
  (``accepted``: newer than any accepted before);
- ``on_tick(md, P, S, s, it, t, got, q, r, vr, r_prev, tau_app, tau, log)``: a servo tick with the
  readings r, vr and the previous tick's r_prev and applied force tau_app: book what that force
  did, run the method's events, fill ``tau`` with the force it commands;
- ``send(md, P, S, s, q, xpos)``: fill packet q (``xpos`` the position read);
- ``after_tick(md, P, S, s, diss, x0, x1, tau, u, fcb)``: the plant has moved over the tick;
- ``log_values(md, P, S, s, r, y, ybar)``: the servo log's y, ybar, and E, storage S, energy
  credited from and handed to the network.
- ``packet_energy(md, P, S, s, q)`` (per-packet methods only): the energy packet q carries,
  which leaves the channel if it is lost (``sim.online``).

``md`` is the run's ``sim.model.Model``, ``P`` the method's parameters (a namedtuple built from
the config by its ``params(cfg, md)``): its type selects the module when the loop compiles
(``interface``).  ``METHODS`` maps the names of ``pspm compare`` to them.
May import pspm.core, pspm.dynamics, pspm.network, pspm.haptics.
"""
from dataclasses import dataclass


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
    overrides : tuple of (str, object)
        Config keys it sets (``pd``: ``pspm.enabled = false``).
    log : str or None
        Its own per-tick log file in a run directory.
    """

    name: str
    doc: str
    module: str
    table: str | None = None
    overrides: tuple = ()
    log: str | None = None


METHODS = {
    "pspm": Method("pspm", "PSPM, Algorithm 1 (all pspm.* options): set-positions modulated by energy reservoirs",
                   "pspm", overrides=(("pspm.enabled", True),)),
    "pd": Method("pd", "plain delayed spring-damper coupling (2) on the raw set-positions", "pspm",
                 overrides=(("pspm.enabled", False),)),
    "tdpa": Method("tdpa", "time-domain passivity: observers of the channel's energy, series variable dampers on "
                   "the set-positions (Ryu, Artigas & Preusche 2010; reflection: Panzirsch et al. 2019)", "tdpa",
                   table="tdpa", log="tdpa.csv"),
    "wave": Method("wave", "wave variables with wave integrals and an energy-bounded reconstruction "
                   "(Niemeyer & Slotine 2004)", "wave", table="wave", log="wave.csv"),
    "tank": Method("tank", "two-layer approach: PD transparency layer, energy tanks exchanging energy "
                   "(Franken, Stramigioli et al. 2011)", "tank", table="tank", log="tank.csv"),
}



def module(name):
    """The module of method ``name``'s compiled interface."""
    import importlib

    return importlib.import_module(f"pspm.coupling.{METHODS[name].module}")
