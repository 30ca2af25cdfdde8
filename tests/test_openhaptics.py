"""The ``openhaptics`` device backend against a stub of OpenHaptics' native library, never hardware.

pyOpenHaptics loads the native library at import with ``ctypes.CDLL("libHD.so")``, a bare name
that the dynamic loader resolves.  The stub (``tests/stubs/libhd_stub.c``) is compiled here with
``gcc -shared -fPIC`` and soname ``libHD.so``; each scenario runs in a fresh interpreter that
has the stub's directory on ``LD_LIBRARY_PATH`` and, first of all, loads the stub by absolute
path, so pyOpenHaptics' ``CDLL("libHD.so")`` is bound to the already loaded stub (a loaded
object matches by soname), whatever else is installed.  The driver checks that binding before
opening a device.  The stub simulates a 3-axis point (fixed, or a unit mass integrating the
rendered force) at 1 kHz in its own scheduler thread and records the force rendered.

Tests needing pyOpenHaptics skip when it is not importable (the ``openhaptics`` extra); tests
needing the stub skip when no C compiler is found.  The missing-package test needs neither.
"""
import importlib.util
import json
import os
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from pspm.runtime.openhaptics import EXTRA_MESSAGE, SWITCH_INTERVAL, DependencyNotInstalled, OpenHapticsDevice

STUB_C = Path(__file__).resolve().parent / "stubs" / "libhd_stub.c"
HAVE_PYOPENHAPTICS = importlib.util.find_spec("pyOpenHaptics") is not None
needs_pyopenhaptics = pytest.mark.skipif(
    not HAVE_PYOPENHAPTICS,
    reason="pyOpenHaptics is not installed (the 'openhaptics' extra: pip install 'pspm[openhaptics]')")

# prepended to every scenario; the scenario fills `out`, which is printed as JSON
PRELUDE = r'''
import ctypes, json, os, sys, time
import numpy as np
STUB = ctypes.CDLL(os.path.join(os.environ["PSPM_HD_STUB_DIR"], "libHD.so"))
from pspm.runtime.openhaptics import (OpenHapticsDevice, OpenHapticsError, DependencyNotInstalled,
                                      load_pyopenhaptics)
if load_pyopenhaptics().hd._lib_hd._handle != STUB._handle or not hasattr(STUB, "stub_ticks"):
    sys.exit("pyOpenHaptics is not bound to the libHD stub: refusing to touch a real device")
vec3 = ctypes.c_double * 3
STUB.stub_set_mass.argtypes = STUB.stub_set_max_force.argtypes = [ctypes.c_double]
STUB.stub_inject_error.argtypes = [ctypes.c_uint]
STUB.stub_init_name.restype = ctypes.c_char_p
STUB.stub_ticks.restype = STUB.stub_frames.restype = ctypes.c_long

def stub_state():
    p, v = vec3(), vec3()
    STUB.stub_get_state(p, v)
    return list(p), list(v)

def stub_force():
    f = vec3()
    STUB.stub_get_force(f)
    return list(f)

def stub_last_set():
    f = vec3()
    STUB.stub_get_last_set(f)
    return list(f)

def flags():
    return dict(open=STUB.stub_device_open(), force_enabled=STUB.stub_force_enabled(),
                running=STUB.stub_scheduler_running(), misuse=STUB.stub_misuse(),
                ticks=STUB.stub_ticks(), frames=STUB.stub_frames())

def wait_for(cond, timeout=10.0):
    end = time.monotonic() + timeout
    while not cond():
        if time.monotonic() > end:
            raise TimeoutError("condition not reached")
        time.sleep(0.002)

def raised(fn):
    try:
        fn()
    except Exception as exc:
        return [type(exc).__name__, str(exc)]
    return None

out = {}
'''


