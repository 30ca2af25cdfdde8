"""The ``forcedimension`` device backend against a stub of the Force Dimension SDK, never hardware.

forcedimension-core loads the SDK's ``libdrd.so`` at import, first from
``$FDSDK/lib/release/lin-ARCH-gcc/libdrd.so.*``.  The stub (``tests/stubs/libdhd_stub.c``, plus
a generated file defining every other dhd/drd function the package binds as a failing call
that counts itself) is compiled here into such a tree; each scenario runs in a fresh
interpreter with ``FDSDK`` pointing at it, and refuses to go on unless the library
forcedimension-core loaded is the stub.  Tests skip without forcedimension-core (the
``forcedimension`` extra) or a C compiler; the missing-package test needs neither.
"""
import importlib.util
import json
import os
import platform
import re
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

STUB_C = Path(__file__).resolve().parent / "stubs" / "libdhd_stub.c"
HAVE_FDCORE = importlib.util.find_spec("forcedimension_core") is not None

PRELUDE = r'''
import ctypes, json, math, os, sys, time
import numpy as np
import forcedimension_core.runtime as rt
if not hasattr(rt._libdhd, "stub_is_dhd_stub"):
    sys.exit("forcedimension-core is not bound to the dhd stub: refusing to touch a real device")
STUB = ctypes.CDLL(os.environ["PSPM_DHD_STUB"])
from pspm.runtime.forcedimension import ForceDimensionDevice, ForceDimensionError, probe
vec3 = ctypes.c_double * 3
STUB.stub_set_refuse_above.argtypes = [ctypes.c_double]
STUB.stub_max_force.restype = ctypes.c_double
for n in ("stub_reads", "stub_forces_set", "stub_refused_sets", "stub_unimplemented"):
    getattr(STUB, n).restype = ctypes.c_long

def force():
    f = vec3()
    STUB.stub_get_force(f)
    return list(f)

def wait_for(cond, timeout=5.0):
    end = time.monotonic() + timeout
    while not cond():
        if time.monotonic() > end:
            raise TimeoutError("condition not reached")
        time.sleep(0.001)

def raised(fn):
    try:
        fn()
    except Exception as exc:
        return [type(exc).__name__, str(exc)]
    return None

def flags():
    return dict(opened=STUB.stub_opened(), force_on=STUB.stub_force_on(), misuse=STUB.stub_misuse(),
                unimplemented=STUB.stub_unimplemented(), closes=STUB.stub_closes())

out = {}
'''


def _bound_names():
    """Every dhd/drd function forcedimension-core binds (it binds them all at import)."""
    root = Path(importlib.util.find_spec("forcedimension_core").origin).parent
    names = set()
    for p in root.rglob("*.py"):
        names |= set(re.findall(r"_lib(?:dhd|drd)\.((?:dhd|drd)\w+)", p.read_text()))
    return names


@pytest.fixture(scope="session")
def stub_lib(tmp_path_factory):
    """The compiled stub, in an FDSDK tree -> (FDSDK, path of the library)."""
    if not HAVE_FDCORE:
        pytest.skip("forcedimension-core is not installed (the 'forcedimension' extra)")
    cc = shutil.which("gcc") or shutil.which("cc")
    if cc is None:
        pytest.skip("no C compiler (gcc) found: cannot build the dhd stub")
    d = tmp_path_factory.mktemp("fdsdk")
    lib_dir = d / "lib" / "release" / f"lin-{platform.machine()}-gcc"
    lib_dir.mkdir(parents=True)
    defined = set(re.findall(r"^[\w ]+?\**\s*((?:dhd|drd)\w+)\(", STUB_C.read_text(), re.M))
    missing = sorted(_bound_names() - defined)
    gen = d / "unimplemented.c"
    gen.write_text("extern long unimplemented;\nvoid stub_set_error(int);\n" + "".join(
        f"int {n}(void) {{ unimplemented++; stub_set_error(10); return -1; }}\n" for n in missing))
    lib = lib_dir / "libdrd.so.3.16.0"
    res = subprocess.run([cc, "-shared", "-fPIC", "-pthread", "-O1", "-o", str(lib), str(STUB_C), str(gen), "-lm"],
                         check=False, capture_output=True, text=True)
    assert res.returncode == 0, f"building the dhd stub failed:\n{res.stderr}"
    return d, lib


def _env(stub):
    env = dict(os.environ)
    env["FDSDK"], env["PSPM_DHD_STUB"] = str(stub[0]), str(stub[1])
    env.pop("FORCEDIM_SDK", None)
    return env


@pytest.fixture
def drive(stub_lib, tmp_path):
    def run(body):
        script = tmp_path / "driver.py"
        script.write_text(PRELUDE + textwrap.dedent(body) + "\nprint(json.dumps(out))\n")
        res = subprocess.run([sys.executable, str(script)], check=False, capture_output=True, text=True,
                             env=_env(stub_lib), timeout=120)
        assert res.returncode == 0, f"driver failed (rc {res.returncode}):\n{res.stdout}\n{res.stderr}"
        return json.loads(res.stdout.strip().splitlines()[-1])
    return run


