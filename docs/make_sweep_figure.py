"""Regenerate the sweep figures under ``docs/``.

* ``docs/sweep_front_paper.png``: the ``paper`` scenario's fixed-weight Pareto front (medians
  over the seeds, quartile bars) and the tuned settings of the default grid;
* ``docs/sweep_fronts.png``: the same for every scenario of the suite (only from a sweep
  directory).

Usage: ``python docs/make_sweep_figure.py`` (runs the ``paper`` scenario's part of the default
grid, 820 closed loops, about 20 s; needs only ``pip install .``), or
``python docs/make_sweep_figure.py DIR`` to draw both figures from an existing sweep directory
(the README's are from ``python -m mpctune sweep --out DIR --seed0 20``).
"""

from __future__ import annotations

import math
import sys
import tempfile
from pathlib import Path

from matplotlib.figure import Figure
from mpctune.metrics import atomic_write
from mpctune.sweep import engine, pareto, report
from mpctune.sweep.grid import default_grid
from mpctune.sweep.results import read_rows_csv

DOCS = Path(__file__).parent


def _save(fig: Figure, name: str, dpi: int) -> None:
    path = DOCS / name
    with atomic_write(path, "wb") as f:
        fig.savefig(f, format="png", dpi=dpi)
    print(f"wrote {path} ({path.stat().st_size // 1024} KiB)")


def main(argv: list[str]) -> None:
    if argv:
        rows = read_rows_csv(Path(argv[0]) / "rows.csv")
    else:
        with tempfile.TemporaryDirectory() as tmp:
            rows = engine.run_sweep(default_grid().select(scenarios=["paper"]), tmp).rows
    table = pareto.analyse(rows)
    seeds = sorted({r["seed"] for r in rows})
    what = f"medians over seeds {seeds[0]}..{seeds[-1]}, quartile bars"
    fig = Figure(figsize=(6.4, 4.4), layout="constrained")
    report.plot_front(fig.add_subplot(), table, "paper")
    fig.axes[0].set_title(f"paper scenario: {what}")
    _save(fig, "sweep_front_paper.png", 80)
    scen = list(dict.fromkeys(t["scenario"] for t in table))
    if len(scen) > 1:
        ncol = 4
        fig = Figure(figsize=(4.2 * ncol, 3.4 * math.ceil(len(scen) / ncol)), layout="constrained")
        axes = fig.subplots(math.ceil(len(scen) / ncol), ncol, squeeze=False)
        for ax, s in zip(axes.flat, scen, strict=False):
            report.plot_front(ax, table, s)
        for ax in list(axes.flat)[len(scen) :]:
            ax.set_visible(False)
        fig.suptitle(f"the scenario suite: {what}")
        _save(fig, "sweep_fronts.png", 60)


if __name__ == "__main__":
    main(sys.argv[1:])
