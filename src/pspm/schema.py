"""The vocabulary of config tables: ``Spec`` (one key: kind, default, bounds, meaning) and
``ConfigError`` (a bad config, one line naming the key).

Here, below every layer, so that a coupling method can declare its own table
(``pspm.coupling.registry``) and ``pspm.scenarios`` can validate it.  May import nothing of pspm.
"""
from dataclasses import dataclass


class ConfigError(ValueError):
    """A bad scenario or override; the message is one line naming the key."""


@dataclass(frozen=True)
class Spec:
    """One config key: its kind, default, bounds and meaning (with units)."""

    kind: str            # float, int, bool, str, choice, axes (float or per-axis list), phases
    default: object
    doc: str
    lo: float | None = None        # inclusive lower bound
    gt: float | None = None        # exclusive lower bound
    hi: float | None = None        # inclusive upper bound
    choices: tuple = ()
