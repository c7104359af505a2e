"""Metrics of the paper's experiment, their statistics over seeds, and atomic writers.

Per closed-loop log (keys of ``closed_loop``) and a set of steps (all, or the burst
windows), :func:`run_metrics` gives

* ``rms_pos_mm`` / ``max_pos_mm`` — RMS / max Euclidean xy error of the **true** pose
  ``‖x_k[:2] − w_k[:2]‖`` in mm;
* ``rms_psi_mrad`` / ``max_psi_mrad`` — RMS / max ``|ψ_k − ψ_ref,k|`` in mrad;
* ``max_abs_u`` — ``max_{k,i} |u_k,i|`` [N];
* ``rms_u`` — RMS over steps and drives of ``u_k,i`` [N];
* ``rms_du`` — RMS over steps ``k ≥ 1`` and drives of ``Δu_k = u_k − u_{k−1}`` [N].

:func:`compare` adds the ratios tuned/untuned for one seed; :func:`summarize` gives
mean, sd and median of every value over seeds; :func:`format_table`, :func:`write_csv`
and :func:`write_json` present them. Every write is atomic (:func:`atomic_write`).
"""

from __future__ import annotations

import contextlib
import csv
import io
import json
import math
import os
import tempfile
from collections.abc import Iterator, Mapping, Sequence
from typing import Any

import numpy as np

__all__ = [
    "METRICS",
    "SCOPES",
    "atomic_write",
    "compare",
    "format_mean_sd",
    "format_table",
    "run_metrics",
    "summarize",
    "summary_rows",
    "write_csv",
    "write_json",
]

#: Metric names, in table order, with their units.
METRICS: dict[str, str] = {
    "rms_pos_mm": "mm",
    "max_pos_mm": "mm",
    "rms_psi_mrad": "mrad",
    "max_psi_mrad": "mrad",
    "max_abs_u": "N",
    "rms_u": "N",
    "rms_du": "N",
}
#: Step sets the metrics are computed over.
SCOPES = ("overall", "burst")
SETTINGS = ("untuned", "tuned", "ratio")


def _rms(a: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(a)))) if a.size else math.nan


def _max(a: np.ndarray) -> float:
    return float(np.max(a)) if a.size else math.nan


def run_metrics(log: Mapping[str, np.ndarray], mask: np.ndarray | None = None) -> dict[str, float]:
    """Metrics of one closed-loop log over the steps selected by ``mask``.

    Parameters
    ----------
    log : mapping
        Needs ``"x"`` (T+1 or T, nx) true states, ``"w"`` (T, ny) pose reference and
        ``"u"`` (T, nu) applied inputs. Step ``k`` pairs ``x[k]`` with ``w[k]``.
    mask : ndarray of bool (T,), optional
        Steps to include (default all). ``Δu_k`` is included for selected ``k ≥ 1``.

    Returns
    -------
    dict
        The :data:`METRICS` keys; NaN when no step is selected.

    Raises
    ------
    ValueError
        ``mask`` does not have one entry per step.

    Examples
    --------
    >>> import numpy as np
    >>> from mpctune import metrics
    >>> x = np.zeros((2, 6)); x[:, :2] = [0.003, 0.004]  # 5 mm off in xy, at both steps
    >>> log = {"x": x, "w": np.zeros((2, 3)), "u": np.array([[1.0, 0, 0, 0], [3.0, 0, 0, 0]])}
    >>> m = metrics.run_metrics(log)
    >>> round(m["rms_pos_mm"], 9), m["max_abs_u"], round(m["rms_u"] ** 2, 12), m["rms_du"]
    (5.0, 3.0, 1.25, 1.0)
    """
    w = np.asarray(log["w"], dtype=float)
    t_len = w.shape[0]
    x = np.asarray(log["x"], dtype=float)[:t_len]
    u = np.asarray(log["u"], dtype=float)[:t_len]
    if mask is None:
        mask = np.ones(t_len, dtype=bool)
    mask = np.asarray(mask, dtype=bool)
    if mask.shape != (t_len,):
        raise ValueError(f"mask: expected shape ({t_len},) but found {mask.shape}")
    err = x[:, :3] - w[:, :3]
    pos = 1e3 * np.hypot(err[:, 0], err[:, 1])[mask]
    psi = 1e3 * np.abs(err[:, 2])[mask]
    du = np.diff(u, axis=0)[mask[1:]]
    um = u[mask]
    return {
        "rms_pos_mm": _rms(pos),
        "max_pos_mm": _max(pos),
        "rms_psi_mrad": _rms(psi),
        "max_psi_mrad": _max(psi),
        "max_abs_u": _max(np.abs(um)),
        "rms_u": _rms(um),
        "rms_du": _rms(du),
    }


