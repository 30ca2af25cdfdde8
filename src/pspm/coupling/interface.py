"""The compiled side of the method registry: each hook of the coupling interface resolved, at
compile time, to the module whose ``Params`` type it is called with.

numba cannot keep functions in a dict, nor cache a loop that takes functions as arguments; but a
function overloaded on the type of its arguments is resolved while the caller compiles.  So the
simulator's loop calls ``on_tick(md, P, S, ...)`` and gets, for ``P`` a ``tdpa.Params``, the
TDPA module's ``on_tick``: one loop source, one compiled and cached specialisation per method,
no switch at run time and no state of the other methods.  ``MODULES`` is read from the one
registry, ``pspm.coupling.METHODS``.
"""
from numba.extending import overload

from pspm.core.inlining import INTERNAL
from pspm.coupling import METHODS, module

#: a method's ``Params`` class -> its module (``pd`` is the PSPM module with ``enabled`` False); a
#: module's ``VARIANTS`` are modules whose ``Params`` its ``params`` may return instead (``tdpa``:
#: ``rkh_haptic``, for ``tdpa.kind = "rkh"`` in haptic mode)
MODULES = {mod.Params: mod for name in METHODS for mod in (module(name), *getattr(module(name), "VARIANTS", ()))}


def _mod(P):
    return MODULES[P.instance_class]


# The stubs below are what the loop calls; numba replaces each by the overload of its method.
def init(md, P, S, s, r):
    """The first reading r (n,) [m] of side s."""
    raise NotImplementedError("compiled code only")


def on_packet(md, P, S, s, q, accepted):
    """A distinct copy of the other side's packet q arrived at side s."""
    raise NotImplementedError("compiled code only")


def on_tick(md, P, S, s, it, t, got, q, r, vr, r_prev, tau_app, tau, log):
    """Servo tick ``it`` at t [s] of side s: book the last tick, run events, fill ``tau``."""
    raise NotImplementedError("compiled code only")


def send(md, P, S, s, q, xpos):
    """Fill packet q of side s (``xpos`` the position read [m])."""
    raise NotImplementedError("compiled code only")


def after_tick(md, P, S, s, diss, x0, x1, tau, u, fcb):
    """After the plant moved side s over the tick from x0 to x1 [m] under u [N]."""
    raise NotImplementedError("compiled code only")


def log_values(md, P, S, s, r, y, ybar):
    """Fill y, ybar (n,) [m]; return (E, storage S, credited, sent) [J] of side s."""
    raise NotImplementedError("compiled code only")


def pending(md, P, S, s):
    """What side s booked to harvest later, not in its storage yet [J] >= 0 (PSPM: the held
    dissipation since its last event; the methods that book every tick: 0)."""
    raise NotImplementedError("compiled code only")


def packet_energy(md, P, S, s, q):
    """The energy [J] packet q of side s carries that leaves the channel if it is lost
    (per-packet methods: pspm, pd, tank; 0 for the others)."""
    raise NotImplementedError("compiled code only")


def ve_event(md, P, S, tk, got, q, x, log):
    """Haptic mode: the proxy's event at its update t_k."""
    raise NotImplementedError("compiled code only")


def ve_ybar(md, P, S, out):
    """Haptic mode: fill ``out`` (n,) with the proxy's set-position ybar [m]."""
    raise NotImplementedError("compiled code only")


def ve_dissipate(md, P, S, d):
    """Haptic mode: the proxy's damper dissipated d [J] over a VE step."""
    raise NotImplementedError("compiled code only")


@overload(init, inline="always", jit_options=INTERNAL)
def _init(md, P, S, s, r):
    f = _mod(P).init

    def impl(md, P, S, s, r):
        return f(md, P, S, s, r)
    return impl


@overload(on_packet, inline="always", jit_options=INTERNAL)
def _on_packet(md, P, S, s, q, accepted):
    f = _mod(P).on_packet

    def impl(md, P, S, s, q, accepted):
        return f(md, P, S, s, q, accepted)
    return impl


@overload(on_tick, inline="always", jit_options=INTERNAL)
def _on_tick(md, P, S, s, it, t, got, q, r, vr, r_prev, tau_app, tau, log):
    f = _mod(P).on_tick

    def impl(md, P, S, s, it, t, got, q, r, vr, r_prev, tau_app, tau, log):
        f(md, P, S, s, it, t, got, q, r, vr, r_prev, tau_app, tau, log)
    return impl


@overload(send, inline="always", jit_options=INTERNAL)
def _send(md, P, S, s, q, xpos):
    f = _mod(P).send

    def impl(md, P, S, s, q, xpos):
        return f(md, P, S, s, q, xpos)
    return impl


@overload(after_tick, inline="always", jit_options=INTERNAL)
def _after_tick(md, P, S, s, diss, x0, x1, tau, u, fcb):
    f = _mod(P).after_tick

    def impl(md, P, S, s, diss, x0, x1, tau, u, fcb):
        return f(md, P, S, s, diss, x0, x1, tau, u, fcb)
    return impl


@overload(log_values, inline="always", jit_options=INTERNAL)
def _log_values(md, P, S, s, r, y, ybar):
    f = _mod(P).log_values

    def impl(md, P, S, s, r, y, ybar):
        return f(md, P, S, s, r, y, ybar)
    return impl


@overload(pending, inline="always", jit_options=INTERNAL)
def _pending(md, P, S, s):
    f = _mod(P).pending

    def impl(md, P, S, s):
        return f(md, P, S, s)
    return impl


@overload(packet_energy, inline="always", jit_options=INTERNAL)
def _packet_energy(md, P, S, s, q):
    f = getattr(_mod(P), "packet_energy", None)
    if f is None:
        def impl(md, P, S, s, q):
            return 0.0
        return impl
    def impl(md, P, S, s, q):
        return f(md, P, S, s, q)
    return impl


# haptic mode is PSPM's (Sec. IV) and, at the device port, RKH's (``rkh_haptic``): the other methods
# refuse it before the loop runs, and their loops compile these as no-ops
@overload(ve_event, inline="always", jit_options=INTERNAL)
def _ve_event(md, P, S, tk, got, q, x, log):
    f = getattr(_mod(P), "ve_event", None)
    if f is None:
        def impl(md, P, S, tk, got, q, x, log):
            return None
        return impl
    def impl(md, P, S, tk, got, q, x, log):
        return f(md, P, S, tk, got, q, x, log)
    return impl


@overload(ve_ybar, inline="always", jit_options=INTERNAL)
def _ve_ybar(md, P, S, out):
    f = getattr(_mod(P), "ve_ybar", None)
    if f is None:
        def impl(md, P, S, out):
            return None
        return impl
    def impl(md, P, S, out):
        return f(md, P, S, out)
    return impl


@overload(ve_dissipate, inline="always", jit_options=INTERNAL)
def _ve_dissipate(md, P, S, d):
    f = getattr(_mod(P), "ve_dissipate", None)
    if f is None:
        def impl(md, P, S, d):
            return None
        return impl
    def impl(md, P, S, d):
        return f(md, P, S, d)
    return impl
