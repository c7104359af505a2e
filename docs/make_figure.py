"""Regenerate ``docs/errors_controls.png``, the README's figure (paper Figs. 4/7, seed 0).

Usage: ``python docs/make_figure.py`` (needs only ``pip install .``).
"""

from __future__ import annotations

from pathlib import Path

from mpctune import paper, plots
from mpctune.scenario import PaperScenario

OUT = Path(__file__).with_name("errors_controls.png")


def main() -> None:
    result = paper.run_paper(PaperScenario(), [0])
    fig = plots.errors_figure(result.logs, result.burst)
    plots.save_figure(fig, OUT, dpi=60)
    print(f"wrote {OUT} ({OUT.stat().st_size // 1024} KiB)")


if __name__ == "__main__":
    main()
