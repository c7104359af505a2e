"""Figures of the paper's experiment (matplotlib, Agg backend, PNG), written atomically.

Each figure shows the untuned run (left) next to the tuned run (right) of one seed,
with the burst windows shaded (the legends say so: :data:`BURST_LABEL`):

* ``fig2_xy_path.png`` — the xy path against the reference (paper Fig. 2);
* ``fig3_6_kinematics.png`` — poses and velocities over time (Figs. 3 and 6);
* ``fig4_7_errors_controls.png`` — tracking errors and drive forces (Figs. 4 and 7);
* ``fig5_qy.png`` — elements of ``Qy`` over time, off-diagonals included (Fig. 5);
* ``monte_carlo_ratios.png`` — with several seeds only: the per-seed tuned/untuned ratio of
  every metric as a box plot with the seeds as dots (:data:`MONTE_CARLO`).

Every figure carries a caption (law, φ, seeds, version: see
:meth:`mpctune.paper.PaperResult.figure_caption`) as its title and in the PNG's metadata.
"""

from __future__ import annotations

import math
import os
import re
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.figure import Figure  # no pyplot: no backend, no global state

from .metrics import atomic_write

__all__ = [
    "BURST_LABEL",
    "FIGURES",
    "MONTE_CARLO",
    "PANELS",
    "errors_figure",
    "monte_carlo_figure",
    "plot_all",
    "plot_run",
    "save_figure",
]

FIGURES = (
    "fig2_xy_path.png",
    "fig3_6_kinematics.png",
    "fig4_7_errors_controls.png",
    "fig5_qy.png",
)
#: The Monte-Carlo figure, written by :func:`plot_all` when there are two seeds or more.
MONTE_CARLO = "monte_carlo_ratios.png"
_SETTINGS = (("untuned", "untuned (Qy = I)"), ("tuned", "tuned Qy"))


def save_figure(
    fig: Any,
    path: str | os.PathLike,
    *,
    dpi: int = 110,
    metadata: Mapping[str, str] | None = None,
) -> None:
    """Save ``fig`` as PNG to a temporary file next to ``path``, fsync, ``os.replace``.

    A failed write raises and leaves ``path`` as it was (:func:`mpctune.metrics.atomic_write`).
    A figure made with pyplot is closed.

    Parameters
    ----------
    fig : matplotlib.figure.Figure
    path : path-like
        The PNG to write (replaced if it exists).
    dpi : int
        Resolution (default 110).
    metadata : mapping, optional
        PNG text chunks (keys as matplotlib's, e.g. ``"Title"``, ``"Description"``,
        ``"Source"``).

    Examples
    --------
    >>> import os, tempfile
    >>> from matplotlib.figure import Figure
    >>> from mpctune.plots import save_figure
    >>> fig = Figure()
    >>> _ = fig.subplots().plot([0, 1], [1, 0])
    >>> path = os.path.join(tempfile.mkdtemp(), "line.png")
    >>> save_figure(fig, path, metadata={"Title": "a line"})
    >>> from pathlib import Path
    >>> Path(path).read_bytes()[1:4]
    b'PNG'
    """
    try:
        with atomic_write(path, "wb") as f:
            fig.savefig(f, format="png", dpi=dpi, metadata=dict(metadata or {}))
    finally:
        plt = sys.modules.get("matplotlib.pyplot")
        if plt is not None:  # a figure made with pyplot: release it
            plt.close(fig)


def _subplots(nrows: int, ncols: int, *, figsize: tuple[float, float], **kw: Any) -> Any:
    """``plt.subplots`` without pyplot: a new :class:`~matplotlib.figure.Figure` and its axes."""
    fig = Figure(figsize=figsize)
    return fig, fig.subplots(nrows, ncols, **kw)


def _windows(t: np.ndarray, burst: np.ndarray) -> list[tuple[float, float]]:
    ts = float(t[1] - t[0]) if len(t) > 1 else 1.0
    out = []
    k = 0
    while k < len(burst):
        if burst[k]:
            j = k
            while j + 1 < len(burst) and burst[j + 1]:
                j += 1
            out.append((float(t[k]), float(t[j]) + ts))
            k = j + 1
        else:
            k += 1
    return out


