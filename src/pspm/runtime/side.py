"""One side of a real networked teleoperator: a soft real-time servo loop over UDP.

Each servo tick (period Ts = 1 / servo_rate on the host's monotonic clock): read the device,
book what the force held over the last tick really dissipated (``pspm.core.sampled``, from the
positions read: a stall is one long tick), take the datagrams that arrived (decoded and verified
by ``wire``, judged by the ``Receiver``), run a PSPM event with the core's ``event`` (one per
accepted packet, or one per network period with the IIR, or one at once when a charge is due),
send a packet every network period, command the control (2) saturated at ``force_limit``, log.  The
loop sleeps, then spins for the last fraction of a period.  A simulated device keeps its
physics exact across a host stall (the missed ticks are run back to back in simulated time); a
real device skips the missed ticks.  Deadline misses are counted either way.

The network side (the helpers around ``run``): wire format 3 through
``session.Transport`` (the master initiates the handshake), a connected socket with a large
receive buffer, a receive time budget per tick, a bounded list of held packets, the energy
``ledger`` between the receiver rule and the PSPM event, statistics in ring buffers.

The output directory is the run contract of one side alone: summary.json (``"side"``, and
``"aborted"`` with its ``"reason"`` when the run did not finish), servo.csv with only this
side's columns and ``t`` on the host clock, events.csv with its events, and the packet logs
(``packetlog``: packets_sent.csv, every packet the loop emitted; packets_received.csv, the
first authenticated copy of every packet received) from which ``pspm teleop`` counts the pair's
losses.  ``pspm.apps.side`` writes summary.json first and has the loop stream the CSV files as
it runs (``stream_to``, ``runlog``: whole rows on disk at least twice a second, so a SIGKILL
loses at most the last second), then completes them and rewrites the summary in a ``finally``:
an exception, a fault or a signal (SIGINT, SIGTERM, SIGHUP) never loses the run, and a full
disk stops it with a fault.
"""
import gc
import os
import socket
import time
from pathlib import Path

import numpy as np

from pspm.core import side as ctl
from pspm.core.sampled import force_change_bound
from pspm.coupling.pspm import side_params
from pspm.network.channel import ACCEPT
from pspm.runtime import wire
from pspm.runtime.devices import DEVICES, SIDE_NAMES
from pspm.runtime.ledger import INSECURE_EVENT_CAP, INSECURE_POWER_CAP, EnergyLedger
from pspm.runtime.packetlog import RECEIVED_COLS, RECEIVED_FILE, SENT_COLS, SENT_FILE, PacketLog
from pspm.runtime.receiver import Receiver
from pspm.runtime.ring import Ring
from pspm.runtime.runlog import LogFull, RunLogs
from pspm.runtime.session import Transport
from pspm.sim.model import axes
from pspm.sim.output import FMT, SERVO_AXES, axis_names, side_events_table, write_csv, write_json

SPIN = 0.3e-3          # spin (busy-wait) for the last 0.3 ms before a deadline [s]
#: most datagrams read per tick: a flood (of garbage or not) cannot hold the servo loop in
#: receive; the rest waits in the kernel queue for the next ticks (normal traffic: ~1 per period)
BURST = 64
#: and at most this fraction of a servo period is spent receiving per tick (a flood of datagrams
#: that each need a decryption must not make the servo late; ~15 forgeries fit in it, genuine
#: traffic is one datagram per period)
RECV_BUDGET = 0.1
#: receive buffer asked for [bytes]: a burst of genuine datagrams must fit beside a flood
SOCKET_BUFFER = 1 << 20
#: most packets held for their send time (genuine traffic: ~HOLD_MAX / period); more are dropped
HOLD_CAP = 256
#: a packet stamped later than this tick (on the host clock both sides share) waits for the
#: tick that reaches its send time, so nothing is credited before it was sent; one stamped more
#: than HOLD_MAX [s] ahead comes from a machine with another clock and is taken at once
HOLD_MAX = 0.5
#: [s] of a run without a session after which the side says why it may have none (``say``)
NO_SESSION_AFTER = 5.0
#: [bytes] held on the run directory's disk for the final summary.json (``stream_to``)
RESERVE = 1 << 16
#: rows of the controller's event log kept in memory by a run that streams its logs
#: (``stream_to``): each tick's events go to events.csv's stream and the log starts over, so a
#: run of hours holds this many rows (~150 B each), not ~0.1 GB an hour
EVENT_ROWS = 256


class SideFault(RuntimeError):
    """A condition under which the side must stop (the message says why)."""


