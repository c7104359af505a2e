"""Tables and figures of a finished sweep: ``regret.csv``, ``summary.csv``, ``report.md``,
``fronts.png`` and ``front_<scenario>.png`` (all written atomically)."""

from __future__ import annotations

import csv
import io
import math
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from mpctune.metrics import atomic_write
from mpctune.sweep import pareto

__all__ = ["format_report", "format_summary", "plot_front", "write_figures", "write_tables"]

_TABLE_COLUMNS = (
    "scenario",
    "setting",
    "kind",
    "qy",
    "n_seeds",
    "n_failed",
    "e",
    "e_q25",
    "e_q75",
    "du",
    "du_q25",
    "du_q75",
    "on_front",
    "best_fixed",
    "e_excess",
    "n_dominating",
    "e_regret",
    "e_clamped",
    "e_front",
    "du_regret",
    "du_clamped",
    "du_front",
)


def _csv(rows: Sequence[Mapping[str, Any]], cols: Sequence[str]) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(cols)
    for r in rows:
        w.writerow([repr(r[c]) if isinstance(r[c], float) else r[c] for c in cols])
    return buf.getvalue()


def _pct(v: float) -> str:
    if not math.isfinite(v):
        return "fail"
    p = round(100 * v)
    return f"{p:+d}%" if p else "0%"


def _g(v: float, nd: int = 3) -> str:
    return "fail" if not math.isfinite(v) else f"{v:.{nd}g}"


def format_report(table: Sequence[Mapping[str, Any]], *, title: str = "Sweep") -> str:
    """Markdown: per-scenario honest table, regret table, worst cases, robust fixed weight.

    Examples
    --------
    >>> import tempfile
    >>> from mpctune.sweep import default_grid, run_sweep
    >>> names = ["fixed-0.01", "fixed-1", "precision"]
    >>> grid = default_grid(1).select(scenarios=["paper"], settings=names)
    >>> result = run_sweep(grid.with_overrides(duration=0.5), tempfile.mkdtemp(), workers=0)
    >>> from mpctune.sweep import pareto, report
    >>> text = report.format_report(pareto.analyse(result.rows), title="Small sweep")
    >>> text.splitlines()[0]
    '# Small sweep'
    """
    summ = pareto.suite_summary(table)
    scen = list(dict.fromkeys(t["scenario"] for t in table))
    by = {(t["scenario"], t["setting"]): t for t in table}
    tuned = [s["setting"] for s in summ if s["kind"] == "tuned"]
    lines = [f"# {title}", ""]
    lines += [
        "Medians over seeds of RMS position error e [mm] and RMS Δu [N]. Regret against "
        "the scenario's fixed-weight Pareto front, interpolated in log-log; negative = "
        "beyond the front; `*` = beyond the front's low end (relative to its end point).",
        "",
        "## Best fixed weight, the paper's baseline (Qy = I) and the tuned settings",
        "",
        "| scenario | best fixed c | e | Δu | Qy = I: e | Δu | "
        + " | ".join(f"{n}: e | Δu" for n in tuned)
        + " |",
        "|---" * (6 + 2 * len(tuned)) + "|",
    ]
    for s in scen:
        t0 = next(t for t in table if t["scenario"] == s)
        b = by.get((s, t0["best_fixed"]))
        base = next(
            (t for t in table if t["scenario"] == s and t["kind"] == "fixed" and t["qy"] == 1.0),
            None,
        )
        cells = [s, _g(b["qy"]) if b else "n/a", _g(b["e"]) if b else "", _g(b["du"]) if b else ""]
        cells += [_g(base["e"]), _g(base["du"])] if base else ["n/a", "n/a"]
        for n in tuned:
            t = by[(s, n)]
            cells += [_g(t["e"]), _g(t["du"])]
        lines.append("| " + " | ".join(cells) + " |")
    lines += [
        "",
        "## Regret of the tuned settings (e_regret / Δu_regret)",
        "",
        "| setting | " + " | ".join(scen) + " | worst |",
        "|---" * (len(scen) + 2) + "|",
    ]
    for n in tuned:
        cells = [n]
        for s in scen:
            t = by[(s, n)]
            cells.append(
                _pct(t["e_regret"])
                + ("*" if t["e_clamped"] else "")
                + " / "
                + _pct(t["du_regret"])
                + ("*" if t["du_clamped"] else "")
            )
        w = next(x for x in summ if x["setting"] == n)
        worst = f"{_pct(w['worst_e_regret'])} / {_pct(w['worst_du_regret'])}"
        if w["n_failed"]:
            worst += f" (failed in {w['n_failed']})"
        cells.append(worst)
        lines.append("| " + " | ".join(cells) + " |")
    rob = pareto.robust_fixed(table)
    lines += [
        "",
        "## One weight for the whole suite",
        "",
        "e_excess = e / (best fixed e of the scenario) − 1; worst case over the scenarios "
        "where the setting ran (a failed run, e.g. the plant leaving its workspace, is "
        "counted in the last column).",
        "",
        "| setting | worst e_excess | scenario | worst e_regret | worst Δu_regret |"
        " dominated by a fixed c in | failed in |",
        "|---|---|---|---|---|---|---|",
    ]
    for x in summ:
        lines.append(
            f"| {x['setting']} | {_pct(x['worst_e_excess'])} | {x['worst_e_excess_scenario']} "
            f"| {_pct(x['worst_e_regret'])} | {_pct(x['worst_du_regret'])} "
            f"| {x['n_dominated']}/{x['n_scenarios']} | {x['n_failed']}/{x['n_scenarios']} |"
        )
    if rob is not None:
        lines += [
            "",
            f"Robust fixed weight: **{rob['setting']}** (worst e_excess "
            f"{_pct(rob['worst_e_excess'])}, in {rob['worst_scenario']}).",
        ]
    return "\n".join(lines) + "\n"


