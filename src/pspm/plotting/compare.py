"""The methods of ``pspm compare`` overlaid: positions, the operator's force, controller storage."""
from pspm.plotting.figures import _plt

#: a colour per method, the same in every figure
COLOURS = {"pspm": "tab:blue", "pd": "tab:gray", "tdpa": "tab:orange", "wave": "tab:green", "tank": "tab:red"}


def _stride(n, points=20000):
    return max(1, n // points)


def plot_compare(results, path=None, *, title=None, axs=None):
    """Overlay the runs of ``results`` ({method: Result}) on three panels: x1 (solid) and x2
    (dashed) [mm], the operator's force f1 [N], the storage S1 + S2 of the controllers [J].
    Written to ``path`` (PNG) if given; returns the axes."""
    plt = _plt()
    fig = None
    if axs is None:
        fig, axs = plt.subplots(3, 1, figsize=(10, 8), sharex=True)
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
        plt.close(fig)
    return axs
