"""The energy ledger of one receiving side: what the peer's authenticated packets carried, and
what of it the side credits to its reservoir.

Three bounds, each a hard rule, whatever a key holder sends:

- credited energy never exceeds what authenticated packets carried (``carried``; the receiver
  rule has already counted each packet once);
- a cap on the *net* inflow, what the peer credits beyond what this side sent it: a power cap
  ``power_cap`` [W] (a token bucket of capacity ``power_cap`` x 1 s, refilled at ``power_cap``)
  on top of an echo allowance, the energy this side sent in the last ``echo_window`` s (``sent``)
  and not yet matched by a credit.  Over any T seconds at most ``power_cap`` (T + 1) J plus what
  this side sent over those T + ``echo_window`` seconds are credited.  Two full reservoirs bounce
  their overflow back and forth (echo on, a direct link): that energy left this side first, so
  it is no injection and never a violation; a peer that could not have sent it is capped as
  before;
- an event cap ``event_cap`` [J]: no PSPM event credits more (echoed energy included).

What a bound holds back is discarded (never credited later: the ledger is no buffer a peer
could fill), counted and logged.  Each event or packet that hits a bound is a violation; when
``violations_max`` of them fall within one second, ``fault`` says why and the side stops.

Pure: time is passed in.  May import nothing of pspm.
"""
import math
from collections import deque

#: what ``--insecure`` (a publicly known key: any local user is a possible peer) may credit
INSECURE_POWER_CAP = 0.25    # [W]
INSECURE_EVENT_CAP = 0.025   # [J]
#: [s] energy sent back may be credited as echo within this long after it was sent (a round
#: trip, plus the relay's delay, plus the IIR's periods)
ECHO_WINDOW = 2.0
#: entries of the echo allowance kept (one per packet sent: 400 s at 200 packets per second)
ECHO_MAX = 1 << 16


class EnergyLedger:
    """Caps on the energy one side credits from its peer.

    Parameters
    ----------
    power_cap : float
        Largest mean power credited over one second [W] (> 0).
    event_cap : float
        Largest energy credited by one PSPM event [J] (> 0).
    violations_max : int
        Violations within one second that make a fault (>= 1).
    echo_window : float
        [s] how long energy this side sent may be credited back as echo, outside the power cap.
    """

    def __init__(self, *, power_cap, event_cap, violations_max, echo_window=ECHO_WINDOW):
        for name, v in (("power_cap", power_cap), ("event_cap", event_cap)):
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a finite number > 0, got {v!r}")
        if int(violations_max) != violations_max or violations_max < 1:
            raise ValueError(f"violations_max must be an integer >= 1, got {violations_max!r}")
        if not (isinstance(echo_window, (int, float)) and math.isfinite(echo_window) and echo_window >= 0):
            raise ValueError(f"echo_window must be a finite number >= 0, got {echo_window!r}")
        self.power_cap, self.event_cap, self.violations_max = float(power_cap), float(event_cap), int(violations_max)
        self.echo_window = float(echo_window)
        self.sent_J = 0.0             # [J] this side sent its peer
        self.echo_credited = 0.0      # [J] credited within the echo allowance
        self._echo = deque()          # (t, J) sent and not yet matched by a credit, oldest first
        self._echo_sum = 0.0
        self.carried = 0.0            # [J] in authenticated, first-seen packets
        self.credited = 0.0           # [J] credited by events
        self.discarded_power = 0.0    # [J] held back by the power cap
        self.discarded_event = 0.0    # [J] held back by the event cap
        self.violations = 0
        self.max_event = 0.0          # [J] largest credit asked by one event (before the caps)
        self._tokens = self.power_cap
        self._t = None
        self._recent = deque(maxlen=self.violations_max)     # times of the latest violations
        self.fault = None             # why the side must stop, or None
        self.log = deque(maxlen=32)   # the latest violations: (t, kind, asked J, credited J)

    def carry(self, dE):
        """A packet's energy, as the receiver rule credits it (once per packet) [J]."""
        self.carried += dE

    def sent(self, t, dE):
        """Energy ``dE`` [J] this side sent its peer at ``t`` [s]: what may come back as echo."""
        if not dE > 0.0:
            return
        self.sent_J += dE
        self._echo.append((t, dE))
        self._echo_sum += dE
        if len(self._echo) > ECHO_MAX:
            self._echo_sum -= self._echo.popleft()[1]

    def _echo_take(self, t, want):
        """Up to ``want`` [J] of the echo allowance at ``t``, oldest first (expired entries go)."""
        q = self._echo
        while q and q[0][0] < t - self.echo_window:
            self._echo_sum -= q.popleft()[1]
        got = 0.0
        while q and got < want:
            t0, e = q[0]
            use = min(e, want - got)
            got += use
            if use >= e:
                q.popleft()
                self._echo_sum -= e
            else:
                q[0] = (t0, e - use)
                self._echo_sum -= use
        if not q:
            self._echo_sum = 0.0          # no drift of the running sum
        return got

    def take(self, t, asked):
        """Energy an event at time ``t`` [s] credits of the ``asked`` [J] that arrived since the
        last event: within the caps (the rest is discarded) [J]."""
        if self._t is not None:
            self._tokens = min(self.power_cap, self._tokens + (t - self._t) * self.power_cap)
        self._t = t
        self.max_event = max(self.max_event, asked)
        give = min(asked, self.event_cap)
        if give < asked:
            self.discarded_event += asked - give
            self._violation(t, "event_cap", asked, give)
        # energy this side sent (its echo) first, then the power cap on the net inflow
        echo = self._echo_take(t, max(give, 0.0))
        net = give - echo
        if net > self._tokens:
            self.discarded_power += net - self._tokens
            self._violation(t, "power_cap", asked, echo + self._tokens)
            net = self._tokens
        net = max(net, 0.0)
        self._tokens -= net
        give = echo + net
        # the rule behind all others: never more than what authenticated packets carried
        give = min(give, self.carried - self.credited)
        self.echo_credited += min(echo, give)
        self.credited += give
        return give

    def _violation(self, t, kind, asked, give):
        self.violations += 1
        self.log.append((t, kind, asked, give))
        self._recent.append(t)
        if self.fault is None and len(self._recent) == self.violations_max and t - self._recent[0] <= 1.0:
            cap = (f"power cap {self.power_cap:g} W" if kind == "power_cap"
                   else f"event cap {self.event_cap:g} J")
            self.fault = (f"energy from the peer over the caps {self.violations_max} times within 1 s "
                          f"(last: {asked:.6g} J asked, {give:.6g} J credited, {cap})")

    def stats(self):
        """Counters for a run summary [J]."""
        return {"carried_J": self.carried, "credited_J": self.credited,
                "discarded_power_J": self.discarded_power, "discarded_event_J": self.discarded_event,
                "violations": self.violations, "max_event_J": self.max_event, "power_cap_W": self.power_cap,
                "sent_J": self.sent_J, "echo_credited_J": self.echo_credited, "echo_window_s": self.echo_window,
                "event_cap_J": self.event_cap, "fault": self.fault,
                "log": [{"t": t, "kind": k, "asked_J": a, "credited_J": g} for t, k, a, g in self.log]}