def compare(
    untuned: Mapping[str, np.ndarray],
    tuned: Mapping[str, np.ndarray],
    burst: np.ndarray,
) -> dict[str, dict[str, dict[str, float]]]:
    """Metrics of one seed: ``{scope: {"untuned"|"tuned"|"ratio": {metric: value}}}``.

    ``ratio`` is tuned / untuned (NaN if the untuned value is 0). The ``"burst"`` scope is
    left out when ``burst`` selects no step (a run that ends before the first burst): there
    is nothing to measure, and a NaN would only stand for "no data".

    Parameters
    ----------
    untuned, tuned : mapping
        Closed-loop logs of the same seed (see :func:`run_metrics`).
    burst : ndarray of bool (T,)
        The burst-window steps.

    Returns
    -------
    dict
        ``{"overall": …, "burst": …}``, each ``{"untuned", "tuned", "ratio"}`` of
        :func:`run_metrics` dicts.

    Examples
    --------
    >>> import numpy as np
    >>> from mpctune import metrics
    >>> x = np.zeros((2, 6)); x[:, :2] = [0.003, 0.004]  # 5 mm off in xy, at both steps
    >>> log = {"x": x, "w": np.zeros((2, 3)), "u": np.array([[1.0, 0, 0, 0], [3.0, 0, 0, 0]])}
    >>> half = {**log, "u": log["u"] / 2}
    >>> r = metrics.compare(log, half, np.array([False, True]))
    >>> sorted(r), r["overall"]["ratio"]["max_abs_u"], r["burst"]["tuned"]["max_abs_u"]
    (['burst', 'overall'], 0.5, 1.5)
    """
    out: dict[str, dict[str, dict[str, float]]] = {}
    scopes: list[tuple[str, np.ndarray | None]] = [("overall", None)]
    if np.any(np.asarray(burst, dtype=bool)):
        scopes.append(("burst", burst))
    for scope, mask in scopes:
        mu = run_metrics(untuned, mask)
        mt = run_metrics(tuned, mask)
        ratio = {k: (mt[k] / mu[k] if mu[k] != 0 else math.nan) for k in METRICS}
        out[scope] = {"untuned": mu, "tuned": mt, "ratio": ratio}
    return out


