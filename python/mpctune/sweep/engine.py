"""Run a sweep grid through any ``concurrent.futures.Executor``, resumably.

One **task** is one scenario × one setting × all its pending seeds: a single
``closed_loop_many`` call (``threads=1``; the parallelism is the executor's workers)
followed by :func:`mpctune.metrics.run_metrics` on every log. A task's rows depend only
on its scenario, setting and seeds (each seed's noise comes from its own generator and
φ from a seeded calibration), never on the executor, the chunking or the order, so a
local process pool and a Dask cluster give the same table bit for bit, and a resumed
sweep equals an uninterrupted one.

φ of the tuned settings is calibrated once per scenario and calibration-relevant
fields (:func:`calibration_key`) in the calling process, before the tasks are sent.
"""

from __future__ import annotations

import concurrent.futures as cf
import math
import multiprocessing
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from mpctune import metrics as _metrics
from mpctune import paper as _sc  # the paper's set-up and runs (tests patch _sc)
from mpctune.scenarios import Scenario
from mpctune.sweep import results as _res
from mpctune.sweep.grid import Grid, Setting, _digest, cell_key

__all__ = [
    "SweepResult",
    "Task",
    "build_controller",
    "calibration_key",
    "calibration_params",
    "plan",
    "run_sweep",
    "run_task",
]

#: Fields of PaperScenario that do not change the φ calibration run.
_NOT_CALIBRATION = {
    "burst_gain",
    "burst_starts",
    "burst_length",
    "forgetting",
    "initial_dispersion",
    "min_dispersion",
    "law",
    "phi",
}


def _version() -> str:
    import mpctune

    return str(mpctune.__version__)


def effective_params(scenario: Scenario, setting: Setting) -> _sc.PaperScenario:
    """The scenario's parameters with the setting's ``qu`` and ``solver`` applied."""
    changes: dict[str, Any] = {}
    if setting.qu is not None:
        changes["qu"] = setting.qu
    if setting.solver is not None:
        changes["solver"] = setting.solver
    return scenario.params.replace(**changes) if changes else scenario.params


def calibration_params(scenario: Scenario, setting: Setting) -> _sc.PaperScenario:
    """Parameters of the set-up run that calibrates φ for ``setting`` on ``scenario``.

    The scenario's own untuned controller (``Qy = qy·I``) with the setting's ``Qu`` and
    solver, on the nominal noise (:func:`mpctune.paper.calibrate_phi`).

    Examples
    --------
    >>> from mpctune.scenarios import get
    >>> from mpctune.sweep.grid import Setting
    >>> from mpctune.sweep.engine import calibration_params
    >>> p = calibration_params(get("paper"), Setting("p", tuning={"law": "precision"}, qu=1e-6))
    >>> p.qu, p.ts
    (1e-06, 0.02)
    """
    return effective_params(scenario, setting)


def calibration_key(scenario: Scenario, setting: Setting) -> str:
    """Hash of the fields the calibration depends on (the cache key of φ).

    Examples
    --------
    >>> from mpctune.scenarios import get
    >>> from mpctune.sweep.grid import Setting
    >>> from mpctune.sweep.engine import calibration_key
    >>> tuned = Setting("p", tuning={"law": "precision"})
    >>> other_law = Setting("q", tuning={"law": "factor"})  # φ does not depend on the law
    >>> calibration_key(get("paper"), tuned) == calibration_key(get("paper"), other_law)
    True
    """
    d = calibration_params(scenario, setting).to_dict()
    return _digest({k: v for k, v in d.items() if k not in _NOT_CALIBRATION})


