"""A MuJoCo scene as the slow, varying-rate virtual environment of Sec. IV (``ve.engine = "mujoco"``).

The driver owns the loop: between two VE updates t_k it runs the haptic device's servo ticks in
one compiled call (``pspm.sim.device.device_ticks``); at each t_k it steps the VE in Python:

1. it takes the device's packets that arrived (``device.receive``, the receiver rule) and runs
   its PSPM event on the proxy body's position x_p(t_k) (``device.log_event``: the core's
   ``event``; the harvest is the coupling's held dissipation since the previous event, the
   charge an audit debt, ``pspm.core.sampled.harvest``);
2. it sends its packet (x_p(t_k), dE_x);
3. it advances the MuJoCo world by T_k in N_k = ceil(T_k / h_max) equal substeps h = T_k / N_k,
   the coupling (2) of the VE, F = K2 (ybar_k - x_p) - B2 v_p, acting on the proxy's joints
   with ybar_k held over the whole step: the spring K2 (ybar_k - x_j) as a generalized force held
   over each substep (``qfrc_applied``), the damper B2 as the joints' damping, which MuJoCo's
   Euler and implicit integrators treat implicitly (-B2 v_{j+1}), so the coupling never
   destabilizes a light proxy.  Over each substep the exact held dissipation of the coupling is
   booked from the positions (``pspm.core.sampled.held_dissipation``):
   h_j = -F_j . dx_j - [1/2|x_{j+1} - ybar|^2_K2 - 1/2|x_j - ybar|^2_K2]
       = v_{j+1}^2 h (B2 - K2 h / 2)  per axis, >= 0 whenever B2 >= K2 h / 2.

Energy audit.  MuJoCo's integrators and soft contacts are not energy-exact.  With
``mjENBL_ENERGY`` MuJoCo computes the world's energy E_w (kinetic + gravity and spring potential
of every body and joint).  Over step k the coupling's work on the world is W_k = sum_j F_j . dx_j
(exact for the forces applied), and the world's generated energy is

    G_k = E_w(t_{k+1}) - E_w(t_k) - W_k.

A passive, energy-exact world has G_k = -(what it dissipated) <= 0.  G_k > 0 is energy the world
made (or released from where E_w does not look).  E_w leaves out: dissipation by contact
damping, friction (sliding, torsional, rolling) and joint damping and frictionloss (they make
G_k < 0); the energy stored in soft constraints (a contact's penetration, an equality's
violation), which looks like dissipation while stored and like generation when released; and
actuators' internal state.  ``ve.audit = "report"`` only measures (``ve.csv`` column ``G``,
summary ``ve_generated_energy`` = sum of G_k > 0); ``"charge"`` adds each positive G_k to the
VE's debt, paid by its next event out of the reservoir and the coupling spring (the core's
``pay_charge``), the rest kept as a debt.  Then the VE with storage
V2 = E_w + 1/2|x_p - ybar|^2_K2 + E2 satisfies, over any run, V2(t_N) - V2(t_0) <= energy received
- energy sent + unpaid debt: it is passive up to its unpaid debt *as MuJoCo measures the world's
energy*.  It does not make the world physically exact: energy G_k hides when the same step also
dissipates (G_k nets both), and soft-constraint energy is not seen at all.

Methods.  ``pspm`` and ``pd`` (``pspm.enabled``) run the side controller on both sides;
``tdpa`` (``tdpa.kind = "rkh"``) runs both plain, as pd, and the device's chunks add Ryu, Kwon &
Hannaford's passivity observer and controller at the device port after (2) (``sim.device``,
the one copy of the rule ``coupling.rkh``), with ``coupling.rkh_haptic``'s log and totals
(``port_results``: ``tdpa.csv``); the VE is behind the port, its world's energy audit only
reported (no charge: nothing pays it).  A named method (``pspm compare``) adds the servo
columns S, Nin, Nout.

Outputs: ``Result.ve`` as today's ``ve.csv`` (x, v of the proxy body at t_k and t_k + T_k, f the
mean force of the rest of the world on the proxy's joints over the step, ybar, E) plus ``E_w``,
``E_w_next``, ``W`` (the coupling's work on the world), ``G``, ``Dh`` (held dissipation) and
``audit_charge``.  May import: numpy, pspm.core, pspm.coupling, pspm.dynamics, pspm.network,
pspm.scenarios, pspm.sim; ``mujoco`` lazily (the ``mujoco`` extra).
"""
import math
from dataclasses import dataclass