def format_summary(table: Sequence[Mapping[str, Any]], *, title: str = "Sweep") -> str:
    """A few lines for the screen: each tuned setting's worst case and the robust fixed weight.

    The whole report (:func:`format_report`) goes to ``report.md``; this is what
    ``mpctune sweep`` prints: one line per tuned setting (worst regret over the scenarios,
    in how many scenarios a fixed weight dominates it, in how many a run failed), then the
    best single fixed weight for the suite.

    Parameters
    ----------
    table : sequence of dict
        :func:`mpctune.sweep.pareto.analyse` output.
    title : str
        First line.

    Returns
    -------
    str
        Lines ending in a newline; as many as tuned settings plus four.

    Examples
    --------
    >>> import tempfile
    >>> from mpctune.sweep import default_grid, run_sweep
    >>> names = ["fixed-0.01", "fixed-1", "precision"]
    >>> grid = default_grid(1).select(scenarios=["paper"], settings=names)
    >>> result = run_sweep(grid.with_overrides(duration=0.5), tempfile.mkdtemp(), workers=0)
    >>> from mpctune.sweep import pareto, report
    >>> text = report.format_summary(pareto.analyse(result.rows), title="Small sweep")
    >>> lines = text.splitlines()
    >>> lines[0], lines[3].split()[0], lines[-1].split(":")[0]
    ('Small sweep', 'precision', 'robust fixed weight')
    """
    summ = pareto.suite_summary(table)
    tuned = [x for x in summ if x["kind"] == "tuned"]
    width = max([len("tuned setting"), *(len(x["setting"]) for x in tuned)])
    lines = [title]
    if tuned:
        lines.append(
            "regret against the fixed weights' Pareto front, medians over seeds "
            "(negative: beyond the front)"
        )
        lines.append(f"{'tuned setting':{width}s}  worst e / Δu regret  dominated in  failed in")
        for x in tuned:
            worst = f"{_pct(x['worst_e_regret'])} / {_pct(x['worst_du_regret'])}"
            n = x["n_scenarios"]
            lines.append(
                f"{x['setting']:{width}s}  {worst:19s}  {x['n_dominated']}/{n:<11d} "
                f"{x['n_failed']}/{n}"
            )
    else:
        lines.append("no tuned settings in this sweep (regret: see report.md)")
    rob = pareto.robust_fixed(table)
    if rob is None:
        lines.append("robust fixed weight: none (no fixed setting ran in every scenario)")
    else:
        lines.append(
            f"robust fixed weight: {rob['setting']} (worst e_excess "
            f"{_pct(rob['worst_e_excess'])}, in {rob['worst_scenario']})"
        )
    return "\n".join(lines) + "\n"


