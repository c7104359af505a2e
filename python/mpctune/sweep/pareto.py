r"""Fixed-weight Pareto fronts and the regret of every setting against them.

Per scenario, each setting is summarised by the **medians over seeds** of its RMS
position error ``e`` (``rms_pos_mm``) and RMS input increment ``Δu`` (``rms_du``). The
**front** is the set of fixed-weight points (``Qy = c·I``) that no other fixed point
dominates (≤ in both, < in one). Against it, a point ``(e, Δu)`` has

.. math::

    e_\mathrm{regret} = \frac{e}{e_F(\Delta u)} - 1, \qquad
    \Delta u_\mathrm{regret} = \frac{\Delta u}{\Delta u_F(e)} - 1,

where ``e_F(Δu) = min{e_fixed : Δu_fixed ≤ Δu}`` and ``Δu_F(e) = min{Δu_fixed :
e_fixed ≤ e}``, both **interpolated along the front in log–log** (piecewise linear in
``(log Δu, log e)`` between consecutive front points). Negative means beyond the front.

Outside the front's range:

* ``Δu`` above the front's largest ``Δu`` (``e`` above its largest ``e``): the
  definition itself gives the front's end value (its smallest ``e``, resp. ``Δu``), so
  the regret is exact there and not flagged;
* ``Δu`` below the front's smallest ``Δu`` (``e`` below its smallest ``e``): no fixed
  point qualifies, the set is empty; the regret is taken **relative to that end point**
  of the front and **flagged** (``e_clamped`` / ``du_clamped``). It is then an upper
  bound for a point worse than the end point (the unknown front beyond it can only be
  worse) and exact in sign for a point beyond it.

Also per scenario: ``e_excess = e / min_c e_c − 1`` (position error over the best fixed
weight of the scenario, whatever its ``Δu``) and the number of fixed points that
dominate the setting; over the suite, each setting's worst case, and the single fixed
``c`` whose worst ``e_excess`` over the suite is smallest (the robust hand-tuned weight).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import numpy as np

__all__ = [
    "DU_METRIC",
    "E_METRIC",
    "analyse",
    "front_indices",
    "judge",
    "medians",
    "regret",
    "robust_fixed",
    "suite_summary",
]

E_METRIC = "rms_pos_mm"
DU_METRIC = "rms_du"


def medians(
    rows: Iterable[Mapping[str, Any]], e_metric: str = E_METRIC, du_metric: str = DU_METRIC
) -> list[dict[str, Any]]:
    """Per (scenario, setting), medians and quartiles of ``e`` and ``Δu`` over seeds.

    A setting with a failed run (``status != "ok"``) gets NaN medians (``n_failed`` > 0)
    and stays out of the front. Order: first appearance in ``rows``.

    Examples
    --------
    >>> import tempfile
    >>> from mpctune.sweep import default_grid, run_sweep
    >>> names = ["fixed-0.01", "fixed-1", "precision"]
    >>> grid = default_grid(1).select(scenarios=["paper"], settings=names)
    >>> result = run_sweep(grid.with_overrides(duration=0.5), tempfile.mkdtemp(), workers=0)
    >>> from mpctune.sweep import pareto
    >>> [m["setting"] for m in pareto.medians(result.rows)]
    ['fixed-0.01', 'fixed-1', 'precision']
    """
    groups: dict[tuple[str, str], list[Mapping[str, Any]]] = {}
    for r in rows:
        groups.setdefault((r["scenario"], r["setting"]), []).append(r)
    out = []
    for (scen, setting), rs in groups.items():
        failed = sum(r["status"] != "ok" for r in rs)
        e = np.array([float(r[e_metric]) for r in rs])
        du = np.array([float(r[du_metric]) for r in rs])
        stats: dict[str, float] = {}
        for name, v in (("e", e), ("du", du)):
            if failed or not np.all(np.isfinite(v)):
                stats.update({name: math.nan, f"{name}_q25": math.nan, f"{name}_q75": math.nan})
            else:
                q25, q50, q75 = np.quantile(v, [0.25, 0.5, 0.75])
                stats.update(
                    {name: float(q50), f"{name}_q25": float(q25), f"{name}_q75": float(q75)}
                )
        out.append(
            {
                "scenario": scen,
                "setting": setting,
                "kind": rs[0]["kind"],
                "qy": float(rs[0]["qy"]),
                "n_seeds": len(rs),
                "n_failed": failed,
                **stats,
            }
        )
    return out


def front_indices(e: Sequence[float], du: Sequence[float]) -> list[int]:
    """Indices of the non-dominated points (minimising both), sorted by ``Δu`` ascending.

    A point is dominated if another is ≤ in both coordinates and < in at least one;
    non-finite points are ignored; of exact duplicates the first is kept.

    Examples
    --------
    >>> from mpctune.sweep.pareto import front_indices
    >>> front_indices(e=[1.0, 0.5, 0.6, 0.2], du=[1.0, 2.0, 3.0, 4.0])  # point 2 is dominated by 1
    [0, 1, 3]
    """
    e_a = np.asarray(e, dtype=float)
    du_a = np.asarray(du, dtype=float)
    ok = [i for i in range(len(e_a)) if np.isfinite(e_a[i]) and np.isfinite(du_a[i])]
    keep = []
    for i in ok:
        dominated = False
        for j in ok:
            if j == i:
                continue
            le = e_a[j] <= e_a[i] and du_a[j] <= du_a[i]
            lt = e_a[j] < e_a[i] or du_a[j] < du_a[i]
            if (le and lt) or (j < i and e_a[j] == e_a[i] and du_a[j] == du_a[i]):
                dominated = True
                break
        if not dominated:
            keep.append(i)
    return sorted(keep, key=lambda i: (du_a[i], -e_a[i]))


def _loglog(xs: np.ndarray, ys: np.ndarray, x: float) -> float:
    """Piecewise-linear interpolation of ``log y`` in ``log x``; ``xs`` ascending."""
    return float(np.exp(np.interp(math.log(x), np.log(xs), np.log(ys))))


def _snap(v: float) -> float:
    """Round-off of the log-log interpolation at a front point (|v| < 1e-12) → 0."""
    return 0.0 if abs(v) < 1e-12 else float(v)


def regret(
    front_e: Sequence[float], front_du: Sequence[float], e: float, du: float
) -> dict[str, Any]:
    """Regret of the point ``(e, Δu)`` against a front (see the module docstring).

    Parameters
    ----------
    front_e, front_du : sequence of float
        The front's points (any order; they must be mutually non-dominated and > 0).
    e, du : float
        The point (> 0).

    Returns
    -------
    dict
        ``e_regret``, ``du_regret``, ``e_front`` (``e_F(Δu)``), ``du_front``
        (``Δu_F(e)``), ``e_clamped``, ``du_clamped`` (True where the point lies beyond
        the front's low end and the end point was used).

    Examples
    --------
    >>> from mpctune.sweep.pareto import regret
    >>> r = regret([1.0, 0.5, 0.2], [1.0, 2.0, 4.0], e=0.5, du=2.0)  # on the front
    >>> round(r["e_regret"], 12), round(r["du_regret"], 12)
    (0.0, 0.0)
    """
    fe = np.asarray(front_e, dtype=float)
    fdu = np.asarray(front_du, dtype=float)
    if fe.size == 0 or fe.shape != fdu.shape:
        raise ValueError("front_e, front_du: expected equal non-empty sequences")
    if not (np.all(fe > 0) and np.all(fdu > 0)):
        raise ValueError("front_e, front_du: log-log interpolation needs values > 0")
    if not (e > 0 and du > 0):
        return {
            "e_regret": math.nan,
            "du_regret": math.nan,
            "e_front": math.nan,
            "du_front": math.nan,
            "e_clamped": False,
            "du_clamped": False,
        }
    order = np.argsort(fdu)
    fdu, fe = fdu[order], fe[order]  # Δu ascending, e descending on a front
    if np.any(np.diff(fe) >= 0) and fe.size > 1:
        raise ValueError("front_e, front_du: points are not mutually non-dominated")
    e_clamped = du < fdu[0]
    e_front = fe[0] if e_clamped else _loglog(fdu, fe, min(du, fdu[-1]))
    fe_up, fdu_up = fe[::-1], fdu[::-1]  # e ascending
    du_clamped = e < fe_up[0]
    du_front = fdu_up[0] if du_clamped else _loglog(fe_up, fdu_up, min(e, fe_up[-1]))
    return {
        "e_regret": _snap(e / e_front - 1.0),
        "du_regret": _snap(du / du_front - 1.0),
        "e_front": float(e_front),
        "du_front": float(du_front),
        "e_clamped": bool(e_clamped),
        "du_clamped": bool(du_clamped),
    }


def analyse(
    rows: Iterable[Mapping[str, Any]], e_metric: str = E_METRIC, du_metric: str = DU_METRIC
) -> list[dict[str, Any]]:
    """Medians, front membership and regret of every (scenario, setting).

    ``e_metric`` and ``du_metric`` name the rows' error and input-motion columns (default the
    robot's ``rms_pos_mm`` and ``rms_du``).

    Returns
    -------
    list of dict
        :func:`medians`' entries with ``on_front``, ``best_fixed`` (the scenario's
        fixed setting of smallest ``e``), ``e_excess``, ``n_dominating`` and the
        :func:`regret` fields.

    Examples
    --------
    >>> import tempfile
    >>> from mpctune.sweep import default_grid, run_sweep
    >>> names = ["fixed-0.01", "fixed-1", "precision"]
    >>> grid = default_grid(1).select(scenarios=["paper"], settings=names)
    >>> result = run_sweep(grid.with_overrides(duration=0.5), tempfile.mkdtemp(), workers=0)
    >>> from mpctune.sweep import pareto
    >>> table = pareto.analyse(result.rows)
    >>> [(t["setting"], t["kind"]) for t in table]
    [('fixed-0.01', 'fixed'), ('fixed-1', 'fixed'), ('precision', 'tuned')]
    """
    med = medians(rows, e_metric, du_metric)
    out = []
    for scen in dict.fromkeys(m["scenario"] for m in med):
        ms = [m for m in med if m["scenario"] == scen]
        fixed = [m for m in ms if m["kind"] == "fixed"]
        idx = front_indices([m["e"] for m in fixed], [m["du"] for m in fixed])
        front = [fixed[i] for i in idx]
        on_front = {id(m) for m in front}
        finite = [m for m in fixed if math.isfinite(m["e"])]
        best = min(finite, key=lambda m: m["e"]) if finite else None
        for m in ms:
            r = dict(m)
            r["on_front"] = id(m) in on_front
            r["best_fixed"] = best["setting"] if best else ""
            r["e_excess"] = m["e"] / best["e"] - 1.0 if best else math.nan
            r["n_dominating"] = sum(
                f["e"] <= m["e"] and f["du"] <= m["du"] and (f["e"] < m["e"] or f["du"] < m["du"])
                for f in finite
            )
            if front and math.isfinite(m["e"]) and math.isfinite(m["du"]):
                r.update(regret([f["e"] for f in front], [f["du"] for f in front], m["e"], m["du"]))
            else:
                r.update(
                    e_regret=math.nan,
                    du_regret=math.nan,
                    e_front=math.nan,
                    du_front=math.nan,
                    e_clamped=False,
                    du_clamped=False,
                )
            out.append(r)
    return out


def _worst(values: list[tuple[float, str]]) -> tuple[float, str]:
    """Largest finite value and its scenario (NaN, "" if none)."""
    finite = [(v, s) for v, s in values if math.isfinite(v)]
    if not finite:
        return math.nan, ""
    return max(finite, key=lambda t: t[0])


def suite_summary(table: Sequence[Mapping[str, Any]]) -> list[dict[str, Any]]:
    """Per setting, the worst case over the suite of ``e_regret``, ``du_regret``, ``e_excess``.

    The worst case is over the scenarios where every run of the setting succeeded; the
    others are counted in ``n_failed`` (a run that fails, e.g. diverges, is worse than
    any regret). Also counts the scenarios where the setting is beyond the front in both
    coordinates (``n_beyond``) and where some fixed weight dominates it (``n_dominated``).

    Examples
    --------
    >>> import tempfile
    >>> from mpctune.sweep import default_grid, run_sweep
    >>> names = ["fixed-0.01", "fixed-1", "precision"]
    >>> grid = default_grid(1).select(scenarios=["paper"], settings=names)
    >>> result = run_sweep(grid.with_overrides(duration=0.5), tempfile.mkdtemp(), workers=0)
    >>> from mpctune.sweep import pareto
    >>> [s["setting"] for s in pareto.suite_summary(pareto.analyse(result.rows))]
    ['fixed-0.01', 'fixed-1', 'precision']
    """
    out = []
    for setting in dict.fromkeys(t["setting"] for t in table):
        ts = [t for t in table if t["setting"] == setting]
        row: dict[str, Any] = {"setting": setting, "kind": ts[0]["kind"], "qy": ts[0]["qy"]}
        for col in ("e_regret", "du_regret", "e_excess"):
            v, s = _worst([(float(t[col]), t["scenario"]) for t in ts])
            row[f"worst_{col}"] = v
            row[f"worst_{col}_scenario"] = s
        row["n_beyond"] = sum(t["e_regret"] < 0 and t["du_regret"] < 0 for t in ts)
        row["n_dominated"] = sum(t["n_dominating"] > 0 for t in ts)
        row["n_failed"] = sum(t["n_failed"] > 0 or not math.isfinite(t["e"]) for t in ts)
        row["n_scenarios"] = len(ts)
        out.append(row)
    return out


def robust_fixed(table: Sequence[Mapping[str, Any]]) -> dict[str, Any] | None:
    """The fixed setting whose worst ``e_excess`` over the suite is smallest.

    Only fixed settings without a failed run in any scenario are candidates.

    Returns
    -------
    dict or None
        ``setting``, ``qy``, ``worst_e_excess``, its scenario, and per scenario the
        setting's ``e``, ``du`` and ``e_excess`` (``per_scenario``); None without fixed
        settings.

    Examples
    --------
    >>> import tempfile
    >>> from mpctune.sweep import default_grid, run_sweep
    >>> names = ["fixed-0.01", "fixed-1", "precision"]
    >>> grid = default_grid(1).select(scenarios=["paper"], settings=names)
    >>> result = run_sweep(grid.with_overrides(duration=0.5), tempfile.mkdtemp(), workers=0)
    >>> from mpctune.sweep import pareto
    >>> pareto.robust_fixed(pareto.analyse(result.rows))["setting"] in names
    True
    """
    summ = [s for s in suite_summary(table) if s["kind"] == "fixed"]
    summ = [s for s in summ if s["n_failed"] == 0 and math.isfinite(s["worst_e_excess"])]
    if not summ:
        return None
    best = min(summ, key=lambda s: s["worst_e_excess"])
    per = {
        t["scenario"]: {"e": t["e"], "du": t["du"], "e_excess": t["e_excess"]}
        for t in table
        if t["setting"] == best["setting"]
    }
    return {
        "setting": best["setting"],
        "qy": best["qy"],
        "worst_e_excess": best["worst_e_excess"],
        "worst_scenario": best["worst_e_excess_scenario"],
        "per_scenario": per,
    }


def judge(
    table: Sequence[Mapping[str, Any]],
    names: Sequence[str],
    tol: float,
    *,
    count_dominating: bool = True,
) -> list[str]:
    """Why each of ``names`` fails to be on or beyond the front, one line per scenario.

    A setting fails a scenario if it has failed runs, a regret above ``tol``, fixed weights
    that dominate it, a regret taken below the front's cheapest end (``e_clamped``: it moves
    the inputs less than any fixed weight tried, so the front cannot vouch for it), or, where
    the table knows the do-nothing error (``controls`` is False), if it does not control.
    ``count_dominating=False`` leaves the dominating fixed points to the regret and its
    tolerance (a fixed point better by 0.1 % in both no longer fails the setting).

    Examples
    --------
    >>> from mpctune.sweep.pareto import judge
    >>> t = [{"setting": "r", "scenario": "s", "n_failed": 0, "e_regret": -0.1,
    ...       "du_regret": -0.2, "n_dominating": 0, "e_clamped": True}]
    >>> judge(t, ["r"], 0.03)
    ["r in s: below the front's cheapest end (Δu smaller than any fixed weight's)"]
    """
    out = []
    for name in names:
        entries = [t for t in table if t["setting"] == name]
        if not entries:
            out.append(f"{name}: not in the sweep")
        for t in entries:
            why = []
            if t.get("n_failed"):
                why.append(f"{t['n_failed']} failed run(s)")
            for col in ("e_regret", "du_regret"):
                v = t.get(col)
                if v is None or not v <= tol:
                    why.append(f"{col} {v:+.3f} > {tol}" if v is not None else f"{col} missing")
            if count_dominating and t.get("n_dominating"):
                why.append(f"{t['n_dominating']} fixed weight(s) dominate it")
            if t.get("e_clamped"):
                why.append("below the front's cheapest end (Δu smaller than any fixed weight's)")
            if t.get("controls") is False:
                why.append(
                    f"does not control (error {t.get('e_ratio', math.nan):.2f} of the "
                    "do-nothing error)"
                )
            if why:
                out.append(f"{name} in {t['scenario']}: " + "; ".join(why))
    return out