import numpy as np

from pspm.core import side
from pspm.core.sampled import held_dissipation
from pspm.coupling.rkh_haptic import port_results
from pspm.dynamics.sensor import velocity_alpha
from pspm.extras import MissingExtra
from pspm.scenarios.config import ConfigError
from pspm.sim import device as dev
from pspm.sim import jitcache

AXIS = {"x": 0, "y": 1, "z": 2}


class MujocoNotInstalled(MissingExtra):
    """The ``mujoco`` package (the ``mujoco`` extra) is not installed."""

    extra = "mujoco"


def import_mujoco():
    """The ``mujoco`` module, or ``MujocoNotInstalled`` naming the extra."""
    try:
        import mujoco
    except ImportError as exc:
        raise MujocoNotInstalled(f"ve.engine = 'mujoco' needs the mujoco package: pip install 'pspm[mujoco]' "
                                 f"({exc})") from None
    return mujoco


@dataclass(frozen=True)
class Scene:
    """A loaded MJCF scene and the proxy body's mapping to the device's axes.

    Attributes
    ----------
    model, data : mujoco.MjModel, mujoco.MjData
        The world (``data`` at its initial state; ``model`` with the coupling's damping added).
    body : int
        The proxy body's id.
    qadr, dadr : ndarray of int, shape (n,)
        Per device axis, the qpos and dof address of the proxy's joint along it.
    sign : ndarray, shape (n,)
        +1 or -1: the device axis along (or against) the world axis.
    offset : ndarray, shape (n,)
        x_p = sign * qpos[qadr] + offset [m]: the proxy's position in world coordinates.
    mass : ndarray, shape (n,)
        The proxy's mass along each axis (its subtree mass) [kg].
    h_max : float
        Largest substep [s].
    inertia : ndarray, shape (n,)
        The proxy's mass and its joint's armature along each axis [kg] (for the world's force on it).
    qadr_l, dadr_l, sign_l, offset_l : tuple
        ``qadr``, ``dadr``, ``sign``, ``offset`` as Python numbers (the substep loop's scalars).
    """

    model: object
    data: object
    body: int
    qadr: np.ndarray
    dadr: np.ndarray
    sign: np.ndarray
    offset: np.ndarray
    mass: np.ndarray
    h_max: float
    inertia: np.ndarray
    qadr_l: tuple
    dadr_l: tuple
    sign_l: tuple
    offset_l: tuple


