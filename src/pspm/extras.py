"""The one exception for an optional part of pspm that is not installed: ``MissingExtra``.

Each optional part (``mujoco``, ``dashboard``, ``sweep``, ``openhaptics``, ``forcedimension``,
``mcap``, ``foxglove``, ``pandas``) raises it, or a
subclass kept under its old name, with a one-line message that names the extra to install
(``pip install 'pspm[EXTRA]'``); ``pspm`` prints that line and exits with 2.  May import
nothing of pspm.
"""


class MissingExtra(ImportError):
    """An optional dependency is missing; the message (one line) names the extra to install.

    Attributes
    ----------
    extra : str or None
        The extra of ``pyproject.toml`` that installs it (``"sweep"``); None: not one package
        (e.g. a native library).
    """

    extra = None

