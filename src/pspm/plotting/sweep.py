"""Robustness maps of a sweep: one heatmap panel per method (``pspm sweep plot``; the maps as
data come from ``pspm.sweep.maps``)."""
from pathlib import Path

import numpy as np

from pspm.plotting.figures import _plt


def _fmt(v):
    return f"{v:.3g}" if np.isfinite(v) else "-"


def plot_maps(maps, path, *, title=""):
    """Draw ``maps`` (``pspm.sweep.maps.Map``, one per method, same axes) side by side with one
    colour scale, and save the figure to ``path`` (PNG)."""
    plt = _plt()
    from matplotlib.colors import LogNorm, Normalize

    n = len(maps)
    fig, axs = plt.subplots(1, n, figsize=(4.2 * n + 1.2, 3.9), squeeze=False, constrained_layout=True)
    z_all = np.concatenate([m.z.ravel() for m in maps])
    fin = z_all[np.isfinite(z_all)]
    log = maps[0].z_log and fin.size and fin.min() > 0
    lo, hi = (fin.min(), fin.max()) if fin.size else (0.0, 1.0)
    if hi <= lo:
        lo, hi = (lo - 0.5, hi + 0.5) if not log else (lo / 2, hi * 2)
    if maps[0].label.startswith("fraction"):
        lo, hi = 0.0, 1.0
    norm = LogNorm(lo, hi) if log else Normalize(lo, hi)
    cmap = plt.get_cmap("viridis").with_extremes(bad="0.85")      # grey: no value (e.g. none stable)
    im = None
    for ax, m in zip(axs[0], maps, strict=True):
        im = ax.imshow(np.ma.masked_invalid(m.z), origin="lower", aspect="auto", cmap=cmap, norm=norm,
                       interpolation="nearest")
        for axis, vals, name in ((ax.xaxis, m.x, m.x_name), (ax.yaxis, m.y, m.y_name)):
            step = max(1, int(np.ceil(len(vals) / 8)))
            axis.set_ticks(range(0, len(vals), step))
            axis.set_ticklabels([_fmt(v) for v in vals[::step]])
            axis.set_label_text(name)
        if m.z.size <= 100:
            for (j, i), v in np.ndenumerate(m.z):
                if np.isfinite(v):
                    light = norm(v) < 0.5
                    ax.text(i, j, _fmt(v), ha="center", va="center", fontsize=7, color="w" if light else "k")
        ax.set_title(m.method)
    fig.colorbar(im, ax=list(axs[0]), label=maps[0].label, shrink=0.9)
    if title:
        fig.suptitle(title, fontsize=9)
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return Path(path)


def plot_sweep(figures, figdir, *, title=""):
    """Draw a sweep's maps (``pspm.sweep.maps.read_maps``: ``[(name, [Map, ...]), ...]``) as
    ``FIGDIR/<name>.png``, one figure per name; returns the paths."""
    figdir = Path(figdir)
    return [plot_maps(maps, figdir / f"{name}.png", title=title) for name, maps in figures]