def load_scene(cfg):
    """Load ``ve.model`` and map ``ve.body`` / ``ve.axes``; ``ConfigError`` (one line) if they do not fit."""
    mujoco = import_mujoco()
    ve = cfg["ve"]
    path = ve["model"]
    try:
        model = mujoco.MjModel.from_xml_path(path)
    except ValueError as exc:
        msg = " ".join(str(exc).split())
        raise ConfigError(f"ve.model: cannot load {path!r}: {msg}") from None
    if model.opt.integrator == mujoco.mjtIntegrator.mjINT_RK4:
        raise ConfigError(f"ve.model: {path!r} uses integrator RK4, which MuJoCo cannot split into mj_step1/"
                          "mj_step2; use Euler, implicit or implicitfast")
    off = model.opt.disableflags
    for flag, why in (("mjDSBL_DAMPER", "the coupling's damper B2 is the proxy's joint damping"),
                      ("mjDSBL_EULERDAMP", "the coupling's damper must be implicit (-B2 v_{j+1})")):
        if off & int(getattr(mujoco.mjtDisableBit, flag)):
            raise ConfigError(f"ve.model: {path!r} disables {flag[7:].lower()} ({why}); enable it")
    body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, ve["body"])
    if body < 0:
        names = [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, b) for b in range(1, model.nbody)]
        raise ConfigError(f"ve.body: no body {ve['body']!r} in {path!r} (bodies: {', '.join(map(str, names))})")
    b = model.body_parentid[body]
    while b > 0:
        if model.body_jntnum[b] > 0:
            raise ConfigError(f"ve.body: {ve['body']!r} must hang from the world through jointless bodies "
                              "(its position is then its joints')")
        b = model.body_parentid[b]
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    j0, nj = model.body_jntadr[body], model.body_jntnum[body]
    types = [int(model.jnt_type[j]) for j in range(j0, j0 + nj)]
    FREE, SLIDE = int(mujoco.mjtJoint.mjJNT_FREE), int(mujoco.mjtJoint.mjJNT_SLIDE)
    n = cfg["dof"]
    qadr, dadr, sign = np.zeros(n, np.int64), np.zeros(n, np.int64), np.ones(n)
    if types == [FREE]:
        for i, a in enumerate(ve["axes"]):
            qadr[i] = model.jnt_qposadr[j0] + AXIS[a.lstrip("-")]
            dadr[i] = model.jnt_dofadr[j0] + AXIS[a.lstrip("-")]
            sign[i] = -1.0 if a.startswith("-") else 1.0
    elif nj > 0 and all(t == SLIDE for t in types):
        for i, a in enumerate(ve["axes"]):
            e = np.zeros(3)
            e[AXIS[a.lstrip("-")]] = 1.0
            hit = [j for j in range(j0, j0 + nj) if abs(abs(float(data.xaxis[j] @ e)) - 1.0) < 1e-9]
            if not hit:
                raise ConfigError(f"ve.axes: body {ve['body']!r} has no slide joint along the world axis "
                                  f"{a.lstrip('-')!r} (axis {i})")
            j = hit[0]
            qadr[i], dadr[i] = model.jnt_qposadr[j], model.jnt_dofadr[j]
            sign[i] = (-1.0 if a.startswith("-") else 1.0) * float(np.sign(data.xaxis[j] @ e))
    else:
        raise ConfigError(f"ve.body: {ve['body']!r} must have one free joint or only slide joints, "
                          f"has joint types {types}")
    if len(set(dadr.tolist())) != n:
        raise ConfigError(f"ve.axes: {ve['axes']!r} map two device axes to one joint of {ve['body']!r}")
    # world position of the body origin along each axis, less what its joint coordinate says
    pos = np.array([data.xpos[body][AXIS[a.lstrip("-")]] for a in ve["axes"]]) * sign
    offset = pos - sign * data.qpos[qadr]
    x0 = np.broadcast_to(np.asarray(cfg["slave"]["x0"], float), (n,))
    if np.max(np.abs(pos - x0)) > 1e-9:
        raise ConfigError(f"slave.x0: must be the proxy body's start in {path!r} along ve.axes "
                          f"({', '.join(f'{q:g}' for q in pos)} m), got {', '.join(f'{q:g}' for q in x0)}")
    B2 = np.broadcast_to(np.asarray(cfg["slave"]["B"], float), (n,))
    for i in range(n):        # the coupling's damper, integrated implicitly by MuJoCo
        model.dof_damping[dadr[i]] += B2[i]
    model.opt.enableflags |= mujoco.mjtEnableBit.mjENBL_ENERGY
    h_max = ve["timestep"] if ve["timestep"] > 0 else float(model.opt.timestep)
    mass = np.full(n, float(model.body_subtreemass[body]))
    mujoco.mj_resetData(model, data)
    inertia = mass + model.dof_armature[dadr]
    return Scene(model=model, data=data, body=int(body), qadr=qadr, dadr=dadr, sign=sign, offset=offset,
                 mass=mass, h_max=float(h_max), inertia=inertia, qadr_l=tuple(int(q) for q in qadr),
                 dadr_l=tuple(int(q) for q in dadr), sign_l=tuple(float(q) for q in sign),
                 offset_l=tuple(float(q) for q in offset))


def world_energy(data):
    """E_w [J]: MuJoCo's potential + kinetic energy of the world (valid after ``mj_step1``)."""
    e = data.energy.tolist()
    return e[0] + e[1]


def proxy_state(scene, out_x, out_v):
    """Fill the proxy's position x_p [m] and velocity v_p [m/s] along the device axes."""
    d = scene.data
    out_x[:] = scene.sign * d.qpos[scene.qadr] + scene.offset
    out_v[:] = scene.sign * d.qvel[scene.dadr]