_SHADE = {"color": "tab:red", "alpha": 0.12, "lw": 0}
#: Legend text of the shaded windows in the paper's figures.
BURST_LABEL = "noise burst (shaded)"


def _shade(ax: Any, windows: list[tuple[float, float]]) -> None:
    for a, b in windows:
        ax.axvspan(a, b, **_SHADE)


def _legend(ax: Any, win: list, **kw: Any) -> None:
    """``ax.legend(**kw)`` of the lines drawn, plus what the shading means if any is drawn."""
    from matplotlib.patches import Patch

    handles, labels = ax.get_legend_handles_labels()
    if win:
        handles.append(Patch(**_SHADE, label=BURST_LABEL))
        labels.append(BURST_LABEL)
    ax.legend(handles, labels, **kw)


def _fig_xy(logs: Mapping[str, Mapping[str, np.ndarray]]) -> Any:
    fig, axes = _subplots(1, 2, figsize=(11, 4.6), sharex=True, sharey=True)
    for ax, (key, title) in zip(axes, _SETTINGS, strict=False):
        log = logs[key]
        w = np.asarray(log["w"])
        x = np.asarray(log["x"])[: len(w)]
        ax.plot(1e3 * w[:, 0], 1e3 * w[:, 1], "k--", lw=1.0, label="reference")
        ax.plot(1e3 * x[:, 0], 1e3 * x[:, 1], lw=0.8, label="true pose")
        ax.set_title(f"Fig. 2 — xy path, {title}")
        ax.set_xlabel("x [mm]")
        ax.set_aspect("equal", adjustable="box")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("y [mm]")
    axes[0].legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    return fig


def _fig_kinematics(logs: Mapping[str, Mapping[str, np.ndarray]], win: list) -> Any:
    fig, axes = _subplots(6, 2, figsize=(12, 12), sharex=True, sharey="row")
    labels = ["x [mm]", "y [mm]", "ψ [mrad]", "ẋ [mm/s]", "ẏ [mm/s]", "ψ̇ [mrad/s]"]
    for col, (key, title) in enumerate(_SETTINGS):
        log = logs[key]
        t = np.asarray(log["t"])
        x = np.asarray(log["x"])[: len(t)]
        w = np.asarray(log["w"])
        xm = np.asarray(log["x_meas"])
        for i in range(6):
            ax = axes[i, col]
            _shade(ax, win)
            ax.plot(t, 1e3 * xm[:, i], color="0.7", lw=0.5, label="measured")
            ax.plot(t, 1e3 * x[:, i], lw=0.9, label="true")
            if i < 3:
                ax.plot(t, 1e3 * w[:, i], "k--", lw=0.8, label="reference")
            ax.grid(alpha=0.3)
            if col == 0:
                ax.set_ylabel(labels[i])
        axes[0, col].set_title(f"Figs. 3/6 — poses and velocities, {title}")
        axes[-1, col].set_xlabel("t [s]")
    _legend(axes[0, 0], win, loc="upper right", fontsize=7)
    fig.tight_layout()
    return fig


def _fig_errors(logs: Mapping[str, Mapping[str, np.ndarray]], win: list) -> Any:
    fig, axes = _subplots(4, 2, figsize=(12, 10), sharex=True, sharey="row")
    for col, (key, title) in enumerate(_SETTINGS):
        plot_run(
            logs[key],
            panels=("errors", "inputs"),
            split_outputs=True,
            output_scale=1e3,
            output_names=["e_x [mm]", "e_y [mm]", "e_ψ [mrad]"],
            input_label="drive forces [N]",
            windows=win,
            title=f"Figs. 4/7 — errors and control actions, {title}",
            legend=False,
            axes=axes[:, col],
        )
    for ax in axes[:, 1]:
        ax.set_ylabel("")
    # on the tuned run's panel: its forces stay small, the legend covers none of them
    _legend(axes[3, 1], win, loc="upper right", fontsize=7, ncol=5)
    fig.tight_layout()
    return fig


