"""Run the paper's experiment (DESIGN §4): tuned vs untuned MPC over seeds.

:func:`run_paper` calibrates ``φ`` once (:func:`mpctune.scenario.calibrate_phi`), then
runs the untuned and the tuned controller for every seed with the compiled
``closed_loop_many`` (seeds in parallel, GIL released). A seed gives the same noise
to both settings, and to both backends: the NumPy twin (``backend="reference"``) is fed
the core's own draws, :func:`mpctune.measurement_noise` (ChaCha8), so that it runs the
very experiment the core runs and reproduces its numbers (see :func:`shared_noise`).
Metrics per seed come from :func:`mpctune.metrics.compare`, their statistics from
:func:`mpctune.metrics.summarize`.
"""

from __future__ import annotations

import copy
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

__all__ = ["PaperResult", "robot_parameters", "run_paper", "shared_noise"]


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
    >>> from mpctune import paper
    >>> from mpctune.scenario import PaperScenario
    >>> r = paper.run_paper(PaperScenario(duration=0.5), seeds=[0, 1], phi=1e7)
    >>> r.seeds, r.phi, sorted(r.logs), r.burst.shape
    ([0, 1], 10000000.0, ['tuned', 'untuned'], (25,))
    """

    scenario: _sc.PaperScenario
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

        Examples
        --------
        >>> from mpctune import paper
        >>> from mpctune.scenario import PaperScenario
        >>> r = paper.run_paper(PaperScenario(duration=0.5), seeds=[0, 1], phi=1e7)
        >>> r.burst_steps, r.notes()[0].split(":")[0]
        (0, 'no burst window within the simulated 0.5 s (the first starts at t = 4 s)')
        """
        out = []
        if self.burst_steps == 0:
            s = self.scenario
            first = min(s.burst_starts) if s.burst_starts else None
            when = f" (the first starts at t = {first:g} s)" if first is not None else ""
            out.append(
                f"no burst window within the simulated {_sc.steps(s) * s.ts:g} s{when}: "
                "the burst metrics are left out"
            )
        return out

    def to_dict(self) -> dict[str, Any]:
        """JSON-friendly dict: version, scenario (with the robot's and the plant's actual
        parameters), seeds, φ, timing, summary and per-seed metrics.

        Returns
        -------
        dict

        Examples
        --------
        >>> from mpctune import paper
        >>> from mpctune.scenario import PaperScenario
        >>> r = paper.run_paper(PaperScenario(duration=0.5), seeds=[0, 1], phi=1e7)
        >>> d = r.to_dict()
        >>> d["steps"], d["seeds"], d["scenario"]["plant"]["slider_mass"]
        (25, [0, 1], 2.0)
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
            "steps": _sc.steps(self.scenario),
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

        Examples
        --------
        >>> from mpctune import paper
        >>> from mpctune.scenario import PaperScenario
        >>> r = paper.run_paper(PaperScenario(duration=0.5), seeds=[0, 1], phi=1e7)
        >>> r.describe().split(", ", 1)[1]
        'law=precision, phi=1e+07, seeds=0..1, 0.5 s (T=25 steps)'
        """
        s = self.scenario
        v = f"mpctune {self.version}, " if self.version else "mpctune, "
        return (
            f"{v}law={s.law}, phi={self.phi:.6g}, {seed_label(self.seeds)}, "
            f"{_sc.steps(s) * s.ts:g} s (T={_sc.steps(s)} steps)"
        )

    def figure_caption(self) -> str:
        """Caption of the per-run figures: :meth:`describe`, and which seed they show.

        Returns
        -------
        str

        Examples
        --------
        >>> from mpctune import paper
        >>> from mpctune.scenario import PaperScenario
        >>> r = paper.run_paper(PaperScenario(duration=0.5), seeds=[0, 1], phi=1e7)
        >>> r.figure_caption().endswith("showing seed 0 (the first of 2)")
        True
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

        Examples
        --------
        >>> from mpctune import paper
        >>> from mpctune.scenario import PaperScenario
        >>> r = paper.run_paper(PaperScenario(duration=0.5), seeds=[0, 1], phi=1e7)
        >>> print(r.table().splitlines()[3].split())
        ['scope', 'metric', 'unit', 'untuned', 'tuned', 'tuned/untuned', 'median', 'ratio']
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


_ROBOT_FIELDS = (
    "rail_y",
    "joints",
    "link_length",
    "platform_mass",
    "platform_inertia",
    "slider_mass",
    "slider_friction",
    "force_limit",
)


def robot_parameters(robot: Any) -> dict[str, Any]:
    """The constructor parameters of a ``MovingSlide`` (either backend), as plain numbers.

    Parameters
    ----------
    robot : MovingSlide
        Core or twin.

    Returns
    -------
    dict
        ``MovingSlide(**robot_parameters(robot))`` rebuilds it.

    Examples
    --------
    >>> import mpctune as mt
    >>> from mpctune.paper import robot_parameters
    >>> p = robot_parameters(mt.MovingSlide(link_length=0.65))
    >>> p["link_length"], p["joints"][0], mt.MovingSlide(**p).link_length
    (0.65, [-0.15, 0.05], 0.65)
    """
    out: dict[str, Any] = {}
    for name in _ROBOT_FIELDS:
        v = np.asarray(getattr(robot, name), dtype=float)
        out[name] = v.tolist() if v.ndim else float(v)
    return out


def shared_noise(be: ModuleType) -> ModuleType:
    """``be`` itself if it draws its own seeded noise (``closed_loop_many``), else a copy of it
    whose ``closed_loop_many`` feeds ``closed_loop`` the core's noise.

    Issue 9: the NumPy twin used to draw its noise with NumPy's generator, so that
    ``--backend reference`` ran another experiment than the core (different noise, other
    numbers), which looked like a broken core. Now the noise of a seed is drawn once, by
    :func:`mpctune.measurement_noise` (the ChaCha8 stream ``closed_loop_many`` uses), and the
    same samples go to both backends. Each seed runs on a deep copy of the controller, as the
    core's ``closed_loop_many`` runs on a clone and leaves the caller's controller untouched.

    Parameters
    ----------
    be : module
        A backend (see :func:`mpctune.scenario.resolve_backend`).

    Returns
    -------
    module

    Examples
    --------
    >>> import mpctune as mt
    >>> from mpctune.paper import shared_noise
    >>> shared_noise(mt) is mt, hasattr(shared_noise(mt.reference), "closed_loop_many")
    (True, True)
    """
    if hasattr(be, "closed_loop_many"):
        return be
    from . import _core

    def closed_loop_many(plant, controller, reference, noise_std, seeds, *, x0=None, substeps=10):
        std = np.asarray(noise_std, dtype=float)
        logs = []
        for seed in seeds:
            noise = _core.measurement_noise(std, int(seed))
            ctrl = copy.deepcopy(controller)
            logs.append(be.closed_loop(plant, ctrl, reference, noise, x0=x0, substeps=substeps))
        return logs

    mod = ModuleType(f"{be.__name__}+core_noise", be.__doc__)
    mod.__dict__.update({k: v for k, v in vars(be).items() if not k.startswith("__")})
    mod.closed_loop_many = closed_loop_many  # type: ignore[attr-defined]
    return mod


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
        See :func:`mpctune.scenario.resolve_backend`. A backend without its own seeded
        noise (the NumPy twin) gets the core's, see :func:`shared_noise`.

    Returns
    -------
    PaperResult

    Raises
    ------
    ValueError
        ``seeds`` is empty, or ``law``, ``phi``, ``backend`` are invalid.

    Examples
    --------
    >>> from mpctune import paper
    >>> from mpctune.scenario import PaperScenario
    >>> r = paper.run_paper(PaperScenario(duration=5.0), seeds=[0])  # φ calibrated
    >>> r.burst_steps, r.summary["burst"]["ratio"]["rms_du"]["mean"] < 1  # tuned: smaller Δu
    (20, True)
    """
    s = _sc.PaperScenario() if s is None else s
    if law is not None:
        s = s.replace(law=law)
    if phi is not None:
        s = s.replace(phi=float(phi))
    seeds = [int(k) for k in seeds]
    if not seeds:
        raise ValueError("seeds: needs at least one seed")
    be = shared_noise(_sc.resolve_backend(backend))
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
        robot=robot_parameters(_sc.make_robot(s, be)),
        plant=robot_parameters(_sc.make_plant(s, be)),
        version=_version(),
    )


def _version() -> str:
    try:
        from . import _core
    except ImportError:  # pragma: no cover - extension not built
        return ""
    return str(_core.__version__)
