"""Scenario configs: defaults, TOML loading, ``--set`` overrides and validation.

A config is a nested dict with the keys of ``SCHEMA`` (dotted names).  ``resolve`` merges, in
order, the defaults, a scenario TOML file (shipped in this package and found by name, or a
path) and ``KEY=VALUE`` overrides, then validates every key: unknown keys, wrong types,
out-of-range values and inconsistent ones raise ``ConfigError`` with a one-line message that
names the key and what is allowed.
"""
import copy
import math
import tomllib
from importlib import resources
from pathlib import Path

import numpy as np

from pspm.coupling import HAPTIC_METHODS, METHOD_TABLES, METHODS  # noqa: F401 (re-exported)
from pspm.dynamics.interaction import PHASE_KINDS, tremor_frequencies
from pspm.dynamics.robots import MODELS
from pspm.dynamics.sensor import VELOCITIES
from pspm.network.channel import DELAYS, LOSS_MODELS, read_trace
from pspm.network.recorded import read_recorded
from pspm.scenarios.conditions import held_violations
from pspm.schema import ConfigError, Spec  # noqa: F401 (ConfigError, Spec: part of this module's API)

DMIN_MODES = ("range", "samples")
SAMPLING_MODES = ("held", "continuous")
MODES = ("teleop", "haptic", "wall")
#: the methods a wall-mode run can use (``tdpa`` with ``tdpa.kind = "rkh"``)
WALL_METHODS = ("pspm", "pd", "tdpa")
#: who moves the master's hand: the script (operator.phases) or the pointer on the live dashboard
OPERATOR_MODES = ("script", "mouse")
VE_T_KINDS = ("uniform", "trace", "measured")
VE_ENGINES = ("proxy", "mujoco")
VE_AUDITS = ("report", "charge")
#: how a device axis maps to the MuJoCo proxy body's position: a world axis, optionally reversed
VE_AXES = ("x", "y", "z", "-x", "-y", "-z")


#: a physiological tremor is sub-millimetre [m]; its frequency well below the servo rate [Hz]
TREMOR_AMP_MAX = 1.0e-3
TREMOR_FREQ_MAX = 50.0
#: the tremor's random stream: numpy.random.default_rng([seed, TREMOR_STREAM]) (the network's is
#: default_rng(seed), the VE's default_rng([seed, 7]))
TREMOR_STREAM = 11
TREMOR_KINDS = ("hold", "minjerk")


def _side(name):
    return {
        f"{name}.model": Spec("choice", "point", "robot model", choices=tuple(MODELS)),
        f"{name}.mass": Spec("axes", 0.5, "point-mass inertia per axis [kg] (model point)", gt=0),
        f"{name}.link_mass": Spec("axes", [1.0, 1.0], "link masses m1, m2 [kg] (model arm2)", gt=0),
        f"{name}.link_length": Spec("axes", [0.3, 0.3], "link lengths l1, l2 [m] (model arm2)", gt=0),
        f"{name}.friction": Spec("axes", 0.0, "internal viscous friction per axis [N s/m]", lo=0),
        f"{name}.force_limit": Spec("float", 1000.0, "actuator saturation |tau_i| [N] (arm: [N m])", gt=0),
        f"{name}.K": Spec("axes", 100.0, "spring gain of control (2) per axis [N/m]", gt=0),
        f"{name}.B": Spec("axes", 5.0, "damping gain of control (2) per axis [N s/m]", gt=0),
        f"{name}.E0": Spec("float", 0.015, "initial reservoir energy E(0) [J]", lo=0),
        f"{name}.Ebar": Spec("float", 0.03, "reservoir ceiling Ebar [J]", gt=0),
        f"{name}.x0": Spec("axes", 0.0, "initial position per axis [m] (arm: [rad])"),
        f"{name}.encoder": Spec("axes", 0.0, "encoder count: the controller reads positions rounded to it, per axis "
                                "[m] (arm: [rad]); 0 reads the exact state", lo=0),
        f"{name}.velocity_cutoff": Spec("float", 20.0, "with an encoder: cutoff of the low-pass filter of the "
                                        "velocity estimated from the readings [Hz]", gt=0),
        f"{name}.velocity": Spec("choice", "filtered", "mode wall: the controller's velocity estimate: 'filtered' "
                                 "(the encoder's low-pass filtered backward difference, the exact velocity without "
                                 "an encoder), 'exact' (the sampled true velocity) or 'backward' ((x_k - x_(k-1)) / "
                                 "T of the readings, as in Colgate's analysis)", choices=tuple(VELOCITIES)),
        f"{name}.friction_trusted": Spec("axes", 0.0, "mode wall: a lower bound b_t of the device's own viscous "
                                         "damping that the held control's booking may count as dissipation, "
                                         "b_t |dx|^2 / T a tick [N s/m] (0: none; at most the modelled friction)",
                                         lo=0),
        f"{name}.wall.enabled": Spec("bool", False, "rigid wall on this side"),
        f"{name}.wall.axis": Spec("int", 0, "coordinate the wall acts on", lo=0),
        f"{name}.wall.side": Spec("int", 1, "+1: wall blocks x > position; -1: blocks x < position",
                                  choices=(1, -1)),
        f"{name}.wall.position": Spec("float", 0.0, "wall position [m]"),
        f"{name}.wall.stiffness": Spec("float", 2.0e4, "wall stiffness [N/m]", gt=0),
        f"{name}.wall.damping": Spec("float", 20.0, "wall damping [N s/m]", lo=0),
    }