def _fig_qy(logs: Mapping[str, Mapping[str, np.ndarray]], win: list) -> Any:
    fig, axes = _subplots(2, 2, figsize=(12, 7), sharex=True, sharey="row")
    names = ["x", "y", "ψ"]
    for col, (key, title) in enumerate(_SETTINGS):
        plot_run(
            logs[key],
            panels=("qy", "qy_offdiag"),
            output_names=names,
            windows=win,
            title=f"Fig. 5 — Qy elements, {title}",
            legend=False,
            axes=axes[:, col],
        )
        axes[0, col].set_yscale("log")
    axes[0, 0].set_ylabel("diagonal of Qy")
    axes[1, 0].set_ylabel("off-diagonal of Qy")
    for ax in axes[:, 1]:
        ax.set_ylabel("")
    # beside the panels, not on them: the tuned weights move everywhere over the run
    for ax in axes[:, 1]:
        _legend(ax, win, loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=7, borderaxespad=0)
    fig.tight_layout()
    return fig


def _caption(fig: Any, caption: str | None) -> None:
    """Put ``caption`` above the panels and redo the layout (``tight_layout`` leaves room for a
    figure's suptitle, matplotlib >= 3.3); then fit the height to panels of fixed aspect
    (:func:`_fit_height`)."""
    if caption:
        fig.suptitle(caption, fontsize=10)
        fig.tight_layout()
    _fit_height(fig)


def _fit_height(fig: Any) -> None:
    """Shrink the figure to the height that panels of fixed aspect (Fig. 2) fill.

    Such a panel keeps its aspect inside the box ``tight_layout`` gives it: a box too tall
    leaves an empty band above and below it, a box too short narrows it. The height at which
    it fills its box is found by bisection (a few layouts and draws, no rendering).
    """
    fixed = [ax for ax in fig.axes if ax.get_aspect() != "auto"]
    if not fixed:
        return

    def band(height: float) -> float:
        """Empty height [in] in the panels' boxes after a layout at ``height``."""
        fig.set_size_inches(fig.get_figwidth(), height)
        fig.tight_layout()
        fig.draw_without_rendering()  # applies the aspects
        return height * min(
            ax.get_position(original=True).height - ax.get_position(original=False).height
            for ax in fixed
        )

    hi = fig.get_figheight()
    empty = band(hi)
    if empty < 0.05:  # inches
        return
    lo = hi - empty  # too short: the margins take a larger share once the band is gone
    for _ in range(8):
        mid = 0.5 * (lo + hi)
        if band(mid) > 0.02:
            hi = mid
        else:
            lo = mid
    band(hi)


def _ratio_fig(per_seed: Sequence[Mapping[str, Any]]) -> Any:
    from .metrics import METRICS, SCOPES

    scopes = [sc for sc in SCOPES if sc in per_seed[0]]
    fig, axes = _subplots(1, len(scopes), figsize=(6 * len(scopes), 4.8), squeeze=False)
    names = list(METRICS)
    rng = np.random.default_rng(0)  # fixed jitter of the dots: the figure is reproducible
    for ax, scope in zip(axes[0], scopes, strict=False):
        data = [np.array([r[scope]["ratio"][m] for r in per_seed], dtype=float) for m in names]
        data = [d[np.isfinite(d)] for d in data]
        ax.boxplot(data, widths=0.6, showfliers=False)  # vertical: works on every matplotlib
        for i, d in enumerate(data):
            x = i + 1 + rng.uniform(-0.18, 0.18, d.size)
            ax.plot(x, d, "o", ms=3, alpha=0.6, color="tab:blue")
        ax.axhline(1.0, color="k", lw=0.8, ls="--")
        ax.set_xticks(range(1, len(names) + 1), names, rotation=30, ha="right")
        ax.set_yscale("log")
        ax.set_ylabel("tuned / untuned, per seed (< 1: tuned smaller)")
        ax.set_title(f"Monte Carlo over {len(per_seed)} seeds — {scope}")
        ax.grid(alpha=0.3, axis="y")
    fig.tight_layout()
    return fig


