"""The plant study: the recommended tuning against the fixed-weight front on every plant.

For each plant of :mod:`mpctune.plants` the set-up runs as a user would run it: on the
controller's own model, with the plant's controller (limits included) and its sensor (the
Kalman filter of an output-feedback plant), nominal noise, seeds 0..2 (:func:`setup`). ``φ``
comes from one calm run of the scenario's plant at ``Qy = q₀ I`` (seed 999), the errors a
user records before switching the tuning on. Then, per plant × scenario kind
(:data:`mpctune.plants.KINDS`) on the study's seeds (default 300..307, never used by the
set-up nor by the choice of the rule and the law): fixed weights ``Qy = c I`` over
``q₀·10^{−3…3}`` (4 per decade) make the front, and the recommended tuning is judged against
it (:func:`mpctune.sweep.pareto.analyse`), with two more verdicts: **controls** (median error
at most :data:`mpctune.autosetup.CONTROLS` of the do-nothing error ``RMS ‖w − C x₀‖``) and the
clamped flag (below the front's cheapest end). ``python -m mpctune.sweep.plants --out DIR``
writes ``rows.csv``, ``regret.csv`` and ``report.md``.
"""

from __future__ import annotations

import argparse
import concurrent.futures as cf
import csv
import math
import os
import shutil
import sys
import tempfile
import time
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

import mpctune as mt
from mpctune import plants as _plants
from mpctune.autosetup import CONTROLS, SetupWarning, from_errors, sweep_levels
from mpctune.loop import feedback_loop, loop_metrics
from mpctune.sweep import pareto

__all__ = ["analyse", "format_report", "main", "run_study", "setup"]

#: Fixed weights of the study: ``q₀ · 10^(k/4)``, ``k = −12..12``.
GRID_STEPS = range(-12, 13)
#: Seed of the calm run that records the errors for ``φ``.
PHI_SEED = 999
#: The file that marks a folder as a plant study's (so that it may be replaced).
MARKER = ".mpctune-plant-study"


def setup(p: _plants.Plant, backend=None) -> dict[str, Any]:
    """The set-up of plant ``p``: ``q₀`` on the model, its time, and what it measured.

    Parameters
    ----------
    p : Plant
    backend : module or str, optional
        See :func:`mpctune._backend.resolve_backend`.

    Returns
    -------
    dict
        ``level``, ``reason``, ``warning``, ``e_ratio`` (the level's error over the
        do-nothing error on the model), ``seconds`` (wall time of the sweep).
    """
    ctrl = p.controller(1.0, backend=backend)
    kf = p.estimator(backend=backend)
    t0 = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", SetupWarning)
        ch = sweep_levels(
            controller=ctrl, estimator=kf, reference=p.reference(), noise_std=np.array(p.noise)
        )
    return {
        "level": ch.level,
        "reason": ch.reason,
        "warning": ch.warning,
        "e_ratio": ch.e_ratio,
        "seconds": time.perf_counter() - t0,
    }


def _e_nothing(p: _plants.Plant) -> float:
    """RMS ``‖w − C x₀‖`` over the run: the error of zero input from rest."""
    w = p.reference()[: p.steps]
    return float(np.sqrt(np.mean(np.sum(w * w, axis=1))))