def auto_setup(params: _sc.PaperScenario) -> tuple[float, float]:
    """φ and the level ``q₀`` of the automatic set-up on a scenario's calm conditions.

    What a user has before running: the model (the scenario's robot model, not the plant),
    ``Qu``, the horizon, the reference and the nominal sensor noise ``noise_sigma``.
    ``q₀ = choose_level(...)`` (:func:`mpctune.autosetup.choose_level`: the knee of a
    fixed-weight sweep on the model), then ``φ`` from the prediction errors of one calm run
    (nominal noise, no bursts, no drift) of the **plant** with ``Qy = q₀ I``
    (:func:`mpctune.paper.calibrate_phi` with ``qy = q₀``).

    Returns
    -------
    (float, float)
        ``(φ, q₀)``.
    """
    from mpctune.autosetup import choose_level

    robot = _sc.make_robot(params)
    kw: dict[str, Any] = {"solver": params.solver, **_sc.input_limits(params, robot)}
    level = choose_level(
        robot,
        params.horizon,
        params.ts,
        params.qu * np.eye(4),
        _sc.reference_path(params),
        np.asarray(params.noise_sigma, dtype=float),
        substeps=params.substeps,
        **kw,
    )
    phi = _sc.calibrate_phi(params.replace(qy=level))
    return float(phi), float(level)


def build_controller(
    scenario: Scenario,
    setting: Setting,
    phi: float | None,
    backend=None,
    level: float | None = None,
):
    """The controller of ``setting`` on ``scenario`` (φ already resolved for tuned ones).

    Fixed: :func:`mpctune.paper.make_controller` (untuned, ``Qy = qy·I``). Tuned:
    ``CovarianceTuning(**{scenario defaults, **setting.tuning, "phi": phi})``.

    Examples
    --------
    >>> from mpctune.scenarios import get
    >>> from mpctune.sweep.grid import Setting
    >>> from mpctune.sweep.engine import build_controller
    >>> build_controller(get("paper"), Setting.fixed(0.03), None).qy[0, 0]
    np.float64(0.03)
    """
    be = _sc.resolve_backend(backend)
    s = effective_params(scenario, setting).replace(qy=setting.qy)
    if not setting.tuned:
        return _sc.make_controller(s, tuned=False, backend=be)
    assert setting.tuning is not None and phi is not None
    kw: dict[str, Any] = {
        "forgetting": s.forgetting,
        "initial_dispersion": s.initial_dispersion,
        "law": s.law,
        "min_dispersion": s.min_dispersion,
    }
    if "half_time" in setting.tuning:
        kw.pop("forgetting")
    kw.update(setting.tuning)
    kw["phi"] = float(phi)
    if level is not None:
        kw["level"] = float(level)
    return _sc.make_controller(s, tuned=True, backend=be, tuning=be.CovarianceTuning(**kw))


@dataclass(frozen=True)
class Task:
    """One unit of work: a scenario, a setting, seeds, their keys, φ and the version."""

    scenario: Scenario
    setting: Setting
    seeds: tuple[int, ...]
    keys: tuple[str, ...]
    phi: float | None
    version: str
    error: str | None = None
    level: float | None = None


def _nan_metrics() -> dict[str, float]:
    return {c: math.nan for c in _res.METRIC_COLUMNS}


_INPUTS: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}