def world_step(mujoco, scene, ybar, K2, B2, T, x, v):
    """Advance the world by T [s] with the coupling to ``ybar`` (see the module docstring).

    ``x``, ``v`` (n,) hold the proxy's state at t_k on entry and at t_k + T on exit.  The world
    must be after ``mj_step1`` on entry; it is again on exit.

    Returns
    -------
    W, Dh, D, f_mean : float, float, float, ndarray (n,)
        The coupling's work on the world [J], its held dissipation [J], the damper's dissipation
        sum B2 v_{j+1}^2 h [J], and the mean force of the rest of the world on the proxy over the
        step [N], from its momentum: M_p (v(t_k + T) - v(t_k)) / T less the coupling's mean force
        (M_p the proxy's mass and armature along the joint: exact for a slide-jointed body, for a
        free body whose centre of mass is its origin).
    """
    m, d = scene.model, scene.data
    N = max(1, int(np.ceil(T / scene.h_max - 1e-9)))
    h = T / N
    m.opt.timestep = h
    qpos, qvel, qfrc = d.qpos, d.qvel, d.qfrc_applied
    qa, da, sg, of = scene.qadr_l, scene.dadr_l, scene.sign_l, scene.offset_l
    n = len(x)
    yb, Kl, Bl = ybar.tolist(), K2.tolist(), B2.tolist()
    v0 = v.copy()
    W = Dh = D = 0.0
    imp = [0.0] * n                            # the coupling's impulse
    Fv = np.zeros(n)
    x1 = np.empty(n)
    for _ in range(N):
        for i in range(n):
            Fs = Kl[i] * (yb[i] - x[i])        # the coupling's spring, held over the substep
            qfrc[da[i]] = sg[i] * Fs
            Fv[i] = Fs
        mujoco.mj_step2(m, d)
        mujoco.mj_step1(m, d)
        for i in range(n):
            x1[i] = sg[i] * qpos[qa[i]] + of[i]
            vi = sg[i] * qvel[da[i]]
            v[i] = vi
            F = Fv[i] - Bl[i] * vi             # what the body got: the implicit damper, -B2 v_{j+1}
            Fv[i] = F
            W += F * (x1[i] - x[i])
            D += Bl[i] * vi * vi * h
            imp[i] += F * h
        Dh += held_dissipation(Fv, x, x1, ybar, K2)
        x[:] = x1
    for i in range(n):
        qfrc[da[i]] = 0.0
    return W, Dh, D, (scene.inertia * (v - v0) - np.array(imp)) / T


