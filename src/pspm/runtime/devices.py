"""Device backends of a side process, by name in ``DEVICES``.

A device is read at each servo tick (x [m], v [m/s], f [N]: the external force, so f.v is the
port power), commanded a force for the coming tick, and, if simulated, advanced by one tick in
simulated time (so its physics stay exact across host stalls).  ``sim`` integrates the
simulator's plant models with ``plant_tick`` (the operator script on the master, the wall on
the slave); ``openhaptics`` drives a PHANTOM through pyOpenHaptics (optional extra).
"""
import numpy as np

from pspm.dynamics.interaction import PUSH, RELEASE, hand_reference, operator_force, phase_advance, wall_force
from pspm.dynamics.plant import plant_tick
from pspm.dynamics.robots import kinetic_energy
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
    """

    simulated = True

    def __init__(self, cfg, side):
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
        self.tau = np.zeros((1, n))
        self.Ts = 1.0 / cfg["servo_rate"]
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
        self.grasp = False
        self.scratch = (np.zeros(n), np.zeros((n, n)), np.zeros((n, n)), np.zeros(n), np.zeros(n))
        self.M = np.zeros((n, n))
        self.t = 0.0
        self.saturated = False
        self.sat_work = 0.0       # energy the saturation put in beyond (2), since last taken [J]
        self.dissipation = 0.0    # int xd^T B xd dt since last taken [J]

    def start(self):
        self._script(0.0)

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
        t1, kind, target, amp, freq, force = self.ph
        self.ph_i, self.ph_t0 = phase_advance(t, self.ph_i, t1, kind, target, amp, freq, self.ph_t0, self.hand_start,
                                              self.x[0], self.xh, self.vh)
        k = kind[self.ph_i]
        hand_reference(k, self.ph_t0, t1[self.ph_i], self.hand_start, target[self.ph_i], amp[self.ph_i],
                       freq[self.ph_i], t, self.xh, self.vh)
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
        """(x [m], v [m/s], f [N]) at the current tick."""
        return self.x[0].copy(), self.v[0].copy(), self.external_force()

    def kinetic_energy(self):
        return float(kinetic_energy(self.model, self.mp[0], self.x[0], self.v[0], self.M))

    def command(self, tau):
        self.tau[0, :] = tau

    def advance(self):
        """Integrate one servo tick with the commanded force held (simulated time)."""
        on, axis, ws, wx, wk, wb = self.wall
        clipped, w, diss = plant_tick(0, self.model, self.mp, self.fric, self.flim, self.B, self.x, self.v,
                                      self.tau, self.grasp, self.Kh, self.Bh, self.xh, self.vh, self.push,
                                      on, axis, ws, wx, wk, wb, self.nsub, self.Ts / self.nsub, *self.scratch)
        self.saturated = bool(clipped)
        self.sat_work += w
        self.dissipation += diss
        self.t += self.Ts
        self._script(self.t)

    def warm_up(self):
        """Run the compiled plant once on scratch copies (loads the numba cache)."""
        on, axis, ws, wx, wk, wb = self.wall
        plant_tick(0, self.model, self.mp, self.fric, self.flim, self.B, self.x.copy(), self.v.copy(),
                   self.tau.copy(), False, self.Kh, self.Bh, self.xh, self.vh, self.push, on, axis, ws, wx, wk, wb,
                   1, self.Ts, *self.scratch)
        phase_advance(0.0, 0, *self.ph[:5], 0.0, self.hand_start.copy(), self.x[0], self.xh.copy(), self.vh.copy())

    def take_sat_work(self):
        w, self.sat_work = self.sat_work, 0.0
        return w


def _openhaptics(cfg, side):
    from pspm.runtime.openhaptics import OpenHapticsDevice

    return OpenHapticsDevice(dof=cfg["dof"], max_force=cfg[SIDE_NAMES[side]]["force_limit"])


#: device backends by name: f(cfg, side) -> device
DEVICES = {"sim": SimDevice, "openhaptics": _openhaptics}