SCHEMA = {
    "name": Spec("str", "", "scenario name"),
    "description": Spec("str", "", "what the scenario shows"),
    "mode": Spec("choice", "teleop", "kind of run", choices=MODES),
    "dof": Spec("int", 1, "degrees of freedom n", lo=1, hi=16),
    "duration": Spec("float", 10.0, "simulated time [s]", gt=0, hi=1.0e5),
    "servo_rate": Spec("float", 1000.0, "servo (control) rate [Hz]", gt=0, hi=1.0e6),
    "physics_substeps": Spec("int", 10, "plant integration substeps per servo tick", lo=1, hi=1000),
    "seed": Spec("int", 0, "seed of the network's randomness", lo=0),
    **_side("master"),
    **_side("slave"),
    "wall.K": Spec("float", 2000.0, "mode wall: stiffness K_w of the virtual wall computed in the device's servo "
                   "loop [N/m]", gt=0, hi=1.0e9),
    "wall.B": Spec("float", 0.0, "mode wall: damping B_w of the virtual wall [N s/m] (0 and negative allowed)",
                   lo=-1.0e6, hi=1.0e6),
    "wall.x": Spec("float", 0.0, "mode wall: the wall's position x_w [m]"),
    "wall.side": Spec("int", 1, "mode wall: +1 blocks x > wall.x (in contact while the reading x > x_w), -1 "
                      "blocks x < wall.x (as master.wall.side)", choices=(1, -1)),
    "operator.K": Spec("axes", 500.0, "operator hand stiffness per axis [N/m]", lo=0),
    "operator.B": Spec("axes", 10.0, "operator hand damping per axis [N s/m]", lo=0),
    "operator.mode": Spec("choice", "script", "the hand's reference: 'script' (operator.phases) or 'mouse' (the "
                          "pointer on the live dashboard, pspm teleop/side --dashboard; the networked runtime only)",
                          choices=OPERATOR_MODES),
    "operator.phases": Spec("phases", [{"until": 1.0e9, "kind": "release"}],
                            "operator script: list of {until [s], kind, target [m], amp [m], freq [Hz], force [N]} "
                            "(hold, minjerk: amp and freq are the tremor's)"),
    "operator.tremor.amp": Spec("float", 0.0, "physiological tremor of the hold and minjerk phases that give no "
                                "amp: its amplitude [m] (0: none; sub-millimetre)", lo=0, hi=TREMOR_AMP_MAX),
    "operator.tremor.freq_min": Spec("float", 8.0, "lowest tremor frequency [Hz] (a phase without freq draws "
                                     "its own from the seed in [freq_min, freq_max])", gt=0, hi=TREMOR_FREQ_MAX),
    "operator.tremor.freq_max": Spec("float", 12.0, "highest tremor frequency [Hz]", gt=0, hi=TREMOR_FREQ_MAX),
    "pspm.enabled": Spec("bool", True, "modulate set-positions (false: plain delayed PD coupling)"),
    "pspm.iir": Spec("bool", False, "IIR-interpolate accepted set-positions, an event every period"),
    "pspm.iir_cutoff": Spec("float", 2.0, "IIR cutoff frequency [Hz]", gt=0),
    "pspm.dmin": Spec("choice", "range", "D_min estimate: eq. (5) 'range' or servo 'samples'",
                      choices=DMIN_MODES),
    "pspm.echo": Spec("bool", True, "send back overflow caused by received energy (the paper)"),
    "pspm.allow_active": Spec("bool", False, "run a config whose held control (2) cannot be passive at its "
                              "servo rate (B >= K T / 2 and B T < 2 M, see the README's sampled-data "
                              "section) instead of refusing it; the run is reported NOT PASSIVE"),
    "pspm.sampling": Spec("choice", "held", "harvest: 'held' = at most what the held control (2) really "
                          "dissipated (passive); 'continuous' = (5) as if (2) were continuous (the paper's "
                          "letter; not passive with a held control)", choices=SAMPLING_MODES),
    "network.period": Spec("float", 0.005, "packet period of each side [s]", gt=0),
    "network.loss": Spec("float", 0.0, "probability a packet copy is lost", lo=0, hi=1),
    "network.duplicate": Spec("float", 0.0, "probability a packet is sent twice", lo=0, hi=1),
    "network.delay.kind": Spec("choice", "uniform", "one-way delay distribution", choices=tuple(DELAYS)),
    "network.delay.min": Spec("float", 0.1, "minimum one-way delay [s]", lo=0),
    "network.delay.max": Spec("float", 0.7, "maximum one-way delay [s]", lo=0),
    "network.delay.file": Spec("str", "", "delay trace (kind = trace): 1 or 2 columns [s]"),
    "network.loss_model": Spec("choice", "bernoulli", "copy loss: bernoulli (network.loss per copy) or gilbert "
                               "(Gilbert-Elliott bursts, network.gilbert.*)", choices=LOSS_MODELS),
    "network.gilbert.p": Spec("float", 0.01, "Gilbert-Elliott: probability per packet of going good -> bad",
                              lo=0, hi=1),
    "network.gilbert.r": Spec("float", 0.3, "Gilbert-Elliott: probability per packet of going bad -> good",
                              lo=0, hi=1),
    "network.gilbert.loss_good": Spec("float", 0.0, "Gilbert-Elliott: loss probability in the good state",
                                      lo=0, hi=1),
    "network.gilbert.loss_bad": Spec("float", 1.0, "Gilbert-Elliott: loss probability in the bad state",
                                     lo=0, hi=1),
    "network.recorded.one_way": Spec("float", 0.5, "kind = recorded: one-way delay as a fraction of the "
                                     "recorded round trip", gt=0, hi=1),
    "network.recorded.fit": Spec("choice", "loop", "kind = recorded: loop the recording, or stretch it over the "
                                 "run", choices=("loop", "stretch")),
    # the real-time runtime only (pspm side, pspm teleop): what a side takes from its peer
    "runtime.power_cap": Spec("float", 5.0, "runtime: largest mean power credited from the peer over 1 s [W]",
                              gt=0, hi=1.0e6),
    "runtime.event_cap": Spec("float", 1.0, "runtime: largest energy one PSPM event credits [J]", gt=0, hi=1.0e6),
    "runtime.cap_violations": Spec("int", 20, "runtime: cap violations within 1 s that stop the side with a fault",
                                   lo=1, hi=1000000),
    "runtime.x_limit": Spec("float", 4.0, "runtime: largest |x_i| accepted from the peer [m] (arm: [rad])",
                            gt=0, hi=1.0e3),
    # the devices of a side process (pspm side, pspm teleop): None = derived (two servo periods)
    "device.watchdog": Spec("float", None, "runtime device: a force not renewed within this time is cut to zero "
                            "[s] (default: two servo periods; 0: no watchdog)", lo=0, hi=60.0),
    "ve.T_kind": Spec("choice", "uniform", "haptic: VE update intervals T_k, 'uniform', 'trace' or (a MuJoCo VE "
                      "in real time) 'measured': the compute time of the previous update, within [T_min, T_max]",
                      choices=VE_T_KINDS),
    "ve.T_min": Spec("float", 0.010, "haptic: shortest VE update interval [s]", gt=0),
    "ve.T_max": Spec("float", 0.050, "haptic: longest VE update interval [s]", gt=0),
    "ve.T_file": Spec("str", "", "haptic: trace of VE update intervals [s], one per line, cyclic"),
    "ve.engine": Spec("choice", "proxy", "haptic: the VE, 'proxy' (the point proxy of (7)) or 'mujoco' (a MuJoCo "
                      "scene; pip install 'pspm[mujoco]')", choices=VE_ENGINES),
    "ve.model": Spec("str", "", "haptic, mujoco: the MJCF scene, a shipped name (mj-wall, mj-box, mj-peg) or a path"),
    "ve.body": Spec("str", "proxy", "haptic, mujoco: the body the device drives (a free or slide-jointed body)"),
    "ve.axes": Spec("strs", None, "haptic, mujoco: per device axis, the world axis of the body's position it maps "
                    "to (default x, y, z for the first dof axes)", choices=VE_AXES),
    "ve.timestep": Spec("float", 0.0, "haptic, mujoco: largest MuJoCo substep [s] (0: the MJCF's timestep); each "
                        "T_k is split into equal substeps no longer", lo=0, hi=0.01),
    "ve.audit": Spec("choice", "report", "haptic, mujoco: 'report' the energy the MuJoCo world generates, or "
                     "'charge' it to the VE reservoir like a debt", choices=VE_AUDITS),
}
# each coupling method's own table, as its module declares it (``pspm.coupling.METHODS``)
for _m in METHODS.values():
    SCHEMA.update(_m.specs)

