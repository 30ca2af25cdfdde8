"""Mode wall: the haptic device against a virtual wall computed in its own servo loop.

The classical setting of the Z-width (Colgate & Brown 1994; Colgate & Schenkel 1997): one
device (side 1, the master, held by the operator) and a one-sided virtual wall rendered at the
servo rate, its force held over each tick (zero-order hold).  With ``wall.side`` s = +1 the wall
blocks x > x_w (s = -1: x < x_w), as ``{side}.wall.side``; the device is in contact while its
reading x^ lies beyond the wall, s (x^ - x_w) > 0, and then

    tau = -K_w (x^ - ybar) - B_w v^,     ybar = x_w for a plain wall (``pd``),

0 outside, saturated at ``master.force_limit``; v^ the velocity estimate ``master.velocity``
(``dynamics.sensor``: exact, backward difference, or the encoder's filtered one).  No network,
no side 2.

The wall is the device side's set-position, through the one side controller
(``pspm.core.side``) like any other: every tick an event with y = x_w in contact and y = x^ out
of contact (where the force is 0 and the spring is let go: the event moves ybar onto the
device, which costs nothing).  ``pd`` (PSPM off) sets ybar = y; ``pspm`` modulates it by
Algorithm 1 with K = wall.K, B = wall.B, harvesting exactly what the held wall dissipated
(``core.sampled.held_dissipation``, the readings and the force applied: ``DMIN_EXACT``, since
(5) of a B_w <= 0 bounds nothing) plus, with ``master.friction_trusted`` b_t > 0, the least
the device's own damping dissipated (``core.side.book_trusted``: b_t dx^2 / T a tick).
``tdpa`` with ``tdpa.kind = "rkh"`` is the plain wall with the passivity observer and
controller of Ryu, Kwon & Hannaford at the device port (``coupling.rkh``).

The loop is a compiled driver of its own, with its own records (``WallModel``, ``WallData``):
a wall run compiles one specialisation of its own and the teleoperation loop
(``sim.engine``) none of it.  May import: numpy, numba, pspm.core, pspm.dynamics,
pspm.coupling, pspm.sim.result.
"""
from collections import namedtuple

import numpy as np
from numba import njit

from pspm.core import side
from pspm.core.sampled import SAMPLINGS, force_change_bound
from pspm.coupling.registry import MethodResults, no_events
from pspm.coupling.rkh import rkh_force, rkh_observe
from pspm.dynamics.interaction import hand_tick, operator_force
from pspm.dynamics.plant import plant_tick
from pspm.dynamics.robots import kinetic_energy
from pspm.dynamics.sensor import VELOCITIES, read_encoder, velocity_alpha, velocity_estimate
from pspm.sim.result import Result

# the device's float scalars: its port work, the operator phase's start, RKH's observed energy
D_W, D_T0, D_EOBS = range(3)
N_D = 3
# the device's int scalars: the operator phase, grasping, saturated ticks, ticks the PC acted
I_PH, I_GRASP, I_SAT, I_PC = range(4)
N_I = 4
# the device's vectors (rows of an (N_V, n) array)
V_R, V_VR, V_RPREV, V_TAU, V_U, V_PUSH, V_START, V_XH, V_VH, V_Y, V_RP2 = range(11)
N_V = 11

#: The wall run's parameters.  n_ticks, nsub : int; Ts [s]; model : int and mp (1, >= 8) the
#: device (a point mass); fric (1, n) its viscous friction [N s/m]; flim [N]; enc (n,) [m];
#: valpha : float; velocity : int (``sensor.VELOCITIES``); Kh, Bh (n,) the operator; ph_* the
#: operator script (``sim.model.phase_arrays``); x_w [m], s_w (+1, -1): the wall; bt (n,)
#: [N s/m] the trusted damping, has_bt : bool; rkh : bool (``coupling.rkh``); side : the
#: controller's ``core.side.SideParams`` (K = wall.K, B = wall.B).
WallModel = namedtuple("WallModel", [
    "n_ticks", "nsub", "Ts", "model", "mp", "fric", "flim", "enc", "valpha", "velocity", "Kh", "Bh", "ph_t1",
    "ph_kind", "ph_target", "ph_amp", "ph_freq", "ph_force", "x_w", "s_w", "bt", "has_bt", "rkh", "side"])