def test_read_in_si_units_limits_and_watchdog_armed_close_cleans_up(drive):
    out = drive("""
        STUB.stub_set_state(vec3(0.0125, -0.04, 0.00725), vec3(0.1, -0.25, 0.003))   # m, m/s
        dev = ForceDimensionDevice(dof=3, max_force=4.0, watchdog=0.002)
        out["before"] = flags()
        dev.start()
        x, v, f = dev.read()
        out.update(x=x.tolist(), v=v.tolist(), f=f.tolist(), name=dev.name, during=flags(),
                   sdk_max=STUB.stub_max_force(), fw=STUB.stub_watchdog(), firmware_watchdog=dev.firmware_watchdog,
                   simulated=dev.simulated)
        # renewed at each poll, as a servo loop does (the 2 ms watchdog cuts a command left alone)
        wait_for(lambda: dev.command([1.0, -2.0, 0.5]) or force() == [1.0, -2.0, 0.5])
        out["applied"] = dev.applied.tolist()
        dev.close()
        dev.close()                                  # idempotent
        out["after"] = flags()
        out["last_force"] = force()
        d1 = ForceDimensionDevice(dof=1, max_force=4.0, watchdog=0.1)   # beyond the firmware's 31.875 ms
        with d1:
            x1, v1, _ = d1.read()
            out.update(x1=x1.tolist(), v1=v1.tolist(), fw1=STUB.stub_watchdog(),
                       firmware_watchdog1=d1.firmware_watchdog)
            wait_for(lambda: d1.command([1.5]) or force()[0] == 1.5)
            out["f1"] = force()
        out["after1"] = flags()
    """)
    assert out["before"]["opened"] == 0
    assert out["x"] == [0.0125, -0.04, 0.00725] and out["v"] == [0.1, -0.25, 0.003]   # SI: no conversion
    assert out["f"] == [0.0, 0.0, 0.0] and out["simulated"] is False and out["name"] == "stub.3"
    assert out["during"]["opened"] == 1 and out["during"]["force_on"] == 1
    assert out["sdk_max"] == 4.0                          # the SDK's own limit is set too
    assert out["fw"] == 16 and out["firmware_watchdog"] == pytest.approx(0.002)     # 2 ms / 125 us
    assert out["applied"] == [1.0, -2.0, 0.5]
    assert out["after"] == {"opened": 0, "force_on": 0, "misuse": 0, "unimplemented": 0, "closes": 1}
    assert out["last_force"] == [0.0, 0.0, 0.0]
    assert out["x1"] == [0.0125] and out["v1"] == [0.1]
    assert out["fw1"] == 255 and out["firmware_watchdog1"] == pytest.approx(0.031875)
    assert out["f1"] == [1.5, 0.0, 0.0]                  # 1 DOF: y and z render nothing
    assert out["after1"]["misuse"] == 0 and out["after1"]["unimplemented"] == 0 and out["after1"]["opened"] == 0


def test_device_not_found(drive):
    out = drive("""
        STUB.stub_set_devices(0)
        dev = ForceDimensionDevice(dof=1, max_force=3.0)
        out["err"] = raised(dev.start)
        out["flags"] = flags()
        out["read_after"] = raised(dev.read)
        out["probe"] = probe()
        STUB.stub_set_devices(2)
        out["probe2"] = probe()
        out["bad_id"] = raised(ForceDimensionDevice(dof=1, max_force=3.0, device_id=5).start)
    """)
    assert out["err"] == ["ForceDimensionError", "could not open the first Force Dimension device: "
                          "no compatible Force Dimension device found"]
    assert out["flags"]["opened"] == 0 and out["flags"]["misuse"] == 0
    assert out["read_after"][0] == "RuntimeError" and "closed" in out["read_after"][1]
    assert out["probe"] == [False, "the SDK loads, but it sees no Force Dimension device connected"]
    assert out["probe2"] == [True, "the SDK loads and sees 2 device(s)"]
    assert out["bad_id"][0] == "ForceDimensionError" and "device 5" in out["bad_id"][1]


def test_read_that_fails_mid_run_stops_with_zero_force(drive):
    out = drive("""
        dev = ForceDimensionDevice(dof=1, max_force=3.0)
        dev.start()
        dev.command([2.0])
        wait_for(lambda: force()[0] == 2.0)
        STUB.stub_fail_reads_after(6)       # 3 frames (a position and a velocity each), then the position fails
        wait_for(lambda: dev.fault is not None)
        out["err"] = raised(dev.read)
        out["force"] = force()
        frames = dev.frames
        time.sleep(0.02)
        out["frames_still"] = dev.frames == frames      # the thread stopped
        dev.close()
        out["flags"] = flags()
    """)
    assert out["err"][0] == "ForceDimensionError"
    assert "reading the position failed: communication error" in out["err"][1]
    assert out["force"] == [0.0, 0.0, 0.0] and out["frames_still"]
    assert out["flags"]["opened"] == 0 and out["flags"]["misuse"] == 0