@pytest.fixture(scope="session")
def stub_dir(tmp_path_factory):
    """Directory holding the compiled libHD.so stub (skips without a C compiler)."""
    cc = shutil.which("gcc") or shutil.which("cc")
    if cc is None:
        pytest.skip("no C compiler (gcc) found: cannot build the libHD stub")
    d = tmp_path_factory.mktemp("libhd_stub")
    res = subprocess.run([cc, "-shared", "-fPIC", "-pthread", "-O1", "-Wl,-soname,libHD.so",
                          "-o", str(d / "libHD.so"), str(STUB_C)],
                         check=False, capture_output=True, text=True)
    assert res.returncode == 0, f"building the libHD stub failed:\n{res.stderr}"
    return d


def _run(body, lib_dir, tmp_path, stub=True):
    """Run PRELUDE + body (or body alone when stub=False) in a fresh interpreter -> `out` dict."""
    script = tmp_path / "driver.py"
    code = textwrap.dedent(body) + "\nprint(json.dumps(out))\n"
    script.write_text((PRELUDE if stub else "import json\nout = {}\n") + code)
    env = dict(os.environ)
    env["LD_LIBRARY_PATH"] = os.pathsep.join(p for p in (str(lib_dir), env.get("LD_LIBRARY_PATH")) if p)
    env["PSPM_HD_STUB_DIR"] = str(lib_dir)
    res = subprocess.run([sys.executable, str(script)], check=False, capture_output=True, text=True,
                         env=env, timeout=120)
    assert res.returncode == 0, f"driver failed (rc {res.returncode}):\n{res.stdout}\n{res.stderr}"
    return json.loads(res.stdout.strip().splitlines()[-1])


@pytest.fixture
def drive(request, tmp_path):
    """Run a scenario against the stub (skips without pyOpenHaptics or a C compiler)."""
    if not HAVE_PYOPENHAPTICS:
        pytest.skip("pyOpenHaptics is not installed (the 'openhaptics' extra: "
                    "pip install 'pspm[openhaptics]')")
    stub = request.getfixturevalue("stub_dir")
    return lambda body: _run(body, stub, tmp_path)


def test_read_converts_mm_to_m_and_close_cleans_up(drive):
    out = drive("""
        STUB.stub_set_state(vec3(12.5, -40.0, 7.25), vec3(100.0, -250.0, 3.0))   # mm, mm/s
        out["switch_before"] = sys.getswitchinterval()
        dev = OpenHapticsDevice(dof=3)
        out["before_start"] = flags()
        dev.start()
        x, v, f = dev.read()
        out.update(x=x.tolist(), v=v.tolist(), f=f.tolist(), shapes=[x.shape, v.shape, f.shape],
                   simulated=dev.simulated, dof=dev.dof, max_force=dev.max_force, model=dev.model,
                   name=STUB.stub_init_name().decode(), running=flags(),
                   switch_during=sys.getswitchinterval())
        dev.close()
        out["after_close"] = flags()
        out["switch_after"] = sys.getswitchinterval()
        out["last_set"] = stub_last_set()
    """)
    assert out["x"] == pytest.approx([0.0125, -0.040, 0.00725], rel=1e-12)
    assert out["v"] == pytest.approx([0.100, -0.250, 0.003], rel=1e-12)
    assert out["f"] == [0.0, 0.0, 0.0]
    assert out["shapes"] == [[3], [3], [3]]
    assert out["simulated"] is False and out["dof"] == 3
    assert out["max_force"] == pytest.approx(3.3)          # the stub's HD_NOMINAL_MAX_FORCE
    assert out["model"] == "pspm stub PHANTOM" and out["name"] == "Default Device"
    assert out["before_start"]["open"] == 0                # construction opens nothing
    run = out["running"]
    assert run["open"] == 1 and run["force_enabled"] == 1 and run["running"] == 1 and run["frames"] >= 1
    done = out["after_close"]
    assert (done["open"], done["force_enabled"], done["running"], done["misuse"]) == (0, 0, 0, 0)
    assert out["last_set"] == [0.0, 0.0, 0.0]               # the last frame rendered zero force
    assert out["switch_during"] <= SWITCH_INTERVAL and out["switch_after"] == out["switch_before"]


