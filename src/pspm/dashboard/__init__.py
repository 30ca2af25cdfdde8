"""The live dashboard: a local web page that shows a running teleoperation and drives its master.

``pspm teleop SCENARIO --dashboard`` and ``pspm side ... --dashboard`` start it (``launch``) in
a process of its own: an ASGI app (starlette, served by uvicorn, WebSockets by ``websockets``:
the ``dashboard`` extra, imported only here and only when asked for) that reads the sides'
snapshots from a Unix datagram socket (``pspm.runtime.dashlink``), turns them into what the
page plots (``aggregate``, pure data) and streams it over a WebSocket; the page (``static/``:
uPlot, vendored with its license, no CDN) sends back the operator's pointer and the controls,
checked here and again by each side.

May import: pspm.extras, pspm.scenarios, pspm.sim, pspm.runtime; never pspm.apps or the CLI; the
web stack only inside ``server``.
"""


from pspm.extras import MissingExtra


class DependencyNotInstalled(MissingExtra):
    """The dashboard's web stack is missing; the message names the extra to install
    (``pspm.extras.MissingExtra`` under its old name)."""

    extra = "dashboard"


def require():
    """Import the web stack, or raise ``DependencyNotInstalled`` with a one-line message."""
    try:
        import starlette  # noqa: F401
        import uvicorn  # noqa: F401
        import websockets  # noqa: F401
    except ImportError as exc:
        raise DependencyNotInstalled(f"--dashboard needs the 'dashboard' extra ({exc.name} is missing): "
                                     "pip install 'pspm[dashboard]'") from None
