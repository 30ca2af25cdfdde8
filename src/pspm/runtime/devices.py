"""Device backends of a side process, by name in ``DEVICES``.

A device is read at each servo tick (x [m], v [m/s]: what its sensors read; f [N]: the external
force, so f.v is the port power), commanded a force for the coming tick, and, if simulated,
advanced by one tick in simulated time (so its physics stay exact across host stalls).  A
device may expose ``applied`` (the force it really renders, after its own saturation), and a
simulated one ``truth()`` (its true x, v: the readings go through its encoder) and ``port_work``
(the exact cumulative work of the external forces [J]).  ``sim`` integrates the simulator's
plant models with ``plant_tick`` (the operator script on the master, the wall on the slave);
given a ``clock`` it behaves as real hardware: its physics follow that clock with the last force
held, also while the servo loop stalls (``simhw`` is that device on the host's monotonic clock).
``openhaptics`` drives a PHANTOM through pyOpenHaptics, ``forcedimension`` a Force Dimension device
through forcedimension-core (optional extras).

The watchdog (``device.watchdog`` [s], default two servo periods, 0: none): a force not renewed
by a ``command`` within that time is cut to zero, as haptic devices do (Force Dimension's
``dhdSetWatchdog``), so a stalled servo loop leaves no stale force on the robot.  A device
with a watchdog reports where it cut (``take_cut()``: the position as its encoder read it at
the cut, once; None when no cut happened since the last call), so that the side books the
force as it was applied: the force held up to the cut, none after.  Only a device whose
physics run on without the loop can see a cut (``simhw``, ``openhaptics``); the simulated-time
``sim`` device is advanced one tick per loop iteration and commanded at each.
"""
import time
from collections import deque

import numpy as np

from pspm.dynamics.interaction import (
    PUSH,
    RELEASE,
    hand_memo,
    hand_over_tick,
    hand_reference,
    operator_force,
    phase_advance,
    wall_force,
)
from pspm.dynamics.plant import plant_scratch, plant_tick
from pspm.dynamics.robots import kinetic_energy
from pspm.dynamics.sensor import read_encoder, velocity_alpha
from pspm.runtime.mouse import MouseHand
from pspm.sim.run import axes, model_params, phase_arrays

SIDE_NAMES = {1: "master", 2: "slave"}


