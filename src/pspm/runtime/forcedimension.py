"""Force Dimension devices (omega, sigma, delta, Novint Falcon) through ``forcedimension-core``
(the SDK's ``dhd`` API; optional extra ``forcedimension``).

``ForceDimensionDevice(dof=1, max_force=F, device_id=None, watchdog=0.0)`` implements the
runtime's device interface (``simulated``, ``dof``, ``start``, ``read``, ``command``, ``applied``,
``take_cut``, ``close``, context manager), with the shape of the OpenHaptics backend
(``pspm.runtime.openhaptics``):

- ``start()`` opens the device (``dhdOpen``, or ``dhdOpenID(device_id)``), sets the SDK's own
  force limit to ``max_force`` (``dhdSetMaxForce``), enables forces, arms the device's firmware
  watchdog (``dhdSetWatchdog``, in units of 125 us, at most 255 units = 31.875 ms) and starts one
  servo thread, then waits for its first frame so that ``read()`` has a sample.
- The servo thread (``rate`` [Hz], default 1 kHz) owns the device: every frame it reads
  ``dhdGetPosition`` [m] and ``dhdGetLinearVelocity`` [m/s] (the SDK's own estimator) and sets
  ``dhdSetForce`` [N] to the last command.  The sample and the command are exchanged with the
  servo loop under a lock; the loop never calls into the SDK itself.  The dhd API is in SI units
  already: nothing is converted (OpenHaptics' is in mm).
- ``read()`` -> ``(x [m], v [m/s], f [N])`` of shape ``(dof,)``; ``f`` is zeros (no force
  sensor).  A 1-DOF device uses the x axis; y and z render no force.
- ``command(tau)`` stores the force [N] to render until the next command, scaled down (direction
  kept) to ``max_force``; a non-finite command is refused: zero force is rendered (``refused``
  counts it, ``saturated`` is set).  ``saturated`` tells whether the last command was scaled or
  refused; ``sdk_saturated`` counts frames where the SDK itself reported ``MOTOR_SATURATED``.
- The watchdog (``watchdog`` [s]; the runtime passes ``device.watchdog``; 0: none), twice:
  the servo thread renders zero force once the last command is older than ``watchdog`` and
  records the position it read in that frame (``take_cut()``, once; ``cuts`` counts them), so
  the side books the force as it was applied, held up to the cut, none after; and the device's
  firmware cuts the force by itself when no force command reaches it for
  ``firmware_watchdog`` [s] (the watchdog rounded up to 125 us units, at most 31.875 ms; None
  if the device has no firmware watchdog), which also covers a stall of the whole process (the
  servo thread included).  After a firmware cut the thread's first frame records the cut, at
  the position it then reads: the motion between the firmware's cut and that frame was free
  (no force acted), so the side then books the held force over a little more motion than it
  acted on.
- A failed read (``dhdGetPosition`` or ``dhdGetLinearVelocity`` returning -1; a velocity
  ``TIMEOUT`` of the SDK's estimator, which needs two position updates in its window, only keeps
  the last velocity) or a force the SDK refuses (``dhdSetForce`` returning -1) stops the thread
  after one last zero-force command, and the next ``read()`` raises :class:`ForceDimensionError`
  with the SDK's message.
- ``close()`` renders zero force, stops the thread, disables forces and closes the device.
  Idempotent; a failed ``start()`` cleans up the same way.

forcedimension-core is imported lazily (at construction).  It loads the SDK's native library
(``libdrd.so``, which holds the dhd API) at import, from ``$FDSDK/lib/release/lin-ARCH-gcc/``,
``~/.local/lib`` or ``/usr/local/lib``; a missing package or library raises
:class:`DependencyNotInstalled` (a ``pspm.extras.MissingExtra``: one line, exit 2 from the command
line).
"""
from __future__ import annotations

import contextlib
import importlib.util
import io
import math
import sys
import threading
import time

import numpy as np

from pspm.extras import MissingExtra
from pspm.runtime.servo_device import ServoThreadDevice

__all__ = ["DependencyNotInstalled", "ForceDimensionDevice", "ForceDimensionError", "load_forcedimension",
           "probe"]

EXTRA_MESSAGE = ("the forcedimension device needs the 'forcedimension' extra: "
                 "pip install 'pspm[forcedimension]'")
#: the firmware watchdog's unit [s] and its largest count (dhdSetWatchdog takes an unsigned char)
WATCHDOG_UNIT, WATCHDOG_MAX_UNITS = 125e-6, 255
FIRST_FRAME_TIMEOUT = 2.0
SWITCH_INTERVAL = 0.0001          # as for OpenHaptics: the servo thread gets the GIL every period
_MOTOR_SATURATED = 2              # forcedimension_core.constants.MOTOR_SATURATED
_TIMEOUT = 7                      # forcedimension_core.constants.ErrorNum.TIMEOUT