#: keys whose default depends on other keys (filled in by ``validate``)
DERIVED = frozenset({"device.watchdog", "ve.axes"})

PHASE_KEYS = {"until", "kind", "target", "amp", "freq", "force", "freq_end"}


def _set(cfg, key, value):
    parts = key.split(".")
    for p in parts[:-1]:
        cfg = cfg.setdefault(p, {})
    cfg[parts[-1]] = value


def get(cfg, key, default=None):
    """cfg['a']['b'] for key 'a.b'."""
    for p in key.split("."):
        if not isinstance(cfg, dict) or p not in cfg:
            return default
        cfg = cfg[p]
    return cfg


def _flatten(d, prefix=""):
    out = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(_flatten(v, key + "."))
        else:
            out[key] = v
    return out


def scenario_names():
    """Names of the scenarios shipped with pspm, sorted."""
    return sorted(p.name[:-5] for p in resources.files("pspm.scenarios").iterdir() if p.name.endswith(".toml"))


def scenario_path(name_or_path):
    """Path of a shipped scenario by name, or of a TOML file."""
    p = Path(name_or_path)
    if p.suffix == ".toml" or p.exists():
        if not p.is_file():
            raise ConfigError(f"scenario file {name_or_path!r} does not exist")
        return p
    res = resources.files("pspm.scenarios") / f"{name_or_path}.toml"
    if not res.is_file():
        raise ConfigError(f"unknown scenario {name_or_path!r}; known: {', '.join(scenario_names())}")
    return Path(str(res))


