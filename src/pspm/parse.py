"""Parsers of the command line's values, one per kind, used by every command: ``hostport``
(``HOST:PORT``), ``duration`` (seconds > 0) and ``partition`` (``T0:T1``), and
``check_partitions`` for windows given as numbers.

Each raises ``ValueError`` with a one-line message (``pspm.cli`` turns it into argparse's usage
error).  May import nothing of pspm.
"""
import math


def hostport(text, *, allow_zero=False):
    """'HOST:PORT' or '[IPv6]:PORT' -> (host, port); port 0 only with ``allow_zero`` (bind to any
    free port)."""
    host, sep, port = str(text).rpartition(":")
    if not sep or not host:
        raise ValueError(f"expected HOST:PORT (e.g. 127.0.0.1:9000), got {text!r}")
    if host.startswith("[") and host.endswith("]"):
        host = host[1:-1]
    elif ":" in host:
        raise ValueError(f"expected HOST:PORT with an IPv6 host in brackets ([::1]:9000), got {text!r}")
    try:
        p = int(port)
    except ValueError:
        raise ValueError(f"port of {text!r} must be an integer, got {port!r}") from None
    lo = 0 if allow_zero else 1
    if not lo <= p <= 65535:
        raise ValueError(f"port of {text!r} must be in {lo}..65535, got {p}")
    return host, p


def duration(text):
    """A duration: a finite number of seconds > 0 -> float [s]."""
    try:
        v = float(text)
    except (TypeError, ValueError):
        v = math.nan
    if not (math.isfinite(v) and v > 0):
        raise ValueError(f"must be a finite number of seconds > 0 (a duration), got {text!r}")
    return v


def check_partitions(partitions):
    """Validate partition windows -> tuple of (t0, t1) floats [s], 0 <= t0 < t1."""
    out = []
    for i, w in enumerate(partitions or ()):
        try:
            t0, t1 = (float(v) for v in w)
        except (TypeError, ValueError):
            raise ValueError(f"partitions[{i}]: expected (t0, t1) in seconds, got {w!r}") from None
        if not (math.isfinite(t0) and math.isfinite(t1) and 0 <= t0 < t1):
            raise ValueError(f"partitions[{i}]: need finite 0 <= t0 < t1 [s], got ({t0:g}, {t1:g})")
        out.append((t0, t1))
    return tuple(out)


def partition(text):
    """'T0:T1' -> (t0, t1) [s] with finite 0 <= T0 < T1."""
    t0, sep, t1 = str(text).partition(":")
    try:
        if not sep:
            raise ValueError
        return check_partitions([(float(t0), float(t1))])[0]
    except ValueError:
        raise ValueError(f"expected T0:T1 in seconds with 0 <= T0 < T1, got {text!r}") from None