def test_commanded_force_reaches_the_device_and_is_clipped(drive):
    out = drive("""
        dev = OpenHapticsDevice(dof=3)
        dev.start()
        dev.command(np.array([0.5, -1.0, 0.25]))
        wait_for(lambda: stub_force() == [0.5, -1.0, 0.25])
        out["small"] = [stub_force(), dev.saturated]
        dev.command([3.0, 4.0, 0.0])                       # |f| = 5 N > 3.3 N nominal
        wait_for(lambda: stub_force()[1] != -1.0)
        out["big"] = [stub_force(), dev.saturated]
        out["bad_shape"] = raised(lambda: dev.command([1.0, 2.0]))
        dev.close()

        dev = OpenHapticsDevice(dof=3, max_force=1.0, device_name="PHANTOM 1")
        dev.start()
        out["name"] = STUB.stub_init_name().decode()
        out["max_force"] = dev.max_force
        dev.command([3.0, 4.0, 0.0])
        wait_for(lambda: stub_force()[0] != 0.0)
        out["limited"] = [stub_force(), dev.saturated]
        dev.command([float("nan"), 0.0, 0.0])
        wait_for(lambda: stub_force() == [0.0, 0.0, 0.0])
        out["nan"] = [stub_force(), dev.saturated]
        dev.command([0.0, 0.0, -0.5])
        wait_for(lambda: stub_force() == [0.0, 0.0, -0.5])
        dev.close()
        out["after_close"] = [stub_force(), stub_last_set(), flags()]
    """)
    assert out["small"] == [[0.5, -1.0, 0.25], False]
    big, sat = out["big"]
    assert big == pytest.approx([3.3 * 0.6, 3.3 * 0.8, 0.0]) and sat is True
    assert out["bad_shape"][0] == "ValueError"
    assert out["name"] == "PHANTOM 1" and out["max_force"] == 1.0
    limited, sat = out["limited"]
    assert limited == pytest.approx([0.6, 0.8, 0.0]) and sat is True
    assert out["nan"] == [[0.0, 0.0, 0.0], True]
    force, last_set, fl = out["after_close"]
    assert force == [0.0, 0.0, 0.0] and last_set == [0.0, 0.0, 0.0] and fl["misuse"] == 0


def test_watchdog_stops_rendering_a_stale_command(drive):
    """With a watchdog, a command not renewed within it is rendered as zero force from the next
    servo frame on, until the next command; the frame's position is reported once as the cut.
    Without one (the class default), a command is rendered until the next.  (Sleeps here only
    wait for the stub's scheduler thread; no time is asserted.)"""
    out = drive("""
        STUB.stub_set_state(vec3(3.0, 0.0, 0.0), vec3(0.0, 0.0, 0.0))   # mm
        dev = OpenHapticsDevice(dof=1, watchdog=0.01)
        dev.start()
        dev.command([0.5])
        out["applied"] = dev.applied.tolist()
        wait_for(lambda: dev.cuts == 1)                    # not renewed for 10 ms: cut
        wait_for(lambda: stub_last_set() == [0.0, 0.0, 0.0])
        cut = dev.take_cut()
        out["cut"] = None if cut is None else cut.tolist()
        out["again"] = dev.take_cut()
        time.sleep(0.05)
        out["still_cut"] = [stub_last_set(), dev.cuts]
        dev.command([-0.25])                               # renewed: rendered again
        wait_for(lambda: stub_last_set()[0] == -0.25 or dev.cuts == 2)
        out["renewed"] = [stub_last_set()[0], dev.cuts]
        dev.close()
        dev = OpenHapticsDevice(dof=1)
        dev.start()
        dev.command([0.5])
        time.sleep(0.05)
        out["no_watchdog"] = [stub_last_set(), dev.cuts, dev.take_cut()]
        dev.close()
        out["bad"] = raised(lambda: OpenHapticsDevice(watchdog=-1.0))
    """)
    assert out["applied"] == [0.5]
    assert out["cut"] == pytest.approx([0.003], rel=1e-12) and out["again"] is None
    assert out["still_cut"] == [[0.0, 0.0, 0.0], 1]
    # rendered again (or, on a host that stalled the test for 10 ms, cut again: counted)
    assert out["renewed"] == [-0.25, 1] or out["renewed"][1] == 2
    assert out["no_watchdog"] == [[0.5, 0.0, 0.0], 0, None]
    assert out["bad"][0] == "ValueError" and "watchdog" in out["bad"][1]