def parse_override(item):
    """'a.b=VALUE' -> ('a.b', value); VALUE is a TOML value (bare words are taken as strings)."""
    if "=" not in item:
        raise ConfigError(f"--set {item!r}: expected KEY=VALUE, e.g. network.delay.max=1.5")
    key, text = (s.strip() for s in item.split("=", 1))
    try:
        value = tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        value = text
    return key, value


def _check_number(key, spec, v):
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise ConfigError(f"{key}: expected a number, got {v!r}")
    if not math.isfinite(v):
        raise ConfigError(f"{key}: must be finite, got {v!r}")
    if spec.lo is not None and v < spec.lo:
        raise ConfigError(f"{key}: must be >= {spec.lo:g}, got {v!r}")
    if spec.gt is not None and v <= spec.gt:
        raise ConfigError(f"{key}: must be > {spec.gt:g}, got {v!r}")
    if spec.hi is not None and v > spec.hi:
        raise ConfigError(f"{key}: must be <= {spec.hi:g}, got {v!r}")


def _check(key, spec, v, dof):
    k = spec.kind
    if k == "float":
        _check_number(key, spec, v)
        return float(v)
    if k == "int":
        if isinstance(v, bool) or not isinstance(v, int):
            raise ConfigError(f"{key}: expected an integer, got {v!r}")
        _check_number(key, spec, v)
        if spec.choices and v not in spec.choices:
            raise ConfigError(f"{key}: must be one of {', '.join(map(str, spec.choices))}, got {v!r}")
        return v
    if k == "bool":
        if not isinstance(v, bool):
            raise ConfigError(f"{key}: expected true or false, got {v!r}")
        return v
    if k == "str":
        if not isinstance(v, str):
            raise ConfigError(f"{key}: expected a string, got {v!r}")
        return v
    if k == "choice":
        if v not in spec.choices:
            raise ConfigError(f"{key}: must be one of {', '.join(map(repr, spec.choices))}, got {v!r}")
        return v
    if k == "axes":
        n = 2 if key.endswith(("link_mass", "link_length")) else dof
        if isinstance(v, list):
            if len(v) != n:
                raise ConfigError(f"{key}: expected a number or a list of {n} numbers, got {len(v)} values")
            for e in v:
                _check_number(key, spec, e)
            return [float(e) for e in v]
        _check_number(key, spec, v)
        return float(v)
    if k == "strs":
        if not isinstance(v, list) or len(v) != dof or not all(isinstance(e, str) for e in v):
            raise ConfigError(f"{key}: expected a list of {dof} strings (one per axis), got {v!r}")
        for e in v:
            if spec.choices and e not in spec.choices:
                raise ConfigError(f"{key}: each must be one of {', '.join(map(repr, spec.choices))}, got {e!r}")
        return list(v)
    if k == "phases":
        return _check_phases(key, v, dof)
    raise AssertionError(k)


