"""What the haptic-device backends with a servo thread of their own share (OpenHaptics, Force
Dimension): the life cycle (start once, close always, a context manager), the latest sample read
under the lock, the command scaled to ``max_force`` and handed to the thread, the watchdog's cut.
A backend sets ``_Error`` and ``_name`` and writes ``_open`` and ``_shutdown``.  May import:
numpy."""
import math
import time

import numpy as np


def limit_force(tau, dof, max_force):
    """A command ``tau`` [N], shape (dof,), as the 3-axis force a device renders: scaled down
    (direction kept) to ``max_force`` [N], zero if not finite.  Returns (f (3,) [N], saturated,
    finite); a wrong shape is a ``ValueError``.  (The OpenHaptics and Force Dimension backends.)"""
    tau = np.asarray(tau, dtype=float).reshape(-1)
    if tau.shape != (dof,):
        raise ValueError(f"command needs {dof} force component(s), got shape {tau.shape}")
    f = np.zeros(3)
    f[:dof] = tau
    norm = float(np.sqrt(f @ f))
    if not math.isfinite(norm):
        f[:] = 0.0
        return f, True, False
    if norm > max_force:
        f *= max_force / norm
        return f, True, True
    return f, False, True


def hand_to_servo_thread(dev, f, saturated):
    """Give the force ``f`` (3,) [N] to a backend's servo thread (under its lock, unless it is
    stopping), restart its watchdog's clock, and record what is applied."""
    with dev._lock:
        if not dev._stopping:
            dev._cmd = (float(f[0]), float(f[1]), float(f[2]))
            dev._t_cmd = time.monotonic()
            dev._cutting = False
    dev.saturated = saturated
    dev._applied = f[: dev.dof].copy()


class ServoThreadDevice:
    """Base of a backend whose servo thread renders ``_cmd`` and samples ``_x``, ``_v`` under
    ``_lock`` (attributes its ``__init__`` sets: ``dof``, ``max_force``, ``_state = "new"``,
    ``_lock``, ``_cmd``, ``_stopping``, ``_x``, ``_v``, ``fault``, ``_cut``, ``_applied``)."""

    _Error = RuntimeError
    _name = "device"
    refused = 0          # non-finite commands refused (rendered as zero force)

    def __enter__(self):
        self.start()
        return self

    def __exit__(self, *exc):
        self.close()
        return False

    def start(self):
        if self._state != "new":
            raise RuntimeError(f"{self._name} already {self._state}; make a new one")
        self._state = "started"
        try:
            self._open()
        except BaseException:
            self._state = "closed"
            self._shutdown()
            raise

    def close(self):
        if self._state == "closed":
            return
        was_started = self._state == "started"
        self._state = "closed"
        if was_started:
            self._shutdown()

    def read(self):
        """The latest servo sample: x [m], v [m/s], f [N] (zeros: no sensor), each (dof,)."""
        if self._state != "started":
            raise RuntimeError(f"{self._name} is {self._state}: start() it first")
        with self._lock:
            x, v, fault = list(self._x), list(self._v), self.fault
        if fault:
            raise self._Error(fault)
        n = self.dof
        return np.array(x[:n]), np.array(v[:n]), np.zeros(n)

    def command(self, tau):
        """Render a force ``tau`` [N], shape (dof,), until the next command: scaled down (direction
        kept) to ``max_force``, zero (and counted in ``refused``) if not finite."""
        f, saturated, finite = limit_force(tau, self.dof, self.max_force)
        if not finite:
            self.refused += 1
        hand_to_servo_thread(self, f, saturated)

    @property
    def applied(self):
        """The force the last command renders [N], shape (dof,) (after the scaling to ``max_force``)."""
        return self._applied.copy()

    def take_cut(self):
        """Where the watchdog stopped rendering a command since the last call: the position read
        in that servo frame [m], shape (dof,); None if it did not."""
        with self._lock:
            c, self._cut = self._cut, None
        return None if c is None else np.array(c[: self.dof])
