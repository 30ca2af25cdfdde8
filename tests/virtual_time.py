"""A fake clock shared by several servo loops in threads: discrete-event virtual time.

Each loop (a ``Side.run`` in its own thread) gets a ``Participant`` whose ``clock`` and
``sleep`` it uses (and its hardware-like device with it).  Exactly one participant runs at a
time: the one whose wake-up time is earliest (ties: the order they were made).  A reading of
the clock advances it by ``tick`` (so a spin loop ends); a ``sleep`` hands the time over to the
others until its wake-up.  A *stall* of a participant at time T (its process descheduled, a
page fault, a garbage collection) is a sleep it does not know about: its first clock reading
after T returns T + duration, while the others ran meanwhile.  Sockets between the loops are
real (loopback UDP, in the same process): a datagram sent at virtual time t is in the
receiver's queue when the receiver next runs.  No wall-clock time is involved, so the runs are
the same whatever the host's load.
"""
import threading


class VirtualTime:
    """Virtual time [s] of a set of participants (see the module docstring).

    Parameters
    ----------
    t0 : float
        Start time [s].
    tick : float
        Advance per clock reading [s].
    """

    def __init__(self, t0=1000.0, tick=5e-6):
        self.now, self.tick = float(t0), float(tick)
        self._cv = threading.Condition()
        self._wake = {}          # name -> wake-up time [s] of each participant not done
        self._order = []
        self._token = None       # the participant that may run

    def participant(self, name, stalls=()):
        """A new participant ``name`` (``stalls``: (time offset from t0 [s], duration [s]) pairs)."""
        with self._cv:
            self._wake[name] = self.now
            self._order.append(name)
            if self._token is None:
                self._token = name
        return Participant(self, name, [(self.now + a, d) for a, d in stalls])

    def _pass(self, name, wake):
        """``name`` sleeps until ``wake`` (None: it is done): the earliest participant runs."""
        with self._cv:
            if wake is None:
                self._wake.pop(name, None)
            else:
                self._wake[name] = wake
            if self._wake:
                nxt = min(self._wake, key=lambda n: (self._wake[n], self._order.index(n)))
                self.now = max(self.now, self._wake[nxt])
                self._token = nxt
            else:
                self._token = None
            self._cv.notify_all()
            if wake is not None:
                self._cv.wait_for(lambda: self._token == name)

    def _enter(self, name):
        with self._cv:
            self._cv.wait_for(lambda: self._token == name)


class Participant:
    """One loop's clock, sleep and end (``done``) in a ``VirtualTime``."""

    def __init__(self, vt, name, stalls):
        self.vt, self.name, self.stalls = vt, name, sorted(stalls)
        self.stalled = []        # (start, end) [s] of the stalls taken

    def clock(self):
        vt = self.vt
        vt._enter(self.name)
        vt.now += vt.tick
        if self.stalls and vt.now >= self.stalls[0][0]:
            t, d = self.stalls.pop(0)
            start = vt.now
            vt._pass(self.name, start + d)
            self.stalled.append((start, vt.now))
        return vt.now

    def sleep(self, dt):
        vt = self.vt
        vt._enter(self.name)
        vt._pass(self.name, vt.now + max(float(dt), 0.0))

    def done(self):
        self.vt._pass(self.name, None)
