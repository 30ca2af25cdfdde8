"""The one method registry: each coupling method's module declares its name, config table and
checks, haptic mode and ``results`` adapter; everything else reads ``pspm.coupling.METHODS``."""
import inspect

import numpy as np
import pytest

from pspm.coupling import HAPTIC_METHODS, METHOD_TABLES, METHODS, interface, module
from pspm.coupling.registry import Method, MethodResults
from pspm.scenarios import SCHEMA, ConfigError, resolve
from pspm.scenarios import config as config_mod


def test_every_method_is_declared_by_its_module():
    assert list(METHODS) == ["pspm", "pd", "tdpa", "wave", "tank"]
    for name, m in METHODS.items():
        assert isinstance(m, Method) and m.name == name
        assert m in module(name).DECLARED


def test_one_results_signature():
    for m in METHODS.values():
        assert list(inspect.signature(m.results).parameters) == ["md", "P", "S", "t", "log"], m.name


def test_the_other_places_read_the_registry():
    assert METHOD_TABLES == {"tdpa": "tdpa", "wave": "wave", "tank": "tank"}
    assert HAPTIC_METHODS == ("pspm", "pd", "tdpa")             # tdpa as tdpa.kind = "rkh"
    assert config_mod.METHOD_TABLES is METHOD_TABLES and config_mod.HAPTIC_METHODS is HAPTIC_METHODS
    variants = {v for n in METHODS for v in getattr(module(n), "VARIANTS", ())}
    assert set(interface.MODULES.values()) == {module(n) for n in METHODS} | variants
    assert {v.__name__ for v in variants} == {"pspm.coupling.rkh_haptic"}
    for m in METHODS.values():
        for key, spec in m.specs.items():
            assert key.split(".", 1)[0] == m.table and SCHEMA[key] is spec


def test_a_config_holds_only_its_methods_table():
    for name, m in METHODS.items():
        cfg = resolve("contact", method=name)
        assert {t for t in METHOD_TABLES if t in cfg} == ({m.table} if m.table else set())


def test_a_methods_own_checks_run_from_its_declaration():
    assert METHODS["tank"].check is not None
    with pytest.raises(ConfigError, match=r"tank\.H_min: must be < tank\.H_max"):
        resolve("contact", ["tank.H_min=0.05"], method="tank")
    resolve("contact", method="tdpa")        # no checks of its own: nothing raised


def test_haptic_mode_refuses_a_non_haptic_method():
    with pytest.raises(ConfigError, match=r"mode: 'haptic' runs with the methods pspm, pd, tdpa \(tdpa.kind = 'rkh'\) only"):
        resolve("haptic-push", method="wave")


@pytest.mark.parametrize("name", ["pspm", "tdpa"])
def test_results_adapter_shapes(name):
    """The adapter's output, for a PSPM-module method and one with its own log."""
    from pspm.sim import engine
    from pspm.sim.run import prepare

    cfg = resolve("contact", ["duration=0.2"], method=name)
    args, sch = prepare(cfg, name)
    lg, S, stats, sat, n_ve = engine.run_loop(*args, True)
    md = args[0]
    t = np.arange(md.n_ticks) * md.Ts
    r = METHODS[name].results(md, args[2], S, t, True)
    assert isinstance(r, MethodResults)
    assert len(r.events) == 2 and r.sent_dE.shape[0] == 2
    assert r.dissipation_sums.shape == (2, 3) and r.accounting.shape == (2, 4)
    assert (r.method_log is None) == (METHODS[name].module == "pspm")
    assert r.events[0]["x"].shape[1] == cfg["dof"]

