"""Figures, in the style of the paper's: the only module that imports matplotlib (lazily, with
the Agg backend, so runs work headless).  ``figures``: a run's positions, forces, energies.
``sweep``: a sweep's robustness maps (heatmaps per method, from ``pspm.sweep.maps``' data).
``compare``: the coupling methods of ``pspm compare`` overlaid.  ``zwidth``: the Z-width of
``pspm zwidth`` (the passive region per method, Colgate's bound).  May import: numpy, matplotlib
(lazily) and the data of every layer below it (results, maps); never the runtime or the CLI.
"""
from pspm.plotting.compare import compare_figure, plot_compare
from pspm.plotting.figures import plot_energies, plot_forces, plot_positions, plot_run, run_figure
from pspm.plotting.sweep import plot_maps, plot_sweep
from pspm.plotting.zwidth import plot_zwidth

__all__ = ["compare_figure", "plot_compare", "plot_energies", "plot_forces", "plot_maps", "plot_positions", "plot_run",
           "plot_sweep", "plot_zwidth", "run_figure"]
