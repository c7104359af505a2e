"""Regenerate ``docs/errors_controls.png``, the README's figure (paper Figs. 4/7, seed 0).

Usage: ``python docs/make_figure.py`` (needs only ``pip install .``). Rendered at
:data:`DPI` (1440 × 1200 px) so that its labels can be read where the README shows it.
"""

from __future__ import annotations

from pathlib import Path

from mpctune import paper, plots
from mpctune.paper import PaperScenario

OUT = Path(__file__).with_name("errors_controls.png")
#: 12 × 10 in at 120 dpi: the axis labels and ticks stay legible when GitHub scales it down.
DPI = 120


def main() -> None:
    result = paper.run_paper(PaperScenario(), [0])
    caption = result.figure_caption()
    fig = plots.errors_figure(result.logs, result.burst, caption=caption)
    plots.save_figure(
        fig, OUT, dpi=DPI, metadata={"Title": "errors_controls", "Description": caption}
    )
    print(f"wrote {OUT} ({OUT.stat().st_size // 1024} KiB): {caption}")


if __name__ == "__main__":
    main()
