"""PHANTOM / Touch devices through the ``pyOpenHaptics`` package (optional extra ``openhaptics``).

``OpenHapticsDevice(dof=1, device_name=None, max_force=None)`` implements the runtime's device
interface (``simulated``, ``dof``, ``start``, ``read``, ``command``, ``close``, context manager)
on top of OpenHaptics' HD API as wrapped by pyOpenHaptics:

- ``start()`` initialises the device (``hdInitDevice``), reads its nominal maximum force, enables
  force output, schedules one asynchronous servo callback and starts the HD scheduler, then waits
  for the first servo tick so that ``read()`` has a sample.
- The servo callback runs in the HD scheduler thread (about 1 kHz): inside one HD frame it reads
  ``HD_CURRENT_POSITION`` [mm] and ``HD_CURRENT_VELOCITY`` [mm/s] and sets ``HD_CURRENT_FORCE``
  [N] to the last command (through the library handle pyOpenHaptics loaded, with calls that keep
  the GIL: see ``_bind_servo_calls``).  The sample and the command are exchanged with the servo
  loop under a lock; the loop never calls into libHD itself.
- ``read()`` -> ``(x [m], v [m/s], f [N])`` of shape ``(dof,)``; ``f`` is zeros (a PHANTOM has no
  force sensor).  A 1-DOF device uses the x axis; y and z render no force.
- ``command(tau)`` stores the force [N] to render until the next command, scaled down (direction
  kept) to ``max_force``: the smaller of the argument and the device's ``HD_NOMINAL_MAX_FORCE``.
  ``saturated`` tells whether the last command was scaled; a non-finite command renders zero
  force (and counts as saturated).
- ``close()`` renders zero force for a last tick, stops the scheduler, disables force output and
  the device.  Idempotent; a failed ``start()`` cleans up the same way.
- The watchdog (``watchdog`` [s], the runtime passes ``device.watchdog``; 0: none): a servo
  callback that finds the last command older than that renders zero force instead, until the
  next command, and records the position it read in that frame (``take_cut()``, once; ``cuts``
  counts them), so the side books the force as it was applied.  This covers a servo loop that
  stalls while the HD scheduler runs on (the process preempted or blocked outside Python's
  lock); a stall that holds the interpreter lock holds the callback too, and then only the
  device's own safety (OpenHaptics has no host-set watchdog) stands between the robot and the
  force set in the last frame.

HD errors drained in the callback are counted in ``hd_errors`` (``last_hd_error`` is the code);
a device error (codes 0x300-0x3ff: fault, communication, timer) stops the callback and the next
``read()`` raises :class:`OpenHapticsError`.  While a device is open the interpreter's thread
switch interval is lowered to 0.1 ms so that the scheduler thread's callback gets the GIL every
servo period even while the servo loop spins; ``close()`` restores it.

pyOpenHaptics is imported lazily (at construction).  Missing package, or a package whose import
cannot load the native library (it runs ``ctypes.CDLL("libHD.so")`` at import, ``HD.dll`` on
Windows, so the library is found by the dynamic loader: ``LD_LIBRARY_PATH`` or the system
library paths), raise :class:`DependencyNotInstalled` (an ``ImportError``).
"""
from __future__ import annotations

import contextlib
import ctypes
import io
import math
import sys
import threading
import time

import numpy as np

from pspm.extras import MissingExtra
from pspm.runtime.servo_device import ServoThreadDevice

__all__ = ["DependencyNotInstalled", "OpenHapticsDevice", "OpenHapticsError"]

EXTRA_MESSAGE = "the openhaptics device needs the 'openhaptics' extra: pip install 'pspm[openhaptics]'"

#: used when the device reports no usable HD_NOMINAL_MAX_FORCE [N] (a Touch's nominal peak)
FALLBACK_MAX_FORCE = 3.3
#: seconds start() waits for the first servo tick, close() for the last (zero-force) one
FIRST_TICK_TIMEOUT = 2.0
LAST_TICK_TIMEOUT = 0.1
#: thread switch interval while a device is open [s]: the longest the HD scheduler thread waits
#: for the GIL when its servo callback starts while the servo loop spins
SWITCH_INTERVAL = 0.0001

