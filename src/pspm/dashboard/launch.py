"""Start the dashboard's process for ``pspm teleop`` or ``pspm side`` (no web stack imported here).

``Dashboard(...)`` checks the options, makes the private link directory (mode 0700: the
sides', the relay's and the dashboard's Unix sockets), binds the page's TCP socket in this
process (so that a busy port is one line before anything starts, and the URL is known), and
starts ``python -m pspm.dashboard.server`` with that socket.  Bound to loopback (the default)
the page needs no token; bound anywhere else (``--dashboard-host``) every request must carry
the random token printed in the URL (403 without it).  ``close()`` (or leaving the ``with``
block) ends the process and removes the directory.
"""
import ipaddress
import json
import os
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import tempfile

from pspm.runtime.dashlink import DASH_SOCK

#: the page's port when none is given (0: any free port)
DEFAULT_PORT = 8765
DEFAULT_HOST = "127.0.0.1"
#: the parent's socket in the link directory (it tells the dashboard that the run is over)
CTL_SOCK = "ctl.sock"
RELAY_SOCK = "relay.sock"


def is_loopback(host):
    """Whether every address ``host`` resolves to is a loopback address (False if it does not resolve)."""
    try:
        infos = socket.getaddrinfo(host, None, socket.AF_UNSPEC, socket.SOCK_STREAM)
    except (socket.gaierror, UnicodeError):
        return False
    return bool(infos) and all(ipaddress.ip_address(i[4][0].split("%")[0]).is_loopback for i in infos)


def check_options(*, dashboard, port, host, open_browser):
    """The dashboard's options, checked: ValueError with one line naming the option."""
    if not dashboard:
        given = [o for o, v in (("--port", port), ("--dashboard-host", host), ("--open", open_browser or None))
                 if v is not None]
        if given:
            raise ValueError(f"{given[0]}: only with --dashboard")
        return
    if port is not None and not 0 <= port <= 65535:
        raise ValueError(f"--port: must be in 0..65535 (0: any free port), got {port}")
    if host is not None:
        if not host or len(host) > 253 or any(c.isspace() for c in host):
            raise ValueError(f"--dashboard-host: expected a host name or address, got {host!r}")


def check_mouse(cfg, *, role, dashboard, device):
    """``operator.mode = "mouse"`` needs the dashboard and a simulated master, and the dashboard a
    side loop it can link to (not a MuJoCo VE's own): ValueError otherwise."""
    if dashboard and cfg["mode"] == "haptic" and cfg["ve"]["engine"] == "mujoco":
        # MujocoVESide runs its own loop, which takes no link: the page would wait for it forever
        raise ValueError('--dashboard: not available with a MuJoCo VE (ve.engine = "mujoco") yet')
    if cfg["operator"]["mode"] != "mouse" or role != "master":
        return
    if not dashboard:
        raise ValueError("operator.mode: 'mouse' needs --dashboard (the pointer on the live page drives the master)")
    if device not in ("sim", "simhw"):
        raise ValueError(f"operator.mode: 'mouse' drives a simulated master (--device sim or simhw), not {device!r}")