class DependencyNotInstalled(MissingExtra):
    """forcedimension-core or the Force Dimension SDK's native library is not available
    (``pspm.extras.MissingExtra``: one line, exit 2 from the command line)."""

    extra = "forcedimension"


class ForceDimensionError(OSError):
    """The SDK reported a failure: no device found, a read that failed, a force it refused."""


def _native_message(detail):
    return ("the forcedimension device needs the Force Dimension SDK's native library libdrd.so, "
            f"which forcedimension-core could not load{detail}: install the SDK and set FDSDK to its "
            "directory (or put libdrd.so in ~/.local/lib or /usr/local/lib)")


def load_forcedimension():
    """Import forcedimension-core -> (dhd, dhd.expert); DependencyNotInstalled if unavailable."""
    if importlib.util.find_spec("forcedimension_core") is None:
        raise DependencyNotInstalled(EXTRA_MESSAGE)
    said = io.StringIO()
    try:
        with contextlib.redirect_stderr(said):     # it writes its search's complaints to stderr
            import forcedimension_core.dhd as dhd
            from forcedimension_core.dhd import expert
    except (ImportError, OSError) as exc:
        why = " ".join(said.getvalue().split()) or str(exc)
        raise DependencyNotInstalled(_native_message(f" ({why})")) from exc
    return dhd, expert


def probe():
    """(can run, why) of this backend on this machine, without opening a device."""
    try:
        dhd, _ = load_forcedimension()
    except DependencyNotInstalled as exc:
        return False, str(exc)
    n = dhd.getDeviceCount()
    if n <= 0:
        return False, "the SDK loads, but it sees no Force Dimension device connected"
    return True, f"the SDK loads and sees {n} device(s)"


