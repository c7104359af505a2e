"""The outcome of the paper's experiment: :class:`PaperResult`, its table and captions."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .. import metrics as _metrics
from .scenario import PaperScenario, steps

__all__ = ["PaperResult", "seed_label"]


@dataclass
class PaperResult:
    """Outcome of :func:`run_paper`.

    Attributes
    ----------
    scenario : PaperScenario
        The scenario as run (with ``law`` and ``phi`` filled in).
    seeds : list of int
    phi : float
        The calibrated (or given) ``φ``.
    per_seed : list of dict
        :func:`mpctune.metrics.compare` output for each seed.
    summary : dict
        :func:`mpctune.metrics.summarize` of ``per_seed``.
    logs : dict
        ``{"untuned": log, "tuned": log}`` of the first seed (for the figures).
    burst : ndarray of bool (T,)
        The burst-window steps.
    timing : dict
        Wall times [s]: ``"calibration"``, ``"untuned"``, ``"tuned"``, ``"total"``.
    robot, plant : dict
        The actual parameters of the controller's robot model and of the simulated plant
        (:func:`robot_parameters`), not just the scenario's overrides.
    version : str
        ``mpctune.__version__`` of the run.

    Examples
    --------
    >>> from mpctune.paper import PaperScenario, run_paper
    >>> r = run_paper(PaperScenario(duration=0.5, phi=1e7), seeds=[0, 1])
    >>> r.seeds, r.phi, sorted(r.logs), r.burst.shape
    ([0, 1], 10000000.0, ['tuned', 'untuned'], (25,))
    >>> r.burst_steps, r.notes()[0].split(":")[0]
    (0, 'no burst window within the simulated 0.5 s (the first starts at t = 4 s)')
    >>> d = r.to_dict()
    >>> d["steps"], d["seeds"], d["scenario"]["plant"]["slider_mass"]
    (25, [0, 1], 2.0)
    >>> r.describe().split(", ", 1)[1]
    'law=precision, phi=1e+07, seeds=0..1, 0.5 s (T=25 steps)'
    >>> r.figure_caption().endswith("showing seed 0 (the first of 2)")
    True
    >>> print(r.table().splitlines()[3].split())
    ['scope', 'metric', 'unit', 'untuned', 'tuned', 'tuned/untuned', 'median', 'ratio']
    """

    scenario: PaperScenario
    seeds: list[int]
    phi: float
    per_seed: list[dict[str, Any]]
    summary: dict[str, Any]
    logs: dict[str, dict[str, np.ndarray]]
    burst: np.ndarray
    timing: dict[str, float] = field(default_factory=dict)
    robot: dict[str, Any] = field(default_factory=dict)
    plant: dict[str, Any] = field(default_factory=dict)
    version: str = ""

    @property
    def burst_steps(self) -> int:
        """Number of simulated steps inside a burst window (0 for a run that ends before)."""
        return int(np.count_nonzero(self.burst))

    def notes(self) -> list[str]:
        """Plain-language remarks on what the results cover (e.g. no burst window).

        Returns
        -------
        list of str

        """
        out = []
        if self.burst_steps == 0:
            s = self.scenario
            first = min(s.burst_starts) if s.burst_starts else None
            when = f" (the first starts at t = {first:g} s)" if first is not None else ""
            out.append(
                f"no burst window within the simulated {steps(s) * s.ts:g} s{when}: "
                "the burst metrics are left out"
            )
        return out

    def to_dict(self) -> dict[str, Any]:
        """JSON-friendly dict: version, scenario (with the robot's and the plant's actual
        parameters), seeds, φ, timing, summary and per-seed metrics.

        Returns
        -------
        dict

        """
        scenario = self.scenario.to_dict()
        if self.robot:
            scenario["robot"] = dict(self.robot)
        if self.plant:
            scenario["plant"] = dict(self.plant)
        return {
            "mpctune_version": self.version,
            "scenario": scenario,
            "seeds": list(self.seeds),
            "phi": self.phi,
            "steps": steps(self.scenario),
            "burst_steps": self.burst_steps,
            "notes": self.notes(),
            "timing_s": dict(self.timing),
            "summary": self.summary,
            "per_seed": [dict(r, seed=s) for s, r in zip(self.seeds, self.per_seed, strict=False)],
        }

    def describe(self) -> str:
        """One line naming the run: version, law, φ, seeds, simulated time.

        Returns
        -------
        str

        """
        s = self.scenario
        v = f"mpctune {self.version}, " if self.version else "mpctune, "
        return (
            f"{v}law={s.law}, phi={self.phi:.6g}, {seed_label(self.seeds)}, "
            f"{steps(s) * s.ts:g} s (T={steps(s)} steps)"
        )

    def figure_caption(self) -> str:
        """Caption of the per-run figures: :meth:`describe`, and which seed they show.

        Returns
        -------
        str

        """
        shown = f"showing seed {self.seeds[0]}"
        if len(self.seeds) > 1:
            shown += f" (the first of {len(self.seeds)})"
        return f"{self.describe()}; {shown}"

    def table(self) -> str:
        """Plain-text metrics table, headed by :meth:`describe` and any :meth:`notes`.

        Returns
        -------
        str

        """
        head = f"mpctune paper: {self.describe()}\n"
        for note in self.notes():
            head += f"note: {note}\n"
        return head + _metrics.format_table(self.summary, n_seeds=len(self.seeds))


def seed_label(seeds: Sequence[int]) -> str:
    """``"seed=3"`` for one seed, ``"seeds=0..49"`` for a range, else a list.

    Parameters
    ----------
    seeds : sequence of int

    Returns
    -------
    str

    Examples
    --------
    >>> from mpctune.paper import seed_label
    >>> seed_label([3]), seed_label(range(50)), seed_label([1, 5])
    ('seed=3', 'seeds=0..49', 'seeds=1,5')
    """
    if len(seeds) == 1:
        return f"seed={seeds[0]}"
    if list(seeds) == list(range(seeds[0], seeds[0] + len(seeds))):
        return f"seeds={seeds[0]}..{seeds[-1]}"
    return "seeds=" + ",".join(str(s) for s in seeds)