def monte_carlo_figure(per_seed: Sequence[Mapping[str, Any]], caption: str | None = None) -> Any:
    """Per-seed tuned/untuned ratios of every metric, box plot plus one dot per seed, unsaved.

    Parameters
    ----------
    per_seed : sequence of dict
        :func:`mpctune.metrics.compare` output of each seed (two or more).
    caption : str, optional
        Title above the panels.

    Returns
    -------
    matplotlib.figure.Figure

    Raises
    ------
    ValueError
        Fewer than two seeds.

    Examples
    --------
    >>> from mpctune import paper, plots
    >>> from mpctune.paper import PaperScenario
    >>> r = paper.run_paper(PaperScenario(duration=0.5, phi=1e7), seeds=[0, 1])
    >>> fig = plots.monte_carlo_figure(r.per_seed, caption="two seeds")
    >>> fig.axes[0].get_title()
    'Monte Carlo over 2 seeds — overall'
    """
    if len(per_seed) < 2:
        raise ValueError(
            f"per_seed: a Monte-Carlo figure needs >= 2 seeds but found {len(per_seed)}"
        )
    fig = _ratio_fig(per_seed)
    _caption(fig, caption)
    return fig


def plot_all(
    logs: Mapping[str, Mapping[str, np.ndarray]],
    burst: np.ndarray,
    out_dir: str | os.PathLike,
    *,
    caption: str | None = None,
    per_seed: Sequence[Mapping[str, Any]] | None = None,
    metadata: Mapping[str, str] | None = None,
) -> list[Path]:
    """Write the figures to ``out_dir`` and return their paths.

    Parameters
    ----------
    logs : mapping
        ``{"untuned": log, "tuned": log}``, closed-loop logs of the same seed.
    burst : ndarray of bool (T,)
        Burst-window steps (shaded).
    out_dir : path-like
        Created if missing.
    caption : str, optional
        Title of every figure (what was run and which seed is shown), also stored as the
        PNG's ``Description``.
    per_seed : sequence of dict, optional
        Per-seed :func:`mpctune.metrics.compare` results; with two or more, the
        Monte-Carlo figure :data:`MONTE_CARLO` is written as well.
    metadata : mapping, optional
        Further PNG text entries (e.g. ``{"Source": run id}``).

    Returns
    -------
    list of Path
        :data:`FIGURES`, then :data:`MONTE_CARLO` if written.

    Examples
    --------
    >>> from mpctune import paper, plots
    >>> from mpctune.paper import PaperScenario
    >>> r = paper.run_paper(PaperScenario(duration=0.5, phi=1e7), seeds=[0, 1])
    >>> import tempfile
    >>> paths = plots.plot_all(r.logs, r.burst, tempfile.mkdtemp(), per_seed=r.per_seed)
    >>> [p.name for p in paths] == [*plots.FIGURES, plots.MONTE_CARLO]
    True
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    win = _windows(np.asarray(logs["untuned"]["t"]), np.asarray(burst, dtype=bool))
    makers = [
        lambda: _fig_xy(logs),
        lambda: _fig_kinematics(logs, win),
        lambda: _fig_errors(logs, win),
        lambda: _fig_qy(logs, win),
    ]
    names = list(FIGURES)
    if per_seed is not None and len(per_seed) >= 2:
        makers.append(lambda: _ratio_fig(per_seed))
        names.append(MONTE_CARLO)
    meta = dict(metadata or {})
    if caption:
        meta.setdefault("Description", caption)
    paths = []
    for name, make in zip(names, makers, strict=True):
        fig = make()  # one figure at a time: bounded memory
        _caption(fig, caption)
        p = out / name
        save_figure(fig, p, metadata={"Title": name.removesuffix(".png"), **meta})
        paths.append(p)
    return paths


def errors_figure(
    logs: Mapping[str, Mapping[str, np.ndarray]],
    burst: np.ndarray,
    caption: str | None = None,
) -> Any:
    """Figs. 4/7 alone (errors and control actions, untuned next to tuned), unsaved.

    Parameters
    ----------
    logs : mapping
        ``{"untuned": log, "tuned": log}`` of the same seed.
    burst : ndarray of bool (T,)
        Burst-window steps (shaded).
    caption : str, optional
        Title above the panels.

    Returns
    -------
    matplotlib.figure.Figure
        4 × 2 panels: the x, y, ψ errors and the drive forces.

    Examples
    --------
    >>> from mpctune import paper, plots
    >>> from mpctune.paper import PaperScenario
    >>> r = paper.run_paper(PaperScenario(duration=0.5, phi=1e7), seeds=[0, 1])
    >>> fig = plots.errors_figure(r.logs, r.burst, caption=r.figure_caption())
    >>> len(fig.axes), fig.axes[0].get_ylabel(), fig.axes[-1].get_xlabel()
    (8, 'e_x [mm]', 't [s]')
    """
    win = _windows(np.asarray(logs["untuned"]["t"]), np.asarray(burst, dtype=bool))
    fig = _fig_errors(logs, win)
    _caption(fig, caption)
    return fig


# --------------------------------------------------------------------------- any run
#: The panels :func:`plot_run` can draw, top to bottom in this order.
PANELS = ("outputs", "errors", "inputs", "qy", "qy_offdiag", "covariance")


def _log_array(log: Mapping[str, Any], key: str, ndim: int) -> np.ndarray:
    if key not in log:
        raise ValueError(f"log: no {key!r} entry (keys found: {sorted(log)})")
    a = np.asarray(log[key], dtype=float)
    if a.ndim != ndim:
        raise ValueError(f"log: {key!r} must have {ndim} dimensions but found shape {a.shape}")
    return a


def _names(arg: str, names: Sequence[str] | None, n: int, default: str) -> list[str]:
    if names is None:
        return [f"{default}{i + 1}" for i in range(n)]
    if isinstance(names, str) or not isinstance(names, Sequence):
        raise TypeError(f"{arg}: expected a sequence of {n} str but found {type(names).__name__}")
    if len(names) != n or not all(isinstance(x, str) for x in names):
        raise ValueError(f"{arg}: expected {n} str but found {list(names)!r}")
    return list(names)


_UNIT = re.compile(r"^(.*?)\s*\[([^\[\]]*)\]\s*$")


def _split_unit(name: str) -> tuple[str, str | None]:
    """``"theta [rad]"`` → ``("theta", "rad")``; a name without ``[unit]`` → ``(name, None)``."""
    m = _UNIT.match(name)
    return (m.group(1), m.group(2)) if m and m.group(1) else (name, None)


def _names_label(names: Sequence[str]) -> str:
    """One axis label for several named outputs: ``x, y [mm]`` if they share one unit, else
    the names as given (``x [mm], ψ [mrad]``)."""
    split = [_split_unit(n) for n in names]
    units = {u for _, u in split}
    if len(units) == 1 and None not in units:
        return ", ".join(b for b, _ in split) + f" [{units.pop()}]"
    return ", ".join(names)


def _limit(arg: str, value: Any, nu: int) -> np.ndarray | None:
    if value is None:
        return None
    try:
        v = np.broadcast_to(np.asarray(value, dtype=float), (nu,)).copy()
    except (TypeError, ValueError):
        raise ValueError(f"{arg}: expected a number or {nu} numbers but found {value!r}") from None
    if np.isnan(v).any():
        raise ValueError(f"{arg}: must not be NaN but found {value!r}")
    return v


def _spans(windows: Any, burst: Any, t: np.ndarray) -> list[tuple[float, float]]:
    out: list[tuple[float, float]] = []
    if burst is not None:
        b = np.asarray(burst)
        if b.dtype != bool:
            raise TypeError(f"burst: expected an array of bool but found dtype {b.dtype}")
        if b.shape != t.shape:
            raise ValueError(f"burst: expected shape {t.shape} (one per step) but found {b.shape}")
        out += _windows(t, b)
    if windows is not None:
        if isinstance(windows, (str, bytes)) or not isinstance(windows, Sequence | np.ndarray):
            raise TypeError(
                f"windows: expected a sequence of (start, stop) but found {type(windows).__name__}"
            )
        for w in windows:
            try:
                a, b = (float(v) for v in w)
            except (TypeError, ValueError):
                raise ValueError(f"windows: expected (start, stop) pairs but found {w!r}") from None
            if not (math.isfinite(a) and math.isfinite(b) and a < b):
                raise ValueError(f"windows: expected finite start < stop but found {w!r}")
            out.append((a, b))
    return out


def _outputs(log: Mapping[str, Any], c: Any, t_len: int, ny: int) -> np.ndarray:
    if "y" in log:  # an output-feedback run logs its measured outputs
        y = _log_array(log, "y", 2)[:t_len]
        if y.shape != (t_len, ny):
            raise ValueError(f"log: 'y' must have shape ({t_len}, {ny}) but found {y.shape}")
        return y
    x = _log_array(log, "x", 2)[:t_len]
    if c is None:
        if x.shape[1] < ny:
            raise ValueError(f"c: required, as the log has {x.shape[1]} states for {ny} outputs")
        return x[:, :ny]
    cm = np.asarray(getattr(c, "c", c), dtype=float)
    if cm.shape != (ny, x.shape[1]):
        raise ValueError(f"c: expected shape ({ny}, {x.shape[1]}) but found {cm.shape}")
    return x @ cm.T


def _auto_panels(log: Mapping[str, Any]) -> list[str]:
    panels = ["outputs", "inputs"]
    if "qy" in log and np.ptp(np.asarray(log["qy"], dtype=float), axis=0).any():
        panels.append("qy")  # Qy that changes: a tuned run
    if "covariance" in log and np.any(np.asarray(log["covariance"], dtype=float)):
        panels.append("covariance")
    return panels


def plot_run(
    log: Mapping[str, Any],
    *,
    panels: Sequence[str] | None = None,
    c: Any = None,
    u_min: Any = None,
    u_max: Any = None,
    windows: Sequence[tuple[float, float]] | None = None,
    burst: Any = None,
    output_names: Sequence[str] | None = None,
    input_names: Sequence[str] | None = None,
    output_scale: float = 1.0,
    output_label: str | None = None,
    input_label: str = "u",
    split_outputs: bool = False,
    title: str | None = None,
    legend: bool = True,
    axes: Sequence[Any] | None = None,
    figsize: tuple[float, float] | None = None,
) -> Figure:
    """Plot a closed-loop run: outputs and references, inputs and their limits, ``Qy``, ``C̃``.

    Works on the log of any closed loop (:func:`mpctune.closed_loop`,
    :func:`mpctune.reference.closed_loop`, one entry of :func:`mpctune.closed_loop_many`,
    :func:`mpctune.paper.simulate`). One panel per row, sharing the time axis; marked
    windows (noise bursts, or any ``(start, stop)`` spans) are shaded on every panel.
    Nothing is shown or kept: the figure is a plain :class:`matplotlib.figure.Figure`
    (no pyplot), for ``fig.savefig(path)`` or display in a notebook.

    Parameters
    ----------
    log : mapping
        The log: ``"t"`` (T,), ``"x"`` (T+1, nx) or ``"y"`` (T, ny), ``"w"`` (T, ny),
        ``"u"`` (T, nu), and for the ``Qy``/``C̃`` panels ``"qy"`` and ``"covariance"``
        (T, ny, ny).
    panels : sequence of str, optional
        Panels to draw, from :data:`PANELS`: ``"outputs"`` (``y`` with the reference ``w``
        dashed), ``"errors"`` (``y − w``), ``"inputs"`` (``u`` as steps, with the limits),
        ``"qy"`` (diagonal of ``Qy``, log scale), ``"qy_offdiag"`` (off-diagonal entries),
        ``"covariance"`` (diagonal of ``C̃``, log scale). Default: outputs and inputs, plus
        ``qy`` if ``Qy`` changes during the run and ``covariance`` if ``C̃`` is logged
        (not all zeros: a tuned controller).
    c : array_like (ny, nx) or model, optional
        Output matrix ``C`` (or an object with a ``c`` attribute, e.g. the model) giving
        ``y = C x`` from the logged states. Default: the first ``ny`` states (``C = [I 0]``,
        as the robot). Not used when the log holds ``"y"``.
    u_min, u_max : float or array_like (nu,), optional
        Input limits, drawn as dotted lines (``±inf``: none).
    windows : sequence of (float, float), optional
        Time spans ``(start, stop)`` [s] to shade, e.g. the noise bursts.
    burst : array_like of bool (T,), optional
        Steps to shade (e.g. :func:`mpctune.paper.burst_mask`), in addition to
        ``windows``.
    output_names, input_names : sequence of str, optional
        Legend names (default ``y1, y2, …`` and ``u1, u2, …``), with or without a unit in
        brackets (``"theta [rad]"``). Output names also label the outputs' axis (``x, y [mm]``
        when they share a unit) and, without their units, the ``Qy``/``C̃`` entries
        (``Qy[theta,theta]``).
    output_scale : float
        Factor applied to outputs and errors before plotting (e.g. ``1e3`` for mm).
    output_label : str, optional
        Y-axis label of the outputs (default: from ``output_names`` as above, ``"error: …"``
        for errors; without names ``"y"``, or ``"y − w"`` for errors).
    input_label : str
        Y-axis label of the inputs.
    split_outputs : bool
        One row per output (for ``"outputs"`` and ``"errors"``), each labelled with its name,
        instead of one row for all.
    title : str, optional
        Title above the top panel.
    legend : bool
        Draw a legend on each panel (default True).
    axes : sequence of Axes, optional
        Draw into these axes (one per row, top to bottom) instead of a new figure, e.g. one
        column of a figure comparing two runs; the figure of the first is returned.
    figsize : (float, float), optional
        Size of a new figure [in] (default 8 wide, 2.2 per row).

    Returns
    -------
    matplotlib.figure.Figure
        The figure; ``fig.axes`` are the panels, top to bottom.

    Raises
    ------
    TypeError
        ``log`` is not a mapping, ``panels``/``windows``/names are not sequences, or
        ``burst`` is not boolean.
    ValueError
        A required log entry is missing or has the wrong shape, an unknown or undrawable
        panel is asked for, or ``c``, ``u_min``, ``u_max``, ``windows``, ``burst``,
        ``output_scale`` or ``axes`` do not fit the run (the message names the argument).

    Examples
    --------
    A tuned double integrator, simulated by the NumPy twin's closed loop:

    >>> import numpy as np
    >>> import mpctune as mt
    >>> from types import SimpleNamespace
    >>> from mpctune.reference import closed_loop
    >>> model = mt.LinearModel([[1, 0.1], [0, 1]], [[0.005], [0.1]], [[1, 0]])
    >>> tuning = mt.CovarianceTuning(half_time=10, phi=1e4)
    >>> ctrl = mt.Controller(model, 10, 0.1, np.eye(1), 1e-2 * np.eye(1), tuning=tuning)
    >>> plant = SimpleNamespace(simulate_step=lambda x, u, *_: model.a @ x + model.b @ u)
    >>> noise = np.random.default_rng(0).normal(0, 0.01, (50, 2))
    >>> log = closed_loop(plant, ctrl, np.ones((60, 1)), noise, x0=np.zeros(2))
    >>> fig = mt.plot_run(log, u_min=-1, u_max=1, windows=[(2.0, 3.0)])
    >>> [ax.get_ylabel() for ax in fig.axes]
    ['y', 'u', 'Qy (diagonal)', 'C̃ (diagonal)']
    >>> import os, tempfile
    >>> fig.savefig(os.path.join(tempfile.mkdtemp(), "run.png"))
    """
    if not isinstance(log, Mapping):
        raise TypeError(
            f"log: expected a mapping (a closed-loop log) but found {type(log).__name__}"
        )
    t = _log_array(log, "t", 1)
    t_len = t.shape[0]
    w = _log_array(log, "w", 2)[:t_len]
    u = _log_array(log, "u", 2)[:t_len]
    ny, nu = w.shape[1], u.shape[1]
    if w.shape[0] != t_len or u.shape[0] != t_len:
        raise ValueError(f"log: 'w' and 'u' need {t_len} rows but found {w.shape}, {u.shape}")
    if panels is None:
        panels = _auto_panels(log)
    elif isinstance(panels, str) or not isinstance(panels, Sequence):
        raise TypeError(f"panels: expected a sequence of str but found {type(panels).__name__}")
    panels = list(panels)
    bad = [p for p in panels if p not in PANELS]
    if bad or not panels or len(set(panels)) != len(panels):
        raise ValueError(f"panels: expected distinct names from {PANELS} but found {panels!r}")
    for p, key in (("qy", "qy"), ("qy_offdiag", "qy"), ("covariance", "covariance")):
        if p in panels and key not in log:
            raise ValueError(f"panels: {p!r} needs a {key!r} entry in the log")
    if not (isinstance(output_scale, int | float) and math.isfinite(output_scale)):
        raise ValueError(f"output_scale: expected a finite number but found {output_scale!r}")
    onames = _names("output_names", output_names, ny, "y")
    # axis labels: the names (their common unit once), or y; in Qy[a,b] the names without units
    default_label = "y" if output_names is None else _names_label(onames)
    error_label = "y − w" if output_names is None else f"error: {default_label}"
    bare = [_split_unit(n)[0] for n in onames]
    inames = _names("input_names", input_names, nu, "u")
    lo, hi = _limit("u_min", u_min, nu), _limit("u_max", u_max, nu)
    if lo is not None and hi is not None and np.any(lo > hi):
        raise ValueError(f"u_min: must not exceed u_max but found {u_min!r} > {u_max!r}")
    spans = _spans(windows, burst, t)
    need_y = "outputs" in panels or "errors" in panels
    y = _outputs(log, c, t_len, ny) if need_y else None

    rows: list[tuple[str, int | None]] = []
    for p in sorted(panels, key=PANELS.index):
        if p in ("outputs", "errors") and split_outputs:
            rows += [(p, i) for i in range(ny)]
        else:
            rows.append((p, None))
    if axes is None:
        fig = Figure(figsize=figsize or (8.0, 0.6 + 2.2 * len(rows)))
        ax_list = list(np.atleast_1d(fig.subplots(len(rows), 1, sharex=True, squeeze=False)[:, 0]))
    else:
        ax_list = list(axes)
        if len(ax_list) != len(rows):
            raise ValueError(
                f"axes: expected {len(rows)} axes (one per row) but found {len(ax_list)}"
            )
        fig = ax_list[0].figure
    colours = [f"C{i % 10}" for i in range(max(ny, nu))]
    for ax, (p, i) in zip(ax_list, rows, strict=True):
        _shade(ax, spans)
        outs = range(ny) if i is None else [i]
        if p == "outputs":
            assert y is not None
            for j in outs:
                ax.plot(t, output_scale * y[:, j], color=colours[j], lw=0.9, label=onames[j])
                ax.plot(
                    t,
                    output_scale * w[:, j],
                    "--",
                    color=colours[j],
                    lw=0.8,
                    label=f"{onames[j]} reference",
                )
            ax.set_ylabel(output_label or (default_label if i is None else onames[i]))
        elif p == "errors":
            assert y is not None
            for j in outs:
                ax.plot(
                    t, output_scale * (y[:, j] - w[:, j]), color=colours[j], lw=0.8, label=onames[j]
                )
            ax.set_ylabel(output_label or (error_label if i is None else onames[i]))
        elif p == "inputs":
            for j in range(nu):
                ax.step(t, u[:, j], where="post", color=colours[j], lw=0.7, label=inames[j])
                for lim in (lo, hi):
                    if lim is not None and math.isfinite(lim[j]):
                        ax.axhline(lim[j], color=colours[j], ls=":", lw=1.0)
            ax.set_ylabel(input_label)
        elif p in ("qy", "covariance"):
            m = np.asarray(log["qy" if p == "qy" else "covariance"], dtype=float)
            sym = "Qy" if p == "qy" else "C̃"
            for j in range(ny):
                lab = f"{sym}[{bare[j]},{bare[j]}]"
                ax.plot(t, m[:t_len, j, j], color=colours[j], lw=0.9, label=lab)
            if np.all(m[:t_len, range(ny), range(ny)] > 0):
                ax.set_yscale("log")
            ax.set_ylabel(f"{sym} (diagonal)")
        else:  # qy_offdiag
            q = np.asarray(log["qy"], dtype=float)
            for a in range(ny):
                for b in range(a + 1, ny):
                    ax.plot(t, q[:t_len, a, b], lw=0.7, label=f"Qy[{bare[a]},{bare[b]}]")
            ax.set_ylabel("Qy (off-diagonal)")
        ax.grid(alpha=0.3)
        if legend and ax.get_legend_handles_labels()[0]:
            ax.legend(loc="upper right", fontsize=7, ncol=min(4, max(ny, nu)))
    ax_list[-1].set_xlabel("t [s]")
    if title:
        ax_list[0].set_title(title)
    if axes is None:
        fig.tight_layout()
    return fig