def test_one_dof_unit_mass_moves_along_x(drive):
    out = drive("""
        STUB.stub_set_mass(1.0)                            # kg: the stub integrates the rendered force
        dev = OpenHapticsDevice()                          # dof=1 -> the x axis
        dev.start()
        dev.command([0.5])
        wait_for(lambda: stub_state()[0][0] > 1.0)         # moved more than 1 mm
        STUB.stub_set_paused(1)                            # freeze: no physics, no callbacks
        ticks = -1
        while ticks != dev.ticks:                          # let an in-flight callback finish
            ticks = dev.ticks
            time.sleep(0.05)
        x, v, f = dev.read()
        p, pv = stub_state()
        out.update(x=x.tolist(), v=v.tolist(), f=f.tolist(), p=p, pv=pv, force=stub_force(),
                   saturated=dev.saturated)
        STUB.stub_set_paused(0)
        dev.close()
        out["flags"] = flags()
    """)
    assert len(out["x"]) == len(out["v"]) == len(out["f"]) == 1
    assert out["x"][0] == pytest.approx(out["p"][0] * 1e-3, rel=1e-12) and out["x"][0] > 1e-3
    assert out["v"][0] == pytest.approx(out["pv"][0] * 1e-3, rel=1e-12) and out["v"][0] > 0
    assert out["p"][1:] == [0.0, 0.0] and out["pv"][1:] == [0.0, 0.0]
    assert out["force"] == [0.5, 0.0, 0.0] and out["saturated"] is False and out["f"] == [0.0]
    assert out["flags"]["running"] == 0 and out["flags"]["misuse"] == 0


def test_context_manager_and_idempotent_close(drive):
    out = drive("""
        fresh = OpenHapticsDevice()
        fresh.close(); fresh.close()                       # never started: no HD calls
        out["fresh"] = flags()
        out["fresh_read"] = raised(fresh.read)
        with OpenHapticsDevice(dof=3) as dev:
            out["inside"] = [dev.read()[0].tolist(), flags()["running"]]
        out["exited"] = flags()
        dev.close(); dev.close()
        out["closed"] = flags()
        out["read_after"] = raised(dev.read)
        out["restart"] = raised(dev.start)
    """)
    assert out["fresh"]["open"] == 0 and out["fresh"]["ticks"] == 0
    assert out["fresh_read"][0] == "RuntimeError"
    assert out["inside"] == [[0.0, 0.0, 0.0], 1]
    for fl in (out["exited"], out["closed"]):
        assert (fl["open"], fl["force_enabled"], fl["running"], fl["misuse"]) == (0, 0, 0, 0)
    assert out["read_after"][0] == "RuntimeError" and out["restart"][0] == "RuntimeError"


