"""Results as data: one row per closed-loop run, stored per finished task, resumable.

Layout of a sweep directory ``OUT``:

* ``OUT/parts/<digest>.json`` — the rows of one finished task (one scenario × one
  setting × its seeds), written atomically (temporary file, fsync, ``os.replace``): a
  part is either complete or absent, so an interrupted sweep never leaves a half row.
  A part also records the task's timings (kept out of the rows, which must depend on
  nothing but the scenario, the setting and the seed).
* ``OUT/rows.csv`` — every row of the current grid in grid order (scenario, setting,
  seed), floats written with ``repr`` (exact round trip), rewritten atomically at the
  end of a run. Parquet is not written (CSV only; the rows are also in the parts).

Each row carries a ``key`` (:func:`mpctune.sweep.grid.cell_key`): the hash of the
scenario's and the setting's full parameter dicts, the seed and the package version.
A run skips every cell whose key is already in a part, so the same command resumes an
interrupted sweep and a changed grid runs only its new cells.
The version is the package's (``mpctune.__version__``): after a change of the core that
changes results without a version bump, use a new directory.
"""

from __future__ import annotations

import csv
import hashlib
import io
import json
import math
import os
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

from mpctune.metrics import METRICS, atomic_write

__all__ = [
    "COLUMNS",
    "ID_COLUMNS",
    "METRIC_COLUMNS",
    "SCOPE_PREFIXES",
    "load_parts",
    "read_rows_csv",
    "write_part",
    "write_rows_csv",
]

#: Step sets of the metrics: all steps, the burst windows, the steps outside them.
SCOPE_PREFIXES = {"overall": "", "burst": "burst_", "calm": "calm_"}
#: Identifying columns of a row.
ID_COLUMNS = (
    "key",
    "scenario",
    "setting",
    "kind",
    "qy",
    "seed",
    "phi",
    "level",
    "version",
    "status",
)
#: Axes of the diagnostic ``qy_median_<axis>``: median over steps of ``Qy``'s diagonal.
QY_AXES = ("x", "y", "psi")
#: Metric columns (every metric of :mod:`mpctune.metrics` per scope, then the median
#: ``Qy`` diagonal over the run).
METRIC_COLUMNS = (
    *(p + m for p in SCOPE_PREFIXES.values() for m in METRICS),
    *(f"qy_median_{a}" for a in QY_AXES),
)
#: All columns, in file order.
COLUMNS = ID_COLUMNS + METRIC_COLUMNS
_FLOATS = {"qy", "phi", "level", *METRIC_COLUMNS}


def parts_dir(out: str | os.PathLike) -> Path:
    """The directory of the finished tasks' parts."""
    return Path(out) / "parts"


def write_part(out: str | os.PathLike, rows: Sequence[Mapping[str, Any]], timing: Mapping) -> Path:
    """Write one task's rows (and timings) as ``parts/<digest>.json``, atomically.

    Examples
    --------
    >>> import tempfile
    >>> from mpctune.sweep.results import load_parts, write_part
    >>> out = tempfile.mkdtemp()
    >>> path = write_part(out, [{"key": "k1", "seed": 0, "rms_du": 0.5}], {"wall_s": 0.1})
    >>> rows, timings = load_parts(out)
    >>> path.parent.name, list(rows), len(timings)
    ('parts', ['k1'], 1)
    """
    d = parts_dir(out)
    d.mkdir(parents=True, exist_ok=True)
    keys = "".join(r["key"] for r in rows)
    path = d / (hashlib.sha256(keys.encode()).hexdigest()[:20] + ".json")
    text = json.dumps({"rows": list(rows), "timing": dict(timing)}, allow_nan=True)
    with atomic_write(path) as f:
        f.write(text + "\n")
    return path


def load_parts(out: str | os.PathLike) -> tuple[dict[str, dict[str, Any]], list[dict]]:
    """All finished rows by key, and the timings of the parts (unreadable parts skipped).

    A part is written atomically, so a damaged one can only come from outside; it is
    ignored (its cells run again) rather than trusted.

    Examples
    --------
    >>> import tempfile
    >>> from mpctune.sweep.results import load_parts
    >>> load_parts(tempfile.mkdtemp())  # nothing finished yet
    ({}, [])
    """
    rows: dict[str, dict[str, Any]] = {}
    timings: list[dict] = []
    d = parts_dir(out)
    if not d.is_dir():
        return rows, timings
    for p in sorted(d.glob("*.json")):
        try:
            data = json.loads(p.read_text(encoding="utf-8"))
            part_rows = data["rows"]
        except (OSError, ValueError, KeyError, TypeError):
            continue
        for r in part_rows:
            rows[r["key"]] = r
        timings.append(data.get("timing", {}))
    return rows, timings


def _cell(v: Any) -> str:
    if isinstance(v, float):
        return "nan" if math.isnan(v) else repr(v)
    return str(v)


def rows_csv_text(rows: Iterable[Mapping[str, Any]]) -> str:
    """The rows as CSV text (:data:`COLUMNS`, floats by ``repr``)."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(COLUMNS)
    for r in rows:
        w.writerow([_cell(r[c]) for c in COLUMNS])
    return buf.getvalue()


def write_rows_csv(path: str | os.PathLike, rows: Iterable[Mapping[str, Any]]) -> None:
    """Write the rows as CSV, atomically.

    Examples
    --------
    >>> import tempfile
    >>> from mpctune.sweep import default_grid, run_sweep
    >>> names = ["fixed-0.01", "fixed-1", "precision"]
    >>> grid = default_grid(1).select(scenarios=["paper"], settings=names)
    >>> result = run_sweep(grid.with_overrides(duration=0.5), tempfile.mkdtemp(), workers=0)
    >>> from mpctune.sweep.results import read_rows_csv, write_rows_csv
    >>> write_rows_csv(result.out / "copy.csv", result.rows)
    >>> back = read_rows_csv(result.out / "copy.csv")
    >>> len(back), back[1]["setting"], back[1]["rms_du"] == result.rows[1]["rms_du"]
    (3, 'fixed-1', True)
    """
    text = rows_csv_text(rows)
    with atomic_write(path) as f:
        f.write(text)


def read_rows_csv(path: str | os.PathLike) -> list[dict[str, Any]]:
    """Read :func:`write_rows_csv`'s file back (floats and seeds converted).

    Examples
    --------
    >>> import tempfile
    >>> from mpctune.sweep import default_grid, run_sweep
    >>> names = ["fixed-0.01", "fixed-1", "precision"]
    >>> grid = default_grid(1).select(scenarios=["paper"], settings=names)
    >>> result = run_sweep(grid.with_overrides(duration=0.5), tempfile.mkdtemp(), workers=0)
    >>> from mpctune.sweep.results import read_rows_csv
    >>> rows = read_rows_csv(result.out / "rows.csv")
    >>> [r["setting"] for r in rows], type(rows[0]["seed"]).__name__
    (['fixed-0.01', 'fixed-1', 'precision'], 'int')
    """
    with open(path, encoding="utf-8", newline="") as f:
        out = []
        for r in csv.DictReader(f):
            d: dict[str, Any] = dict(r)
            for c in _FLOATS:
                d[c] = float(d[c])
            d["seed"] = int(d["seed"])
            out.append(d)
    return out