def _check_phases(key, v, dof):
    if not isinstance(v, list) or not v or not all(isinstance(p, dict) for p in v):
        raise ConfigError(f"{key}: expected a non-empty list of tables {{until, kind, ...}}")
    out, last = [], 0.0
    for i, p in enumerate(v):
        where = f"{key}[{i}]"
        bad = set(p) - PHASE_KEYS
        if bad:
            raise ConfigError(f"{where}: unknown key {sorted(bad)[0]!r}; allowed: {', '.join(sorted(PHASE_KEYS))}")
        if "until" not in p or "kind" not in p:
            raise ConfigError(f"{where}: needs 'until' [s] and 'kind'")
        until = _check(f"{where}.until", Spec("float", 0, "", gt=last), p["until"], dof)
        kind = _check(f"{where}.kind", Spec("choice", "", "", choices=tuple(PHASE_KINDS)), p["kind"], dof)
        q = {"until": until, "kind": kind}
        if kind in ("move", "minjerk") and "target" not in p:
            raise ConfigError(f"{where}: a '{kind}' phase needs 'target' [m]")
        if kind == "shake" and ("amp" not in p or "freq" not in p):
            raise ConfigError(f"{where}: a 'shake' phase needs 'amp' [m] and 'freq' [Hz]")
        if kind == "chirp" and ("amp" not in p or "freq" not in p or "freq_end" not in p):
            raise ConfigError(f"{where}: a 'chirp' phase needs 'amp' [m], 'freq' and 'freq_end' [Hz]")
        if "freq_end" in p and kind != "chirp":
            raise ConfigError(f"{where}.freq_end: only for a 'chirp' phase, got kind {kind!r}")
        if "target" in p:
            q["target"] = _check(f"{where}.target", Spec("axes", 0, ""), p["target"], dof)
        if "amp" in p:
            q["amp"] = _check(f"{where}.amp", Spec("axes", 0, ""), p["amp"], dof)
        if kind == "push" and "force" not in p:
            raise ConfigError(f"{where}: a 'push' phase needs 'force' [N]")
        if "force" in p:
            q["force"] = _check(f"{where}.force", Spec("axes", 0, ""), p["force"], dof)
        if "freq" in p:
            q["freq"] = _check(f"{where}.freq", Spec("float", 0, "", lo=0), p["freq"], dof)
        if "freq_end" in p:
            q["freq_end"] = _check(f"{where}.freq_end", Spec("float", 0, "", lo=0), p["freq_end"], dof)
        if kind in TREMOR_KINDS:        # amp and freq are a tremor's
            if any(abs(a) > TREMOR_AMP_MAX for a in _as_list(q.get("amp", 0.0))):
                raise ConfigError(f"{where}.amp: a tremor ({kind}) is sub-millimetre: each |amp| must be <= "
                                  f"{TREMOR_AMP_MAX:g} m, got {q['amp']!r}")
            if q.get("freq", 0.0) > TREMOR_FREQ_MAX:
                raise ConfigError(f"{where}.freq: a tremor's frequency must be <= {TREMOR_FREQ_MAX:g} Hz, "
                                  f"got {q['freq']!r}")
        out.append(q)
        last = until
    return out


def defaults():
    """The default config (nested dict)."""
    cfg = {}
    for key, spec in SCHEMA.items():
        _set(cfg, key, copy.deepcopy(spec.default))
    return cfg