class Dashboard:
    """The dashboard's process and its link directory (a context manager: both always go).

    Parameters
    ----------
    scenario : str
        Scenario name or path, as given to the command.
    overrides : sequence of str
        ``--set`` items.
    seed : int or None
        ``--seed``.
    roles : sequence of str
        The sides it shows and drives.
    host : str or None
        Address to bind (None: 127.0.0.1).
    port : int or None
        TCP port (None: ``DEFAULT_PORT``; 0: any free port).
    relay : bool
        Whether a relay takes live channel changes at ``relay_path``.
    python : str
        The interpreter of the server process.
    """

    def __init__(self, *, scenario, overrides=(), seed=None, roles, host=None, port=None, relay=False,
                 python=sys.executable):
        host = DEFAULT_HOST if host is None else host
        port = DEFAULT_PORT if port is None else port
        self.dir = tempfile.mkdtemp(prefix="pspm-dash-")        # mode 0700
        self.proc, self._ctl = None, None
        self.listener = None
        try:
            loop = is_loopback(host)
            self.token = None if loop else secrets.token_urlsafe(18)
            try:
                infos = socket.getaddrinfo(host, port, socket.AF_UNSPEC, socket.SOCK_STREAM, 0, socket.AI_PASSIVE)
            except (socket.gaierror, UnicodeError) as exc:
                raise OSError(f"--dashboard-host {host!r}: cannot resolve: {exc}") from None
            fam, _, _, _, sa = infos[0]
            lst = socket.socket(fam, socket.SOCK_STREAM)
            try:
                lst.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
                lst.bind(sa)
                lst.listen(64)
            except OSError as exc:
                lst.close()
                raise OSError(f"--port {port}: cannot listen on {host}:{port}: {exc.strerror or exc}"
                              + ("; choose another (--port 0: any free port)" if exc.errno == 98 else "")) from None
            self.listener = lst
            self.port = lst.getsockname()[1]
            if host in ("0.0.0.0", "::"):       # every address: name this machine
                host = socket.gethostname()
            shown = f"[{host}]" if ":" in host else host
            self.url = f"http://{shown}:{self.port}/" + (f"?token={self.token}" if self.token else "")
            self.relay_path = os.path.join(self.dir, RELAY_SOCK) if relay else None
            cmd = [python, "-m", "pspm.dashboard.server", "--fd", str(lst.fileno()), "--dir", self.dir,
                   "--roles", ",".join(roles), "--scenario", str(scenario), "--port", str(self.port)]
            for o in overrides:
                cmd += ["--set", o]
            if seed is not None:
                cmd += ["--seed", str(seed)]
            if self.relay_path:
                cmd += ["--relay", self.relay_path]
            if loop:
                cmd.append("--loopback")
            env = dict(os.environ)
            env.pop("PSPM_KEY", None)                    # the dashboard holds no key
            if self.token:
                env["PSPM_DASHBOARD_TOKEN"] = self.token     # not on a command line others can read
            # its own process group: a Ctrl-C at the terminal reaches the command, which ends it
            self.proc = subprocess.Popen(cmd, pass_fds=(lst.fileno(),), env=env, process_group=0)
        except BaseException:
            self.close()
            raise

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def notify(self, doc):
        """Tell the page something (``{"type": "finished", ...}``); never waits, never fails."""
        try:
            if self._ctl is None:
                self._ctl = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
                self._ctl.bind(os.path.join(self.dir, CTL_SOCK))
                self._ctl.setblocking(False)
            self._ctl.sendto(json.dumps(doc).encode(), os.path.join(self.dir, DASH_SOCK))
        except OSError:
            pass

    def close(self):
        """End the server process (SIGTERM, then SIGKILL after 5 s) and remove the directory."""
        try:
            if self.proc is not None and self.proc.poll() is None:
                self.proc.send_signal(signal.SIGTERM)
                try:
                    self.proc.wait(timeout=5)
                except subprocess.TimeoutExpired:
                    self.proc.kill()
                    self.proc.wait()
        finally:
            for s in (self.listener, self._ctl):
                if s is not None:
                    s.close()
            self.listener = self._ctl = None
            shutil.rmtree(self.dir, ignore_errors=True)


def for_side(args, cfg, role, *, echo):
    """``pspm side``'s dashboard options -> (``SideLink`` or None, ``Dashboard`` or None).

    ``--dashboard``: a dashboard of this side alone, in its own process; ``--dashboard-link
    DIR`` (given by ``pspm teleop``): the link to the pair's dashboard.  Bad options raise
    ValueError (one line); ``echo`` prints the URL."""
    from pspm.runtime.dashlink import SideLink

    dash = getattr(args, "dashboard", False)
    linkdir = getattr(args, "dashboard_link", None)
    check_options(dashboard=dash, port=getattr(args, "port", None), host=getattr(args, "dashboard_host", None),
                  open_browser=getattr(args, "open", False))
    check_mouse(cfg, role=role, dashboard=dash or linkdir is not None, device=args.device)
    if linkdir is not None:
        if dash:
            raise ValueError("--dashboard-link: not with --dashboard")
        if not os.path.isdir(linkdir):
            raise ValueError(f"--dashboard-link: no such directory {linkdir!r}")
        return SideLink(linkdir, role), None
    if not dash:
        return None, None
    from pspm.dashboard import require

    require()
    d = Dashboard(scenario=args.scenario, overrides=args.set, seed=args.seed, roles=(role,),
                  host=args.dashboard_host, port=args.port)
    try:
        link = SideLink(d.dir, role)
    except BaseException:
        d.close()
        raise
    echo(f"dashboard: {d.url} (press Start on the page; Ctrl-C to quit)")
    if args.open:
        import webbrowser

        webbrowser.open(d.url)
    return link, d
