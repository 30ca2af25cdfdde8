"""The VE side of Sec. IV in real time: a MuJoCo scene at its slow, varying rate over UDP.

``pspm side slave SCENARIO`` with ``ve.engine = "mujoco"`` runs this loop instead of a servo
loop: the slave is the virtual environment.  Its updates t_k follow the host's monotonic clock
with the intervals T_k of the config (``ve.T_kind``: uniform in [T_min, T_max] from the seed, or a
trace; the same draw as the simulator's), or with ``ve.T_kind = "measured"`` as a heavy scene
runs: T_k is the time the previous update took to compute (its event, packet, world step and
logs), within [T_min, T_max], so the world advances as much time as its computation costs.
A scene whose step takes longer than its T_k starts its next update late: the update runs at
once, counted as a deadline miss, the world still steps T_k (so the world's time falls behind the
clock by the lateness, which the tick lateness statistics show).  At each t_k, as the
simulator's driver (``pspm.sim.mujoco_ve``): take the datagrams that arrived (``Side._drain``:
wire format 3, the receiver rule, the energy ledger), a PSPM event with the core's ``event`` on
the proxy body's position (harvesting the coupling's held dissipation of the step before, the
audit's charge with ``ve.audit = "charge"``), send one packet, and advance the world by T_k
(``mujoco_ve.world_step``).  Everything else (keys, sessions, caps, logs that survive a signal) is
``Side``'s.

Outputs (the per-side run directory): servo.csv a row per VE update (t on the host clock, the
proxy's x2, v2, f2, tau2, y2, ybar2, E2, ke2), events.csv, the packet logs, and ve.csv (the
contract's columns with the world's energy audit).  Under ``pspm side`` (``Side.stream_to``) all
of them are streamed as the device side's are (``runlog``: whole rows on disk at least twice a
second, a SIGKILL loses at most the last second; memory bounded for a run of hours: the audit's
sums are kept, not its rows), and a VE with no session after ``NO_SESSION_AFTER`` s says why.
The side rule is the controller's (``pspm.core.side``, as in the simulator's driver): this loop
only feeds it the proxy's position, the packets, the coupling's held dissipation and the audit's
charge.  May import: pspm.core, pspm.runtime, pspm.sim; ``mujoco`` lazily.
"""
import gc
from pathlib import Path

import numpy as np

from pspm.core import side as ctl
from pspm.runtime import side as rside
from pspm.runtime.runlog import LogFull
from pspm.runtime.side import RECV_BUDGET, Side, SideFault
from pspm.sim.mujoco_ve import import_mujoco, load_scene, proxy_state, world_energy, world_step
from pspm.sim.output import FMT, VE_AXES, VE_WORLD, axis_names, write_csv
from pspm.sim.run import ve_intervals


class _NoDevice:
    """The VE side drives no device: the world is the scene."""

    simulated = True

    def close(self):
        pass