class ForceDimensionDevice(ServoThreadDevice):
    """A Force Dimension device as a runtime device (see the module docstring).

    Parameters
    ----------
    dof : {1, 3}
        Axes used: 3 = the device's Cartesian x, y, z; 1 = x only (y, z render no force).
    max_force : float
        Limit on the rendered force magnitude [N] (also set as the SDK's, ``dhdSetMaxForce``).
    device_id : int, optional
        The device to open (``dhdOpenID``); default the first available (``dhdOpen``).
    watchdog : float, optional
        A command older than this [s] is no longer rendered (zero force until the next one),
        and the device's firmware watchdog is armed with it (rounded up to 125 us, at most
        31.875 ms); 0 (the default): neither.
    rate : float, optional
        Frames of the servo thread per second [Hz] (1000).

    Attributes
    ----------
    simulated : bool
        False: real hardware (the servo loop skips missed ticks).
    saturated : bool
        Whether the last ``command`` was scaled down to ``max_force`` or refused.
    refused, cuts, frames, sdk_saturated, velocity_timeouts : int
        Non-finite commands refused; commands the watchdog stopped rendering; servo frames run;
        frames where the SDK saturated the force; velocity estimates the SDK had not ready.
    firmware_watchdog : float or None
        The firmware watchdog armed [s] (None: none, or the device has none).
    fault : str or None
        Why the servo thread stopped.
    """

    simulated = False

    _Error = ForceDimensionError
    _name = "ForceDimensionDevice"

    def __init__(self, dof=1, *, max_force, device_id=None, watchdog=0.0, rate=1000.0):
        if dof not in (1, 3):
            raise ValueError(f"dof must be 1 or 3 (a Force Dimension device renders 3 Cartesian axes), not {dof!r}")
        if not (isinstance(max_force, (int, float)) and math.isfinite(max_force) and max_force > 0):
            raise ValueError(f"max_force must be a positive finite force [N], not {max_force!r}")
        if not (isinstance(watchdog, (int, float)) and math.isfinite(watchdog) and watchdog >= 0):
            raise ValueError(f"watchdog must be a finite time >= 0 [s], not {watchdog!r}")
        if not (math.isfinite(rate) and 10.0 <= rate <= 10000.0):
            raise ValueError(f"rate must be within [10, 10000] Hz, not {rate!r}")
        self.dof, self.max_force, self.watchdog, self.period = int(dof), float(max_force), float(watchdog), 1.0 / rate
        self.device_id = None if device_id is None else int(device_id)
        self._dhd, self._expert = load_forcedimension()
        self.saturated = False
        self.refused = self.cuts = self.frames = self.sdk_saturated = self.velocity_timeouts = 0
        self.firmware_watchdog = None
        self.fault = None
        self.name = None
        self._id = None                # the SDK's device ID once open
        self._lock = threading.Lock()
        self._first = threading.Event()
        self._thread = None
        self._stopping = False
        self._x = [0.0, 0.0, 0.0]
        self._v = [0.0, 0.0, 0.0]
        self._cmd = (0.0, 0.0, 0.0)
        self._t_cmd = None
        self._cutting = False
        self._cut = None
        self._applied = np.zeros(self.dof)
        self._state = "new"
        self._saved_switch_interval = None

    def _sdk_error(self):
        try:
            return self._dhd.errorGetLastStr()
        except Exception:  # noqa: BLE001 -- a message only
            return "unknown error"

    def _open(self):
        dhd = self._dhd
        ID = dhd.open() if self.device_id is None else dhd.openID(self.device_id)
        if ID < 0:
            which = "the first" if self.device_id is None else f"device {self.device_id}"
            raise ForceDimensionError(f"could not open {which} Force Dimension device: {self._sdk_error()}")
        self._id = ID
        self.name = dhd.getSystemName(ID)
        if dhd.setMaxForce(self.max_force, ID) < 0:
            raise ForceDimensionError(f"dhdSetMaxForce({self.max_force:g}) failed: {self._sdk_error()}")
        if dhd.enableForce(True, ID) < 0:
            raise ForceDimensionError(f"dhdEnableForce failed: {self._sdk_error()}")
        if self.watchdog > 0.0:
            units = min(WATCHDOG_MAX_UNITS, max(1, math.ceil(self.watchdog / WATCHDOG_UNIT - 1e-9)))
            if self._expert.setWatchdog(units, ID) >= 0:     # a device without one says -1
                self.firmware_watchdog = units * WATCHDOG_UNIT
        self._saved_switch_interval = sys.getswitchinterval()
        sys.setswitchinterval(min(self._saved_switch_interval, SWITCH_INTERVAL))
        self._thread = threading.Thread(target=self._serve, name="pspm-forcedimension", daemon=True)
        self._thread.start()
        if not self._first.wait(FIRST_FRAME_TIMEOUT):
            raise ForceDimensionError(f"the servo thread ran no frame within {FIRST_FRAME_TIMEOUT:g} s")
        if self.fault:
            raise ForceDimensionError(self.fault)

    def _shutdown(self):
        """Zero force, stop the thread, disable forces, close the device; never raises."""
        with self._lock:
            self._cmd = (0.0, 0.0, 0.0)
            self._stopping = True
        if self._thread is not None:
            self._thread.join(1.0)
            self._thread = None
        if self._id is not None:
            dhd, ID = self._dhd, self._id
            with contextlib.suppress(Exception):
                dhd.setForce((0.0, 0.0, 0.0), ID)
            with contextlib.suppress(Exception):
                dhd.enableForce(False, ID)
            with contextlib.suppress(Exception):
                dhd.close(ID)
            self._id = None
        if self._saved_switch_interval is not None:
            sys.setswitchinterval(self._saved_switch_interval)
            self._saved_switch_interval = None

    # ---- servo loop side --------------------------------------------------------------------
    # ---- the servo thread ---------------------------------------------------------------------
    def _serve(self):
        dhd, ID = self._dhd, self._id
        p, v = [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]
        nxt = time.monotonic()
        try:
            while True:
                if dhd.getPosition(p, ID) < 0:
                    return self._stop(f"reading the position failed: {self._sdk_error()}")
                timeout = False
                if dhd.getLinearVelocity(v, ID) < 0:
                    if dhd.errorGetLast() != _TIMEOUT:
                        return self._stop(f"reading the velocity failed: {self._sdk_error()}")
                    timeout = True                 # the estimator is not ready: keep the last one
                now = time.monotonic()
                with self._lock:
                    f = self._cmd
                    stopping = self._stopping
                    if (self.watchdog > 0.0 and self._t_cmd is not None and now - self._t_cmd > self.watchdog
                            and any(f)):
                        f = (0.0, 0.0, 0.0)           # a stale command: no force
                        if not self._cutting:
                            self._cutting = True
                            self.cuts += 1
                            self._cut = tuple(p)
                r = dhd.setForce(f, ID)
                if r < 0:
                    return self._stop(f"the device refused the force {list(f)} N: {self._sdk_error()}")
                with self._lock:
                    self._x = list(p)
                    if timeout:
                        self.velocity_timeouts += 1
                    else:
                        self._v = list(v)
                    self.frames += 1
                    if r == _MOTOR_SATURATED:
                        self.sdk_saturated += 1
                self._first.set()
                if stopping:
                    return None
                nxt += self.period
                d = nxt - time.monotonic()
                if d > 0:
                    time.sleep(d)
                else:
                    nxt = time.monotonic()          # late: no burst of catch-up frames
        except BaseException as exc:  # noqa: BLE001 -- the thread reports, never unwinds silently
            return self._stop(f"servo thread failed: {exc!r}")

    def _stop(self, why):
        with contextlib.suppress(Exception):
            self._dhd.setForce((0.0, 0.0, 0.0), self._id)
        with self._lock:
            self.fault = f"Force Dimension device {self.name or self._id!r} stopped: {why}"
        self._first.set()
