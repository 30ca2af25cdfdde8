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
- ``pending(md, P, S, s)``: what side s booked to harvest later, outside its storage (the windowed
  passivity margin credits it at a window's start; 0 for a method that books every tick);
- ``packet_energy(md, P, S, s, q)`` (per-packet methods only): the energy packet q carries,
  which leaves the channel if it is lost (``sim.online``).

``md`` is the run's ``sim.model.Model``, ``P`` the method's parameters (a namedtuple built from
the config by its ``params(cfg, md)``): its type selects the module when the loop compiles
(``interface``).

Each module also declares itself (``DECLARED``, a tuple of ``registry.Method``): its name, its
config table and checks, whether it runs in haptic mode, and its ``results`` adapter.
``METHODS`` (name -> ``Method``) is built from those declarations here, and is the one registry:
the config schema (``pspm.scenarios``), the compiled dispatch (``interface``), the simulator's
driver (``pspm.sim.run``) and the CLI read it.
May import: pspm.schema, pspm.core, pspm.dynamics, pspm.network, pspm.haptics.
"""
import importlib

from pspm.coupling import pspm as _pspm
from pspm.coupling import tank as _tank
from pspm.coupling import tdpa as _tdpa
from pspm.coupling import wave as _wave
from pspm.coupling.registry import Method, MethodResults  # noqa: F401

#: name -> Method, in the order of ``pspm compare``'s default
METHODS = {m.name: m for mod in (_pspm, _tdpa, _wave, _tank) for m in mod.DECLARED}
#: own config table -> the method it belongs to
METHOD_TABLES = {m.table: m.name for m in METHODS.values() if m.table is not None}
#: the methods a haptic-mode run can use
HAPTIC_METHODS = tuple(m.name for m in METHODS.values() if m.haptic)


def module(name):
    """The module of method ``name``'s compiled interface."""
    return importlib.import_module(f"pspm.coupling.{METHODS[name].module}")
