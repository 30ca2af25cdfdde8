"""The Z-width figure of ``pspm zwidth``: the wall damping B on x, the wall stiffness K on y (log),
the passive region of each method shaded, Colgate's bound drawn (the data: ``pspm.api.ZWidth``)."""
import math

import numpy as np

from pspm.plotting.figures import _plt

#: a colour per method (others cycle through matplotlib's)
COLOURS = {"pd": "tab:blue", "pspm": "tab:red", "pspm-trusted": "tab:orange", "rkh": "tab:green"}


def plot_zwidth(zw, ax=None, *, title=None):
    """Draw a Z-width: per method the region of (B, K) up to the boundary where every run is
    passive, shaded, its edge a line; Colgate's bound K = 2 (b - |B|) / T (b the device's
    damping, T the servo period) dashed, and the first-order line b + B = K T / 2 dotted.

    Parameters
    ----------
    zw : pspm.api.ZWidth
        The result (``summary``, ``rows``, ``b`` [N s/m], ``T`` [s]).
    ax : matplotlib.axes.Axes, optional
        Where to draw (default: a new figure's).
    title : str, optional

    Returns
    -------
    matplotlib.figure.Figure
    """
    plt = _plt()
    if ax is None:
        fig, ax = plt.subplots(figsize=(6.4, 4.6), constrained_layout=True)
    else:
        fig = ax.figure
    Ks = np.array([r["wall_K"] for r in zw.rows])
    k_lo, k_hi = float(Ks.min()), float(Ks.max())
    Bs = np.unique([r["wall_B"] for r in zw.rows])
    for i, (m, s) in enumerate(zw.summary.items()):
        c = COLOURS.get(m, f"C{i + 4}")
        B = np.array([q["B"] for q in s["boundary"]])
        K = np.array([q["K_passive"] if math.isfinite(q["K_active"]) else k_hi for q in s["boundary"]])
        K = np.where(np.isfinite(K), K, np.nan)
        if len(B) == 1:                   # one B: a bar of its passive range
            B, K = B[0] + np.array([-0.05, 0.05]) * max(zw.b, 1e-3), np.repeat(K, 2)
        ax.fill_between(B, k_lo, K, where=np.isfinite(K), color=c, alpha=0.18, step=None, linewidth=0)
        ax.plot(B, K, "-o", color=c, ms=3, lw=1.5, label=f"{m}: passive")
    lo, hi = (Bs.min(), Bs.max()) if Bs.max() > Bs.min() else (Bs[0] - 0.05 * zw.b, Bs[0] + 0.05 * zw.b)
    Bl = np.linspace(lo, hi, 200)
    Kc = 2.0 * (zw.b - np.abs(Bl)) / zw.T
    ax.plot(Bl, np.where(Kc > 0, Kc, np.nan), "k--", lw=1.2, label=r"Colgate: $b = KT/2 + |B|$")
    Ke = 2.0 * (zw.b + Bl) / zw.T
    ax.plot(Bl, np.where(Ke > 0, Ke, np.nan), "k:", lw=1.0, label=r"$b + B = KT/2$ (smooth motion)")
    ax.set_yscale("log")
    ax.set_ylim(k_lo, k_hi)
    ax.set_xlim(lo, hi)
    ax.set_xlabel("wall damping B [N s/m]")
    ax.set_ylabel("wall stiffness K [N/m]")
    ax.legend(fontsize=7, loc="lower center")
    ax.grid(True, which="both", alpha=0.25)
    ax.set_title(title or f"{zw.config['name']}: Z-width (b = {zw.b:g} N s/m, T = {1e3 * zw.T:g} ms, "
                 f"velocity {zw.velocity})", fontsize=9)
    return fig
