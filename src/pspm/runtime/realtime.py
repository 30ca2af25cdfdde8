"""Real-time scheduling of a servo loop: SCHED_FIFO, memory locked, one CPU (``--realtime``).

``RealtimeScope(priority=DEFAULT_PRIORITY, cpu=None)`` asks, for the calling thread (the servo
loop), in this order: to run on one CPU (``sched_setaffinity``; default the last CPU this
process may use), to lock the process's memory now and later (``mlockall(MCL_CURRENT |
MCL_FUTURE)``: no page fault in the loop), and the SCHED_FIFO policy at ``priority``
(``sched_setscheduler``: the loop preempts every normal process).  What the OS refuses (no
CAP_SYS_NICE or RLIMIT_RTPRIO, a RLIMIT_MEMLOCK below the process, a CPU outside the allowed
set, a platform without the call) is said in one line and the loop goes on without it;
``granted`` says which were granted, for the run summary.  ``restore()`` (or leaving the
``with`` block) puts back the policy, the affinity and unlocks the memory.

The servo loop still sleeps and then spins for the last 0.3 ms of each period: under
SCHED_FIFO the spin holds its CPU, which is why the loop is pinned to one CPU of its own (two
sides of ``pspm teleop`` get two), and the kernel's real-time throttling (by default 95 % of
each second, ``/proc/sys/kernel/sched_rt_runtime_us``) keeps a spinning loop from locking up
a core.

May import the standard library only.
"""
import ctypes
import ctypes.util
import os

#: SCHED_FIFO priority asked by default: above every normal process and the usual real-time
#: user threads (50: the kernel's threaded IRQs), below the kernel's own watchdog and migration
#: threads (99)
DEFAULT_PRIORITY = 80
MCL_CURRENT, MCL_FUTURE = 1, 2


def priority_range():
    """(lowest, highest) SCHED_FIFO priority of this OS; (1, 99) where it cannot say."""
    try:
        return os.sched_get_priority_min(os.SCHED_FIFO), os.sched_get_priority_max(os.SCHED_FIFO)
    except (AttributeError, OSError):
        return 1, 99


def allowed_cpus():
    """The CPUs this process may run on, sorted (empty where the OS cannot say)."""
    try:
        return sorted(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return []


def check_priority(priority):
    """``priority`` as an int within ``priority_range()``; ValueError with a one-line message."""
    lo, hi = priority_range()
    if isinstance(priority, bool) or not isinstance(priority, int) or not lo <= priority <= hi:
        raise ValueError(f"--realtime-priority: must be an integer in {lo}..{hi} (SCHED_FIFO), got {priority!r}")
    return priority


def check_cpu(cpu):
    """``cpu`` (None: the default) as one of ``allowed_cpus()``; ValueError with a one-line message."""
    if cpu is None:
        return None
    cpus = allowed_cpus()
    if isinstance(cpu, bool) or not isinstance(cpu, int) or (cpus and cpu not in cpus):
        allowed = ", ".join(map(str, cpus)) if cpus else "any"
        raise ValueError(f"--realtime-cpu: must be a CPU this process may use ({allowed}), got {cpu!r}")
    return cpu


def _libc():
    """The C library (for ``mlockall``, ``munlockall``)."""
    return ctypes.CDLL(ctypes.util.find_library("c"), use_errno=True)


def _why(exc):
    return exc.strerror or str(exc) if isinstance(exc, OSError) else str(exc)


class RealtimeScope:
    """SCHED_FIFO, mlockall and one CPU for the calling thread, as far as the OS grants them.

    Parameters
    ----------
    priority : int
        SCHED_FIFO priority (``priority_range()``; ``DEFAULT_PRIORITY``).
    cpu : int, optional
        CPU to pin the thread to; default the last of ``allowed_cpus()``.
    echo : callable, optional
        Called with the one line saying what was refused (default: nothing printed).

    Attributes
    ----------
    granted : dict
        ``sched_fifo`` (bool), ``priority`` (int or None), ``mlockall`` (bool), ``cpu`` (int or
        None), ``refused`` {what: why}.
    """

    def __init__(self, *, priority=DEFAULT_PRIORITY, cpu=None, echo=None):
        self.priority, self.cpu, self.echo = check_priority(priority), check_cpu(cpu), echo
        self.granted = None
        self._old_policy = self._old_affinity = None
        self._locked = False

    def __enter__(self):
        self.enter()
        return self.granted

    def __exit__(self, *exc):
        self.restore()

    def enter(self):
        """Ask for each; returns ``granted`` (and echoes one line if something was refused)."""
        g = {"sched_fifo": False, "priority": None, "mlockall": False, "cpu": None, "refused": {}}
        cpus = allowed_cpus()
        cpu = self.cpu if self.cpu is not None else (cpus[-1] if cpus else None)
        try:
            if cpu is None:
                raise OSError(0, "the CPUs allowed are unknown")
            self._old_affinity = os.sched_getaffinity(0)
            os.sched_setaffinity(0, {cpu})
            g["cpu"] = cpu
        except (AttributeError, OSError) as exc:
            self._old_affinity = None
            g["refused"]["cpu"] = _why(exc) if not isinstance(exc, AttributeError) else "not on this platform"
        try:
            libc = _libc()
            if libc.mlockall(MCL_CURRENT | MCL_FUTURE) != 0:
                e = ctypes.get_errno()
                raise OSError(e, os.strerror(e))
            self._locked, g["mlockall"] = True, True
        except (AttributeError, OSError) as exc:
            g["refused"]["mlockall"] = _why(exc) if not isinstance(exc, AttributeError) else "not on this platform"
        try:
            self._old_policy = (os.sched_getscheduler(0), os.sched_getparam(0))
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(self.priority))
            g["sched_fifo"], g["priority"] = True, self.priority
        except (AttributeError, OSError) as exc:
            self._old_policy = None
            g["refused"]["sched_fifo"] = _why(exc) if not isinstance(exc, AttributeError) else "not on this platform"
        self.granted = g
        if g["refused"] and self.echo is not None:
            self.echo(self.refusal_line())
        return g

    def refusal_line(self):
        """The one line that says what was refused and that the loop goes on."""
        g = self.granted
        names = {"sched_fifo": f"SCHED_FIFO priority {self.priority}", "mlockall": "mlockall",
                 "cpu": f"CPU {self.cpu if self.cpu is not None else 'pinning'}"}
        refused = "; ".join(f"{names[k]} ({g['refused'][k]})" for k in names if k in g["refused"])
        got = [n for k, n in (("sched_fifo", names["sched_fifo"]), ("mlockall", "mlockall"),
                              ("cpu", f"CPU {g['cpu']}")) if g[k] not in (False, None)]
        return (f"--realtime: refused {refused}; " + (f"granted {', '.join(got)}; " if got else "")
                + "going on without it")

    def restore(self):
        """Put back the scheduling policy, the affinity, and unlock the memory (never raises)."""
        if self._old_policy is not None:
            try:
                os.sched_setscheduler(0, self._old_policy[0], self._old_policy[1])
            except OSError:
                pass
            self._old_policy = None
        if self._old_affinity is not None:
            try:
                os.sched_setaffinity(0, self._old_affinity)
            except OSError:
                pass
            self._old_affinity = None
        if self._locked:
            try:
                _libc().munlockall()
            except (AttributeError, OSError):
                pass
            self._locked = False