def validate(raw, base_dir=None, method=None):
    """Check a merged config (defaults + scenario + overrides) and return the resolved one.

    ``method``: the coupling method that will run it (``pspm.coupling.METHODS``; None: pspm or
    pd by ``pspm.enabled``); the resolved config keeps only that method's own table."""
    flat = _flatten(raw)
    for key in flat:
        if key not in SCHEMA:
            near = [k for k in SCHEMA if k.rsplit(".", 1)[-1] == key.rsplit(".", 1)[-1]]
            hint = f"; did you mean {near[0]!r}?" if near else ""
            raise ConfigError(f"unknown config key {key!r}{hint}")
    dof = flat.get("dof", 1)
    dof = _check("dof", SCHEMA["dof"], dof, 1)
    out = {}
    for key, spec in SCHEMA.items():
        derived = flat[key] is None and key in DERIVED        # not given (TOML has no null)
        _set(out, key, None if derived else _check(key, spec, flat[key], dof))
    if out["device"]["watchdog"] is None:
        out["device"]["watchdog"] = 2.0 / out["servo_rate"]
    if out["ve"]["axes"] is None:
        out["ve"]["axes"] = ["x", "y", "z"][:dof] if dof <= 3 else ["x"] * dof
    _tremor(out)
    for side in ("master", "slave"):
        s = out[side]
        if s["E0"] > s["Ebar"]:
            raise ConfigError(f"{side}.E0: must be <= {side}.Ebar ({s['Ebar']:g} J), got {s['E0']:g}")
        if s["model"] == "arm2":
            if dof != 2:
                raise ConfigError(f"{side}.model: 'arm2' needs dof = 2, got dof = {dof}")
            del s["mass"]
        else:
            del s["link_mass"], s["link_length"]
        if s["wall"]["axis"] >= dof:
            raise ConfigError(f"{side}.wall.axis: must be < dof = {dof}, got {s['wall']['axis']}")
    _wall_mode(out, method)
    if out["mode"] == "haptic":
        if out["pspm"]["iir"]:
            raise ConfigError("pspm.iir: not available with mode = 'haptic' (the VE sends one packet per update "
                              "and runs an event at each); set pspm.iir = false")
        if any(q > 0 for q in _as_list(out["slave"]["encoder"])):
            raise ConfigError("slave.encoder: must be 0 with mode = 'haptic' (side 2 is the virtual proxy, "
                              "its state is exact)")
    net = out["network"]
    if net["delay"]["max"] < net["delay"]["min"]:
        raise ConfigError(f"network.delay.max: must be >= network.delay.min ({net['delay']['min']:g} s), "
                          f"got {net['delay']['max']:g}")
    Ts = 1.0 / out["servo_rate"]
    ratio = net["period"] / Ts
    if (abs(ratio - round(ratio)) > 1e-6 or round(ratio) < 1) and out["mode"] != "wall":     # wall: no network
        raise ConfigError(f"network.period: must be a whole number of servo periods ({Ts:g} s), "
                          f"got {net['period']:g}")
    if net["delay"]["kind"] == "trace":
        net["delay"]["file"] = _trace_file("network.delay.file", net["delay"]["file"], base_dir,
                                           "network.delay.kind = 'trace'")
        _read("network.delay.file", net["delay"]["file"])
    elif net["delay"]["kind"] == "recorded":
        net["delay"]["file"] = _trace_file("network.delay.file", net["delay"]["file"], base_dir,
                                           "network.delay.kind = 'recorded'")
        try:
            read_recorded(net["delay"]["file"])
        except ValueError as exc:
            raise ConfigError(f"network.delay.file: {exc}") from None
    else:       # the recorded trace's keys only where they are used (older run directories stay as they were)
        del net["recorded"]
    if net["loss_model"] == "gilbert":
        g = net["gilbert"]
        if g["p"] + g["r"] <= 0:
            raise ConfigError("network.gilbert.r: p + r must be > 0 (else the chain never moves), got p = r = 0")
        if net["loss"] != 0:
            raise ConfigError(f"network.loss: must be 0 with network.loss_model = 'gilbert' (the loss is "
                              f"network.gilbert.loss_good, loss_bad), got {net['loss']:g}")
    else:       # Bernoulli loss, the default: the resolved config as it always was
        del net["loss_model"], net["gilbert"]
    if method in (None, "pspm") or (out["mode"] == "wall" and method == "pd"):
        bad = held_violations(out)
        if bad and not out["pspm"]["allow_active"]:
            raise ConfigError(f"{bad[0].message}; lower it, raise servo_rate, or set pspm.allow_active = true "
                              f"(--allow-active) to run it anyway, reported NOT PASSIVE")
    if not out["pspm"]["allow_active"]:     # the default: the resolved config as it always was
        del out["pspm"]["allow_active"]
    for table, owner in METHOD_TABLES.items():
        if owner != method:
            del out[table]
    if method is not None and out["mode"] == "wall" and method not in WALL_METHODS:
        raise ConfigError(f"mode: 'wall' runs with the methods {', '.join(WALL_METHODS)} (tdpa.kind = 'rkh') only "
                          f"(no network, no side 2), got method {method!r}")
    if method is not None and out["mode"] == "haptic" and method not in HAPTIC_METHODS:
        raise ConfigError(f"mode: 'haptic' runs with the methods {', '.join(HAPTIC_METHODS)} (tdpa.kind = 'rkh') "
                          f"only (the virtual proxy of Sec. IV: PSPM's, or RKH's observer at the device port), got "
                          f"method {method!r}")
    if method in METHODS and METHODS[method].check is not None:      # the checks across its own keys
        METHODS[method].check(out)
    ve = out["ve"]
    if ve["T_max"] < ve["T_min"]:
        raise ConfigError(f"ve.T_max: must be >= ve.T_min ({ve['T_min']:g} s), got {ve['T_max']:g}")
    if ve["T_kind"] == "trace":
        ve["T_file"] = _trace_file("ve.T_file", ve["T_file"], base_dir, "ve.T_kind = 'trace'")
        T = _read("ve.T_file", ve["T_file"])[:, 0]
        if T.min() < ve["T_min"] or T.max() > ve["T_max"]:
            raise ConfigError(f"ve.T_file: intervals must lie in [ve.T_min, ve.T_max] = "
                              f"[{ve['T_min']:g}, {ve['T_max']:g}] s, got {T.min():g}..{T.max():g}")
    if ve["T_kind"] == "measured" and ve["engine"] != "mujoco":
        raise ConfigError("ve.T_kind: 'measured' needs ve.engine = 'mujoco' (the compute time of a scene's update)")
    if ve["engine"] == "mujoco":
        if out["mode"] != "haptic":
            raise ConfigError("ve.engine: 'mujoco' needs mode = 'haptic'")
        ve["model"] = _mjcf_file(ve["model"], base_dir)
        if len(set(a.lstrip("-") for a in ve["axes"])) != len(ve["axes"]):
            raise ConfigError(f"ve.axes: each world axis at most once, got {ve['axes']!r}")
        if out["slave"]["wall"]["enabled"]:
            raise ConfigError("slave.wall.enabled: must be false with ve.engine = 'mujoco' (walls are the scene's)")
    return out