_HD_SUCCESS = 0
_HD_INVALID_HANDLE = 0xFFFFFFFF
_HD_DEVICE_ERRORS = range(0x0300, 0x0400)
_HD_ERROR_NAMES = {
    0x0100: "HD_INVALID_ENUM", 0x0101: "HD_INVALID_VALUE", 0x0103: "HD_INVALID_OPERATION",
    0x0104: "HD_BAD_HANDLE", 0x0200: "HD_WARM_MOTORS", 0x0201: "HD_EXCEEDED_MAX_FORCE",
    0x0202: "HD_EXCEEDED_MAX_FORCE_IMPULSE", 0x0203: "HD_EXCEEDED_MAX_VELOCITY",
    0x0204: "HD_FORCE_ERROR", 0x0300: "HD_DEVICE_FAULT", 0x0301: "HD_DEVICE_ALREADY_INITIATED",
    0x0302: "HD_COMM_ERROR", 0x0303: "HD_COMM_CONFIG_ERROR", 0x0304: "HD_TIMER_ERROR",
    0x0400: "HD_ILLEGAL_BEGIN", 0x0401: "HD_ILLEGAL_END", 0x0402: "HD_FRAME_ERROR",
    0x0500: "HD_INVALID_PRIORITY", 0x0501: "HD_SCHEDULER_FULL", 0x0600: "HD_INVALID_LICENSE",
}
#: what the adapter uses from pyOpenHaptics (all present in 1.0.x)
_REQUIRED = {
    "hd": ("_lib_hd", "_get_doublev", "_get_error", "init_device", "get_model", "get_vendor",
           "enable_force", "start_scheduler", "stop_scheduler", "close_device"),
    "hd_callback": ("hdAsyncSheduler",),
    "hd_define": ("HDCallbackCode", "HDenum", "HHD", "HDErrorInfo", "HD_CALLBACK_DONE",
                  "HD_CALLBACK_CONTINUE", "HD_CURRENT_POSITION", "HD_CURRENT_VELOCITY",
                  "HD_CURRENT_FORCE", "HD_NOMINAL_MAX_FORCE", "HD_FORCE_OUTPUT"),
}



class DependencyNotInstalled(MissingExtra):
    """pyOpenHaptics or the OpenHaptics native library (libHD) is not available (``pspm.extras.MissingExtra``
    under its old name)."""

    extra = "openhaptics"


class OpenHapticsError(RuntimeError):
    """The HD library reported a failure (device not found, device fault, scheduler did not run)."""


def hd_error_name(code):
    """'HD_DEVICE_FAULT (0x0300)' for an HD error code."""
    return f"{_HD_ERROR_NAMES.get(code, 'HD error')} (0x{code:04x})"


def _native_message(exc):
    if sys.platform == "win32":
        where = "put the directory holding HD.dll on PATH"
    else:
        where = ("put the directory holding libHD.so on LD_LIBRARY_PATH (e.g. "
                 "LD_LIBRARY_PATH=/usr/lib/OpenHaptics:$LD_LIBRARY_PATH) before starting Python")
    return (f"the openhaptics device needs the OpenHaptics native library libHD (3D Systems "
            f"OpenHaptics and the device driver), which pyOpenHaptics could not load ({exc}): "
            f"install OpenHaptics and {where}")