def test_forces_refused_scaled_and_refused_by_the_sdk(drive):
    out = drive("""
        dev = ForceDimensionDevice(dof=3, max_force=2.0)
        dev.start()
        dev.command([3.0, 4.0, 0.0])                   # |f| = 5 N > 2 N: scaled, direction kept
        wait_for(lambda: force()[0] != 0.0)
        out["scaled"] = force()
        out["scaled_sat"] = dev.saturated
        dev.command([float("nan"), 0.0, 0.0])          # refused: zero force
        wait_for(lambda: force() == [0.0, 0.0, 0.0])
        out["nan"] = [dev.refused, dev.saturated, dev.applied.tolist()]
        dev.command([1.0, 0.0, 0.0])
        wait_for(lambda: force()[0] == 1.0)
        out["ok_sat"] = dev.saturated
        STUB.stub_set_refuse_above(0.5)                 # the SDK now refuses 1 N
        wait_for(lambda: dev.fault is not None)
        out["err"] = raised(dev.read)
        out["refused_sets"] = STUB.stub_refused_sets()
        dev.close()
        out["flags"] = flags()
    """)
    assert out["scaled"] == pytest.approx([1.2, 1.6, 0.0], abs=1e-12) and out["scaled_sat"] is True
    assert out["nan"] == [1, True, [0.0, 0.0, 0.0]]
    assert out["ok_sat"] is False
    assert out["err"][0] == "ForceDimensionError"
    assert "refused the force [1.0, 0.0, 0.0] N: invalid argument" in out["err"][1]
    assert out["refused_sets"] >= 1
    assert out["flags"]["opened"] == 0 and out["flags"]["misuse"] == 0


def test_watchdog_cuts_a_stale_force_and_books_where(drive):
    out = drive("""
        STUB.stub_set_state(vec3(0.01, 0.0, 0.0), vec3(0.0, 0.0, 0.0))
        dev = ForceDimensionDevice(dof=1, max_force=3.0, watchdog=0.005)
        dev.start()
        dev.command([1.0])
        out["none_yet"] = dev.take_cut() is None
        wait_for(lambda: dev.cuts == 1)                  # the loop "stalls": no command
        STUB.stub_set_state(vec3(0.02, 0.0, 0.0), vec3(0.0, 0.0, 0.0))    # moved on after the cut
        time.sleep(0.02)
        out["force"] = force()
        out["cut"] = dev.take_cut().tolist()             # where it was at the cut, not where it is
        out["again"] = dev.take_cut() is None            # reported once
        out["cuts"] = dev.cuts
        wait_for(lambda: dev.command([0.5]) or force()[0] == 0.5)      # renewed commands render again
        out["cuts_after"] = dev.cuts
        dev.close()
    """)
    assert out["none_yet"] and out["force"] == [0.0, 0.0, 0.0]
    assert out["cut"] == [0.01] and out["again"] and out["cuts"] == 1 and out["cuts_after"] >= 1


def test_runtime_registry_and_pspm_devices(stub_lib, drive):
    out = drive("""
        from pspm.runtime.devices import DEVICES
        from pspm.scenarios import resolve
        cfg = resolve("teleop-demo", ["master.force_limit=2.5", "device.watchdog=0.004"])
        dev = DEVICES["forcedimension"](cfg, 1)
        out.update(max_force=dev.max_force, watchdog=dev.watchdog, dof=dev.dof, period=dev.period)
    """)
    assert out == {"max_force": 2.5, "watchdog": 0.004, "dof": 1, "period": 0.001}
    res = subprocess.run([sys.executable, "-m", "pspm", "devices"], capture_output=True, text=True,
                         env=_env(stub_lib), timeout=120, check=False)
    assert res.returncode == 0, res.stderr
    rows = {ln.split()[0]: ln.split(None, 2)[1:] for ln in res.stdout.splitlines()}
    assert list(rows) == ["sim", "simhw", "openhaptics", "forcedimension"]
    assert rows["forcedimension"] == ["yes", "the SDK loads and sees 1 device(s)"]
    assert rows["sim"][0] == "yes"


def test_without_the_package_or_library_one_line(monkeypatch, tmp_path):
    from pspm.runtime import forcedimension as fd

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda n, *a: None if n == "forcedimension_core" else real(n, *a))
    with pytest.raises(fd.DependencyNotInstalled) as e:
        fd.ForceDimensionDevice(dof=1, max_force=1.0)
    assert str(e.value) == fd.EXTRA_MESSAGE
    assert fd.probe() == (False, fd.EXTRA_MESSAGE)
    env = dict(os.environ, FDSDK=str(tmp_path), HOME=str(tmp_path))      # no SDK anywhere it looks
    res = subprocess.run([sys.executable, "-m", "pspm", "devices"], capture_output=True, text=True, env=env,
                         timeout=120, check=False)
    assert res.returncode == 0, res.stderr
    line = next(ln for ln in res.stdout.splitlines() if ln.startswith("forcedimension"))
    assert line.split()[1] == "no"
    assert ("'forcedimension' extra" in line) if not HAVE_FDCORE else ("libdrd.so" in line and "FDSDK" in line)