def write_tables(out: str | os.PathLike, table: Sequence[Mapping[str, Any]]) -> None:
    """``regret.csv`` (every scenario × setting), ``summary.csv`` and ``report.md``.

    Examples
    --------
    >>> import tempfile
    >>> from mpctune.sweep import default_grid, run_sweep
    >>> names = ["fixed-0.01", "fixed-1", "precision"]
    >>> grid = default_grid(1).select(scenarios=["paper"], settings=names)
    >>> result = run_sweep(grid.with_overrides(duration=0.5), tempfile.mkdtemp(), workers=0)
    >>> import os
    >>> from mpctune.sweep import pareto, report
    >>> report.write_tables(result.out, pareto.analyse(result.rows))
    >>> sorted(f for f in os.listdir(result.out) if f.endswith((".csv", ".md")))
    ['regret.csv', 'report.md', 'rows.csv', 'summary.csv']
    """
    out = Path(out)
    with atomic_write(out / "regret.csv") as f:
        f.write(_csv(table, _TABLE_COLUMNS))
    summ = pareto.suite_summary(table)
    with atomic_write(out / "summary.csv") as f:
        f.write(_csv(summ, list(summ[0])))
    with atomic_write(out / "report.md") as f:
        f.write(format_report(table))


def plot_front(ax, table: Sequence[Mapping[str, Any]], scenario: str, *, legend: bool = True):
    """Draw one scenario: fixed weights (IQR bars), the front, the tuned settings.

    Examples
    --------
    >>> import tempfile
    >>> from mpctune.sweep import default_grid, run_sweep
    >>> names = ["fixed-0.01", "fixed-1", "precision"]
    >>> grid = default_grid(1).select(scenarios=["paper"], settings=names)
    >>> result = run_sweep(grid.with_overrides(duration=0.5), tempfile.mkdtemp(), workers=0)
    >>> from matplotlib.figure import Figure
    >>> from mpctune.sweep import pareto, report
    >>> ax = Figure().subplots()
    >>> report.plot_front(ax, pareto.analyse(result.rows), "paper")
    >>> ax.get_xscale(), ax.get_yscale()
    ('log', 'log')
    """
    ts = [t for t in table if t["scenario"] == scenario and math.isfinite(t["e"])]
    fixed = sorted((t for t in ts if t["kind"] == "fixed"), key=lambda t: t["qy"])
    front = sorted((t for t in fixed if t["on_front"]), key=lambda t: t["du"])

    def bars(t):
        return (
            [[t["du"] - t["du_q25"]], [t["du_q75"] - t["du"]]],
            [[t["e"] - t["e_q25"]], [t["e_q75"] - t["e"]]],
        )

    ax.plot([t["du"] for t in fixed], [t["e"] for t in fixed], "-", color="0.75", lw=1)
    for t in fixed:
        xe, ye = bars(t)
        ax.errorbar(t["du"], t["e"], xerr=xe, yerr=ye, fmt="o", ms=3, color="0.45", lw=0.8)
    ax.plot(
        [t["du"] for t in front],
        [t["e"] for t in front],
        "-",
        color="k",
        lw=1.6,
        label="fixed Qy = c I, front",
    )
    for t in fixed:
        if t["qy"] in (fixed[0]["qy"], fixed[-1]["qy"], 1.0) or t["setting"] == t["best_fixed"]:
            ax.annotate(
                f"c={t['qy']:.3g}",
                (t["du"], t["e"]),
                textcoords="offset points",
                xytext=(4, 4),
                fontsize=7,
            )
    marks = iter("s^DvP*X")
    for t in ts:
        if t["kind"] != "tuned":
            continue
        xe, ye = bars(t)
        ax.errorbar(
            t["du"],
            t["e"],
            xerr=xe,
            yerr=ye,
            fmt=next(marks, "o"),
            ms=6,
            lw=1,
            label=f"{t['setting']} ({_pct(t['e_regret'])} / {_pct(t['du_regret'])})",
        )
    from matplotlib.ticker import FormatStrFormatter

    ax.set_xscale("log")
    ax.set_yscale("log")
    for axis in (ax.xaxis, ax.yaxis):
        axis.set_major_formatter(FormatStrFormatter("%g"))
        axis.set_minor_formatter(FormatStrFormatter(""))
    lo, hi = ax.get_ylim()
    if hi / lo < 30:  # few decades: label the minor ticks too
        ax.yaxis.set_minor_formatter(FormatStrFormatter("%g"))
        ax.tick_params(axis="y", which="minor", labelsize=7)
    failed = [t for t in table if t["scenario"] == scenario and not math.isfinite(t["e"])]
    if failed:
        qs = sorted(t["qy"] for t in failed if t["kind"] == "fixed")
        names = [t["setting"] for t in failed if t["kind"] != "fixed"]
        if len(qs) > 2:  # a long run of weights: say how many and their range
            names.insert(0, f"{len(qs)} fixed weights (c = {qs[0]:.3g} … {qs[-1]:.3g})")
        else:
            names[:0] = [t["setting"] for t in failed if t["kind"] == "fixed"]
        ax.text(
            0.02,
            0.02,
            "failed (a run diverged): " + ", ".join(names),
            transform=ax.transAxes,
            fontsize=6,
            va="bottom",
            wrap=True,
        )
    ax.set_xlabel("RMS Δu [N]")
    ax.set_ylabel("RMS position error [mm]")
    ax.set_title(scenario)
    ax.grid(True, which="both", alpha=0.3)
    if legend:
        ax.legend(fontsize=7, loc="upper right")