def simulate(cfg, method=None):
    """Simulate a haptic config with a MuJoCo VE; returns a ``pspm.sim.run.Result``.

    Parameters
    ----------
    cfg : dict
        A resolved haptic-mode config with ``ve.engine = "mujoco"``.
    method : str, optional
        ``pspm``, ``pd`` or ``tdpa`` (``tdpa.kind = "rkh"``: RKH's PO/PC at the device port,
        both sides plain); None: a plain run (PSPM, or pd by ``pspm.enabled``), its ``Result``
        without a method.
    """
    from pspm.sim.model import axes, model_params, phase_arrays, schedules, ve_intervals
    from pspm.sim.result import Result, packet_table

    mujoco = import_mujoco()
    if cfg["ve"]["T_kind"] == "measured":
        raise ConfigError("ve.T_kind: 'measured' runs in real time only (pspm side slave, pspm teleop); the "
                          "simulator draws T_k ('uniform' or 'trace') so that a run is reproducible from its seed")
    scene = load_scene(cfg)
    cfg = {**cfg, "slave": {**cfg["slave"], "mass": scene.mass.tolist() if cfg["dof"] > 1 else
                            float(scene.mass[0])}}
    n = cfg["dof"]
    Ts = 1.0 / cfg["servo_rate"]
    n_ticks = int(round(cfg["duration"] / Ts)) + 1
    ve_t, ve_T = ve_intervals(cfg)
    nK = len(ve_t)
    sch = schedules(cfg, n_ticks, Ts, ve_t)
    from pspm.coupling.pspm import side_params

    dv = cfg["master"]
    model, mp = model_params(dv, n)
    w = dv["wall"]
    nsub = cfg["physics_substeps"]
    rkh = method == "tdpa"            # both sides plain (PSPM off), RKH's PO/PC at the device port
    plain = False if rkh else None
    p1, p2 = side_params(cfg, 0, enabled=plain), side_params(cfg, 1, enabled=plain)
    P = dev.DeviceModel(
        model=model, mp=mp[None, :], fric=axes(dv["friction"], n)[None, :], flim=float(dv["force_limit"]),
        B=p1.B[None, :], enc=p1.enc, side=p1, rkh=rkh,
        valpha=float(velocity_alpha(dv["velocity_cutoff"], Ts)), Kh=axes(cfg["operator"]["K"], n),
        Bh=axes(cfg["operator"]["B"], n), **dict(zip(("ph_t1", "ph_kind", "ph_target", "ph_amp", "ph_freq",
                                                      "ph_force"), phase_arrays(cfg["operator"], n), strict=True)),
        w_on=bool(w["enabled"]), w_axis=int(w["axis"]), w_side=float(w["side"]), w_x=float(w["position"]),
        w_K=float(w["stiffness"]), w_B=float(w["damping"]), nsub=nsub, Ts=Ts,
        period_ticks=int(round(cfg["network"]["period"] / Ts)), n_sent=int(sch[0].n_sent))
    x0d = axes(dv["x0"], n)
    D = dev.new_data(p1, n, n_ticks, sch[0].n_sent, sch[1].n_sent, sch[1].tick, sch[1].seq, x0d, nsub, True,
                     n_ticks, rkh)
    # the VE side: its controller (an event at every update, its dissipation exact), its receiver
    K2, B2 = p2.K, p2.B
    x, v = np.zeros(n), np.zeros(n)
    proxy_state(scene, x, v)
    st2 = side.new_state(p2, x.copy(), max(1, nK))
    vcnt = np.zeros(dev.N_C, np.int64)
    vcnt[dev.C_NEWEST] = -1
    at = np.asarray(sch[0].tick, np.int64)
    aq = np.asarray(sch[0].seq, np.int64)
    seen2 = np.zeros(sch[0].n_sent + 1, np.bool_)
    charge_audit = cfg["ve"]["audit"] == "charge"
    log = {c: np.zeros((nK, n)) for c in ("x", "v", "x_next", "v_next", "f", "ybar", "tau", "y")}
    logs = {c: np.zeros(nK) for c in ("E", "E_w", "E_w_next", "W", "G", "Dh", "audit_charge")}
    ybar2, y2 = st2.vec[side.V_YBAR], st2.vec[side.V_Y]
    d = scene.data
    mujoco.mj_step1(scene.model, d)
    done = 0
    if not jitcache.told() and jitcache.must_compile(dev.device_ticks, (done, 1, P, D, len(sch[1].tick), True)):
        jitcache.announce(jitcache.SECONDS["device"])
    for k in range(nK):
        tk = ve_t[k]
        it_k = min(math.ceil((tk - 1e-12) / Ts), n_ticks - 1)
        if it_k + 1 > done:       # the device's ticks up to this update (its packets of tick it_k included)
            dev.device_ticks(done, it_k + 1, P, D, len(sch[1].tick), True)
            done = it_k + 1
        lim = math.floor(tk / Ts + 1e-9)
        got = dev.receive(lim, it_k, at, aq, len(at), seen2, D.sent_dE, vcnt, st2)
        if got:
            side.accept(p2, st2, D.sent_x[vcnt[dev.C_NEWEST]])
        if side.event_due(p2, st2, k, got):
            side.run_event(p2, st2, tk, x.copy(), True)
        if k < sch[1].n_sent:
            D.peer_x[k] = x
            D.peer_dE[k] = side.take_dEx(st2)
        log["x"][k] = x; log["v"][k] = v; log["ybar"][k] = ybar2; log["y"][k] = y2
        logs["E"][k] = st2.sc[side.S_E]
        Ew0 = world_energy(d)
        Wk, Dhk, Dk, fk = world_step(mujoco, scene, ybar2.copy(), K2, B2, ve_T[k], x, v)
        Ew1 = world_energy(d)
        G = Ew1 - Ew0 - Wk
        side.book_exact(st2, Dhk, Dk)
        if charge_audit and G > 0.0 and p2.enabled:
            side.book_charge(st2, G)      # paid by the next event, like the held control's debt
            logs["audit_charge"][k] = G
        log["x_next"][k] = x; log["v_next"][k] = v; log["f"][k] = fk
        log["tau"][k] = -(K2 * (log["x"][k] - ybar2) + B2 * log["v"][k])    # the coupling at t_k
        logs["E_w"][k] = Ew0; logs["E_w_next"][k] = Ew1; logs["W"][k] = Wk; logs["G"][k] = G; logs["Dh"][k] = Dhk
    if done < n_ticks:
        dev.device_ticks(done, n_ticks, P, D, len(sch[1].tick), True)
    return _result(cfg, scene, Ts, n_ticks, ve_t, ve_T, sch, D, log, logs, st2, vcnt, Result, packet_table, method,
                   P, p2)


def _cumulative(ev_t, e, t):
    """Sum of the event energies ``e`` (m,) [J] at times ``ev_t`` (m,) [s] up to each servo time
    ``t`` (N,) [s], an event at a row's own time included (a row logs its tick after the event)."""
    c = np.concatenate([[0.0], np.cumsum(e)])
    return c[np.searchsorted(ev_t, t + 1e-12, side="right")]


