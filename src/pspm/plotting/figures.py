"""Run figures: positions with y and ybar, forces, reservoir energies (Figs. 2-5 of the paper)."""
import numpy as np


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _axes_of(res):
    n = res.config["dof"]
    return range(min(n, 3))


def _suffix(j, res):
    return "" if res.config["dof"] == 1 else f"[{j}]"


def _unit(res, side):
    return "rad" if res.config[side]["model"] == "arm2" else "mm"


def plot_positions(res, ax=None):
    """x1, x2 and the set-positions y, ybar of both sides [mm] (joint space: [rad])."""
    ax = ax or _plt().gca()
    scale = 1.0 if _unit(res, "master") == "rad" else 1e3
    t = res.t
    for j in _axes_of(res):
        sj = _suffix(j, res)
        ax.plot(t, scale * res.servo["x"][0][:, j], "b-", lw=1.2, label=f"$x_1${sj}" if j == 0 else None)
        ax.plot(t, scale * res.servo["x"][1][:, j], "r-", lw=1.2, label=f"$x_2${sj}" if j == 0 else None)
        for s, c in ((0, "c"), (1, "m")):
            e = res.events[s]
            if len(e["t"]):
                ax.step(e["t"], scale * e["y"][:, j], c, where="post", lw=0.5, alpha=0.5,
                        label=f"$y_{s + 1}$" if j == 0 else None)
                ax.step(e["t"], scale * e["ybar"][:, j], c + "--", where="post", lw=0.8,
                        label=rf"$\bar y_{{{s + 1}}}$" if j == 0 else None)
    w = res.config["slave"]["wall"]
    if res.config["mode"] == "wall":          # the servo loop's wall, on the device
        ax.axhline(scale * res.config["wall"]["x"], color="k", lw=0.8, ls=":", label="wall")
    elif w["enabled"]:
        ax.axhline(scale * w["position"], color="k", lw=0.8, ls=":", label="wall")
    ax.set_ylabel(f"position [{_unit(res, 'master')}]")
    ax.legend(loc="upper right", fontsize=7, ncol=4)
    ax.grid(alpha=0.3)
    return ax


def plot_forces(res, ax=None):
    """External forces on master (operator) and slave (environment) [N]."""
    ax = ax or _plt().gca()
    for j in _axes_of(res):
        sj = _suffix(j, res)
        ax.plot(res.t, res.servo["f"][0][:, j], "b-", lw=0.8, label=f"$f_1${sj}")
        ax.plot(res.t, res.servo["f"][1][:, j], "r-", lw=0.8, label=f"$f_2${sj}")
    K1, K2 = (np.broadcast_to(np.asarray(res.config[s]["K"], float), (res.config["dof"],))[0]
              for s in ("master", "slave"))
    ax.plot(res.t, -(K1 / K2) * res.servo["f"][1][:, 0], "k:", lw=0.8, label=r"$-K_1K_2^{-1}f_2$")
    ax.set_ylabel("force [N]" if res.config["master"]["model"] == "point" else "torque [N m]")
    ax.legend(loc="upper right", fontsize=7, ncol=3)
    ax.grid(alpha=0.3)
    return ax


def plot_energies(res, ax=None):
    """Reservoir energies E1, E2 [J] with the ceilings; RKH's observer at a device port
    (``tdpa.kind = "rkh"``: no reservoirs) its observed energy E_obs and the PC's damping."""
    ax = ax or _plt().gca()
    tab = (res.method_log or {}).get("table", {})
    if "E_obs" in tab:
        ax.plot(res.t, tab["E_obs"], "b-", lw=1, label="$E_{obs}$ (RKH's observer)")
        ax.set_ylabel("observed energy [J]")
        ax.set_xlabel("time [s]")
        ax2 = ax.twinx()
        ax2.plot(res.t, tab["alpha"], "r-", lw=0.6, alpha=0.7, label=r"PC's $\alpha$")
        ax2.set_ylabel(r"$\alpha$ [N s/m]", color="r")
        ax.legend(loc="upper left", fontsize=7)
        ax2.legend(loc="upper right", fontsize=7)
        ax.grid(alpha=0.3)
        return ax
    ax.plot(res.t, res.servo["E"][0], "b-", lw=1, label="$E_1$")
    ax.plot(res.t, res.servo["E"][1], "r-", lw=1, label="$E_2$")
    for s, c in (("master", "b"), ("slave", "r")):
        ax.axhline(res.config[s]["Ebar"], color=c, lw=0.6, ls=":")
    ax.set_ylabel("reservoir [J]")
    ax.set_xlabel("time [s]")
    ax.legend(loc="upper right", fontsize=7)
    ax.grid(alpha=0.3)
    return ax


def plot_ve_audit(res, ax=None):
    """A MuJoCo VE's energy audit [mJ]: the world's energy E_w less E_w(0), the coupling's
    cumulative work on it, and the cumulative generated energy sum G_k (positive steps only)."""
    ax = ax or _plt().gca()
    ve = res.ve
    t1 = ve["t"] + ve["T"]
    G = ve["G"]
    ax.plot(t1, 1e3 * (ve["E_w_next"] - ve["E_w"][0]), "g-", lw=1, label=r"$E_w - E_w(0)$")
    ax.plot(t1, 1e3 * np.cumsum(ve["W"]), "k-", lw=0.8, label=r"coupling work $\sum W_k$")
    ax.plot(t1, 1e3 * np.cumsum(np.maximum(G, 0.0)), "r-", lw=1, label=r"generated $\sum (G_k)_+$")
    ax.plot(t1, 1e3 * np.cumsum(G), "r:", lw=0.8, label=r"net $\sum G_k$")
    ax.set_ylabel("MuJoCo world [mJ]")
    ax.set_xlabel("time [s]")
    ax.legend(loc="upper left", fontsize=7, ncol=2)
    ax.grid(alpha=0.3)
    return ax


def run_figure(res, *, title=None):
    """The run's figure: positions, forces and reservoir energies over time (a MuJoCo VE adds its
    energy audit), as ``pspm run`` writes it to figure.png.

    Parameters
    ----------
    res : pspm.sim.result.Result
        A simulated run.
    title : str, optional
        The figure's title (default: the scenario's name and description).

    Returns
    -------
    matplotlib.figure.Figure
        A figure of 3 panels (4 with a MuJoCo VE's audit), not attached to pyplot: it needs no
        display, and ``fig.savefig`` writes it.
    """
    from matplotlib.figure import Figure

    audit = res.ve is not None and "G" in res.ve
    fig = Figure(figsize=(9, 9.5 if audit else 7.5))
    axs = fig.subplots(4 if audit else 3, 1, sharex=True)
    plot_positions(res, axs[0])
    plot_forces(res, axs[1])
    plot_energies(res, axs[2])
    if audit:
        axs[2].set_xlabel("")
        plot_ve_audit(res, axs[3])
    c = res.config
    axs[0].set_title(title or f"{c['name']}: {c['description']}", fontsize=9)
    fig.tight_layout()
    return fig


def plot_run(res, path, *, title=None):
    """Write the figure of a run (``run_figure``) to ``path`` (PNG); returns ``path``."""
    run_figure(res, title=title).savefig(path, dpi=110)
    return path
