"""Figures of the paper's experiment (matplotlib, Agg backend, PNG), written atomically.

Each figure shows the untuned run (left) next to the tuned run (right) of one seed,
with the burst windows shaded:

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

import contextlib
import os
import tempfile
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt
import numpy as np

__all__ = [
    "FIGURES",
    "MONTE_CARLO",
    "errors_figure",
    "monte_carlo_figure",
    "plot_all",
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

    ``metadata`` goes into the PNG's text chunks (keys as matplotlib's, e.g. ``"Title"``,
    ``"Description"``, ``"Source"``).
    """
    path = os.fspath(path)
    d = os.path.dirname(os.path.abspath(path))
    fd, tmp = tempfile.mkstemp(prefix="." + os.path.basename(path) + ".", suffix=".tmp", dir=d)
    try:
        _default_mode(tmp)
        with os.fdopen(fd, "wb") as f:
            fig.savefig(f, format="png", dpi=dpi, metadata=dict(metadata or {}))
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise
    finally:
        plt.close(fig)


def _default_mode(path: str) -> None:
    """Give a ``mkstemp`` file (mode 0600) the usual ``0666 & ~umask`` mode."""
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(path, 0o666 & ~umask)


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


def _shade(ax: Any, windows: list[tuple[float, float]]) -> None:
    for a, b in windows:
        ax.axvspan(a, b, color="tab:red", alpha=0.12, lw=0)


def _fig_xy(logs: Mapping[str, Mapping[str, np.ndarray]]) -> Any:
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.6), sharex=True, sharey=True)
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
    fig, axes = plt.subplots(6, 2, figsize=(12, 12), sharex=True, sharey="row")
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
    axes[0, 0].legend(loc="upper right", fontsize=7)
    fig.tight_layout()
    return fig


def _fig_errors(logs: Mapping[str, Mapping[str, np.ndarray]], win: list) -> Any:
    fig, axes = plt.subplots(4, 2, figsize=(12, 10), sharex=True, sharey="row")
    for col, (key, title) in enumerate(_SETTINGS):
        log = logs[key]
        t = np.asarray(log["t"])
        x = np.asarray(log["x"])[: len(t)]
        w = np.asarray(log["w"])
        u = np.asarray(log["u"])
        e = x[:, :3] - w[:, :3]
        for i, lab in enumerate(["e_x [mm]", "e_y [mm]", "e_ψ [mrad]"]):
            ax = axes[i, col]
            _shade(ax, win)
            ax.plot(t, 1e3 * e[:, i], lw=0.8)
            ax.grid(alpha=0.3)
            if col == 0:
                ax.set_ylabel(lab)
        ax = axes[3, col]
        _shade(ax, win)
        for j in range(u.shape[1]):
            ax.plot(t, u[:, j], lw=0.7, label=f"u{j + 1}")
        ax.grid(alpha=0.3)
        if col == 0:
            ax.set_ylabel("drive forces [N]")
        ax.set_xlabel("t [s]")
        axes[0, col].set_title(f"Figs. 4/7 — errors and control actions, {title}")
    axes[3, 0].legend(loc="upper right", fontsize=7, ncol=4)
    fig.tight_layout()
    return fig


def _fig_qy(logs: Mapping[str, Mapping[str, np.ndarray]], win: list) -> Any:
    fig, axes = plt.subplots(2, 2, figsize=(12, 7), sharex=True, sharey="row")
    names = ["x", "y", "ψ"]
    for col, (key, title) in enumerate(_SETTINGS):
        log = logs[key]
        t = np.asarray(log["t"])
        q = np.asarray(log["qy"])
        top, bottom = axes[0, col], axes[1, col]
        _shade(top, win)
        _shade(bottom, win)
        for i in range(3):
            top.plot(t, q[:, i, i], lw=0.9, label=f"Qy[{names[i]},{names[i]}]")
            for j in range(i + 1, 3):
                bottom.plot(t, q[:, i, j], lw=0.7, label=f"Qy[{names[i]},{names[j]}]")
        top.set_yscale("log")
        top.set_title(f"Fig. 5 — Qy elements, {title}")
        bottom.set_xlabel("t [s]")
        top.grid(alpha=0.3)
        bottom.grid(alpha=0.3)
    axes[0, 0].set_ylabel("diagonal of Qy")
    axes[1, 0].set_ylabel("off-diagonal of Qy")
    axes[0, 1].legend(loc="lower right", fontsize=7)
    axes[1, 1].legend(loc="lower right", fontsize=7)
    fig.tight_layout()
    return fig


def _caption(fig: Any, caption: str | None) -> None:
    """Put ``caption`` above the panels (after ``tight_layout``, leaving room for it)."""
    if not caption:
        return
    fig.suptitle(caption, fontsize=10)
    fig.tight_layout(rect=(0.0, 0.0, 1.0, 1.0 - 0.35 / fig.get_figheight()))


def _ratio_fig(per_seed: Sequence[Mapping[str, Any]]) -> Any:
    from .metrics import METRICS, SCOPES

    scopes = [sc for sc in SCOPES if sc in per_seed[0]]
    fig, axes = plt.subplots(1, len(scopes), figsize=(6 * len(scopes), 4.8), squeeze=False)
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
    """Figs. 4/7 alone (errors and control actions, tuned next to untuned), unsaved."""
    win = _windows(np.asarray(logs["untuned"]["t"]), np.asarray(burst, dtype=bool))
    fig = _fig_errors(logs, win)
    _caption(fig, caption)
    return fig
