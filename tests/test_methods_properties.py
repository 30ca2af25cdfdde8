"""Every coupling method over the whole valid teleoperation config space (``configs.random_config``:
light frictionless devices, 2-link arms, 1-3 DOF, 250-2000 Hz, packets every 1-20 ms, one-way
delays up to 2 s, loss, duplication, saturation, walls, a random operator script): ``pspm``,
``tdpa``, ``wave`` and ``tank`` never generate energy, recomputed here from the logs alone
(``energy_checks``): each controller's G = sum tau.dx + S - net energy in never grows (TDPA, wave
and tank book every tick: over every window; PSPM harvests at its events: cumulatively), the
closed loop with the energy in flight stays within its port work, S >= 0, and no side ever
credits energy the other side's arrived packets did not carry.  A debt (a held force that gave
more than the controller held, booked and paid first) is the only allowance.  ``pd`` is reported
(hypothesis ``event``), not asserted: plain delayed PD coupling is not passive.
"""
import numpy as np
from configs import random_config
from energy_checks import (
    credited_beyond_sent,
    method_closed_loop_excess,
    method_tolerance,
    storage_excess,
)
from hypothesis import event, given, settings
from hypothesis import strategies as st

from pspm.comparison import resolve_methods
from pspm.sim import simulate

PASSIVE = ("pspm", "tdpa", "wave", "tank")


def run(base, overrides, method, extra=()):
    cfg = resolve_methods(base, (method,), [*overrides, *extra])[method]
    return simulate(cfg, method)


def assert_never_generates(res, method):
    tol = method_tolerance(res)
    debt = res.accounting[:, 2]
    assert np.all(res.servo["S"] >= -tol), f"{method}: storage below 0: {res.servo['S'].min()}"
    for s in (0, 1):
        ex = storage_excess(res, s, windowed=method != "pspm")
        assert ex <= tol + debt[s], f"{method} side {s + 1}: the controller generated {ex:.3g} J (debt {debt[s]:.3g})"
    ex = method_closed_loop_excess(res)
    assert ex <= tol + debt.sum(), f"{method}: the closed loop generated {ex:.3g} J"
    over = credited_beyond_sent(res)
    assert over <= tol, f"{method}: credited {over:.3g} J that the peer did not send"


@settings(max_examples=200, deadline=None)
@given(random_config(haptic=False), st.sampled_from(PASSIVE + ("pd",)), st.booleans())
def test_methods_never_generate_energy(c, method, reflection):
    """The four passive methods on random configs and channel draws (TDPA with and without
    reflection); pd only reported."""
    base, ov = c
    res = run(base, ov, method, [f"tdpa.reflection={'true' if reflection else 'false'}"] if method == "tdpa" else [])
    if method == "pd":
        tol = method_tolerance(res)
        event(f"pd generated energy: {method_closed_loop_excess(res) > tol}")
        return
    assert_never_generates(res, method)
    event(f"{method}: debt {'> 0' if res.accounting[:, 2].max() > 0 else '= 0'}")


@settings(max_examples=40, deadline=None)
@given(random_config(haptic=False, duration=(2.0, 4.0), rates=(1000.0,)), st.sampled_from(("tdpa", "wave", "tank")),
       st.floats(0.5, 2.0), st.sampled_from([0.0, 0.3, 0.8]), st.sampled_from([0.0, 0.5]))
def test_long_varying_delays_loss_and_duplication(c, method, dmax, loss, dup):
    """Delays up to 2 s one way, varying from 0 (reordering), heavy loss and duplication."""
    base, ov = c
    res = run(base, ov, method, [f'network.delay={{kind="uniform", min=0.0, max={dmax}}}', f"network.loss={loss}",
                                 f"network.duplicate={dup}"])
    assert_never_generates(res, method)