def _tuning(p: _plants.Plant, kind: str, level: float, overrides: dict[str, Any] | None = None):
    """The recommended tuning for plant ``p`` under ``kind``: φ from a calm run at ``q₀``."""
    s = _plants.scenario_inputs(p, kind)
    calm = s.noise_std[:1].repeat(p.steps, axis=0)
    if kind in ("bursts", "drift"):
        calm = np.tile(np.asarray(p.noise, dtype=float), (p.steps, 1))
    noise = np.asarray(mt.measurement_noise(calm, PHI_SEED))
    log = feedback_loop(s.plant, p.controller(level), p.reference(), noise, estimator=p.estimator())
    skip = max(1, p.steps // 10)
    return from_errors(log["prediction_error"][skip:], level=level, **(overrides or {}))


def _run(args: tuple[str, str, str, float, Sequence[int], Any]) -> list[dict[str, Any]]:
    """One task: plant × kind × setting over its seeds (a worker's unit)."""
    name, kind, setting, c, seeds, tuning = args
    p = _plants.get(name)
    s = _plants.scenario_inputs(p, kind)
    w = p.reference()
    e0 = _e_nothing(p)
    rows = []
    for seed in seeds:
        noise = np.asarray(mt.measurement_noise(s.noise_std, seed))
        ctrl = p.controller(c, tuning=tuning)
        status, e, du = "ok", math.nan, math.nan
        try:
            log = feedback_loop(s.plant, ctrl, w, noise, estimator=p.estimator(), load=s.load)
            e, du = loop_metrics(log)
        except (ValueError, ArithmeticError) as exc:
            status = f"failed: {exc}"[:120]
        rows.append(
            {
                "scenario": f"{name}:{kind}",
                "plant": name,
                "scenario_kind": kind,
                "setting": setting,
                "kind": "fixed" if tuning is None else "tuned",
                "qy": float(c),
                "seed": int(seed),
                "status": status,
                "e": e,
                "du": du,
                "e_nothing": e0,
            }
        )
    return rows


def run_study(
    plant_names: Sequence[str],
    kinds: Sequence[str] = _plants.KINDS,
    seeds: Sequence[int] = tuple(range(300, 308)),
    workers: int | None = None,
    progress=None,
    overrides: dict[str, Any] | None = None,
) -> tuple[list[dict[str, Any]], dict[str, dict[str, Any]]]:
    """Run the study: the set-up per plant, then every plant × kind × setting over ``seeds``.

    Parameters
    ----------
    plant_names : sequence of str
        Plants of :data:`mpctune.plants.PLANTS`.
    kinds : sequence of str
        Scenario kinds (:data:`mpctune.plants.KINDS`).
    seeds : sequence of int
        Noise seeds of the runs (default 300..307, none of the set-up's).
    workers : int, optional
        Worker processes (default the CPUs; 0 or 1: in this process).
    progress : callable, optional
        ``progress(done, total)`` after each task.
    overrides : dict, optional
        :class:`~mpctune.CovarianceTuning` keywords replacing the recommended law's (as
        ``from_errors(..., **overrides)``), to study other laws around the level.

    Returns
    -------
    (list of dict, dict)
        One row per closed loop (``scenario`` = ``plant:kind``, ``setting``, ``kind``,
        ``qy``, ``seed``, ``status``, ``e``, ``du``, ``e_nothing``) and the set-up per plant
        (:func:`setup`).
    """
    setups = {name: setup(_plants.get(name)) for name in plant_names}
    tasks = []
    for name in plant_names:
        p, q0 = _plants.get(name), setups[name]["level"]
        for kind in kinds:
            tuning = _tuning(p, kind, q0, overrides)
            tasks.append((name, kind, "recommended", q0, list(seeds), tuning))
            for k in GRID_STEPS:
                c = q0 * 10.0 ** (k / 4)
                tasks.append((name, kind, f"fixed-{c:.4g}", c, list(seeds), None))
    rows: list[dict[str, Any]] = []
    workers = (os.cpu_count() or 1) if workers is None else workers
    if workers <= 1:
        for i, t in enumerate(tasks):
            rows += _run(t)
            if progress:
                progress(i + 1, len(tasks))
    else:
        with cf.ProcessPoolExecutor(workers) as ex:
            for i, r in enumerate(ex.map(_run, tasks, chunksize=4)):
                rows += r
                if progress:
                    progress(i + 1, len(tasks))
    return rows, setups


def analyse(rows: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """Medians, front and regret per cell, and whether each setting controls.

    Parameters
    ----------
    rows : sequence of dict
        :func:`run_study`'s rows.

    Returns
    -------
    list of dict
        :func:`mpctune.sweep.pareto.analyse`'s entries with ``e_ratio`` (the median error
        over the do-nothing error), ``controls`` (``e_ratio`` ≤
        :data:`mpctune.autosetup.CONTROLS`), ``plant`` and ``scenario_kind``.
    """
    table = pareto.analyse(rows, e_metric="e", du_metric="du")
    e0 = {r["scenario"]: r["e_nothing"] for r in rows}
    for t in table:
        ratio = t["e"] / e0[t["scenario"]] if e0[t["scenario"]] > 0 else math.nan
        t["e_ratio"] = ratio
        t["controls"] = bool(ratio <= CONTROLS) if math.isfinite(ratio) else False
        t["plant"], t["scenario_kind"] = t["scenario"].split(":")
    return table


def _pct(v: float) -> str:
    return "n/a" if not math.isfinite(v) else f"{100 * v:+.0f} %"


def format_report(
    table: Sequence[dict[str, Any]], setups: dict[str, dict[str, Any]], seeds: Sequence[int]
) -> str:
    """The study's ``report.md``: set-up per plant, then the regret table plant × scenario.

    Parameters
    ----------
    table : sequence of dict
        :func:`analyse`'s entries.
    setups : dict
        :func:`run_study`'s set-ups per plant.
    seeds : sequence of int
        The seeds of the runs (named in the report).

    Returns
    -------
    str
    """
    kinds = list(dict.fromkeys(t["scenario_kind"] for t in table))
    names = list(dict.fromkeys(t["plant"] for t in table))
    rec = {t["scenario"]: t for t in table if t["setting"] == "recommended"}
    lines = [
        "# Plant study: the recommended tuning against the fixed-weight front",
        "",
        f"Seeds {seeds[0]}..{seeds[-1]} (the set-up used 0..2 on the model, φ seed {PHI_SEED}).",
        "Cells: `e_regret / du_regret` of `recommended` (negative = beyond the front);",
        "`*` below the front's cheapest end (clamped), `✗` does not control (error above "
        f"{CONTROLS:g} of the do-nothing error); `(r)` the error over the do-nothing error.",
        "",
        "| plant | q₀ (set-up) | set-up [s] | " + " | ".join(kinds) + " |",
        "|---|---|---|" + "---|" * len(kinds),
    ]
    for name in names:
        su = setups[name]
        cells = []
        for kind in kinds:
            t = rec.get(f"{name}:{kind}")
            if t is None:
                cells.append("")
                continue
            flag = ("*" if t.get("e_clamped") else "") + ("" if t["controls"] else " ✗")
            cells.append(
                f"{_pct(t['e_regret'])} / {_pct(t['du_regret'])}{flag} ({t['e_ratio']:.2f})"
            )
        lines.append(
            f"| {name} | {su['level']:.3g} ({su['reason']}) | {su['seconds']:.2f} | "
            + " | ".join(cells)
            + " |"
        )
    ok = [t for t in rec.values() if t["controls"] and t["e_regret"] <= 0.03]
    ok = [t for t in ok if t["du_regret"] <= 0.03 and not t.get("e_clamped")]
    lines += ["", f"Controls and not dominated (regret ≤ +3 %): {len(ok)} of {len(rec)} cells."]
    for kind in ("bursts", "drift"):
        cells = [t for t in rec.values() if t["scenario_kind"] == kind]
        good = [t for t in cells if t["du_regret"] <= -0.10]
        if cells:
            lines.append(f"du_regret ≤ −10 % in `{kind}`: {len(good)} of {len(cells)} plants.")
    warned = [f"- {n}: {s['warning']}" for n, s in setups.items() if s["warning"]]
    if warned:
        lines += ["", "Set-up warnings:", *warned]
    return "\n".join(lines) + "\n"


def check_out(out: Path) -> None:
    """Refuse an ``--out`` that is a file, or a folder holding anything but a plant study.

    Raises
    ------
    ValueError
        Naming ``--out`` and why.
    """
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out: {out} is a file, not a folder")
    if out.is_dir() and any(out.iterdir()) and not (out / MARKER).exists():
        raise ValueError(f"--out: {out} holds files that are not a plant study's; choose another")


def _write(out: Path, rows, table, report: str) -> None:
    """Write the results folder whole: into a temporary sibling, then swapped in.

    An earlier study in ``out`` is moved aside first and put back if the swap fails, so the
    folder holds either the old results or the new ones, never a part.
    """
    out = Path(out)
    check_out(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", dir=out.parent))
    try:
        with open(tmp / "rows.csv", "w", encoding="utf-8", newline="") as f:
            cols_r = list(rows[0]) if rows else []
            wr = csv.writer(f)
            wr.writerow(cols_r)
            for r in rows:
                wr.writerow([repr(v) if isinstance(v, float) else v for v in r.values()])
        cols = [
            "scenario", "setting", "kind", "qy", "e", "du", "e_ratio", "controls", "on_front",
            "e_regret", "du_regret", "e_clamped", "du_clamped", "n_dominating", "n_failed",
        ]  # fmt: skip
        with open(tmp / "regret.csv", "w", encoding="utf-8") as f:
            f.write(",".join(cols) + "\n")
            for t in table:
                f.write(",".join(str(t.get(c, "")) for c in cols) + "\n")
        (tmp / "report.md").write_text(report, encoding="utf-8")
        (tmp / MARKER).write_text("written by python -m mpctune.sweep.plants\n", encoding="utf-8")
        if out.exists():
            old = Path(tempfile.mkdtemp(prefix=f".{out.name}.old.", dir=out.parent))
            os.replace(out, old / "x")
            try:
                os.replace(tmp, out)
            except OSError:
                os.replace(old / "x", out)  # the old results back, whole
                raise
            finally:
                shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp, out)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m mpctune.sweep.plants``: run the plant study and write its folder."""
    ap = argparse.ArgumentParser(prog="python -m mpctune.sweep.plants", description=__doc__)
    ap.add_argument("--out", required=True, type=Path, metavar="DIR")
    ap.add_argument("--plants", default="all", help="comma-separated plant names, or 'all'")
    ap.add_argument("--kinds", default="all", help="comma-separated scenario kinds, or 'all'")
    ap.add_argument("--seeds", type=int, default=8, metavar="K")
    ap.add_argument("--seed0", type=int, default=300, metavar="S")
    ap.add_argument("--workers", type=int, default=None, metavar="N")
    ap.add_argument("--require-front", default=None, metavar="SETTINGS")
    ap.add_argument("--tolerance", type=float, default=0.03)
    ap.add_argument(
        "--tuning",
        default="",
        metavar="K=V,...",
        help="CovarianceTuning keywords replacing the recommended law's (a study of laws)",
    )
    ap.add_argument("--list", action="store_true", help="list the plants and exit")
    args = ap.parse_args(argv)
    if args.list:
        for p in _plants.PLANTS.values():
            print(f"{p.name:15s} {p.description}  [{p.source}]")
        return 0
    try:
        names = [p.name for p in _plants.select(args.plants)]
        kinds = list(_plants.KINDS) if args.kinds == "all" else args.kinds.split(",")
        for k in kinds:
            if k not in _plants.KINDS:
                raise ValueError(f"--kinds: unknown {k!r}; known: {', '.join(_plants.KINDS)}")
        if args.seeds < 1:
            raise ValueError("--seeds: expected at least 1")
        overrides: dict[str, Any] = {}
        for item in filter(None, args.tuning.split(",")):
            key, _, val = item.partition("=")
            try:
                overrides[key.strip()] = float(val)
            except ValueError:
                overrides[key.strip()] = val.strip()
        if not names:
            raise ValueError("--plants: no plant named")
        if overrides:
            from_errors(np.ones((4, 1)), level=1.0, **overrides)  # bad keywords fail here
        check_out(args.out)
    except (ValueError, TypeError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    seeds = list(range(args.seed0, args.seed0 + args.seeds))
    t0 = time.perf_counter()
    rows, setups = run_study(names, kinds, seeds, workers=args.workers, overrides=overrides)
    table = analyse(rows)
    report = format_report(table, setups, seeds)
    try:
        _write(args.out, rows, table, report)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    summary = report[report.index("Controls and not dominated") :]
    print(summary.rstrip())
    print(
        f"{len(rows)} runs in {time.perf_counter() - t0:.0f} s; wrote {args.out}/rows.csv, "
        f"{args.out}/regret.csv, {args.out}/report.md"
    )
    if args.require_front:
        bad = pareto.judge(
            table, args.require_front.split(","), args.tolerance, count_dominating=False
        )
        for line in bad:
            print(f"dominated: {line}", file=sys.stderr)
        if bad:
            return 3
        print(f"on or beyond the fixed-weight front, and controlling, everywhere: "
              f"{args.require_front}")  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