#: The wall run's state and logs (mutated in place by ``wall_ticks``): x, v, tau_app (1, n);
#: vec (N_V, n), dsc (N_D,), si (N_I,); side the controller's ``SideState``; scratch; per tick
#: the logs sx .. svr (N, n), sE, ske, sW, sEo (RKH's observed energy E_obs(n): the samples
#: done and this sample's f v T), sEp (the samples done only: what the held force exchanged, from
#: the readings), sal (the PC's damping), sbt (the trusted damping booked) (N,).
WallData = namedtuple("WallData", [
    "x", "v", "tau_app", "vec", "dsc", "si", "side", "xh_sub", "vh_sub", "memo", "scratch_n", "Msc",
    "sx", "sv", "sf", "stau", "sy", "syb", "sxr", "svr", "sE", "ske", "sW", "sEo", "sEp", "sal", "sbt"])


@njit(cache=True, error_model="numpy")
def wall_ticks(P, D, log):
    """Run the wall's servo ticks 0 .. n_ticks - 1 (each: sense, the side controller's booking
    and event, the wall's force gated by contact, RKH's controller, saturation, log, the plant
    over the tick), updating ``D`` (``WallData``) in place; ``P`` a ``WallModel``."""
    Ts = P.Ts
    n = D.x.shape[1]
    dt = Ts / P.nsub
    vec, dsc, si = D.vec, D.dsc, D.si
    p, st = P.side, D.side
    r, vr, r_prev = vec[V_R], vec[V_VR], vec[V_RPREV]
    tau, u, push, y = vec[V_TAU], vec[V_U], vec[V_PUSH], vec[V_Y]
    start, xh, vh, r_prev_rkh = vec[V_START], vec[V_XH], vec[V_VH], vec[V_RP2]
    ybar = st.vec[side.V_YBAR]
    F0, Cd, vm, xb, vb = D.scratch_n[0], D.scratch_n[1], D.scratch_n[2], D.scratch_n[3], D.scratch_n[4]
    x, v, tau_app = D.x, D.v, D.tau_app
    s_w, x_w = P.s_w, P.x_w
    for it in range(P.n_ticks):
        t = it * Ts
        # -- sense: the reading and the velocity estimate
        read_encoder(x[0], v[0], P.enc, P.valpha, Ts, it == 0, r, vr)
        velocity_estimate(P.velocity, v[0], r, r_prev, Ts, it == 0, vr)
        # -- the side controller: book the tick just ended, an event at y every tick
        bt = 0.0
        if it == 0:
            side.begin(st, r, t)
        else:
            side.book_tick(p, st, r_prev, r, tau_app[0], tau, Ts)
            if P.has_bt:
                bt = side.book_trusted(st, P.bt, r_prev, r, Ts, P.enc)
        contact = s_w * (r[0] - x_w) > 0.0
        for i in range(n):
            y[i] = x_w if contact else r[i]   # out of contact the spring is let go: ybar onto the device
        side.accept(p, st, y)
        if side.event_due(p, st, it, True):
            side.run_event(p, st, t, r, log)
        for i in range(n):
            r_prev_rkh[i] = r_prev[i]
            r_prev[i] = r[i]
        # -- the wall's force, held over the tick: (2) at the modulated ybar in contact, 0 outside
        side.control(p, st, r, vr, tau)
        if not contact:
            for i in range(n):
                tau[i] = 0.0
        al = 0.0
        if P.rkh:
            if it > 0:
                rkh_observe(dsc, D_EOBS, tau_app[0], r_prev_rkh, r)
            al = rkh_force(dsc, D_EOBS, tau, vr, Ts)
            if al > 0.0:
                si[I_PC] += 1
        clipped = False
        for i in range(n):
            ti = tau[i]
            if ti > P.flim:
                ti = P.flim; clipped = True
            elif ti < -P.flim:
                ti = -P.flim; clipped = True
            u[i] = ti
        if it > 0 and p.has_enc:
            side.book_budget(st, force_change_bound(u, tau_app[0], P.enc))
        eo = 0.0
        if P.rkh:                             # RKH's E_obs(n): the samples done and this one's f v T
            eo = dsc[D_EOBS]
            for i in range(n):
                eo -= u[i] * vr[i] * Ts
        for i in range(n):
            tau_app[0, i] = u[i]
        if clipped:
            si[I_SAT] += 1
        # -- the operator: the hand at the tick and through it
        ph, t0, grasp = hand_tick(t, si[I_PH], dsc[D_T0], P.ph_t1, P.ph_kind, P.ph_target, P.ph_amp, P.ph_freq,
                                  P.ph_force, start, x[0], dt, xh, vh, D.xh_sub, D.vh_sub, D.memo, push)
        si[I_PH] = ph; dsc[D_T0] = t0
        si[I_GRASP] = 1 if grasp else 0
        if log:
            for i in range(n):
                fi = push[i]
                if grasp:
                    fi += operator_force(P.Kh[i], P.Bh[i], xh[i], vh[i], x[0, i], v[0, i])
                D.sf[it, i] = fi
                D.sx[it, i] = x[0, i]; D.sv[it, i] = v[0, i]; D.stau[it, i] = tau[i]
                D.sy[it, i] = y[i]; D.syb[it, i] = ybar[i]; D.sxr[it, i] = r[i]; D.svr[it, i] = vr[i]
            D.sE[it] = st.sc[side.S_E]; D.sW[it] = dsc[D_W]
            D.ske[it] = kinetic_energy(P.model, P.mp[0], x[0], v[0], D.Msc)
            D.sEo[it] = eo; D.sEp[it] = dsc[D_EOBS]; D.sal[it] = al; D.sbt[it] = bt
        # -- the plant over the tick, the force held (zero-order hold); its friction's dissipation
        # b int v^2 dt is the event log's D (what b_t may at most claim)
        w, diss = plant_tick(0, P.model, P.mp, P.fric, P.fric, x, v, tau_app, grasp, P.Kh, P.Bh, D.xh_sub,
                             D.vh_sub, push, False, 0, 1.0, 0.0, 0.0, 0.0, P.nsub, dt, F0, Cd, vm, xb, vb, D.Msc)
        dsc[D_W] += w
        side.book_dissipation(st, diss)


