"""Figures, in the style of the paper's: the only module that imports matplotlib (lazily, with
the Agg backend, so runs work headless)."""
from pspm.plotting.figures import plot_energies, plot_forces, plot_positions, plot_run

__all__ = ["plot_energies", "plot_forces", "plot_positions", "plot_run"]