def test_device_not_found_and_device_fault_are_clear_errors(drive):
    out = drive("""
        STUB.stub_set_fail_init(1)
        dev = OpenHapticsDevice(device_name="Left Touch")
        out["init"] = raised(dev.start)
        out["init_flags"] = flags()
        dev.close()
        STUB.stub_set_fail_init(0)

        dev = OpenHapticsDevice(dof=3)
        dev.start()
        STUB.stub_inject_error(0x0300)                     # HD_DEVICE_FAULT
        wait_for(lambda: dev.fault is not None)
        out["fault"] = raised(dev.read)
        out["errors"] = [dev.hd_errors, dev.last_hd_error]
        dev.close()
        out["fault_flags"] = flags()
    """)
    kind, msg = out["init"]
    assert kind == "OpenHapticsError" and "Left Touch" in msg and "HD_DEVICE_FAULT" in msg
    assert out["init_flags"]["running"] == 0 and out["init_flags"]["misuse"] == 0
    kind, msg = out["fault"]
    assert kind == "OpenHapticsError" and "HD_DEVICE_FAULT" in msg
    assert out["errors"] == [1, 0x0300]
    fl = out["fault_flags"]
    assert (fl["open"], fl["force_enabled"], fl["running"], fl["misuse"]) == (0, 0, 0, 0)


@needs_pyopenhaptics
def test_missing_native_library_names_libhd(tmp_path):
    empty = tmp_path / "no_libhd"
    empty.mkdir()
    out = _run("""
        from pspm.runtime.openhaptics import OpenHapticsDevice, DependencyNotInstalled
        try:
            OpenHapticsDevice()
            out["found"] = True
        except DependencyNotInstalled as exc:
            out.update(msg=str(exc), is_import_error=isinstance(exc, ImportError),
                       cause=type(exc.__cause__).__name__)
    """, empty, tmp_path, stub=False)
    if out.get("found"):
        pytest.skip("a real libHD.so is installed on this machine: cannot simulate its absence")
    assert out["is_import_error"] and out["cause"] == "OSError"
    assert "libHD" in out["msg"] and "LD_LIBRARY_PATH" in out["msg"] and "OpenHaptics" in out["msg"]
    assert "\n" not in out["msg"]


def test_missing_package_names_the_extra(monkeypatch):
    for name in ("pyOpenHaptics", "pyOpenHaptics.hd", "pyOpenHaptics.hd_callback",
                 "pyOpenHaptics.hd_define", "pyOpenHaptics.hdu_matrix"):
        monkeypatch.setitem(sys.modules, name, None)       # makes `import` fail as if absent
    with pytest.raises(DependencyNotInstalled) as info:
        OpenHapticsDevice(dof=3)
    assert isinstance(info.value, ImportError)
    assert str(info.value) == EXTRA_MESSAGE
    assert "pip install 'pspm[openhaptics]'" in str(info.value)
    assert isinstance(info.value.__cause__, ModuleNotFoundError)


def test_arguments_are_checked_before_any_import(monkeypatch):
    monkeypatch.setitem(sys.modules, "pyOpenHaptics", None)
    with pytest.raises(ValueError, match="dof"):
        OpenHapticsDevice(dof=2)
    with pytest.raises(ValueError, match="max_force"):
        OpenHapticsDevice(max_force=-1.0)


def test_side_with_openhaptics_and_no_libhd_is_a_one_line_error(tmp_path):
    """`pspm side ... --device openhaptics` without the native library (or the extra): exit 2,
    one line naming what is missing, nothing written."""
    import ctypes.util

    if ctypes.util.find_library("HD"):
        pytest.skip("a real libHD is installed here")
    out = tmp_path / "side"
    env = dict(os.environ, PSPM_KEY="ab" * 32, LD_LIBRARY_PATH="")
    p = subprocess.run([sys.executable, "-m", "pspm", "side", "master", "contact", "--bind", "127.0.0.1:0",
                        "--peer", "127.0.0.1:9", "--out", str(out), "--device", "openhaptics"],
                       capture_output=True, text=True, env=env, timeout=60)
    assert p.returncode == 2, p.stderr
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("pspm: error:")
    assert "libHD" in lines[0] or "openhaptics" in lines[0]
    assert not out.exists()