def _axes(v, n):
    return np.broadcast_to(np.asarray(v, float), (n,)).copy()


def method_of(cfg, method=None):
    """The wall's method: ``pd``, ``pspm`` (by ``pspm.enabled`` when None) or ``tdpa`` (RKH)."""
    if method is None:
        return "pspm" if cfg["pspm"]["enabled"] else "pd"
    return method


def build(cfg, method=None):
    """(``WallModel``, ``WallData``) of a resolved wall-mode config, logs for every tick."""
    from pspm.core.pspm import DMIN_RANGE  # noqa: F401 (the modes' home)
    from pspm.dynamics.robots import MODELS
    from pspm.sim.model import phase_arrays

    name = method_of(cfg, method)
    n = cfg["dof"]
    m, w, op = cfg["master"], cfg["wall"], cfg["operator"]
    Ts = 1.0 / cfg["servo_rate"]
    n_ticks = int(round(cfg["duration"] / Ts)) + 1
    enc = _axes(m["encoder"], n)
    pspm_on = name == "pspm"
    sp = side.SideParams(
        K=_axes(w["K"], n), B=_axes(w["B"], n), enc=enc, has_enc=bool(np.any(enc > 0.0)), E0=float(m["E0"]),
        Ebar=float(m["Ebar"]), enabled=pspm_on, echo=bool(cfg["pspm"]["echo"]), iir=False, alpha=0.0,
        period_ticks=1, dmin_mode=side.DMIN_EXACT, sampling=int(SAMPLINGS[cfg["pspm"]["sampling"]]), every=True)
    bt = _axes(m["friction_trusted"], n) if pspm_on else np.zeros(n)
    mp = np.zeros((1, max(8, n)))
    mp[0, :n] = _axes(m["mass"], n)
    P = WallModel(
        n_ticks=n_ticks, nsub=int(cfg["physics_substeps"]), Ts=Ts, model=MODELS["point"], mp=mp,
        fric=_axes(m["friction"], n)[None, :], flim=float(m["force_limit"]), enc=enc,
        valpha=float(velocity_alpha(m["velocity_cutoff"], Ts)), velocity=VELOCITIES[m["velocity"]],
        Kh=_axes(op["K"], n), Bh=_axes(op["B"], n), **dict(zip(
            ("ph_t1", "ph_kind", "ph_target", "ph_amp", "ph_freq", "ph_force"), phase_arrays(op, n), strict=True)),
        x_w=float(w["x"]), s_w=float(w["side"]), bt=bt, has_bt=bool(np.any(bt > 0.0)), rkh=name == "tdpa", side=sp)
    x0 = _axes(m["x0"], n)
    N = n_ticks
    z = lambda *s: np.zeros(s)
    vec = np.zeros((N_V, n))
    vec[V_START] = x0
    vec[V_R] = x0
    vec[V_RPREV] = x0
    D = WallData(
        x=x0[None, :].copy(), v=z(1, n), tau_app=z(1, n), vec=vec, dsc=z(N_D), si=np.zeros(N_I, np.int64),
        side=side.new_state(sp, x0, N), xh_sub=z(P.nsub, n), vh_sub=z(P.nsub, n), memo=np.full(6, np.nan),
        scratch_n=z(5, n), Msc=z(n, n), sx=z(N, n), sv=z(N, n), sf=z(N, n), stau=z(N, n), sy=z(N, n),
        syb=z(N, n), sxr=z(N, n), svr=z(N, n), sE=z(N), ske=z(N), sW=z(N), sEo=z(N), sEp=z(N), sal=z(N), sbt=z(N))
    return P, D


