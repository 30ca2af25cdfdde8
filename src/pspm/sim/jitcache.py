"""Whether a compiled entry point must compile before it runs, and the one line that says so.

numba compiles a specialisation of the simulator's loop (``engine._ticks``: one per coupling
method, teleoperation or haptic) or of the haptic device's chunks (``device.device_ticks``) the
first time it runs on a machine, and caches it (``cache=True``); a new user's first ``pspm run``
would otherwise wait without a word.  ``must_compile`` tells from numba's own cache index (the
index file of the function, the key of the signature the arguments have), without compiling or
loading anything; ``announce`` prints, once per process, to stderr:

    compiling the simulation core for this machine, once: ~N s

with N the CPU seconds such a compile took on a 2-core machine (``pspm bench --cold``), times
the number of specialisations due.  A warm run (the specialisation cached, or already compiled
in this process) prints nothing.  ``pspm reproduce`` shows the same words in its progress
(``showing``: the notices go to its progress line instead of stderr).  May import numba and the standard
library only.
"""
import sys

#: CPU seconds of a first compile (``pspm bench --cold``, 2026-12-20 08:59 UTC, this project's
#: 2-core machine, load 0.8-1.0): a process's first loop specialisation (``contact`` with pspm:
#: 20.8 s; ``haptic-push`` 28.5 s; tdpa alone 16.4 s), each further method's (``compare-after``:
#: 33.6 s for three, one after the other), the haptic device's chunks of a MuJoCo scene
#: (``mj-wall``: 25.0 s); rounded up, as this machine's speed moves by up to a half
SECONDS = {"loop": 25, "method": 12, "device": 25}

#: the words of the notice (``announce``), without the estimate
WORDS = "compiling the simulation core for this machine, once"

_state = {"told": False, "sink": None}


def must_compile(dispatcher, args):
    """True if calling the numba ``dispatcher`` with ``args`` would compile: its specialisation
    for their types is neither in this process nor in numba's cache.  Reads the cache's index
    file only; False if that cannot be told (a notice is never printed for a warm run)."""
    try:
        sig = tuple(dispatcher.typeof_pyval(a) for a in args)
        if sig in dispatcher.overloads:
            return False
        cache = dispatcher._cache          # numba's FunctionCache (a NullCache without cache=True)
        index = getattr(cache, "_cache_file", None)
        if index is None:
            return False
        key = cache._index_key(sig, dispatcher.targetctx.codegen())
        return key not in index._load_index()
    except Exception:                      # a numba without these internals: say nothing
        return False


def notice(seconds):
    """The notice's line for an estimated ``seconds`` of compile."""
    return f"{WORDS}: ~{max(1, round(seconds))} s"


def estimate(n, first=None):
    """CPU seconds of ``n`` loop specialisations (``first``: whether one is this process's first;
    None: if nothing was announced yet)."""
    if n <= 0:
        return 0.0
    first = not _state["told"] if first is None else first
    return (SECONDS["loop"] if first else SECONDS["method"]) + SECONDS["method"] * (n - 1)


def told():
    """Whether this process has printed the notice (a second compile stays silent on stderr)."""
    return _state["told"] and _state["sink"] is None


def announce(seconds):
    """Print ``notice(seconds)`` to stderr unless this process already did; with a ``sink``
    (``showing``), hand every notice to it instead."""
    sink = _state["sink"]
    first = not _state["told"]
    _state["told"] = True
    if sink is not None:
        sink(notice(seconds))
    elif first:
        print(notice(seconds), file=sys.stderr, flush=True)


class showing:
    """Context manager: every notice goes to ``sink(line)`` (``pspm reproduce``'s progress line)
    instead of stderr."""

    def __init__(self, sink):
        self.sink = sink

    def __enter__(self):
        self.prev = _state["sink"]
        _state["sink"] = self.sink
        return self

    def __exit__(self, *exc):
        _state["sink"] = self.prev
        return False