def _wall_mode(out, method):
    """Mode wall's checks (the device against a virtual wall in its own servo loop, ``pspm.sim.wall``),
    and elsewhere the resolved config as it always was (the wall table and the default velocity
    estimate and trusted damping dropped), in place."""
    sides = ("master", "slave")
    if out["mode"] != "wall":
        for s in sides:
            if out[s]["velocity"] != "filtered":
                raise ConfigError(f"{s}.velocity: {out[s]['velocity']!r} needs mode = 'wall' (the teleoperation and "
                                  f"haptic loops read the encoder's filtered estimate)")
            if any(b > 0 for b in _as_list(out[s]["friction_trusted"])):
                raise ConfigError(f"{s}.friction_trusted: needs mode = 'wall' (elsewhere the held booking counts "
                                  f"no device damping)")
            del out[s]["velocity"], out[s]["friction_trusted"]
        del out["wall"]
        return
    if out["dof"] != 1:
        raise ConfigError(f"dof: mode = 'wall' renders a 1-DOF wall, got dof = {out['dof']}")
    m = out["master"]
    if m["model"] != "point":
        raise ConfigError(f"master.model: mode = 'wall' needs the point-mass device, got {m['model']!r}")
    if m["wall"]["enabled"]:
        raise ConfigError("master.wall.enabled: must be false with mode = 'wall' (the wall is the servo loop's, "
                          "wall.K, wall.B, wall.x)")
    if out["pspm"]["iir"]:
        raise ConfigError("pspm.iir: not available with mode = 'wall' (no network: the wall is a set-position every "
                          "tick); set pspm.iir = false")
    if out["operator"]["mode"] != "script":
        raise ConfigError("operator.mode: mode = 'wall' plays operator.phases ('script')")
    b, bt = _as_list(m["friction"])[0], _as_list(m["friction_trusted"])[0]
    if bt > b:
        raise ConfigError(f"master.friction_trusted: must be <= master.friction = {b:g} N s/m (the device's modelled "
                          f"damping; trusting more than it has is not passive), got {bt:g}")
    if any(b > 0 for b in _as_list(out["slave"]["friction_trusted"])) or out["slave"]["velocity"] != "filtered":
        raise ConfigError("slave.velocity, slave.friction_trusted: mode = 'wall' has no side 2 (set master.*)")


def _mjcf_file(f, base_dir):
    """ve.model: a shipped scene's name (``pspm/scenarios/mjcf/NAME.xml``) or a path (relative to the
    scenario file), resolved to an absolute path that exists."""
    if not f:
        raise ConfigError("ve.model: needed with ve.engine = 'mujoco' (a shipped scene name or an MJCF path)")
    shipped = resources.files("pspm.scenarios") / "mjcf" / f"{f}.xml"
    if "/" not in f and not f.endswith(".xml") and shipped.is_file():
        return str(Path(str(shipped)).resolve())
    p = Path(f)
    if not p.is_absolute() and base_dir is not None and not p.exists():
        p = Path(base_dir) / p
    if not p.is_file():
        raise ConfigError(f"ve.model: no shipped scene or file {f!r}")
    return str(p.resolve())