def _two(a):
    """Side 1's log ``a`` (N, ...) with a side 2 of zeros: shape (2, N, ...)."""
    return np.stack([a, np.zeros_like(a)])


def simulate(cfg, method=None):
    """Simulate a resolved wall-mode config with ``pd``, ``pspm`` or ``tdpa`` (``tdpa.kind =
    "rkh"``) and return its ``Result`` (side 2 all zeros; no network, no packets)."""
    name = method_of(cfg, method)
    P, D = build(cfg, name)
    wall_ticks(P, D, True)
    N, n = P.n_ticks, cfg["dof"]
    t = np.arange(N) * P.Ts
    servo = dict(x=_two(D.sx), v=_two(D.sv), f=_two(D.sf), tau=_two(D.stau), y=_two(D.sy), ybar=_two(D.syb),
                 E=_two(D.sE), ke=_two(D.ske), W=_two(D.sW), xr=_two(D.sxr), vr=_two(D.svr),
                 S=_two(D.sE + 0.5 * P.side.K[0] * (D.sxr - D.syb)[:, 0] ** 2), Nin=np.zeros((2, N)),
                 Nout=np.zeros((2, N)))
    network = {d: dict(sent=0, arrived=0, accepted=0, stale=0, duplicates=0, lost=0, accepted_fraction=0.0,
                       mean_accepted_interval=None) for d in ("1->2", "2->1")}
    sc = D.side.sc
    acct = np.zeros((2, 4))
    sums = np.zeros((2, 3))
    mlog = None
    if name == "tdpa":
        events = [no_events(n), no_events(n)]
        eo = D.sEo
        deficit = float(max(0.0, -eo.min()))
        mlog = {"table": {"t": t, "E_obs": eo.copy(), "E_port": D.sEp.copy(), "alpha": D.sal.copy()},
                "totals": {"E_obs_min": [float(eo.min()), 0.0], "E_obs_final": [float(eo[-1]), 0.0],
                           "E_port_min": [float(D.sEp.min()), 0.0],
                           # what the PC's damper took, sum alpha v^2 T (``analysis.compare``'s mechanism energy)
                           "withheld": [float(np.sum(D.sal * D.svr[:, 0] ** 2) * P.Ts), 0.0],
                           "pc_ticks": [int(D.si[I_PC]), 0], "debt_max": [deficit, 0.0],
                           "debt_final": [float(max(0.0, -eo[-1])), 0.0]}}
    else:
        events = [side.event_log(D.side), no_events(n)]
        acct[0] = sc[[side.S_HELD_SUM, side.S_PAID_SUM, side.S_DEBT_MAX, side.S_DEBT]]
        sums[0] = sc[[side.S_DR_SUM, side.S_DS_SUM, side.S_D_SUM]]
    mr = MethodResults(events, np.zeros((2, 1)), sums, acct, mlog)
    return Result(config=cfg, t=t, servo=servo, events=mr.events, network=network,
                  saturated_ticks=[int(D.si[I_SAT]), 0], sent_dE=mr.sent_dE, dissipation_sums=mr.dissipation_sums,
                  ve=None, packets=None, accounting=mr.accounting, method=method, method_log=mr.method_log)