class _Table:
    """Rows of floats appended one at a time into a growing array (``ring``: a fixed one reused,
    for rows that are streamed to disk as they are made: memory bounded for a run of hours)."""

    def __init__(self, cols, cap=4096, ring=False):
        self.cols, self.n, self.ring = list(cols), 0, ring
        self.a = np.zeros((cap, len(cols)))

    def row(self):
        if self.ring:
            r = self.a[self.n % len(self.a)]
            self.n += 1
            return r
        if self.n == len(self.a):
            self.a = np.concatenate([self.a, np.zeros_like(self.a)])
        r = self.a[self.n]
        self.n += 1
        return r

    def data(self):
        return self.a[:self.n]


class _Events:
    """The side's event rows as events.csv has them (``sim.output.side_events_table`` of the
    controller's log): ``n`` (every event of the run), ``cols``, ``data()`` (the rows in memory:
    all of them, unless the run streams its logs, ``stream_to``, which keeps only those not yet
    handed to events.csv; ``Side.event_totals`` has the sums over the whole run)."""

    def __init__(self, side):
        self._side = side

    @property
    def n(self):
        return self._side._ev_base + int(self._side.st.fl[ctl.F_NEV])

    @property
    def cols(self):
        return side_events_table(self._side.side, ctl.event_log(self._side.st), self._side.n)[0]

    def data(self):
        return side_events_table(self._side.side, ctl.event_log(self._side.st), self._side.n)[1]