def _tremor(cfg):
    """Give the hold and minjerk phases that give no amp the operator's tremor amplitude, and those
    with a tremor but no freq a frequency drawn from the seed (``TREMOR_STREAM``), in place."""
    op = cfg["operator"]
    tr = op["tremor"]
    if tr["freq_max"] < tr["freq_min"]:
        raise ConfigError(f"operator.tremor.freq_max: must be >= operator.tremor.freq_min ({tr['freq_min']:g} Hz), "
                          f"got {tr['freq_max']:g}")
    todo = []
    for q in op["phases"]:
        if q["kind"] not in TREMOR_KINDS:
            continue
        if "amp" not in q and tr["amp"] > 0:
            q["amp"] = tr["amp"]
        if "freq" not in q and any(a != 0 for a in _as_list(q.get("amp", 0.0))):
            todo.append(q)
    if todo:
        f = tremor_frequencies(np.random.default_rng([cfg["seed"], TREMOR_STREAM]), len(todo),
                               (tr["freq_min"], tr["freq_max"]))
        for q, fq in zip(todo, f, strict=True):
            q["freq"] = float(fq)


def _as_list(v):
    return v if isinstance(v, list) else [v]


def _read(key, path):
    try:
        return read_trace(path)
    except ValueError as exc:
        raise ConfigError(f"{key}: {exc}") from None


def _trace_file(key, f, base_dir, when):
    if not f:
        raise ConfigError(f"{key}: required when {when}")
    p = Path(f)
    if not p.is_absolute() and base_dir is not None and not p.exists():
        p = Path(base_dir) / p
    if not p.is_file():
        raise ConfigError(f"{key}: no such file {f!r}")
    return str(p.resolve())


def _merge(dst, src, given=None, prefix=""):
    for k, v in src.items():
        if isinstance(v, dict) and isinstance(dst.get(k), dict):
            _merge(dst[k], v, given, f"{prefix}{k}.")
        else:
            dst[k] = copy.deepcopy(v)
        if given is not None and not isinstance(v, dict):
            given.add(f"{prefix}{k}")


#: parsed scenario files by (path, mtime, size): a sweep resolves one scenario per run
_PARSED = {}


def _scenario_data(path):
    """The parsed TOML of a scenario file (read again when the file changes; never mutated:
    ``_merge`` copies what it takes)."""
    try:
        st = path.stat()
    except OSError:
        st = None
    key = (str(path), st.st_mtime_ns, st.st_size) if st is not None else None
    if key is not None and key in _PARSED:
        return _PARSED[key]
    try:
        data = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"scenario {str(path)!r}: invalid TOML: {exc}") from None
    if key is not None:
        if len(_PARSED) > 64:
            _PARSED.clear()
        _PARSED[key] = data
    return data


def resolve(name_or_path, overrides=(), seed=None, method=None):
    """Resolve a scenario by name or path with ``KEY=VALUE`` overrides (and an optional seed).

    ``method``: the coupling method that will run it (a name of ``pspm.coupling.METHODS``; None:
    a plain run, pspm or pd by ``pspm.enabled``).  A key of another method's table (``tdpa.*``,
    ``wave.*``, ``tank.*``) is an error.

    Returns
    -------
    dict
        The fully resolved, validated config (nested keys as in ``SCHEMA``; of the method
        tables only ``method``'s).
    """
    path = scenario_path(name_or_path)
    data = _scenario_data(path)
    raw, given = defaults(), set()
    _merge(raw, data, given)
    for item in overrides:
        key, value = parse_override(item) if isinstance(item, str) else item
        # a table value (--set 'network.delay={kind="constant", min=0.2, max=0.2}') sets its keys
        items = _flatten(value, key + ".").items() if isinstance(value, dict) else [(key, value)]
        for k, v in items:
            if k not in SCHEMA:
                near = [q for q in SCHEMA if q.rsplit(".", 1)[-1] == k.rsplit(".", 1)[-1]]
                hint = f"; did you mean {near[0]!r}?" if near else ""
                raise ConfigError(f"unknown config key {k!r}{hint}")
            _set(raw, k, v)
            given.add(k)
    if seed is not None:
        _set(raw, "seed", seed)
    if not raw.get("name"):
        raw["name"] = path.stem
    # mass given explicitly for an arm is an error; the default is dropped silently
    raw_given = {s: f"{s}.mass" in given for s in ("master", "slave")}
    for key in sorted(given):
        table = key.split(".", 1)[0]
        if table in METHOD_TABLES and METHOD_TABLES[table] != method:
            raise ConfigError(f"{key}: a key of method {METHOD_TABLES[table]!r}, but the method run is "
                              f"{method or 'pspm'!r}")
    cfg = validate(raw, base_dir=path.parent, method=method)
    for s in ("master", "slave"):
        if raw_given[s] and cfg[s]["model"] == "arm2":
            raise ConfigError(f"{s}.mass: not used by model 'arm2' (set {s}.link_mass)")
    return cfg


