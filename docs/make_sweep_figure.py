"""Regenerate ``docs/sweep_front_paper.png``: the ``paper`` scenario's fixed-weight Pareto
front (medians over seeds 0..19, quartile bars) and the tuned settings of the default grid.

Usage: ``python docs/make_sweep_figure.py`` (runs the 320 closed loops of the ``paper``
scenario, a few seconds; needs only ``pip install .``), or
``python docs/make_sweep_figure.py DIR`` to draw from an existing sweep directory
(``python -m mpctune sweep --out DIR``).
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

from matplotlib.figure import Figure
from mpctune.metrics import atomic_write
from mpctune.sweep import engine, pareto, report
from mpctune.sweep.grid import default_grid
from mpctune.sweep.results import read_rows_csv

OUT = Path(__file__).with_name("sweep_front_paper.png")


def main(argv: list[str]) -> None:
    if argv:
        rows = [r for r in read_rows_csv(Path(argv[0]) / "rows.csv") if r["scenario"] == "paper"]
    else:
        with tempfile.TemporaryDirectory() as tmp:
            rows = engine.run_sweep(default_grid().select(scenarios=["paper"]), tmp).rows
    table = pareto.analyse(rows)
    fig = Figure(figsize=(6.4, 4.4), layout="constrained")
    ax = fig.add_subplot()
    report.plot_front(ax, table, "paper")
    ax.set_title("paper scenario: medians over 20 seeds, quartile bars")
    with atomic_write(OUT, "wb") as f:
        fig.savefig(f, format="png", dpi=80)
    print(f"wrote {OUT} ({OUT.stat().st_size // 1024} KiB)")


if __name__ == "__main__":
    main(sys.argv[1:])
