"""Closed-loop runs of the paper's experiment (DESIGN §4): tuned vs untuned MPC over seeds.

* :func:`simulate` — one controller on the plant, one closed loop per seed;
* :func:`calibrate_phi` — the paper's automatic set-up of ``φ`` (a calm untuned run);
* :func:`run_paper` — the experiment: ``φ`` calibrated once, then the untuned and the tuned
  controller for every seed, their metrics (:func:`mpctune.metrics.compare`) and statistics
  (:func:`mpctune.metrics.summarize`) in a :class:`PaperResult`.

The compiled ``closed_loop_many`` runs the seeds in parallel (GIL released). A seed gives the
same noise to both settings, and to both backends: the NumPy twin (``backend="reference"``)
is fed the core's own draws, :func:`mpctune.measurement_noise` (ChaCha8), so that it runs the
very experiment the core runs and reproduces its numbers (see :func:`shared_noise`).
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable, Sequence
from types import ModuleType
from typing import Any

import numpy as np

from .. import metrics as _metrics
from .noise import burst_mask, noise_std, shared_noise
from .path import reference_path
from .result import PaperResult
from .scenario import PaperScenario, resolve_backend, steps
from .setup import _with_tuning, make_controller, make_plant, make_robot, robot_parameters

__all__ = ["calibrate_phi", "run_paper", "simulate"]


def simulate(
    s: PaperScenario,
    controller,
    seeds: Sequence[int],
    *,
    std: np.ndarray | None = None,
    reference: np.ndarray | None = None,
    backend: ModuleType | str | None = None,
) -> list[dict[str, np.ndarray]]:
    """Closed loop of ``controller`` on the plant for each seed.

    One ``closed_loop_many`` call runs every seed: the compiled core's (seeds in parallel,
    each with its seeded generator, on a clone of the controller), or for a backend without
    one (the NumPy twin) :func:`shared_noise`'s, which feeds ``closed_loop`` the core's
    ``measurement_noise(std, seed)`` on a copy of the controller. Either way a seed gives the
    same noise to every controller and to both backends, and ``controller`` is not changed.

    Parameters
    ----------
    s : PaperScenario
    controller : Controller
        From :func:`make_controller` with the same backend.
    seeds : sequence of int
    std : ndarray (T, 6), optional
        Noise standard deviation; default :func:`noise_std` ``(s)``.
    reference : ndarray (T+N+1, 3), optional
        Default :func:`reference_path` ``(s)``.
    backend : module or str, optional
        See :func:`resolve_backend`.

    Returns
    -------
    list of dict
        The closed-loop logs (keys of ``closed_loop``), one per seed.

    Examples
    --------
    >>> from mpctune.paper import PaperScenario, make_controller, simulate
    >>> s = PaperScenario(duration=0.2)
    >>> logs = simulate(s, make_controller(s, tuned=False), [0, 1])
    >>> len(logs), logs[0]["u"].shape
    (2, (10, 4))
    """
    be = shared_noise(resolve_backend(backend))
    std = noise_std(s) if std is None else np.asarray(std, dtype=float)
    reference = reference_path(s) if reference is None else reference
    seeds = [int(k) for k in seeds]
    logs = be.closed_loop_many(
        make_plant(s, be), controller, reference, std, seeds, substeps=s.substeps
    )
    return [dict(log) for log in logs]


def calibrate_phi(
    s: PaperScenario,
    seed: int | None = None,
    backend: ModuleType | str | None = None,
) -> float:
    """The paper's "automatic set-up" of ``φ`` (DESIGN §2.6).

    1. Run the **untuned** controller (``Qy = qy I``) in closed loop on the reference
       path with **nominal** measurement noise only (``noise_sigma``, no bursts) for
       ``calibration_steps`` steps (default: the scenario duration), noise seed ``seed``
       (default ``s.calibration_seed``).
    2. Collect the one-step prediction errors ``e_k`` (log key ``"prediction_error"``),
       dropping row 0 (no error yet) and the first ``calibration_skip`` steps
       (start-up transient; at most half of a short record).
    3. Return ``φ = ny / mean_k(e_kᵀ e_k)`` via the backend's ``calibrate_phi``.

    With this ``φ`` the filtered ``C̃ ≈ φ E[e eᵀ]`` has mean trace ``ny`` on nominal noise,
    so the tuned ``Qy`` sits near the untuned ``I`` in normal operation and drops by
    about ``burst_gain²`` during a burst.

    Parameters
    ----------
    s : PaperScenario
    seed : int, optional
        Noise seed of the calibration run (default ``s.calibration_seed``).
    backend : module or str, optional
        See :func:`resolve_backend`.

    Returns
    -------
    float

    Examples
    --------
    >>> from mpctune.paper import PaperScenario, calibrate_phi
    >>> phi = calibrate_phi(PaperScenario(duration=1.0))
    >>> 1e6 < phi < 1e8  # about 1 / σ² of the 2e-4 position noise
    True
    """
    be = resolve_backend(backend)
    t_cal = steps(s) if s.calibration_steps is None else int(s.calibration_steps)
    cal = s.replace(duration=t_cal * s.ts)
    std = noise_std(cal, bursts=False)
    ctrl = make_controller(cal, tuned=False, backend=be)
    seed = s.calibration_seed if seed is None else int(seed)
    (log,) = simulate(cal, ctrl, [seed], std=std, backend=be)
    skip = max(1, min(int(s.calibration_skip), t_cal // 2))  # short runs: keep half
    errors = np.asarray(log["prediction_error"], dtype=float)[skip:]
    return float(be.calibrate_phi(errors))


def _run_setting(
    s: PaperScenario,
    ctrl: Any,
    seeds: list[int],
    std: np.ndarray,
    ref: np.ndarray,
    be: ModuleType,
    chunk: int,
    progress: Callable[[int], None] | None,
) -> tuple[dict[str, np.ndarray], list[dict[str, np.ndarray]]]:
    """The first seed's log in full and every seed's trimmed to what the metrics need."""
    first: dict[str, np.ndarray] = {}
    kept: list[dict[str, np.ndarray]] = []
    for i in range(0, len(seeds), chunk):
        batch = seeds[i : i + chunk]
        for log in simulate(s, ctrl, batch, std=std, reference=ref, backend=be):
            if not first:
                first = log
            kept.append({"x": log["x"], "w": log["w"], "u": log["u"]})  # bounds the memory
        if progress is not None:
            progress(len(batch))
    return first, kept


def run_paper(
    s: PaperScenario | None = None,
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
        Default ``PaperScenario()`` (DESIGN §4). Its ``law`` and ``phi`` set the tuned
        controller; ``phi = None``: ``φ`` is calibrated by :func:`calibrate_phi`.
    seeds : sequence of int
        Noise seeds; the same seed drives both settings with identical noise.
    law : {"precision", "factor"}, optional
        Deprecated alias: ``run_paper(s.replace(law=law), ...)``.
    phi : float, optional
        Deprecated alias: ``run_paper(s.replace(phi=phi), ...)``.
    progress : callable, optional
        Called with the number of seed runs just finished (``2 * len(seeds)`` in total,
        e.g. ``tqdm.update``). With it the seeds are run in chunks of at least
        ``os.cpu_count()`` seeds (at most about 50 calls per setting)
        so progress can be reported; without it each setting is one
        ``closed_loop_many`` call.
    backend : module or str, optional
        See :func:`resolve_backend`. A backend without its own seeded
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
    >>> from mpctune.paper import PaperScenario, run_paper
    >>> r = run_paper(PaperScenario(duration=5.0), seeds=[0])  # φ calibrated
    >>> r.burst_steps, r.summary["burst"]["ratio"]["rms_du"]["mean"] < 1  # tuned: smaller Δu
    (20, True)
    """
    s = _with_tuning(PaperScenario() if s is None else s, law, phi, "run_paper")
    seeds = [int(k) for k in seeds]
    if not seeds:
        raise ValueError("seeds: needs at least one seed")
    be = shared_noise(resolve_backend(backend))
    timing: dict[str, float] = {}
    t_start = time.perf_counter()
    if s.phi is None:
        s = s.replace(phi=calibrate_phi(s, backend=be))
    timing["calibration"] = time.perf_counter() - t_start
    assert s.phi is not None and math.isfinite(s.phi)

    std = noise_std(s)
    ref = reference_path(s)
    burst = burst_mask(s)
    # with progress: chunks of >= cpu_count seeds, at most ~50 calls per setting
    chunk = len(seeds) if progress is None else max(os.cpu_count() or 1, -(-len(seeds) // 50))
    first: dict[str, dict[str, np.ndarray]] = {}
    kept: dict[str, list[dict[str, np.ndarray]]] = {}
    for setting, tuned in (("untuned", False), ("tuned", True)):
        ctrl = make_controller(s, tuned=tuned, backend=be)
        t0 = time.perf_counter()
        first[setting], kept[setting] = _run_setting(s, ctrl, seeds, std, ref, be, chunk, progress)
        timing[setting] = time.perf_counter() - t0

    per_seed = [
        _metrics.compare(u, t, burst) for u, t in zip(kept["untuned"], kept["tuned"], strict=False)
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
        robot=robot_parameters(make_robot(s, be)),
        plant=robot_parameters(make_plant(s, be)),
        version=_version(),
    )


def _version() -> str:
    try:
        from .. import _core
    except ImportError:  # pragma: no cover - extension not built
        return ""
    return str(_core.__version__)