def _inputs(sc: Scenario, s: _sc.PaperScenario) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Reference, noise std and burst mask of a scenario, cached per worker process."""
    key = _digest({"scenario": sc.to_dict(), "params": s.to_dict()})
    hit = _INPUTS.get(key)
    if hit is None:
        if len(_INPUTS) > 64:
            _INPUTS.clear()
        hit = (_sc.reference_path(s), sc.noise_std(), _sc.burst_mask(s))
        _INPUTS[key] = hit
    return hit


def _error(exc: BaseException) -> str:
    return f"error: {type(exc).__name__}: {exc}".replace("\n", " ")


def _row_metrics(log: Any, burst: np.ndarray) -> tuple[str, dict[str, float]]:
    """``("ok", metrics)`` of one log, or ``(message, NaNs)`` for a failed run."""
    if isinstance(log, str):
        return log, _nan_metrics()
    m: dict[str, float] = {}
    for scope, mask in (("overall", None), ("burst", burst), ("calm", ~burst)):
        pre = _res.SCOPE_PREFIXES[scope]
        for k, v in _metrics.run_metrics(log, mask).items():
            m[pre + k] = float(v)
    qy = np.diagonal(np.asarray(log["qy"], dtype=float), axis1=1, axis2=2)
    for i, axis in enumerate(_res.QY_AXES):
        m[f"qy_median_{axis}"] = float(np.median(qy[:, i]))
    return "ok", m


def run_task(task: Task) -> dict[str, Any]:
    """Run one task (in a worker): its rows and timings.

    A controller or closed loop that raises (e.g. the plant leaves its workspace) gives
    rows with ``status = "error: ..."`` and NaN metrics, per seed, not a failed sweep.

    Returns
    -------
    dict
        ``{"rows": [...], "timing": {"loops_s", "total_s", "cpu_s", "cells", "pid"}}``
        (wall time of the closed loops and of the task, CPU time of the task).
    """
    t0, c0 = time.perf_counter(), time.process_time()
    sc, st = task.scenario, task.setting
    base = {
        "scenario": sc.name,
        "setting": st.name,
        "kind": "tuned" if st.tuned else "fixed",
        "qy": float(st.qy),
        "phi": math.nan if task.phi is None else float(task.phi),
        "level": math.nan if task.level is None else float(task.level),
        "version": task.version,
    }
    loops = 0.0
    per_seed: list[tuple[str, dict[str, float]]]
    try:
        if task.error is not None:
            raise RuntimeError(task.error)
        import mpctune

        s = effective_params(sc, st)
        ctrl = build_controller(sc, st, task.phi, level=task.level)
        plant = _sc.make_plant(s)
        ref, std, burst = _inputs(sc, s)

        def loops_of(seeds: list[int]) -> list[dict[str, np.ndarray]]:
            return mpctune.closed_loop_many(
                plant, ctrl, ref, std, seeds, substeps=s.substeps, threads=1
            )

        t1 = time.perf_counter()
        try:
            logs: list[Any] = loops_of(list(task.seeds))
        except (ValueError, ArithmeticError):
            # one seed failed the batch: run them one by one, so that each row's status
            # depends on its own seed only (not on which seeds share the task)
            logs = []
            for seed in task.seeds:
                try:
                    logs.append(loops_of([seed])[0])
                except (ValueError, ArithmeticError) as exc:
                    logs.append(_error(exc))
        loops = time.perf_counter() - t1
        per_seed = [_row_metrics(log, burst) for log in logs]
    except Exception as exc:  # deterministic failure of a setting: recorded, not raised
        per_seed = [(_error(exc), _nan_metrics()) for _ in task.seeds]
    rows = []
    for key, seed, (status, m) in zip(task.keys, task.seeds, per_seed, strict=True):
        rows.append({"key": key, **base, "seed": int(seed), "status": status, **m})
    timing = {
        "loops_s": loops,
        "total_s": time.perf_counter() - t0,
        "cpu_s": time.process_time() - c0,
        "cells": len(rows),
        "pid": os.getpid(),
    }
    return {"rows": rows, "timing": timing}


def plan(
    grid: Grid, done: set[str] | frozenset[str] = frozenset(), *, chunk: int | None = None
) -> list[tuple[Scenario, Setting, tuple[int, ...], tuple[str, ...]]]:
    """Pending work: ``(scenario, setting, seeds, keys)`` for cells not in ``done``.

    ``chunk`` caps the seeds per task (default all pending seeds of the pair).

    Examples
    --------
    >>> from mpctune.sweep import default_grid
    >>> from mpctune.sweep.engine import plan
    >>> g = default_grid(2).select(scenarios=["paper"], settings=["fixed-1"])
    >>> [(sc.name, st.name, seeds) for sc, st, seeds, keys in plan(g)]
    [('paper', 'fixed-1', (0, 1))]
    """
    version = _version()
    out = []
    for sc in grid.scenarios:
        for st in grid.settings:
            pend = [
                (seed, k)
                for seed in grid.seeds
                if (k := cell_key(sc, st, seed, version)) not in done
            ]
            step = len(pend) if chunk is None else max(1, int(chunk))
            for i in range(0, len(pend), max(step, 1)):
                part = pend[i : i + step]
                out.append((sc, st, tuple(p[0] for p in part), tuple(p[1] for p in part)))
    return out


@dataclass
class SweepResult:
    """Outcome of :func:`run_sweep`.

    Examples
    --------
    >>> import tempfile
    >>> from mpctune.sweep import default_grid, run_sweep
    >>> names = ["fixed-0.01", "fixed-1", "precision"]
    >>> grid = default_grid(1).select(scenarios=["paper"], settings=names)
    >>> result = run_sweep(grid.with_overrides(duration=0.5), tempfile.mkdtemp(), workers=0)
    >>> sorted(result.rows[0])[:3], result.out.is_dir()
    (['burst_max_abs_u', 'burst_max_pos_mm', 'burst_max_psi_mrad'], True)
    """

    grid: Grid
    out: Path
    rows: list[dict[str, Any]]
    ran_cells: int
    skipped_cells: int
    wall_s: float
    timings: list[dict[str, Any]] = field(default_factory=list)
    phis: dict[str, Any] = field(default_factory=dict)


def _calibrate_all(grid: Grid, pending, workers: int) -> dict[str, Any]:
    """Per cache key: φ (calibrated settings), ``(φ, q₀)`` (``setup="auto"``), or the error
    message of a failed set-up run."""
    need: dict[str, tuple[Any, _sc.PaperScenario]] = {}
    for sc, st, _, _ in pending:
        if st.setup == "auto":
            need.setdefault(_setup_key(sc, st), (auto_setup, calibration_params(sc, st)))
        elif st.calibrated:
            need.setdefault(
                calibration_key(sc, st), (_sc.calibrate_phi, calibration_params(sc, st))
            )
    if not need:
        return {}
    # closed_loop_many releases the GIL: threads calibrate in parallel.
    with cf.ThreadPoolExecutor(max_workers=max(1, workers)) as pool:
        futs = {k: pool.submit(fn, p) for k, (fn, p) in need.items()}
        out: dict[str, Any] = {}
        for k, f in futs.items():
            try:
                out[k] = f.result()
            except (ValueError, ArithmeticError) as exc:  # e.g. the set-up run diverges
                out[k] = f"calibration of phi failed: {exc}"
        return out


def _setup_key(scenario: Scenario, setting: Setting) -> str:
    """Cache key of the automatic set-up (:func:`auto_setup`) of ``setting`` on ``scenario``."""
    return "auto:" + calibration_key(scenario, setting)


def _default_workers() -> int:
    return max(1, len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else 1)


def run_sweep(
    grid: Grid,
    out: str | os.PathLike,
    *,
    executor: cf.Executor | None = None,
    workers: int | None = None,
    chunk: int | None = None,
    progress: Callable[[int], Any] | None = None,
    on_task: Callable[[dict[str, Any]], Any] | None = None,
) -> SweepResult:
    """Run every pending cell of ``grid``, writing rows under ``out``; resume if any exist.

    Parameters
    ----------
    grid : Grid
    out : path-like
        Sweep directory (created); finished tasks in ``out/parts``, all rows of the
        grid in ``out/rows.csv`` at the end.
    executor : concurrent.futures.Executor, optional
        Where tasks run, e.g. ``dask.distributed.Client(addr).get_executor()``. Default:
        a process pool of ``workers`` spawned processes, shut down at the end.
    workers : int, optional
        Size of the default pool (default: the CPUs available); ``0`` runs the tasks
        in this process, one after another. Also the threads calibrating φ.
    chunk : int, optional
        Most seeds per task (default all seeds of a scenario × setting).
    progress : callable, optional
        Called with the number of cells already done (once, if any), then with the
        number of cells of each finished task.
    on_task : callable, optional
        Called with each finished task's result after its part is written (an
        exception raised there stops the sweep, like an interrupt).

    Returns
    -------
    SweepResult

    Examples
    --------
    >>> import tempfile
    >>> from mpctune.sweep import default_grid, run_sweep
    >>> names = ["fixed-0.01", "fixed-1", "precision"]
    >>> grid = default_grid(1).select(scenarios=["paper"], settings=names)
    >>> result = run_sweep(grid.with_overrides(duration=0.5), tempfile.mkdtemp(), workers=0)
    >>> result.ran_cells, result.skipped_cells, len(result.rows)
    (3, 0, 3)
    """
    t0 = time.perf_counter()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    n_workers = _default_workers() if workers is None else int(workers)
    if n_workers < 0:
        raise ValueError(f"workers: must be >= 0 but found {workers}")
    done, _ = _res.load_parts(out)
    pending = plan(grid, set(done), chunk=chunk)
    already = grid.n_cells - sum(len(p[2]) for p in pending)
    if progress is not None and already:
        progress(already)
    phis = _calibrate_all(grid, pending, max(1, n_workers))
    version = _version()
    tasks = []
    for sc, st, seeds, keys in pending:
        phi, err, level = None, None, None
        if st.setup == "auto":
            got = phis[_setup_key(sc, st)]
            if isinstance(got, str):
                err = got.replace("calibration of phi", "automatic set-up")
            else:
                phi, level = got
        elif st.tuned:
            phi = st.phi
            if phi is None:
                cal = phis[calibration_key(sc, st)]
                if isinstance(cal, str):
                    err = cal
                else:
                    phi = cal * st.phi_factor
        tasks.append(Task(sc, st, seeds, keys, phi, version, err, level))
    ran = 0
    new_timings: list[dict[str, Any]] = []

    def finish(res: dict[str, Any]) -> None:
        nonlocal ran
        _res.write_part(out, res["rows"], res["timing"])
        for r in res["rows"]:
            done[r["key"]] = r
        ran += len(res["rows"])
        new_timings.append(res["timing"])
        if progress is not None:
            progress(len(res["rows"]))
        if on_task is not None:
            on_task(res)

    if tasks and executor is None and n_workers == 0:
        for t in tasks:
            finish(run_task(t))
    elif tasks:
        own = executor is None
        ex = executor or cf.ProcessPoolExecutor(
            max_workers=min(n_workers, len(tasks)),
            mp_context=multiprocessing.get_context("spawn"),
        )
        futs: list[cf.Future] = []
        try:
            futs = [ex.submit(run_task, t) for t in tasks]
            for f in cf.as_completed(futs):
                finish(f.result())
        finally:
            for f in futs:
                f.cancel()
            if own:
                ex.shutdown(wait=True, cancel_futures=True)
    rows = [
        done[cell_key(sc, st, seed, version)]
        for sc in grid.scenarios
        for st in grid.settings
        for seed in grid.seeds
    ]
    _res.write_rows_csv(out / "rows.csv", rows)
    n = grid.n_cells
    return SweepResult(
        grid=grid,
        out=out,
        rows=rows,
        ran_cells=ran,
        skipped_cells=n - ran,
        wall_s=time.perf_counter() - t0,
        timings=new_timings,
        phis=phis,
    )


def overhead_per_cell(result: SweepResult, workers: int) -> dict[str, float]:
    """Per-cell cost split: closed loops vs everything else, from a run's timings.

    ``overhead_ms = (wall·workers − Σ closed-loop time) / cells`` (scheduling, process
    start, controller set-up, metrics, writing), the closed-loop (wall) time per cell
    and the tasks' CPU time per cell (what a cell costs on an idle core).
    """
    cells = sum(t["cells"] for t in result.timings)
    loops = sum(t["loops_s"] for t in result.timings)
    tasks = sum(t["total_s"] for t in result.timings)
    cpu = sum(t.get("cpu_s", math.nan) for t in result.timings)
    if not cells:
        return {"cells": 0}
    return {
        "cells": cells,
        "cpu_ms_per_cell": 1e3 * cpu / cells,
        "loop_ms_per_cell": 1e3 * loops / cells,
        "task_overhead_ms_per_cell": 1e3 * (tasks - loops) / cells,
        "overhead_ms_per_cell": 1e3 * (result.wall_s * workers - loops) / cells,
    }


def rows_of(result: SweepResult) -> Sequence[dict[str, Any]]:
    """The rows of a finished sweep (grid order)."""
    return result.rows
