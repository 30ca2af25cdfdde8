"""``pspm devices``: the device backends of ``DEVICES`` and whether each can run on this machine.

A probe loads a backend's package and native library but opens no device (opening one would
start it: a PHANTOM's HD scheduler, a Force Dimension device's forces).
"""
from pspm.runtime.devices import DEVICES


def _simulated():
    return True, "simulated plant (always available)"


def _openhaptics():
    from pspm.runtime.openhaptics import DependencyNotInstalled, load_pyopenhaptics

    try:
        load_pyopenhaptics()
    except DependencyNotInstalled as exc:
        return False, str(exc)
    return True, "pyOpenHaptics loads libHD (a device is looked for only when a side opens it)"


def _forcedimension():
    from pspm.runtime.forcedimension import probe

    return probe()


#: backend name -> () -> (can run, why)
PROBES = {"sim": _simulated, "simhw": _simulated, "openhaptics": _openhaptics, "forcedimension": _forcedimension}


def status():
    """[(name, can run, why)] for every backend of ``DEVICES``, in its order."""
    out = []
    for name in DEVICES:
        probe = PROBES.get(name)
        ok, why = probe() if probe is not None else (False, "no probe for this backend")
        out.append((name, ok, why))
    return out


def cli(a):
    """``pspm devices``: one line per backend; exit 0."""
    for name, ok, why in status():
        print(f"{name:<16} {'yes' if ok else 'no':<4} {why}")
    return 0