def _method_servo(servo, events, K, t):
    """A named method's servo columns (``sim.output.METHOD_SERVO``): per side the controller's
    storage S = E + 1/2 |x^ - ybar|_K^2 [J] (the VE: the proxy at its latest update) and the
    energy credited from, handed to the network Nin, Nout [J], cumulative, from the event rows."""
    S = [servo["E"][s] + 0.5 * (K[s] * (servo["xr"][s] - servo["ybar"][s]) ** 2).sum(axis=1) for s in range(2)]
    Nin = [_cumulative(events[s]["t"], events[s]["dEy"], t) for s in range(2)]
    Nout = [_cumulative(events[s]["t"], events[s]["dEx"], t) for s in range(2)]
    return dict(S=np.stack(S), Nin=np.stack(Nin), Nout=np.stack(Nout))


def _result(cfg, scene, Ts, n_ticks, ve_t, ve_T, sch, D, log, logs, st2, vcnt, Result, packet_table, method, P,
            p2):
    t = np.arange(n_ticks) * Ts
    # side 2 on the servo ticks: the latest VE update at or before each tick (as the engine logs it)
    kr = np.maximum(np.searchsorted(ve_t, t + 1e-12, side="right") - 1, 0)
    M2 = scene.mass
    s2 = dict(x=log["x"][kr], v=log["v"][kr], f=log["f"][kr], tau=log["tau"][kr], y=log["y"][kr],
              ybar=log["ybar"][kr], E=logs["E"][kr], ke=0.5 * (M2 * log["v"][kr] ** 2).sum(axis=1),
              W=np.zeros(n_ticks), xr=log["x"][kr], vr=log["v"][kr])
    s1 = dict(x=D.sx, v=D.sv, f=D.sf, tau=D.stau, y=D.sy, ybar=D.syb, E=D.sE, ke=D.ske, W=D.sW, xr=D.sxr,
              vr=D.svr)
    servo = {c: np.stack([s1[c], s2[c]]) for c in s1}
    events = [side.event_log(D.side), side.event_log(st2)]
    network = {}
    for d, (name, c) in enumerate((("1->2", vcnt), ("2->1", D.cnt))):
        acc = int(c[dev.C_ACCEPTED])
        network[name] = dict(
            sent=int(sch[d].n_sent), arrived=int(c[dev.C_ARRIVED]), accepted=acc, stale=int(c[dev.C_STALE]),
            duplicates=int(c[dev.C_DUP]), lost=int(sch[d].n_lost), accepted_fraction=acc / max(1, sch[d].n_sent),
            mean_accepted_interval=(float((c[dev.C_LAST] - c[dev.C_FIRST]) * Ts / (acc - 1)) if acc > 1 else None))
    m = max(sch[0].n_sent, sch[1].n_sent)
    sent_dE = np.zeros((2, m + 1))
    sent_dE[0, :sch[0].n_sent] = D.sent_dE[:sch[0].n_sent]
    sent_dE[1, :sch[1].n_sent] = D.peer_dE[:sch[1].n_sent]
    scs = np.stack([D.side.sc, st2.sc])
    evsum = scs[:, [side.S_DR_SUM, side.S_DS_SUM, side.S_D_SUM]]
    acct = scs[:, [side.S_HELD_SUM, side.S_PAID_SUM, side.S_DEBT_MAX, side.S_DEBT]]
    ve = dict(k=np.arange(len(ve_t)), t=ve_t, T=ve_T, **{c: log[c] for c in ("x", "v", "x_next", "v_next", "f",
                                                                             "ybar")}, **logs)
    if method is not None:
        servo.update(_method_servo(servo, events, (P.side.K, p2.K), t))
    mlog = None
    if P.rkh:                  # RKH's log and totals, as the point proxy's loop gives them (``rkh_haptic``)
        mr = port_results(t, D.sEo, D.sEp, D.sal, float(D.dsc[dev.D_TAKEN]), int(D.si[dev.I_PC]), cfg["dof"],
                          m + 1)
        events, sent_dE, evsum, acct, mlog = mr
    return Result(config=cfg, t=t, servo=servo, events=events, network=network,
                  saturated_ticks=[int(D.si[dev.I_SAT]), 0], sent_dE=sent_dE, dissipation_sums=evsum, ve=ve,
                  packets=packet_table(cfg, sch, sent_dE, ve_t), accounting=acct, method=method, method_log=mlog)
