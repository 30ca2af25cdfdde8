"""The run-directory contract: summary.json, servo.csv, events.csv, packets.csv, ve.csv in haptic mode (and
figure.png, written by the plotting module).  Files are written under a temporary name and renamed into place, so a
reader never sees a half-written file.

A run of a named coupling method (``pspm compare``: ``Result.method`` set) adds ``"method"`` to summary.json and
the servo columns ``S{s}`` (the controller's storage [J]), ``Nin{s}``, ``Nout{s}`` (energy credited from and handed
to the network, cumulative [J]); events.csv is PSPM's (pspm, pd), and the other methods write their own log
(``tdpa.csv``, ``wave.csv``, ``tank.csv``).  A plain ``pspm run`` writes exactly what it always did."""
import json
import os
from pathlib import Path

import numpy as np

from pspm.core.side import EVENT_AXES, EVENT_COLUMNS

SERVO_AXES = ("x", "v", "f", "tau", "y", "ybar")
# events.csv: the side controller's one event-row schema (``core.side``), in the order the file
# has always had (t, the event's energies, the axes, the harvest's detail); the raw jump dP_raw
# stays in ``Result.events`` (a metric's input), not in the file
EVENT_SCALARS = EVENT_COLUMNS[1:8]
EVENT_EXTRA = EVENT_COLUMNS[8:14]
assert EVENT_SCALARS == ("E_prev", "dEy", "Dmin_prev", "dP", "E", "dEx", "dEd")
assert EVENT_EXTRA == ("Dmin_range", "Dmin_samples", "D", "Dmin_held", "charge", "debt")
PACKET_COLS = ("side", "seq", "t_send", "dE", "arrivals", "t_arrival")
FMT = "%.12g"


def axis_names(base, n):
    return [base] if n == 1 else [f"{base}_{j}" for j in range(n)]


def has_encoder(cfg, side):
    """Whether side (1, 2) reads its robot through an encoder (servo.csv then has xr, vr)."""
    q = cfg[("master", "slave")[side - 1]]["encoder"]
    return any(e > 0 for e in (q if isinstance(q, list) else [q]))


def servo_table(res):
    """(header, (N, c) array) of servo.csv.  ``W{s}``: the exact cumulative port work of side s
    (not for the VE proxy of haptic mode, whose port is discrete: ve.csv); ``xr{s}, vr{s}``: what
    the controller read, where side s has an encoder (``x{s}, v{s}`` are then the truth)."""
    cfg = res.config
    n = cfg["dof"]
    cols, data = ["t"], [res.t[:, None]]
    for s in range(2):
        for c in SERVO_AXES:
            cols += axis_names(f"{c}{s + 1}", n)
            data.append(res.servo[c][s])
        for c in ("E", "ke"):
            cols.append(f"{c}{s + 1}")
            data.append(res.servo[c][s][:, None])
        if not (res.ve is not None and s == 1):
            cols.append(f"W{s + 1}")
            data.append(res.servo["W"][s][:, None])
        if has_encoder(cfg, s + 1):
            for c in ("xr", "vr"):
                cols += axis_names(f"{c}{s + 1}", n)
                data.append(res.servo[c][s])
    if res.method is not None:          # after the usual columns: a plain run's are a prefix
        for s in range(2):
            for c in METHOD_SERVO:
                cols.append(f"{c}{s + 1}")
                data.append(res.servo[c][s][:, None])
    return cols, np.hstack(data)


#: servo columns of a run of a named method: storage S [J], energy credited / handed to the network [J]
METHOD_SERVO = ("S", "Nin", "Nout")


def method_log_table(res):
    """(header, (m, c) array) of a method's own log (``Result.method_log["table"]``)."""
    tab = res.method_log["table"]
    cols = list(tab)
    return cols, np.column_stack([np.asarray(tab[c], float) for c in cols]) if cols else np.zeros((0, 0))


def packets_table(pk):
    """(header, (m, 6) array) of packets.csv: a row per packet sent, in send order per side."""
    return list(PACKET_COLS), np.column_stack([np.asarray(pk[c], float) for c in PACKET_COLS])


