"""The methods of ``pspm compare`` overlaid: positions, the operator's force, controller storage."""
#: a colour per method, the same in every figure
COLOURS = {"pspm": "tab:blue", "pd": "tab:gray", "tdpa": "tab:orange", "wave": "tab:green", "tank": "tab:red"}


def _stride(n, points=20000):
    return max(1, n // points)


def plot_compare(results, path=None, *, title=None, axs=None):
    """Overlay the runs of ``results`` ({method: Result}) on three panels: x1 (solid) and x2
    (dashed) [mm], the operator's force f1 [N], the storage S1 + S2 of the controllers [J].
    Written to ``path`` (PNG) if given; returns the axes."""
    fig = None
    if axs is None:
        fig = compare_figure_base()
        axs = fig.axes
    for m, res in results.items():
        k = _stride(len(res.t))
        t, c = res.t[::k], COLOURS.get(m, None)
        axs[0].plot(t, 1e3 * res.servo["x"][0][::k, 0], "-", color=c, lw=1.0, label=m)
        axs[0].plot(t, 1e3 * res.servo["x"][1][::k, 0], "--", color=c, lw=0.8)
        axs[1].plot(t, res.servo["f"][0][::k, 0], "-", color=c, lw=0.7, label=m)
        axs[2].plot(t, res.servo["S"].sum(axis=0)[::k], "-", color=c, lw=0.9, label=m)
    w = next(iter(results.values())).config["slave"]["wall"]
    if w["enabled"]:
        axs[0].axhline(1e3 * w["position"], color="k", lw=0.8, ls=":")
    axs[0].set_ylabel("x1 (solid), x2 (dashed) [mm]")
    axs[1].set_ylabel("operator force f1 [N]")
    axs[2].set_ylabel("storage S1 + S2 [J]")
    axs[2].set_yscale("symlog", linthresh=1e-3)
    axs[2].set_xlabel("time [s]")
    for ax in axs:
        ax.grid(alpha=0.3)
        ax.legend(loc="upper right", fontsize=7, ncol=len(results))
    if title:
        axs[0].set_title(title, fontsize=9)
    if path is not None and fig is not None:
        fig.tight_layout()
        fig.savefig(path, dpi=110)
    return axs


def compare_figure_base():
    """An empty figure of the comparison's three panels (not attached to pyplot)."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(10, 8))
    fig.subplots(3, 1, sharex=True)
    return fig


def compare_figure(results, *, title=None):
    """The comparison's figure (``plot_compare``'s three panels) of ``results`` ({method: Result}).

    Parameters
    ----------
    results : dict of str to pspm.sim.result.Result
        One run per method, on the same scenario.
    title : str, optional
        The figure's title.

    Returns
    -------
    matplotlib.figure.Figure
        Not attached to pyplot (``fig.savefig`` writes it).
    """
    fig = compare_figure_base()
    plot_compare(results, title=title, axs=fig.axes)
    fig.tight_layout()
    return fig
