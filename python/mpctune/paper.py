"""Run the paper's experiment (DESIGN §4): tuned vs untuned MPC over seeds.

:func:`run_paper` calibrates ``φ`` once (:func:`mpctune.scenario.calibrate_phi`), then
runs the untuned and the tuned controller for every seed with the compiled
``closed_loop_many`` (seeds in parallel, GIL released). A seed gives the same noise
to both settings. Metrics per seed come from :func:`mpctune.metrics.compare`, their
statistics from :func:`mpctune.metrics.summarize`.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from types import ModuleType
from typing import Any

import numpy as np

from . import metrics as _metrics
from . import scenario as _sc

__all__ = ["PaperResult", "run_paper"]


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
    """

    scenario: _sc.PaperScenario
    seeds: list[int]
    phi: float
    per_seed: list[dict[str, Any]]
    summary: dict[str, Any]
    logs: dict[str, dict[str, np.ndarray]]
    burst: np.ndarray
    timing: dict[str, float] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        """JSON-friendly dict: scenario, seeds, φ, timing, summary and per-seed metrics."""
        return {
            "scenario": self.scenario.to_dict(),
            "seeds": list(self.seeds),
            "phi": self.phi,
            "timing_s": dict(self.timing),
            "summary": self.summary,
            "per_seed": [dict(r, seed=s) for s, r in zip(self.seeds, self.per_seed, strict=False)],
        }

    def table(self) -> str:
        """Plain-text metrics table."""
        head = (
            f"mpctune paper: law={self.scenario.law}, phi={self.phi:.6g}, "
            f"seeds={_seed_span(self.seeds)}, T={_sc.steps(self.scenario)} steps\n"
        )
        return head + _metrics.format_table(self.summary, n_seeds=len(self.seeds))


def _seed_span(seeds: Sequence[int]) -> str:
    if len(seeds) > 1 and list(seeds) == list(range(seeds[0], seeds[0] + len(seeds))):
        return f"{seeds[0]}..{seeds[-1]}"
    return ",".join(str(s) for s in seeds)


def _run_setting(
    s: _sc.PaperScenario,
    ctrl: Any,
    seeds: list[int],
    std: np.ndarray,
    ref: np.ndarray,
    be: ModuleType,
    chunk: int,
    progress: Callable[[int], None] | None,
    keep: Callable[[int, dict[str, np.ndarray]], None],
) -> None:
    for i in range(0, len(seeds), chunk):
        batch = seeds[i : i + chunk]
        logs = _sc.simulate(s, ctrl, batch, std=std, reference=ref, backend=be)
        for j, log in enumerate(logs):
            keep(i + j, log)
        if progress is not None:
            progress(len(batch))


def run_paper(
    s: _sc.PaperScenario | None = None,
    seeds: Sequence[int] = (0,),
    *,
    law: str | None = None,
    phi: float | None = None,
    progress: Callable[[int], None] | None = None,
    backend: ModuleType | str | None = None,
) -> PaperResult:
    """Run untuned and tuned closed loops for each seed and compute the metrics.

    Parameters
    ----------
    s : PaperScenario, optional
        Default ``PaperScenario()`` (DESIGN §4).
    seeds : sequence of int
        Noise seeds; the same seed drives both settings with identical noise.
    law : {"precision", "factor"}, optional
        Overrides ``s.law``.
    phi : float, optional
        Overrides ``s.phi``; if both are None, ``φ`` is calibrated by
        :func:`mpctune.scenario.calibrate_phi`.
    progress : callable, optional
        Called with the number of seed runs just finished (``2 * len(seeds)`` in total,
        e.g. ``tqdm.update``). With it the seeds are run in chunks of at least
        ``os.cpu_count()`` seeds (at most about 50 calls per setting)
        so progress can be reported; without it each setting is one
        ``closed_loop_many`` call.
    backend : module or str, optional
        See :func:`mpctune.scenario.resolve_backend`.

    Returns
    -------
    PaperResult
    """
    s = _sc.PaperScenario() if s is None else s
    if law is not None:
        s = s.replace(law=law)
    if phi is not None:
        s = s.replace(phi=float(phi))
    seeds = [int(k) for k in seeds]
    if not seeds:
        raise ValueError("seeds: needs at least one seed")
    be = _sc.resolve_backend(backend)
    timing: dict[str, float] = {}
    t_start = time.perf_counter()
    if s.phi is None:
        s = s.replace(phi=_sc.calibrate_phi(s, backend=be))
    timing["calibration"] = time.perf_counter() - t_start
    assert s.phi is not None and math.isfinite(s.phi)

    std = _sc.noise_std(s)
    ref = _sc.reference_path(s)
    burst = _sc.burst_mask(s)
    # with progress: chunks of >= cpu_count seeds, at most ~50 calls per setting
    chunk = len(seeds) if progress is None else max(os.cpu_count() or 1, -(-len(seeds) // 50))
    logs: dict[str, list[Any]] = {"untuned": [None] * len(seeds), "tuned": [None] * len(seeds)}
    first: dict[str, dict[str, np.ndarray]] = {}
    per: dict[str, list[dict[str, Any]]] = {"untuned": [], "tuned": []}

    for setting, tuned in (("untuned", False), ("tuned", True)):
        ctrl = _sc.make_controller(s, tuned=tuned, phi=s.phi, backend=be)

        def keep(i: int, log: dict[str, np.ndarray], setting: str = setting) -> None:
            if i == 0:
                first[setting] = log
            # keep only what the metrics need, to bound memory for many seeds
            logs[setting][i] = {"x": log["x"], "w": log["w"], "u": log["u"]}

        t0 = time.perf_counter()
        _run_setting(s, ctrl, seeds, std, ref, be, chunk, progress, keep)
        timing[setting] = time.perf_counter() - t0
        per[setting] = logs[setting]

    per_seed = [
        _metrics.compare(u, t, burst) for u, t in zip(per["untuned"], per["tuned"], strict=False)
    ]
    timing["total"] = time.perf_counter() - t_start
    return PaperResult(
        scenario=s,
        seeds=seeds,
        phi=float(s.phi),
        per_seed=per_seed,
        summary=_metrics.summarize(per_seed),
        logs=first,
        burst=burst,
        timing=timing,
    )