def event_columns(n):
    """The columns of events.csv for n axes."""
    cols = ["side", "k", "t", *EVENT_SCALARS]
    for c in EVENT_AXES:
        cols += axis_names(c, n)
    return cols + list(EVENT_EXTRA)


def side_events_table(side, e, n):
    """(header, (m, c) array) of one side's events (``side`` 1 or 2; ``e`` its event log, as
    ``core.side.event_log`` returns it): the rows of events.csv, used by the simulator's run
    directory and by a real-time side's."""
    m = len(e["t"])
    tab = np.hstack([np.full((m, 1), float(side)), e["k"][:, None].astype(float), e["t"][:, None],
                     *[e[c][:, None] for c in EVENT_SCALARS], *[np.asarray(e[c]).reshape(m, n) for c in EVENT_AXES],
                     *[e[c][:, None] for c in EVENT_EXTRA]])
    return event_columns(n), tab


def events_table(res):
    """(header, (m, c) array) of events.csv, rows in time order (side 1 first at equal times)."""
    n = res.config["dof"]
    tab = np.vstack([side_events_table(s + 1, res.events[s], n)[1] for s in range(2)])
    order = np.lexsort((tab[:, 0], tab[:, 2]))
    return event_columns(n), tab[order]


VE_AXES = ("x", "v", "x_next", "v_next", "f", "ybar")
#: ve.csv columns of a MuJoCo VE (``pspm.sim.mujoco_ve``): the world's energy at t_k and t_k + T_k, the
#: coupling's work on it, the generated energy G, the coupling's held dissipation, the audit's charge [J]
VE_WORLD = ("E_w", "E_w_next", "W", "G", "Dh", "audit_charge")


def ve_table(res):
    """(header, (K, c) array) of ve.csv (haptic mode): one row per VE step k."""
    n, ve = res.config["dof"], res.ve
    cols, data = ["k", "t", "T"], [ve["k"][:, None].astype(float), ve["t"][:, None], ve["T"][:, None]]
    for c in VE_AXES:
        cols += axis_names(c, n)
        data.append(ve[c])
    cols.append("E")
    data.append(ve["E"][:, None])
    for c in VE_WORLD:     # a MuJoCo VE: the world's energy audit per step
        if c in ve:
            cols.append(c)
            data.append(ve[c][:, None])
    return cols, np.hstack(data)


def write_csv(path, cols, tab):
    tmp = path.with_name(path.name + ".tmp")
    fmt = [("%d" if c in ("side", "k", "seq", "arrivals", "events") else
            ("%.17g" if c in ("t", "T", "t_send", "t_arrival") else FMT)) for c in cols]
    np.savetxt(tmp, tab, fmt=fmt, delimiter=",", header=",".join(cols), comments="")
    os.replace(tmp, path)


def write_json(path, obj):
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(obj, indent=2, allow_nan=False, default=_jsonable) + "\n")
    os.replace(tmp, path)


def _jsonable(o):
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(type(o))


def write_run(res, outdir, metrics):
    """Write summary.json, servo.csv, events.csv (or the method's own log) and packets.csv of a
    run into ``outdir`` (created)."""
    from pspm.coupling import METHODS

    out = Path(outdir)
    out.mkdir(parents=True, exist_ok=True)
    write_csv(out / "servo.csv", *servo_table(res))
    m = METHODS[res.method] if res.method is not None else None
    if m is None or m.log is None:
        write_csv(out / "events.csv", *events_table(res))
    else:
        write_csv(out / m.log, *method_log_table(res))
    if res.packets is not None:
        write_csv(out / "packets.csv", *packets_table(res.packets))
    if res.ve is not None:
        write_csv(out / "ve.csv", *ve_table(res))
    head = {"scenario": res.config["name"]}
    if res.method is not None:
        head["method"] = res.method
    write_json(out / "summary.json", {**head, "config": res.config, "metrics": metrics})


def read_csv(path):
    """A CSV written by ``write_csv`` -> {column: float array} (works for a header-only file)."""
    path = Path(path)
    with open(path) as fh:
        cols = fh.readline().strip().split(",")
    data = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    if data.size == 0:
        data = np.zeros((0, len(cols)))
    return {c: data[:, j] for j, c in enumerate(cols)}
