"""A device of your own behind pspm's real-time side loop (``pspm.Side``, what `pspm side` runs).

A device is an object with ``start()``, ``read() -> (x, v, f)`` [m, m/s, N] (each an array of
``dof``), ``command(u)`` (the force to apply [N], already saturated at ``force_limit``),
``close()`` and ``simulated`` (True: the loop calls ``advance()`` once per servo tick and never
skips a tick; a real device sets it False and moves on its own).  Here the "hardware" is a
0.6 kg slider with viscous friction integrated in Python, and, so that the example runs anywhere
in a second, the side runs on a fake clock and a fake network, as the test suite does: the
master's packets (a set-position that steps 20 mm) are sealed by a real ``Transport`` with the
pre-shared key and arrive 40-120 ms late, out of order.  On real hardware, drop the fake clock
and network: ``Side(cfg, 2, bind=("0.0.0.0", 7002), peer=("master-host", 7001), key=key,
device=MyDevice(...))`` and ``side.run()``.

    python examples/custom_device.py [--duration 1.0]
"""
import argparse

import numpy as np

import pspm
from pspm.runtime import wire
from pspm.runtime.session import Transport

T0 = 1000.0                     # the fake clock's start [s]
KEY = bytes(range(32))          # a pre-shared key (pspm keygen FILE writes a random one)


class Slider:
    """The "hardware": a point mass on a rail with viscous friction, one servo tick per advance."""

    simulated = True

    def __init__(self, *, mass=0.6, friction=0.5, x0=-0.05, Ts=1e-3):
        self.m, self.b, self.Ts = mass, friction, Ts
        self.x, self.v, self.u = np.array([x0]), np.zeros(1), np.zeros(1)

    def start(self):
        pass

    def read(self):
        return self.x.copy(), self.v.copy(), np.zeros(1)        # position [m], velocity [m/s], external force [N]

    def command(self, u):
        self.u = np.array(u, float)

    def advance(self):                                          # semi-implicit Euler over one tick
        self.v = (self.v + self.Ts * self.u / self.m) / (1.0 + self.Ts * self.b / self.m)
        self.x = self.x + self.Ts * self.v

    def close(self):
        self.u = np.zeros(1)


class FakeClock:
    """A monotonic clock that advances only when read (a little) or slept on."""

    def __init__(self):
        self.now = T0

    def clock(self):
        self.now += 1e-7
        return self.now

    def sleep(self, dt):
        self.now += max(dt, 0.0)


class FakeNet:
    """The side's socket: datagrams delivered at their arrival times; what the side sends goes to
    the master's transport (its handshake reply, its data packets opened)."""

    def __init__(self, fc, peer):
        self.fc, self.peer, self.inbox, self.received = fc, peer, [], 0

    def deliver(self, t, data):
        self.inbox.append((t, bytes(data)))
        self.inbox.sort(key=lambda e: e[0])

    def send(self, data):
        _, pkt, reply = self.peer.receive(bytes(data), self.fc.now)
        self.received += pkt is not None
        if reply is not None:
            self.deliver(self.fc.now, reply)
        return len(data)

    def recv(self, n):
        if self.inbox and self.inbox[0][0] <= self.fc.now:
            return self.inbox.pop(0)[1]
        raise BlockingIOError

    def close(self):
        pass


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--duration", type=float, default=1.0, help="run time on the fake clock [s]")
    a = p.parse_args(argv)
    cfg = pspm.load_config("teleop-demo", overrides={"duration": a.duration, "pspm.iir": False})
    fc = FakeClock()
    dev = Slider(x0=cfg["slave"]["x0"], Ts=1.0 / cfg["servo_rate"])
    side = pspm.Side(cfg, 2, bind=("127.0.0.1", 0), peer=("127.0.0.1", 9), key=KEY, device=dev,
                     clock=fc.clock, sleep=fc.sleep)
    side.sock.close()
    master = Transport(KEY, initiator=True, prologue=wire.prologue(cfg), dof=1)
    net = side.sock = FakeNet(fc, master)
    (hello,) = master.poll(T0)                          # the handshake, as over UDP
    _, _, reply = side.transport.receive(hello, T0)
    master.receive(reply, T0)
    rng = np.random.default_rng(0)
    period, x0 = cfg["network"]["period"], cfg["slave"]["x0"]
    for q in range(int(a.duration / period)):          # the master's packets: y steps 20 mm at 0.2 s
        t_send = T0 + q * period
        y = x0 + (0.02 if t_send - T0 >= 0.2 else 0.0)
        net.deliver(t_send + rng.uniform(0.04, 0.12), master.seal(t_send, (y,), 0.0))
    with side:                                          # the socket and the device always close
        m = side.run()
    print(f"slave side with a custom device: {m['ticks']} ticks, {m['events']} PSPM events, "
          f"{net.received} packets sent to the master")
    print(f"  slider moved {1e3 * (dev.x[0] - x0):.2f} mm towards the 20 mm step; reservoir E2 = "
          f"{1e3 * side.E:.2f} mJ (ceiling {1e3 * cfg['slave']['Ebar']:.0f} mJ)")
    return side, dev


if __name__ == "__main__":
    main()
