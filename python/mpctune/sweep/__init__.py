"""Sweeps: controller settings × scenarios × seeds, Pareto fronts and regret.

* :mod:`mpctune.sweep.grid` — :class:`Setting`, :class:`Grid`, the default grid, TOML;
* :mod:`mpctune.sweep.engine` — :func:`run_sweep` through any ``concurrent.futures``
  executor (local processes, a Dask cluster), resumable;
* :mod:`mpctune.sweep.results` — one row per run, CSV, atomic parts;
* :mod:`mpctune.sweep.pareto` — fixed-weight Pareto fronts, regret, summary tables;
* :mod:`mpctune.sweep.cli` — ``python -m mpctune.sweep`` / ``mpctune sweep``.
"""

from mpctune.sweep.engine import SweepResult, run_sweep
from mpctune.sweep.grid import Grid, Setting, default_grid, default_settings, load_grid

__all__ = [
    "Grid",
    "Setting",
    "SweepResult",
    "default_grid",
    "default_settings",
    "load_grid",
    "run_sweep",
]