def write_figures(out: str | os.PathLike, table: Sequence[Mapping[str, Any]]) -> list[Path]:
    """``front_<scenario>.png`` per scenario and ``fronts.png`` with all of them.

    Examples
    --------
    >>> import tempfile
    >>> from mpctune.sweep import default_grid, run_sweep
    >>> names = ["fixed-0.01", "fixed-1", "precision"]
    >>> grid = default_grid(1).select(scenarios=["paper"], settings=names)
    >>> result = run_sweep(grid.with_overrides(duration=0.5), tempfile.mkdtemp(), workers=0)
    >>> from mpctune.sweep import pareto, report
    >>> [p.name for p in report.write_figures(result.out, pareto.analyse(result.rows))]
    ['front_paper.png', 'fronts.png']
    """
    from matplotlib.figure import Figure  # no pyplot: no backend, no global state

    out = Path(out)
    scen = list(dict.fromkeys(t["scenario"] for t in table))
    paths = []
    for s in scen:
        fig = Figure(figsize=(6, 4.2), layout="constrained")
        plot_front(fig.add_subplot(), table, s)
        p = out / f"front_{s}.png"
        with atomic_write(p, "wb") as f:
            fig.savefig(f, format="png", dpi=110)
        paths.append(p)
    ncol = min(4, len(scen))
    nrow = math.ceil(len(scen) / ncol)
    fig = Figure(figsize=(4.2 * ncol, 3.4 * nrow), layout="constrained")
    axes = fig.subplots(nrow, ncol, squeeze=False)
    for ax, s in zip(axes.flat, scen, strict=False):
        plot_front(ax, table, s, legend=True)
    for ax in list(axes.flat)[len(scen) :]:
        ax.set_visible(False)
    p = out / "fronts.png"
    with atomic_write(p, "wb") as f:
        fig.savefig(f, format="png", dpi=90)
    paths.append(p)
    return paths