def summarize(per_seed: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """Mean, sd (ddof=1; 0 for one seed), median, min and max over seeds.

    Parameters
    ----------
    per_seed : sequence of dict
        Outputs of :func:`compare` (the scopes of the first one are summarised).

    Returns
    -------
    dict
        ``{scope: {setting: {metric: {"mean", "sd", "median", "min", "max"}}}}``.

    Raises
    ------
    ValueError
        ``per_seed`` is empty.

    Examples
    --------
    >>> import numpy as np
    >>> from mpctune import metrics
    >>> x = np.zeros((2, 6)); x[:, :2] = [0.003, 0.004]  # 5 mm off in xy, at both steps
    >>> log = {"x": x, "w": np.zeros((2, 3)), "u": np.array([[1.0, 0, 0, 0], [3.0, 0, 0, 0]])}
    >>> calm = np.zeros(2, dtype=bool)
    >>> seeds = [metrics.compare(log, {**log, "u": k * log["u"]}, calm) for k in (1, 3)]
    >>> metrics.summarize(seeds)["overall"]["ratio"]["rms_u"]
    {'mean': 2.0, 'sd': 1.4142135623730951, 'median': 2.0, 'min': 1.0, 'max': 3.0}
    """
    if not per_seed:
        raise ValueError("per_seed: needs at least one seed")
    out: dict[str, Any] = {}
    for scope in _scopes(per_seed[0]):
        out[scope] = {}
        for setting in SETTINGS:
            out[scope][setting] = {}
            for m in METRICS:
                v = np.array([float(r[scope][setting][m]) for r in per_seed])
                out[scope][setting][m] = {
                    "mean": float(np.mean(v)),
                    "sd": float(np.std(v, ddof=1)) if v.size > 1 else 0.0,
                    "median": float(np.median(v)),
                    "min": float(np.min(v)),
                    "max": float(np.max(v)),
                }
    return out


def _scopes(d: Mapping[str, Any]) -> list[str]:
    return [scope for scope in SCOPES if scope in d]


def summary_rows(summary: Mapping[str, Any]) -> list[dict[str, Any]]:
    """Flat rows of a :func:`summarize` result, one per scope and metric.

    Parameters
    ----------
    summary : mapping
        :func:`summarize` output.

    Returns
    -------
    list of dict
        Keys ``scope, metric, unit``, then ``{setting}_mean`` and ``{setting}_sd`` for
        untuned, tuned and ratio, then ``ratio_median``.

    Examples
    --------
    >>> import numpy as np
    >>> from mpctune import metrics
    >>> x = np.zeros((2, 6)); x[:, :2] = [0.003, 0.004]  # 5 mm off in xy, at both steps
    >>> log = {"x": x, "w": np.zeros((2, 3)), "u": np.array([[1.0, 0, 0, 0], [3.0, 0, 0, 0]])}
    >>> summary = metrics.summarize([metrics.compare(log, log, np.zeros(2, dtype=bool))])
    >>> rows = metrics.summary_rows(summary)
    >>> len(rows), rows[0]["metric"], rows[0]["tuned_mean"]
    (7, 'rms_pos_mm', 5.0)
    """
    rows = []
    for scope in _scopes(summary):
        for m, unit in METRICS.items():
            row: dict[str, Any] = {"scope": scope, "metric": m, "unit": unit}
            for setting in SETTINGS:
                st = summary[scope][setting][m]
                row[f"{setting}_mean"] = st["mean"]
                row[f"{setting}_sd"] = st["sd"]
            row["ratio_median"] = summary[scope]["ratio"][m]["median"]
            rows.append(row)
    return rows


def _num(v: float) -> str:
    if not math.isfinite(v):
        return "nan"
    a = abs(v)
    if a != 0 and (a >= 1e5 or a < 1e-3):
        return f"{v:.3e}"
    return f"{v:.4g}"


def format_mean_sd(mean: float, sd: float) -> str:
    """``"mean ± sd"`` with both numbers to the same decimal place.

    The standard deviation is shown to two significant digits and the mean to the same
    decimal place (but never beyond its fourth significant digit), so ``0.41099 ± 0.06829``
    prints ``0.411 ± 0.068``. Magnitudes the table prints in scientific notation
    (``|mean| ≥ 1e5`` or ``< 1e-3``) keep it: four significant digits for the mean, two for
    the sd.

    Parameters
    ----------
    mean, sd : float
        A mean and its standard deviation (``sd >= 0``; NaN prints ``nan``).

    Returns
    -------
    str

    Examples
    --------
    >>> from mpctune.metrics import format_mean_sd
    >>> format_mean_sd(0.41099, 0.06829), format_mean_sd(39.9, 4.31), format_mean_sd(2.5, 0.0)
    ('0.411 ± 0.068', '39.9 ± 4.3', '2.500 ± 0.000')
    >>> format_mean_sd(1.234e-5, 5.67e-7)
    '1.234e-05 ± 5.7e-07'
    """
    mean, sd = float(mean), float(sd)
    if not (math.isfinite(mean) and math.isfinite(sd)):
        return f"{_num(mean)} ± {_num(sd)}"
    a = abs(mean)
    if a != 0 and (a >= 1e5 or a < 1e-3):
        return f"{mean:.3e} ± {sd:.1e}"
    # decimal places of the mean's 4th significant digit, and of the sd's 2nd
    places = 3 - math.floor(math.log10(a)) if a != 0 else 3
    if sd > 0:
        places = min(places, 1 - math.floor(math.log10(sd)))
    places = max(places, 0)
    return f"{mean:.{places}f} ± {sd:.{places}f}"


def format_table(summary: Mapping[str, Any], *, n_seeds: int | None = None) -> str:
    """Plain-text table: untuned, tuned (mean ± sd) and ratio (mean ± sd, median).

    With ``n_seeds=1`` there is no spread: the columns are the values of the one run, with
    no "± sd" and no median column.

    Parameters
    ----------
    summary : mapping
        :func:`summarize` output.
    n_seeds : int, optional
        Number of seeds summarised (shown in the header line).

    Returns
    -------
    str

    Examples
    --------
    >>> import numpy as np
    >>> from mpctune import metrics
    >>> x = np.zeros((2, 6)); x[:, :2] = [0.003, 0.004]  # 5 mm off in xy, at both steps
    >>> log = {"x": x, "w": np.zeros((2, 3)), "u": np.array([[1.0, 0, 0, 0], [3.0, 0, 0, 0]])}
    >>> summary = metrics.summarize([metrics.compare(log, log, np.zeros(2, dtype=bool))])
    >>> text = metrics.format_table(summary, n_seeds=1)
    >>> print(text.splitlines()[1].split())
    ['scope', 'metric', 'unit', 'untuned', 'tuned', 'tuned/untuned']
    """
    single = n_seeds == 1
    head = ["scope", "metric", "unit", "untuned", "tuned", "tuned/untuned"]
    if not single:
        head.append("median ratio")

    def cell(r: Mapping[str, Any], setting: str) -> str:
        if single:
            return _num(r[f"{setting}_mean"])
        return format_mean_sd(r[f"{setting}_mean"], r[f"{setting}_sd"])

    body = []
    for r in summary_rows(summary):
        row = [r["scope"], r["metric"], r["unit"]] + [cell(r, k) for k in SETTINGS]
        if not single:
            row.append(_num(r["ratio_median"]))
        body.append(row)
    widths = [max(len(h), *(len(b[i]) for b in body)) for i, h in enumerate(head)]
    lines = []
    if single:
        lines.append("one seed: the values of a single run")
    elif n_seeds is not None:
        lines.append(f"mean ± sd over {n_seeds} seed(s)")
    lines.append("  ".join(h.ljust(wd) for h, wd in zip(head, widths, strict=False)))
    lines.append("  ".join("-" * wd for wd in widths))
    for b in body:
        lines.append("  ".join(c.ljust(wd) for c, wd in zip(b, widths, strict=False)))
    return "\n".join(lines) + "\n"


# --------------------------------------------------------------------------- writers
@contextlib.contextmanager
def atomic_write(path: str | os.PathLike, mode: str = "w") -> Iterator[Any]:
    """Open a temporary file next to ``path``; on success fsync and ``os.replace`` it.

    On any exception (including KeyboardInterrupt) the temporary file is removed and
    ``path`` is left as it was, so no half-written result survives.

    Parameters
    ----------
    path : path-like
    mode : {"w", "wb"}
        Text (UTF-8) or binary.

    Yields
    ------
    file object
        The temporary file, open for writing.

    Examples
    --------
    >>> import os, tempfile
    >>> from mpctune.metrics import atomic_write
    >>> path = os.path.join(tempfile.mkdtemp(), "out.txt")
    >>> with atomic_write(path) as f:
    ...     _ = f.write("done")
    >>> from pathlib import Path
    >>> Path(path).read_text(), os.listdir(os.path.dirname(path))
    ('done', ['out.txt'])
    """
    path = os.fspath(path)
    d = os.path.dirname(os.path.abspath(path))
    fd, tmp = tempfile.mkstemp(prefix="." + os.path.basename(path) + ".", suffix=".tmp", dir=d)
    try:
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        kw = {} if "b" in mode else {"encoding": "utf-8", "newline": ""}
        with os.fdopen(fd, mode, **kw) as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def write_csv(path: str | os.PathLike, summary: Mapping[str, Any]) -> None:
    """Write :func:`summary_rows` as CSV, atomically (floats with 10 significant digits).

    Parameters
    ----------
    path : path-like
    summary : mapping
        :func:`summarize` output.

    Examples
    --------
    >>> import numpy as np
    >>> from mpctune import metrics
    >>> x = np.zeros((2, 6)); x[:, :2] = [0.003, 0.004]  # 5 mm off in xy, at both steps
    >>> log = {"x": x, "w": np.zeros((2, 3)), "u": np.array([[1.0, 0, 0, 0], [3.0, 0, 0, 0]])}
    >>> import os, tempfile
    >>> path = os.path.join(tempfile.mkdtemp(), "metrics.csv")
    >>> metrics.write_csv(path, metrics.summarize([metrics.compare(log, log, np.zeros(2, bool))]))
    >>> from pathlib import Path
    >>> Path(path).read_text().split(",")[:4]
    ['scope', 'metric', 'unit', 'untuned_mean']
    """
    rows = summary_rows(summary)
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=list(rows[0]), lineterminator="\n")
    writer.writeheader()
    for r in rows:
        writer.writerow({k: (f"{v:.10g}" if isinstance(v, float) else v) for k, v in r.items()})
    with atomic_write(path) as f:
        f.write(buf.getvalue())


def _clean(obj: Any) -> Any:
    if isinstance(obj, Mapping):
        return {str(k): _clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_clean(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _clean(obj.tolist())
    if isinstance(obj, (np.floating, float)):
        v = float(obj)
        return v if math.isfinite(v) else None
    if isinstance(obj, np.integer):
        return int(obj)
    return obj


def write_json(path: str | os.PathLike, data: Mapping[str, Any]) -> None:
    """Write ``data`` as JSON (NaN/inf as null, NumPy values as numbers), atomically.

    Parameters
    ----------
    path : path-like
    data : mapping

    Examples
    --------
    >>> import json, os, tempfile
    >>> import numpy as np
    >>> from mpctune.metrics import write_json
    >>> path = os.path.join(tempfile.mkdtemp(), "m.json")
    >>> write_json(path, {"phi": np.float64(2.5), "ratio": float("nan"), "x": np.arange(2)})
    >>> from pathlib import Path
    >>> json.loads(Path(path).read_text())
    {'phi': 2.5, 'ratio': None, 'x': [0, 1]}
    """
    text = json.dumps(_clean(data), indent=2, allow_nan=False) + "\n"
    with atomic_write(path) as f:
        f.write(text)