class Side:
    """One side's servo loop (a context manager: the socket and the device always close).

    Parameters
    ----------
    cfg : dict
        Resolved scenario config (the run lasts ``duration``).
    side : int
        1 (master) or 2 (slave).
    bind, peer : (str, int)
        Local address to bind and the peer's (or the relay's) address.
    key : bytes
        Pre-shared key (>= 32 bytes) of the handshake.
    device : str or object
        Backend name in ``DEVICES`` or a device object.
    clock, sleep : callables
        Injected time source [s] (host monotonic) and sleep, for tests.
    insecure : bool
        The key is the public ``wire.INSECURE_KEY``: the energy credited is capped further
        (``ledger.INSECURE_POWER_CAP``, ``INSECURE_EVENT_CAP``).
    realtime : realtime.RealtimeScope, optional
        Entered by ``run`` once the compiled code is loaded, just before the clock starts
        (SCHED_FIFO, mlockall, one CPU, as far as granted: ``metrics()["realtime"]``), left by
        ``close``.  None: a normal process.
    link : dashlink.SideLink, optional
        The live dashboard's link: the run waits for its ``start``, publishes a snapshot of the
        loop every few ticks without ever waiting on it, and takes its commands (stop, PSPM on
        or off, the mouse operator's pointer).  Closed by ``close``.
    """

    def __init__(self, cfg, side, *, bind, peer, key, device="sim", clock=time.monotonic, sleep=time.sleep,
                 insecure=False, realtime=None, link=None):
        self.cfg, self.side = cfg, side
        self.link = link
        self.realtime = realtime
        self._frozen = False
        self.name = SIDE_NAMES[side]
        sc = cfg[self.name]
        n = self.n = cfg["dof"]
        # the side controller (core.side): its parameters from the config, as every driver's
        self.p = side_params(cfg, side - 1)
        self.K, self.B, self.Ebar = self.p.K, self.p.B, self.p.Ebar
        self.mass = axes(sc.get("mass", 0.0), n)
        self.enc, self.has_enc = self.p.enc, self.p.has_enc     # reading-error bound of the booked work [m]
        self.flim = float(sc["force_limit"])
        self.Ts = 1.0 / cfg["servo_rate"]
        self.period_ticks = self.p.period_ticks
        self.st = ctl.new_state(self.p, np.zeros(n), 1)          # sized for the run by ``run``
        other = cfg[SIDE_NAMES[3 - side]]
        # no packet may carry more than the sender's whole reservoir ceiling plus what it can
        # harvest in one period: anything above is forged or broken, never credited
        self.dE_cap = 10.0 * max(float(other["Ebar"]), 1e-6)
        self.clock, self.sleep = clock, sleep
        family = socket.AF_INET6 if ":" in bind[0] else socket.AF_INET
        try:
            # resolved once: a host name would otherwise be looked up (DNS) at every send
            self.peer = socket.getaddrinfo(peer[0], peer[1], family, socket.SOCK_DGRAM)[0][4]
        except OSError as exc:
            raise OSError(f"cannot resolve peer {peer[0]}:{peer[1]}: {exc.strerror or exc}") from None
        self.sock = self._open_socket(family, bind)
        try:
            self.dev = DEVICES[device](cfg, side) if isinstance(device, str) else device
        except BaseException:
            self.sock.close()
            raise
        self.session = int.from_bytes(os.urandom(8), "little")     # this process's life (metrics only)
        rt = cfg["runtime"]
        self.transport = Transport(key, initiator=side == 1, prologue=wire.prologue(cfg), dof=n,
                                   dE_cap=self.dE_cap, x_limit=rt["x_limit"])
        caps = (min(rt["power_cap"], INSECURE_POWER_CAP), min(rt["event_cap"], INSECURE_EVENT_CAP)) if insecure \
            else (rt["power_cap"], rt["event_cap"])
        self.ledger = EnergyLedger(power_cap=caps[0], event_cap=caps[1], violations_max=rt["cap_violations"])
        self.insecure = bool(insecure)
        self.receiver = Receiver()
        self.decode_stats = wire.DecodeStats()
        self.stop = False
        self.stop_reason = None   # why the run stopped early (a signal), for the summary
        self.fault = None         # why the side stopped itself (SideFault, the ledger)
        cols = ["t"]
        for c in SERVO_AXES:
            cols += axis_names(f"{c}{side}", n)
        cols += [f"E{side}", f"ke{side}"]
        self.has_W = hasattr(self.dev, "port_work")
        if self.has_W:
            cols.append(f"W{side}")
        if self.has_enc:
            for c in ("xr", "vr"):
                cols += axis_names(f"{c}{side}", n)
        # a simulated operator (the master's script or the dashboard's pointer): the hand's
        # reference [m] and whether it grasps, at the tick's start
        self.has_hand = bool(getattr(self.dev, "operator", False))
        if self.has_hand:
            cols += axis_names(f"xh{side}", n) + [f"grasp{side}"]
        cols.append(f"enabled{side}")     # pspm.enabled at this tick (the dashboard switches it live)
        self.servo = _Table(cols, cap=int(cfg["duration"] / self.Ts) + 16)
        self.events = _Events(self)
        self.send_errors = 0
        self.sent = 0             # data datagrams sent
        self.unsent = 0           # packets not sent: no session yet (lost, like a dropped packet)
        self.control_sent = 0     # handshake datagrams sent
        self.held_dropped = 0     # packets dropped because HOLD_CAP were held
        self.budget_hits = 0      # ticks whose receive stopped at the time budget or the burst
        self.delays = Ring()
        self.periods = Ring()
        self.lateness = Ring()       # how late each tick started after its deadline [s]
        self.packets = PacketLog()   # every packet sent, every authenticated copy received
        self.misses = 0
        self.skipped = 0
        self.pending = []         # decoded packets not yet due (sent after the current tick time)
        self.accept_t = None      # (first, last) tick time of an accepted packet [s]
        self.cut_ticks = 0        # ticks booked with a watchdog cut
        self._log_dir = None      # ``stream_to``: the run directory the loop writes as it runs
        self._logs = None         # its RunLogs while the loop runs
        self._logged = [0, 0, 0]  # events, packets sent, packets received already streamed
        # events streamed to events.csv and dropped from the controller's log (``_stream``), and
        # their sums of dEx, dEy, dEd [J]: with the rows still in the log, the whole run's
        self._ev_base = 0
        self._ev_sums = np.zeros(3)
        self.no_session_said = False
        self.say = None           # callable(str): one line for the operator (``pspm side``: stderr)

    # -- the side controller's state, read by the dashboard, the progress file and the metrics
    @property
    def enabled(self):
        """PSPM on (True) or off (plain coupling; the reservoir keeps what it had)."""
        return self.p.enabled

    @enabled.setter
    def enabled(self, on):
        self.p = ctl.with_enabled(self.p, on)

    @property
    def E(self):
        """The reservoir E [J]."""
        return float(self.st.sc[ctl.S_E])

    @property
    def debt(self):
        """The charge not yet paid by the reservoir [J]."""
        return float(self.st.sc[ctl.S_DEBT])

    @property
    def debt_max(self):
        return float(self.st.sc[ctl.S_DEBT_MAX])

    @property
    def held_sum(self):
        """What the held control dissipated, summed [J]."""
        return float(self.st.sc[ctl.S_HELD_SUM])

    def event_totals(self):
        """The whole run's events: ``{"events", "dEx", "dEy", "dEd"}`` (count; energy sent, credited,
        discarded [J]), whether their rows are still in memory or already in events.csv."""
        ev = ctl.event_log(self.st)
        return {"events": self.events.n, "dEx": float(self._ev_sums[0] + ev["dEx"].sum()),
                "dEy": float(self._ev_sums[1] + ev["dEy"].sum()), "dEd": float(self._ev_sums[2] + ev["dEd"].sum())}

    def _grow_events(self):
        """Room for more event rows (the controller logs into preallocated arrays)."""
        st = self.st
        m = len(st.evf)
        self.st = st._replace(evf=np.concatenate([st.evf, np.zeros_like(st.evf)]),
                              evx=np.concatenate([st.evx, np.zeros_like(st.evx)]))
        assert len(self.st.evf) == 2 * m

    def _event(self, t, x):
        """The controller's event at t [s] on the reading x: the energy pending in credited through
        the ledger first (its caps), the true dissipation (a simulated device's) for the log."""
        st = self.st
        if self.p.enabled:
            st.sc[ctl.S_PEND_IN] = self._credit(t, float(st.sc[ctl.S_PEND_IN]))
        ctl.book_dissipation(st, self._dissipation())
        ctl.run_event(self.p, st, t, x, True)
        if st.fl[ctl.F_NEV] == len(st.evf):
            self._grow_events()

    def _wait_until(self, t, last_wall):
        """Sleep, then spin for the last fraction, until the deadline ``t`` [s] on the host clock;
        book the tick's lateness and the period since ``last_wall``; returns the time now [s]."""
        now = self.clock()
        if now < t:
            if t - now > SPIN:
                self.sleep(t - now - SPIN)
            while self.clock() < t:
                pass
            now = self.clock()
        self.lateness.append(max(now - t, 0.0))
        if last_wall is not None:
            self.periods.append(now - last_wall)
        return now

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def close(self):
        try:
            self.sock.close()
        finally:
            try:
                self.dev.close()
            finally:
                if self.link is not None:
                    self.link.close()
                if self._frozen:
                    gc.unfreeze()
                    self._frozen = False
                if self.realtime is not None:
                    self.realtime.restore()

    def _open_socket(self, family, bind):
        sock = socket.socket(family, socket.SOCK_DGRAM)
        try:
            sock.bind(bind)
        except OSError as exc:
            sock.close()
            raise OSError(f"cannot bind {bind[0]}:{bind[1]}: {exc.strerror or exc}") from None
        try:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, SOCKET_BUFFER)
        except OSError:
            pass                 # the kernel's default buffer still works, only smaller
        try:
            # connected: the kernel drops datagrams from any other address before they cost a thing
            sock.connect(self.peer)
        except OSError as exc:
            sock.close()
            raise OSError(f"cannot connect to peer {self.peer[0]}:{self.peer[1]}: {exc.strerror or exc}") from None
        sock.setblocking(False)
        return sock

    def _read(self):
        """The device's (x, v, f); a non-finite value is a fault: zero force, then ``SideFault``."""
        x, v, f = self.dev.read()
        if not (np.isfinite(x).all() and np.isfinite(v).all() and np.isfinite(f).all()):
            self.dev.command(np.zeros(self.n))
            self.fault = (f"non-finite device reading: x = {np.asarray(x).tolist()}, v = {np.asarray(v).tolist()}, "
                          f"f = {np.asarray(f).tolist()}")
            raise SideFault(self.fault)
        return x, v, f

    def _credit(self, t, asked):
        """Energy the event at ``t`` credits of ``asked`` [J] (the ledger's caps); a fault of the
        ledger stops the loop."""
        dEy = self.ledger.take(t, asked)
        if self.ledger.fault is not None and self.fault is None:
            self.fault = self.ledger.fault
            self.stop = True
        return dEy

    def _warm_up(self):
        """Load (or compile) the core's compiled functions before the clock starts: a first
        call inside the loop would stall it for a second or more."""
        n = self.n
        a, b = np.zeros(n), np.ones(n)
        st = ctl.new_state(self.p, a, 2)
        ctl.begin(st, a, 0.0)
        ctl.book_tick(self.p, st, a, b, a, b, 1.0)
        ctl.book_tick_cut(self.p, st, a, b, a, a, b, 1.0)
        ctl.book_budget(st, 0.0)
        ctl.book_dissipation(st, 0.0)
        ctl.book_exact(st, 0.0, 0.0)
        ctl.book_charge(st, 0.0)
        ctl.receive(st, 0.0)
        ctl.accept(self.p, st, b)
        ctl.event_due(self.p, st, 0, True)
        ctl.run_event(self.p, st, 1.0, a, True)
        ctl.take_dEx(st)
        ctl.control(self.p, st, a, b, a.copy())
        force_change_bound(a, b, b)
        warm = getattr(self.dev, "warm_up", None)
        if warm is not None:
            warm()
        wire.DataCipher(bytes(32)).open(wire.DataCipher(bytes(32)).seal(0, 0, 0.0, tuple(a), 0.0), n,
                                         dE_cap=1.0, x_limit=1.0)

    def _book_tick(self, tau_app, tau2, x_prev, x, dt):
        """Book the tick just ended with the controller (``core.side.book_tick``).  A device that
        cut the force (its ``take_cut``: the position read at the cut) applied ``tau_app`` from
        ``x_prev`` to the cut and no force after: ``book_tick_cut`` books the two parts, plus the
        reading-error bound of the cut; ``tau_app`` is then zero (the force in effect when the next
        command changes it)."""
        take = getattr(self.dev, "take_cut", None)
        xc = take() if take is not None else None
        if xc is None:
            ctl.book_tick(self.p, self.st, x_prev, x, tau_app, tau2, dt)
            return
        xc = np.asarray(xc, float)
        ctl.book_tick_cut(self.p, self.st, x_prev, xc, x, tau_app, tau2, dt)
        if self.has_enc:
            ctl.book_budget(self.st, force_change_bound(np.zeros(self.n), tau_app, self.enc))
        tau_app[:] = 0.0
        self.cut_ticks += 1

    def _kinetic_energy(self, v):
        ke = getattr(self.dev, "kinetic_energy", None)
        if ke is not None:
            return ke()
        return 0.5 * float(np.sum(self.mass * v * v))     # a real device: its configured mass

    def _dissipation(self):
        d = getattr(self.dev, "dissipation", None)
        if d is None:
            return float("nan")
        self.dev.dissipation = 0.0
        return d

    # -- network ---------------------------------------------------------------------------
    def _drain(self, now, budget=None):
        """Receive what arrived, within ``BURST`` datagrams and ``RECV_BUDGET`` of a period (or
        ``budget`` [s]); send the handshake's datagrams (a hello due, a reply)."""
        for data in self.transport.poll(now):
            self._sendraw(data, control=True)
        end = self.clock() + (RECV_BUDGET * self.Ts if budget is None else budget)
        for i in range(BURST):
            if i and self.clock() > end:
                self.budget_hits += 1
                return
            try:
                data = self.sock.recv(2048)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:          # e.g. ICMP port unreachable reported on a UDP socket
                continue
            reason, pkt, reply = self.transport.receive(data, now)
            self.decode_stats.count(reason)
            if reason == "duplicate":        # a copy (the relay duplicates) or a replay: logged if identical
                self.packets.copy(data, wire.parse_header(data, self.n)[1], wire.data_seq(data), now)
            if reply is not None:
                self._sendraw(reply, control=True)
            if pkt is not None:
                if len(self.pending) >= HOLD_CAP:
                    self.held_dropped += 1
                    self.packets.delivered(data, pkt, now)     # received, dropped here: not lost
                    continue
                self.packets.delivered(data, pkt, now)
                self.delays.append(now - pkt.t_send)
                self.pending.append(pkt)
        self.budget_hits += 1

    def _take_due(self, t, ylatest):
        """Offer the receiver rule every held packet sent by ``t`` [s] (the others keep waiting):
        (whether one was accepted, its position then in ``ylatest``; the energy credited [J])."""
        got, credit_sum, keep = False, 0.0, []
        for pkt in self.pending:
            if t < pkt.t_send < t + HOLD_MAX:
                keep.append(pkt)
                continue
            code, credit = self.receiver.offer(pkt)
            self.ledger.carry(credit)
            credit_sum += credit
            if code == ACCEPT:
                ylatest[:] = pkt.x
                got = True
                self.accept_t = (self.accept_t[0] if self.accept_t else t, t)
        self.pending = keep
        return got, credit_sum

    def _sendraw(self, data, control=False):
        try:
            self.sock.send(data)
        except OSError:              # peer absent (ICMP refused), buffer full: the datagram is lost
            self.send_errors += 1
            return
        if control:
            self.control_sent += 1

    def _send(self, t, x, dE):
        data = self.transport.seal(t, tuple(float(q) for q in x), dE)
        if data is None:             # no session yet: the packet (and its dE) is lost
            self.unsent += 1
            self.packets.sent(None, -1, t, dE)
            return
        self.sent += 1
        self.packets.sent(self.transport.live.sid, self.transport.live.next_seq - 1, t, dE)
        self.ledger.sent(t, dE)       # what may come back as echo: outside the cap on net inflow
        self._sendraw(data)

    def _say_no_session(self, elapsed):
        """Once, after ``NO_SESSION_AFTER`` s of a run (``elapsed`` [s]) still without a session: say why
        (``no_session_reason``) through ``say``."""
        if (not self.no_session_said and self.transport.live is None and self.say is not None
                and elapsed >= NO_SESSION_AFTER):
            self.no_session_said = True
            self.say(self.no_session_reason(elapsed))

    def no_session_reason(self, elapsed):
        """One line: why there is no session after ``elapsed`` [s], from what arrived."""
        d = self.decode_stats.as_dict()
        peer = f"{self.peer[0]}:{self.peer[1]}"
        got = self.decode_stats.received
        head = f"no session after {elapsed:.0f} s"
        if got == 0:
            what = "sent hellos" if self.side == 1 else "waited for hellos"
            return (f"{head}: nothing at all arrived from the peer {peer} ({what}; "
                    f"{self.send_errors} sends refused): is the other side running, and are --peer and --bind right?")
        if d["version"] or d["dof"]:
            return (f"{head}: {d['version']} datagrams of another wire version and {d['dof']} of another dof "
                    f"from {peer}: both sides must run the same pspm and scenario")
        bad = d["mac"] + d["auth"]
        if bad:
            return (f"{head}: {bad} handshake or data datagrams from {peer} failed authentication (mac {d['mac']}: "
                    f"another key; auth {d['auth']}: the same key, another scenario or settings): check --key-file / "
                    f"PSPM_KEY and the scenario on both sides")
        return (f"{head}: {got} datagrams from {peer}, none completing a handshake "
                f"({ {k: v for k, v in d.items() if v} }): is the peer the other role (master <-> slave)?")

    # -- crash-safe logs ---------------------------------------------------------------------
    def stream_to(self, out):
        """Have ``run`` write servo.csv, events.csv and the packet logs of ``out`` as it runs
        (``runlog``: whole rows, on disk at least every ``runlog.FLUSH`` s), so that a SIGKILL
        loses at most the last second; ``write`` then only completes them.  Room for the final
        summary is held in ``out/.reserve`` (``RESERVE`` bytes) until then: a disk that fills up
        during the run still gets the summary that says so."""
        self._log_dir = Path(out)
        self._log_dir.mkdir(parents=True, exist_ok=True)
        fd = os.open(self._log_dir / ".reserve", os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        try:
            os.posix_fallocate(fd, 0, RESERVE)
        except OSError:
            pass                  # no room even for it, or no fallocate: the run fails at its first write
        finally:
            os.close(fd)

    def _release_reserve(self):
        if self._log_dir is not None:
            try:
                os.unlink(self._log_dir / ".reserve")
            except OSError:
                pass

    def _open_logs(self):
        out = self._log_dir
        out.mkdir(parents=True, exist_ok=True)
        logs = RunLogs()
        cols = self.servo.cols
        logs.open("servo", out / "servo.csv", cols, ["%.17g" if c == "t" else FMT for c in cols])
        ecols = self.events.cols
        logs.open("events", out / "events.csv", ecols,
                  ["%d" if c in ("side", "k") else "%.17g" if c == "t" else FMT for c in ecols])
        logs.open("sent", out / SENT_FILE, SENT_COLS, ["%d", "%s", "%d", "%.17g", "%.17g"])
        logs.open("received", out / RECEIVED_FILE, RECEIVED_COLS, ["%s", "%d", "%.17g"])
        self._logs = logs
        self.servo = _Table(cols, cap=4096, ring=True)    # the rows are on disk: no copy of the run in memory

    def _stream(self, now, servo_row=None, final=False):
        """Hand the rows made since the last call to the run's streams; flush when due (or
        ``final``).  A write the disk refuses stops the run with a fault (``LogFull``)."""
        logs = self._logs
        if logs is None or logs.failed is not None:
            return
        st = logs.streams
        if servo_row is not None:
            st["servo"].add(servo_row)
        m = int(self.st.fl[ctl.F_NEV])
        if m:
            # the rows made since the last call, numbered on from the ones already streamed; then
            # the controller's log starts over (its sums kept): memory bounded for a run of hours
            e = ctl.event_log(self.st)
            e["k"] = e["k"] + self._ev_base
            _, tab = side_events_table(self.side, e, self.n)
            for row in tab:
                st["events"].add(row)
            self._ev_sums += (e["dEx"].sum(), e["dEy"].sum(), e["dEd"].sum())
            self._ev_base += m
            self.st.fl[ctl.F_NEV] = 0
            self._logged[0] = self._ev_base
        pk = self.packets
        for i, q in enumerate(pk.sent_since(self._logged[1]), self._logged[1]):
            st["sent"].add((i, f"{int(q['session']):016x}" if q["sent"] else "", int(q["seq"]), q["t_send"], q["dE"]))
        self._logged[1] = pk.n_sent
        for q in pk.received_since(self._logged[2]):
            st["received"].add((f"{int(q['session']):016x}", int(q["seq"]), q["t_arrival"]))
        self._logged[2] = pk.n_received
        if final or logs.due(now):
            try:
                logs.flush(now)
            except LogFull as exc:
                if self.fault is None:
                    self.fault = f"run directory not writable, the run stops: {exc}"
                self.stop = True
            pk.trim()                 # on disk (or the run stops): memory bounded for hours

    def write_summary(self, out, metrics, *, aborted=None):
        """Write summary.json alone (atomically): at the start of a run, ``aborted`` says that a
        run which never rewrites it was killed; ``write`` rewrites it at the end."""
        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        write_json(out / "summary.json", {"scenario": self.cfg["name"], "side": self.side, "config": self.cfg,
                                          "aborted": aborted is not None, "reason": aborted, "metrics": metrics})

    # -- the loop --------------------------------------------------------------------------
    def run(self, *, duration=None, progress=None):
        """Run the servo loop for ``duration`` [s] (default: the scenario's) or until ``stop``.

        Parameters
        ----------
        duration : float, optional
            How long to run [s] on the side's clock (None: the scenario's ``duration``).
        progress : callable, optional
            Called about twice a second as ``progress(side, elapsed)`` (elapsed [s] since the loop
            started), e.g. to write ``progress.json``.

        Returns
        -------
        dict
            The side's metrics (``metrics``: ticks, events, servo period percentiles [s],
            energies [J], the transport's and the ledger's counters).
        """
        n, Ts = self.n, self.Ts
        duration = self.cfg["duration"] if duration is None else duration
        dev = self.dev
        self._warm_up()
        if self.link is not None and self.link.wait:
            self.link.wait_start(self)       # the dashboard's start (or a signal)
        # everything loaded so far (numba, numpy, the device) out of the garbage collector's
        # sight: a full collection over it took 15-45 ms here, a stall in the loop
        gc.collect()
        gc.freeze()
        self._frozen = True
        if self.realtime is not None:
            self.realtime.enter()
        if self._log_dir is not None:
            try:
                self._open_logs()
            except LogFull as exc:
                self.fault = f"run directory not writable, the run stops: {exc}"
                raise SideFault(self.fault) from None
        dev.start()
        n_ticks = int(round(duration / Ts)) + 1
        # the controller's state, its event log sized for an event per tick of the run at most
        # (grown if a longer run needs more); a streamed run's starts over every tick
        rows = EVENT_ROWS if self._logs is not None else 1 << 16
        self.st = ctl.new_state(self.p, np.zeros(n), min(n_ticks, rows) + 1)
        st = self.st
        x_prev = np.zeros(n)
        tau_app = np.zeros(n)                  # the force applied over the last tick [N]
        tau2 = np.zeros(n)                     # the force (2) asked for over the last tick [N]
        tau = np.zeros(n)
        ylatest = np.zeros(n)
        t0 = self.clock()
        it, last_wall, next_progress = 0, None, t0
        t_last = t0
        first = True
        truth = getattr(dev, "truth", None)
        while it < n_ticks and not (self.stop and it > 0):    # tick 0 always: x(0) is in the logs
            t = t0 + it * Ts
            now = self._wait_until(t, last_wall)
            last_wall = now
            if now - t > Ts:
                self.misses += 1
                if not dev.simulated:            # a real device: skip the missed ticks
                    skip = int((now - t) / Ts)
                    self.skipped += skip
                    it += skip
                    t = t0 + it * Ts
            x, v, f = self._read()               # what the controller reads
            if first:
                ctl.begin(st, x, t)              # Algorithm 1, line 1: ybar(0) = x(0) as read
                first = False
            else:
                # the tick's real length (a real device may skip), and what the force held since the
                # last reading really dissipated: a stall is one long tick
                self._book_tick(tau_app, tau2, x_prev, x, t - t_last)
            t_last = t
            x_prev[:] = x
            # -- receive: packets due by this tick's time (causality on the shared host clock)
            self._drain(now)
            got, credit = self._take_due(t, ylatest)
            ctl.receive(st, credit)
            if got:
                ctl.accept(self.p, st, ylatest)
            if ctl.event_due(self.p, st, it, got):
                self._event(t, x)
                st = self.st
            if it % self.period_ticks == 0:
                self._send(t, x, ctl.take_dEx(st))
            ctl.control(self.p, st, x, v, tau)                  # control (2), from the readings
            cmd = np.clip(tau, -self.flim, self.flim)           # saturated here: the force applied is known
            dev.command(cmd)
            app = getattr(dev, "applied", None)
            app = cmd if app is None else np.asarray(app, float)
            if it > 0 and self.has_enc:   # worst error of the booked work from this change of force
                ctl.book_budget(st, force_change_bound(app, tau_app, self.enc))
            tau_app[:] = app
            tau2[:] = tau
            r = self.servo.row()
            r[0] = t
            xt, vt = truth() if truth is not None else (x, v)
            r[1:1 + 6 * n] = np.concatenate([xt, vt, f, tau, st.vec[ctl.V_Y], st.vec[ctl.V_YBAR]])
            r[1 + 6 * n] = self.E
            r[2 + 6 * n] = self._kinetic_energy(vt)
            c = 3 + 6 * n
            if self.has_W:
                r[c] = dev.port_work
                c += 1
            if self.has_enc:
                r[c:c + 2 * n] = np.concatenate([x, v])
                c += 2 * n
            if self.has_hand:
                r[c:c + n] = dev.xh
                r[c + n] = 1.0 if dev.grasp else 0.0
            r[-1] = 1.0 if self.enabled else 0.0
            if self.link is not None:
                self.link.tick(self, r, it)
            if self._logs is not None:
                self._stream(now, r)
            self._say_no_session(t - t0)
            if dev.simulated:
                dev.advance()
            if progress is not None and now >= next_progress:
                progress(self, t - t0)
                next_progress = now + 0.5
            it += 1
        if self.link is not None:
            self.link.finish(self)
        return self.metrics(self.clock() - t0)

    def metrics(self, wall):
        per, d = self.periods, self.delays
        ev = self.event_totals()
        m = {"side": self.side, "wall_seconds": wall, "ticks": int(self.servo.n), "events": int(ev["events"]),
             "servo_period_p50": per.percentile(50) or 0.0, "servo_period_p99": per.percentile(99) or 0.0,
             "servo_period_max": per.max or 0.0, "deadline_misses": int(self.misses),
             "tick_lateness_p50": self.lateness.percentile(50), "tick_lateness_p99": self.lateness.percentile(99),
             "tick_lateness_max": self.lateness.max,
             "realtime": None if self.realtime is None else self.realtime.granted,
             "ticks_skipped": int(self.skipped), "packets_sent": int(self.sent), "send_errors": int(self.send_errors),
             "packets_unsent": int(self.unsent), "handshake_datagrams_sent": int(self.control_sent),
             "held_dropped": int(self.held_dropped), "receive_budget_hits": int(self.budget_hits),
             "copies_received": int(self.packets.copies), "duplicates_foreign": int(self.packets.foreign),
             "decode": self.decode_stats.as_dict(), "receiver": self.receiver.stats(),
             "transport": self.transport.stats(), "ledger": self.ledger.stats(), "insecure": self.insecure,
             "one_way_delay_mean": d.mean, "one_way_delay_p50": d.percentile(50),
             "one_way_delay_p99": d.percentile(99), "one_way_delay_max": d.max,
             "energy_sent": ev["dEx"], "energy_received": ev["dEy"],
             "energy_discarded": ev["dEd"], "events_unlogged": int(self.st.fl[ctl.F_NOLOG]),
             "held_dissipation": float(self.held_sum), "debt_max": float(self.debt_max),
             "debt_final": float(self.debt), "watchdog": getattr(self.dev, "watchdog", None),
             "watchdog_cuts": int(self.cut_ticks),
             "pspm_enabled_final": bool(self.enabled),
             "dashboard": None if self.link is None else self.link.stats(),
             "session": f"{self.session:016x}"}
        acc = m["receiver"].get("accepted", 0)
        m["accepted_fraction"] = acc / max(1, m["decode"].get("ok", 0))
        m["mean_accepted_interval"] = ((self.accept_t[1] - self.accept_t[0]) / (acc - 1)
                                       if self.accept_t and acc > 1 else None)
        return m

    def write(self, out, metrics, *, aborted=None):
        """Write the per-side run directory (summary.json, servo.csv, events.csv, the packet logs); ``aborted``:
        why the run did not finish (None: it did).  After a streamed run (``stream_to``) the logs
        are only completed (their last rows flushed, closed) and the summary rewritten.  Raises
        ``OSError`` (``LogFull``: one line naming the file) when the disk refuses."""
        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        try:
            if self._logs is not None:
                try:
                    self._stream(None, final=True)
                finally:
                    self._logs.close()
            else:
                write_csv(out / "servo.csv", self.servo.cols, self.servo.data())
                write_csv(out / "events.csv", self.events.cols, self.events.data())      # sim.output's schema
                self.packets.write(out)
        finally:
            # the summary last, whatever happened to the logs, in the room held for it
            self._release_reserve()
            if self._logs is not None and self._logs.failed is not None and not (aborted or "").startswith("fault"):
                aborted = f"fault: {self.fault}"      # the last flush failed: the summary says so
            self.write_summary(out, metrics, aborted=aborted)