class SimDevice:
    """Simulated device of side 1 (master, with the operator script) or 2 (slave, with its wall).

    Parameters
    ----------
    cfg : dict
        Resolved scenario config.
    side : int
        1 (master) or 2 (slave).
    clock : callable, optional
        A clock [s].  Given one, the device behaves as real hardware (``simulated`` False): its
        physics advance with that clock, a tick of Ts at a time under the last force commanded,
        whether or not the servo loop keeps up (a stall is a long tick under a held force, cut by
        the watchdog).

    Attributes
    ----------
    watchdog : float
        ``device.watchdog`` [s]: a tick that starts this long after the last command (in the
        device's time) runs with zero force, and so do the next ones until a command (0: never).
    cuts : int
        Forces the watchdog cut.
    cut_log : deque of (float, ndarray)
        The latest cuts: (time [s] on the device's clock, or simulated time; true position [m]).
    """

    simulated = True

    def __init__(self, cfg, side, clock=None):
        n = cfg["dof"]
        sc = cfg[SIDE_NAMES[side]]
        self.dof, self.side = n, side
        self.model, mp = model_params(sc, n)
        self.mp = mp[None, :]
        self.fric = axes(sc["friction"], n)[None, :]
        self.flim = float(sc["force_limit"])
        self.B = axes(sc["B"], n)[None, :]
        self.x = axes(sc["x0"], n)[None, :].copy()
        self.v = np.zeros((1, n))
        self.tau = np.zeros((1, n))          # the force applied (saturated)
        self.tau_cmd = np.zeros(n)             # the force commanded
        self.Ts = 1.0 / cfg["servo_rate"]
        self.enc = axes(sc["encoder"], n)
        self.valpha = velocity_alpha(sc["velocity_cutoff"], self.Ts)
        self.r, self.vr = self.x[0].copy(), np.zeros(n)
        self._read_t = None                    # time of the previous reading [s]
        self.port_work = 0.0                   # exact cumulative work of the external forces [J]
        self.clock = clock
        if clock is not None:
            self.simulated = False
        self.watchdog = float(cfg["device"]["watchdog"])
        self._t_cmd = None                     # device time of the last command [s]
        self._cut = None                       # reading at the latest cut, not yet taken [m]
        self.cuts = 0
        self.cut_log = deque(maxlen=4096)
        self._t_start = None
        self.nsub = cfg["physics_substeps"]
        w = sc["wall"]
        self.wall = (bool(w["enabled"]), int(w["axis"]), float(w["side"]), float(w["position"]),
                     float(w["stiffness"]), float(w["damping"]))
        op = cfg["operator"]
        self.operator = side == 1
        self.Kh, self.Bh = axes(op["K"], n), axes(op["B"], n)
        self.ph = phase_arrays(op, n)
        self.ph_i, self.ph_t0 = 0, 0.0
        self.hand_start = self.x[0].copy()
        self.xh, self.vh, self.push = np.zeros(n), np.zeros(n), np.zeros(n)
        self.xh_sub, self.vh_sub = np.zeros((self.nsub, n)), np.zeros((self.nsub, n))
        self.hand_memo = hand_memo()
        self.grasp = False
        # operator.mode = "mouse": the hand's reference comes from the dashboard's pointer
        self.hand = MouseHand(cfg) if self.operator and op["mode"] == "mouse" else None
        self.scratch = plant_scratch(n)
        self.M = np.zeros((n, n))
        self.t = 0.0
        self.saturated = False
        self.dissipation = 0.0    # int xd^T B xd dt since last taken [J]

    def start(self):
        self._script(0.0)
        self._t_start = self.clock() if self.clock is not None else None

    def __enter__(self):
        self.start()
        return self

    def __exit__(self, *exc):
        self.close()

    def close(self):
        pass

    def _script(self, t):
        if not self.operator:
            return
        if self.hand is not None:          # a person at the dashboard: grasp while the button is down
            self.grasp = self.hand.over_tick(self.xh, self.vh, self.xh_sub, self.vh_sub)
            return
        t1, kind, target, amp, freq, force = self.ph
        self.ph_i, self.ph_t0 = phase_advance(t, self.ph_i, t1, kind, target, amp, freq, self.ph_t0, self.hand_start,
                                              self.x[0], self.xh, self.vh)
        k = kind[self.ph_i]
        hand_reference(k, self.ph_t0, t1[self.ph_i], self.hand_start, target[self.ph_i], amp[self.ph_i],
                       freq[self.ph_i], t, self.xh, self.vh)
        if k != RELEASE and k != PUSH:     # the hand through the coming tick
            hand_over_tick(k, self.ph_t0, t1[self.ph_i], self.hand_start, target[self.ph_i], amp[self.ph_i],
                           freq[self.ph_i], t, self.Ts / self.nsub, self.xh_sub, self.vh_sub, self.hand_memo)
        self.grasp = k != RELEASE and k != PUSH
        self.push[:] = force[self.ph_i] if k == PUSH else 0.0

    def external_force(self):
        """Operator and wall force on the device at the current state [N], shape (n,)."""
        f = self.push.copy()
        x, v = self.x[0], self.v[0]
        if self.grasp:
            for i in range(self.dof):
                f[i] += operator_force(self.Kh[i], self.Bh[i], self.xh[i], self.vh[i], x[i], v[i])
        on, axis, ws, wx, wk, wb = self.wall
        if on:
            f[axis] += wall_force(ws, wx, wk, wb, x[axis], v[axis])
        return f

    def read(self):
        """(x [m], v [m/s], f [N]) at the current tick: the encoder's readings (the exact state
        where ``encoder`` is 0) and the external force.  Hardware-like (a clock): the physics
        first catch up with the clock."""
        if self.clock is not None:
            self._catch_up()
        t = self.t
        first = self._read_t is None
        dt = self.Ts if first or t <= self._read_t else t - self._read_t
        read_encoder(self.x[0], self.v[0], self.enc, self.valpha, dt, first, self.r, self.vr)
        self._read_t = t
        return self.r.copy(), self.vr.copy(), self.external_force()

    def truth(self):
        """The true (x [m], v [m/s]) beside the readings."""
        return self.x[0].copy(), self.v[0].copy()

    @property
    def applied(self):
        """The force the actuator renders [N] (the command saturated at ``force_limit``)."""
        return self.tau[0].copy()

    def kinetic_energy(self):
        return float(kinetic_energy(self.model, self.mp[0], self.x[0], self.v[0], self.M))

    def command(self, tau):
        self.tau_cmd[:] = tau
        self.tau[0, :] = np.clip(tau, -self.flim, self.flim)
        self.saturated = bool(np.any(self.tau[0] != self.tau_cmd))
        self._t_cmd = self.t

    def take_cut(self):
        """Where the watchdog cut the force since the last call: the position as the encoder
        read it at the cut [m], shape (n,); None if it did not."""
        c, self._cut = self._cut, None
        return c

    def _watch(self):
        """The watchdog, at the start of a tick: cut a force older than ``watchdog``."""
        if (self.watchdog > 0.0 and self._t_cmd is not None and self.t - self._t_cmd >= self.watchdog - 1e-9 * self.Ts
                and np.any(self.tau[0] != 0.0)):
            self.tau[0, :] = 0.0
            self.tau_cmd[:] = 0.0          # nothing commanded any more: no saturation either
            self.saturated = False
            r, vr = self.r.copy(), self.vr.copy()
            read_encoder(self.x[0], self.v[0], self.enc, self.valpha, self.Ts, True, r, vr)
            self._cut = r
            self.cuts += 1
            self.cut_log.append((self.t + (self._t_start or 0.0), self.x[0].copy()))

    def _catch_up(self):
        """Hardware-like: integrate whole ticks up to the clock, the last force held."""
        due = int((self.clock() - self._t_start) / self.Ts + 1e-9)
        while self.t < due * self.Ts - 0.5 * self.Ts:
            self._tick()

    def advance(self):
        """Integrate one servo tick with the commanded force held (simulated time)."""
        self._tick()

    def _tick(self):
        self._watch()
        on, axis, ws, wx, wk, wb = self.wall
        w, diss = plant_tick(0, self.model, self.mp, self.fric, self.B, self.x, self.v, self.tau, self.grasp,
                             self.Kh, self.Bh, self.xh_sub, self.vh_sub, self.push, on, axis, ws, wx, wk, wb, self.nsub,
                             self.Ts / self.nsub, *self.scratch)
        self.port_work += w
        self.dissipation += diss
        self.t += self.Ts
        self._script(self.t)

    def warm_up(self):
        """Run the compiled plant and the encoder once on scratch copies (loads the numba cache)."""
        on, axis, ws, wx, wk, wb = self.wall
        plant_tick(0, self.model, self.mp, self.fric, self.B, self.x.copy(), self.v.copy(),
                   self.tau.copy(), False, self.Kh, self.Bh, self.xh_sub, self.vh_sub, self.push, on, axis, ws, wx,
                   wk, wb, self.nsub, self.Ts / self.nsub, *self.scratch)
        read_encoder(self.x[0], self.v[0], self.enc, self.valpha, self.Ts, True, self.r.copy(), self.vr.copy())
        phase_advance(0.0, 0, *self.ph[:5], 0.0, self.hand_start.copy(), self.x[0], self.xh.copy(), self.vh.copy())


def _openhaptics(cfg, side):
    from pspm.runtime.openhaptics import OpenHapticsDevice

    return OpenHapticsDevice(dof=cfg["dof"], max_force=cfg[SIDE_NAMES[side]]["force_limit"],
                             watchdog=cfg["device"]["watchdog"])


def _forcedimension(cfg, side):
    from pspm.runtime.forcedimension import ForceDimensionDevice

    return ForceDimensionDevice(dof=cfg["dof"], max_force=cfg[SIDE_NAMES[side]]["force_limit"],
                                watchdog=cfg["device"]["watchdog"], rate=cfg["servo_rate"])


def _simhw(cfg, side):
    return SimDevice(cfg, side, clock=time.monotonic)


#: device backends by name: f(cfg, side) -> device
DEVICES = {"sim": SimDevice, "simhw": _simhw, "openhaptics": _openhaptics, "forcedimension": _forcedimension}