def load_pyopenhaptics():
    """Import pyOpenHaptics -> namespace of its modules; DependencyNotInstalled if unavailable."""
    try:
        from pyOpenHaptics import hd, hd_callback, hd_define  # hd loads libHD
    except OSError as exc:
        raise DependencyNotInstalled(_native_message(exc), name="pyOpenHaptics") from exc
    except ImportError as exc:
        raise DependencyNotInstalled(EXTRA_MESSAGE, name="pyOpenHaptics") from exc
    mods = {"hd": hd, "hd_callback": hd_callback, "hd_define": hd_define}
    for mod, names in _REQUIRED.items():
        missing = [n for n in names if not hasattr(mods[mod], n)]
        if missing:
            if mod == "hd" and "_lib_hd" in missing:   # platform without a libHD loader branch
                raise DependencyNotInstalled(_native_message(f"not supported on {sys.platform}"),
                                             name="pyOpenHaptics")
            raise DependencyNotInstalled(f"{EXTRA_MESSAGE} (the installed pyOpenHaptics lacks "
                                         f"pyOpenHaptics.{mod}.{', '.join(missing)})",
                                         name="pyOpenHaptics")
    return type("PyOpenHaptics", (), mods)


class OpenHapticsDevice(ServoThreadDevice):
    """A PHANTOM/Touch device as a runtime device (see the module docstring).

    Parameters
    ----------
    dof : {1, 3}
        Axes used: 3 = the device's Cartesian x, y, z; 1 = x only (y, z render no force).
    device_name : str, optional
        OpenHaptics device name (as configured with Touch Setup); default "Default Device".
    max_force : float, optional
        Limit on the rendered force magnitude [N]; never above the device's nominal maximum
        (``HD_NOMINAL_MAX_FORCE``), which is the limit when omitted.
    watchdog : float, optional
        A command older than this [s] is no longer rendered (zero force until the next one);
        0 (the default of the class): none.

    Raises
    ------
    DependencyNotInstalled
        pyOpenHaptics is not installed, or it cannot load the native library libHD.

    Attributes
    ----------
    simulated : bool
        False: real hardware (the servo loop skips missed ticks, integrates measured dt).
    saturated : bool
        Whether the last ``command`` was scaled down to ``max_force`` (or was non-finite).
    ticks, last_update : int, float or None
        Servo callbacks completed, and ``time.monotonic()`` of the latest sample.
    hd_errors, last_hd_error, fault : int, int or None, str or None
        HD errors seen in the servo callback, the last code, and why the callback stopped.
    cuts : int
        Commands the watchdog stopped rendering.
    """

    simulated = False

    _Error = OpenHapticsError
    _name = "OpenHapticsDevice"

    def __init__(self, dof=1, *, device_name=None, max_force=None, watchdog=0.0):
        if dof not in (1, 3):
            raise ValueError(f"dof must be 1 or 3 (a PHANTOM renders 3 Cartesian axes), not {dof!r}")
        if max_force is not None and not (math.isfinite(max_force) and max_force > 0):
            raise ValueError(f"max_force must be a positive finite force [N], not {max_force!r}")
        if not (isinstance(watchdog, (int, float)) and math.isfinite(watchdog) and watchdog >= 0):
            raise ValueError(f"watchdog must be a finite time >= 0 [s], not {watchdog!r}")
        self.watchdog = float(watchdog)
        self.cuts = 0
        self._t_cmd = None             # time.monotonic() of the last command
        self._cut = None               # position [m] read in the frame of the latest cut, not yet taken
        self._cutting = False          # the last command is no longer rendered
        self._applied = np.zeros(int(dof))
        self.dof = int(dof)
        self.device_name = "Default Device" if device_name is None else str(device_name)
        self._max_force_arg = None if max_force is None else float(max_force)
        self._oh = load_pyopenhaptics()
        self.max_force = self._max_force_arg if self._max_force_arg is not None else FALLBACK_MAX_FORCE
        self.saturated = False
        self.model = self.vendor = None
        self.ticks = 0                 # servo callbacks completed
        self.last_update = None        # time.monotonic() of the latest sample
        self.hd_errors = 0
        self.last_hd_error = None
        self.fault = None              # message once the callback stopped on an error
        self._lock = threading.Lock()
        self._first_tick = threading.Event()
        self._stopped = threading.Event()
        self._x = (0.0, 0.0, 0.0)      # m
        self._v = (0.0, 0.0, 0.0)      # m/s
        self._cmd = (0.0, 0.0, 0.0)    # N
        self._stopping = False
        self._handle = None
        self._state = "new"            # new -> started -> closed
        self._scheduler_started = False
        self._saved_switch_interval = None
        self._callback = None          # keep the ctypes callback alive while scheduled
        self._hd_gil = None            # libHD calls of the servo callback (see _bind_servo_calls)
        self._buf = [(ctypes.c_double * 3)() for _ in range(3)]   # position, velocity, force

    # ---- context manager ----------------------------------------------------------------
    # ---- lifecycle --------------------------------------------------------------------------
    def _open(self):
        oh = self._oh
        hd, d = oh.hd, oh.hd_define
        self._drain_errors()           # stale errors from earlier users of the library
        with contextlib.redirect_stdout(io.StringIO()):   # pyOpenHaptics prints progress
            handle = hd.init_device(self.device_name)
        errors = self._drain_errors()
        if handle is None or handle == _HD_INVALID_HANDLE or errors:
            why = ", ".join(map(hd_error_name, errors)) or "invalid handle"
            raise OpenHapticsError(f"could not initialise haptic device {self.device_name!r}: {why}")
        self._handle = int(handle)
        try:
            self.model, self.vendor = hd.get_model(), hd.get_vendor()
        except (AttributeError, UnicodeDecodeError):      # NULL or odd strings: informational only
            pass
        nominal = hd._get_doublev(d.HD_NOMINAL_MAX_FORCE, ctypes.c_double).value
        if self._drain_errors() or not (math.isfinite(nominal) and nominal > 0):
            nominal = FALLBACK_MAX_FORCE
        self.max_force = nominal if self._max_force_arg is None else min(self._max_force_arg, nominal)

        self._saved_switch_interval = sys.getswitchinterval()
        sys.setswitchinterval(min(self._saved_switch_interval, SWITCH_INTERVAL))
        self._bind_servo_calls()
        self._callback = ctypes.CFUNCTYPE(d.HDCallbackCode, ctypes.POINTER(ctypes.c_void_p))(self._servo)
        with contextlib.redirect_stdout(io.StringIO()):
            hd.enable_force()
        oh.hd_callback.hdAsyncSheduler(self._callback)
        hd.start_scheduler()
        self._scheduler_started = True
        if not self._first_tick.wait(FIRST_TICK_TIMEOUT):
            raise OpenHapticsError(self.fault or f"the HD scheduler ran no servo tick within "
                                   f"{FIRST_TICK_TIMEOUT:g} s for device {self.device_name!r}")
        if self.fault:
            raise OpenHapticsError(self.fault)

    def _shutdown(self):
        """Zero force, stop the scheduler, disable forces and the device; never raises."""
        oh = self._oh
        with self._lock:
            self._cmd = (0.0, 0.0, 0.0)
            self._stopping = True
        if self._scheduler_started:
            self._stopped.wait(LAST_TICK_TIMEOUT)          # the callback renders zero force, ends
            with contextlib.suppress(Exception):
                oh.hd.stop_scheduler()
            self._scheduler_started = False
        if self._handle is not None:
            with contextlib.suppress(Exception):
                lib = oh.hd._lib_hd
                lib.hdDisable.argtypes = [oh.hd_define.HDenum]
                lib.hdDisable.restype = None
                lib.hdDisable(oh.hd_define.HD_FORCE_OUTPUT)
            with contextlib.suppress(Exception):
                oh.hd.close_device(self._handle)
            self._handle = None
            with contextlib.suppress(Exception):
                self._drain_errors()
        if self._saved_switch_interval is not None:
            sys.setswitchinterval(self._saved_switch_interval)
            self._saved_switch_interval = None

    # ---- servo loop side --------------------------------------------------------------------
    # ---- HD scheduler thread ----------------------------------------------------------------
    def _drain_errors(self, get_error=None, limit=16):
        """Pop the HD error stack -> list of error codes."""
        get_error = get_error or self._oh.hd._get_error
        codes = []
        for _ in range(limit):
            code = int(get_error().errorCode)
            if code == _HD_SUCCESS:
                break
            codes.append(code)
        return codes

    def _bind_servo_calls(self):
        """The servo callback's libHD calls, through the library pyOpenHaptics loaded.

        They go through a ``ctypes.PyDLL`` view of the same library handle, which keeps the GIL
        during each call: pyOpenHaptics' ``CDLL`` releases the GIL at every call, so a callback
        making its half dozen calls that way would wait for the GIL again after each one while
        the servo loop runs, instead of once on entry (and its per-call argtypes setting would
        triple the callback's cost).  The calls are short, non-blocking HD state
        accesses in the scheduler thread.
        """
        d = self._oh.hd_define
        lib = ctypes.PyDLL(self._oh.hd._lib_hd._name, handle=self._oh.hd._lib_hd._handle)
        vec = ctypes.POINTER(ctypes.c_double)
        for name, argtypes, restype in (("hdBeginFrame", [d.HHD], None), ("hdEndFrame", [d.HHD], None),
                                        ("hdGetDoublev", [d.HDenum, vec], None),
                                        ("hdSetDoublev", [d.HDenum, vec], None),
                                        ("hdGetError", [], d.HDErrorInfo)):
            fn = getattr(lib, name)
            fn.argtypes, fn.restype = argtypes, restype
        self._hd_gil = lib

    def _servo(self, _user_data):
        d = self._oh.hd_define
        in_frame = False
        try:
            lib, (p, v, f) = self._hd_gil, self._buf
            lib.hdBeginFrame(self._handle)
            in_frame = True
            lib.hdGetDoublev(d.HD_CURRENT_POSITION, p)           # mm
            lib.hdGetDoublev(d.HD_CURRENT_VELOCITY, v)           # mm/s
            t_frame = time.monotonic()
            with self._lock:
                f[0], f[1], f[2] = self._cmd                     # N
                stopping = self._stopping
                if (self.watchdog > 0.0 and self._t_cmd is not None and t_frame - self._t_cmd > self.watchdog
                        and (f[0] or f[1] or f[2])):
                    f[0] = f[1] = f[2] = 0.0                     # a stale command: no force
                    if not self._cutting:
                        self._cutting = True
                        self.cuts += 1
                        self._cut = (p[0] * 1e-3, p[1] * 1e-3, p[2] * 1e-3)
            lib.hdSetDoublev(d.HD_CURRENT_FORCE, f)
            lib.hdEndFrame(self._handle)
            in_frame = False
            errors = self._drain_errors(lib.hdGetError)
            now = time.monotonic()
            fatal = [c for c in errors if c in _HD_DEVICE_ERRORS]
            with self._lock:
                self._x = (p[0] * 1e-3, p[1] * 1e-3, p[2] * 1e-3)
                self._v = (v[0] * 1e-3, v[1] * 1e-3, v[2] * 1e-3)
                self.last_update = now
                self.ticks += 1
                if errors:
                    self.hd_errors += len(errors)
                    self.last_hd_error = errors[-1]
                if fatal:
                    self.fault = (f"haptic device {self.device_name!r} stopped: "
                                  f"{', '.join(map(hd_error_name, fatal))}")
            self._first_tick.set()
            if fatal or stopping:
                self._stopped.set()
                return d.HD_CALLBACK_DONE
            return d.HD_CALLBACK_CONTINUE
        except BaseException as exc:  # noqa: BLE001 -- nothing may unwind into libHD
            if in_frame:
                with contextlib.suppress(Exception):
                    self._hd_gil.hdEndFrame(self._handle)
            with self._lock:
                self.fault = f"haptic device {self.device_name!r} servo callback failed: {exc!r}"
            self._first_tick.set()
            self._stopped.set()
            return d.HD_CALLBACK_DONE