class MujocoVESide(Side):
    """The slave side as a MuJoCo VE (a context manager, as ``Side``).

    Parameters are ``Side``'s (``side`` must be 2; ``device`` is ignored): the scene comes from the
    config's ``ve.model``, ``ve.body``, ``ve.axes``.
    """

    def __init__(self, cfg, side, **kw):
        if side != 2:
            raise ValueError("a MuJoCo VE is the slave side (side 2)")
        import_mujoco()
        self.scene = load_scene(cfg)       # a bad scene: one line before any socket opens
        kw["device"] = _NoDevice()
        cfg = {**cfg, "slave": {**cfg["slave"], "mass": self.scene.mass.tolist() if cfg["dof"] > 1
                                else float(self.scene.mass[0])}}
        super().__init__(cfg, side, **kw)
        n = self.n
        vcols = ["k", "t", "T"]
        for c in VE_AXES:
            vcols += axis_names(c, n)
        vcols += ["E", *VE_WORLD]
        self.ve_cols = vcols
        self.ve_rows = []         # rows of ve.csv not yet streamed (all of them when not streaming)
        # the audit's sums over the run: steps, generated energy (positive steps, net), steps that
        # generated, charged [J], sum of T_k [s]
        self._ve_sums = {"steps": 0, "G_pos": 0.0, "G_net": 0.0, "G_steps": 0, "charged": 0.0, "T": 0.0}

    def _open_logs(self):
        super()._open_logs()
        self._logs.open("ve", self._log_dir / "ve.csv", self.ve_cols,
                        ["%d" if c == "k" else "%.17g" if c in ("t", "T") else FMT for c in self.ve_cols])

    def _stream(self, now, servo_row=None, final=False):
        logs = self._logs
        if logs is not None and logs.failed is None:
            ve = logs.streams["ve"]
            for r in self.ve_rows:
                ve.add(r)
            self.ve_rows.clear()       # on its way to disk: memory bounded for a run of hours
        super()._stream(now, servo_row, final)

    def run(self, *, duration=None, progress=None):
        """Run the VE for ``duration`` [s] (default: the scenario's) or until ``stop``."""
        mujoco = import_mujoco()
        n, K, B = self.n, self.K, self.B
        duration = self.cfg["duration"] if duration is None else duration
        measured = self.cfg["ve"]["T_kind"] == "measured"
        T_lo, T_hi = self.cfg["ve"]["T_min"], self.cfg["ve"]["T_max"]
        if measured:       # no draw: each T_k is the previous update's compute time (the first: T_min)
            T_draw = np.full(int(np.ceil(duration / T_lo)) + 2, T_lo)
        else:
            _, T_draw = ve_intervals({**self.cfg, "duration": duration})
        busy = None        # the previous update's compute time [s]
        sc, d = self.scene, self.scene.data
        audit = self.cfg["ve"]["audit"] == "charge"
        self._warm_up()
        x, v = np.zeros(n), np.zeros(n)
        proxy_state(sc, x, v)
        world_step(mujoco, sc, x.copy(), K, B, 1e-6, x.copy(), v.copy())   # MuJoCo's first step, off the clock
        mujoco.mj_resetData(sc.model, d)
        mujoco.mj_step1(sc.model, d)
        gc.collect()
        gc.freeze()
        self._frozen = True
        if self.realtime is not None:
            self.realtime.enter()
        if self._log_dir is not None:
            try:
                self._open_logs()
            except LogFull as exc:
                self.fault = f"run directory not writable, the run stops: {exc}"
                raise SideFault(self.fault) from None
        proxy_state(sc, x, v)
        n_up = len(T_draw)
        # the event log: a row per update at most (a streamed run's starts over every update)
        rows = rside.EVENT_ROWS if self._logs is not None else 1 << 16
        self.st = st = ctl.new_state(self.p, x.copy(), min(n_up, rows) + 1)
        ybar, y, ylatest = st.vec[ctl.V_YBAR], st.vec[ctl.V_Y], np.zeros(n)
        t0 = self.clock()
        t_rel, k, last_wall, next_progress = 0.0, 0, None, t0
        while t_rel <= duration + 1e-12 and not (self.stop and k > 0) and k < len(T_draw):
            t = t0 + t_rel
            now = self._wait_until(t, last_wall)
            if now - t > T_draw[k]:
                self.misses += 1
            # a late update runs now and the next one is due T_k after it
            if now > t:
                t_rel, t = now - t0, now
            last_wall = now
            # a tenth of the update's interval to receive (a servo period's tenth is too short for ~T_k / period
            # datagrams), at most BURST datagrams
            self._drain(now, budget=RECV_BUDGET * T_draw[k])
            got, credit = self._take_due(t, ylatest)
            ctl.receive(st, credit)
            if got:
                ctl.accept(self.p, st, ylatest)
            if ctl.event_due(self.p, st, k, got):
                self._event(t, x.copy())
                st = self.st
                ybar, y = st.vec[ctl.V_YBAR], st.vec[ctl.V_Y]
            self._send(t, x, ctl.take_dEx(st))
            x_k, v_k, E_k = x.copy(), v.copy(), self.E
            tau = -(K * (x - ybar) + B * v)
            Ew0 = world_energy(d)
            if measured and busy is not None:
                T_draw[k] = min(max(busy, T_lo), T_hi)
            T = T_draw[k]
            W, Dh, D, f = world_step(mujoco, sc, ybar.copy(), K, B, T, x, v)
            Ew1 = world_energy(d)
            G = Ew1 - Ew0 - W
            ctl.book_exact(st, Dh, D)
            charged = G if (audit and G > 0.0 and self.enabled) else 0.0
            ctl.book_charge(st, charged)
            r = self.servo.row()
            r[0] = t
            r[1:1 + 6 * n] = np.concatenate([x_k, v_k, f, tau, y, ybar])
            r[1 + 6 * n] = E_k
            r[2 + 6 * n] = 0.5 * float(np.sum(sc.mass * v_k * v_k))
            self.ve_rows.append([k, t, T, *x_k, *v_k, *x, *v, *f, *ybar, E_k, Ew0, Ew1, W, G, Dh, charged])
            vs = self._ve_sums
            vs["steps"] += 1
            vs["G_net"] += G
            vs["charged"] += charged
            vs["T"] += T
            if G > 0.0:
                vs["G_pos"] += G
                vs["G_steps"] += 1
            if self._logs is not None:
                self._stream(now, r)
            self._say_no_session(t - t0)
            busy = self.clock() - now
            if progress is not None and now >= next_progress:
                progress(self, t - t0)
                next_progress = now + 0.5
            t_rel += T
            k += 1
        return self.metrics(self.clock() - t0)

    def _dissipation(self):
        return 0.0          # the world's damper dissipation is booked with each step (``book_exact``)

    def metrics(self, wall):
        m = super().metrics(wall)
        vs = self._ve_sums
        m.update(ve_steps=vs["steps"], ve_generated_energy=float(vs["G_pos"]), ve_generated_net=float(vs["G_net"]),
                 ve_generated_steps=vs["G_steps"], ve_audit_charged=float(vs["charged"]),
                 ve_T_mean=vs["T"] / vs["steps"] if vs["steps"] else None)
        return m

    def write(self, out, metrics, *, aborted=None):
        streamed = self._logs is not None      # ve.csv then streamed with the others, completed by Side.write
        super().write(out, metrics, aborted=aborted)
        if not streamed:
            tab = np.array(self.ve_rows, float) if self.ve_rows else np.zeros((0, len(self.ve_cols)))
            write_csv(Path(out) / "ve.csv", self.ve_cols, tab)


