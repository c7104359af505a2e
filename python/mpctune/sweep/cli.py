"""Command line: ``python -m mpctune.sweep --out DIR`` (also ``mpctune sweep``).

Runs a grid of controller settings × scenarios × seeds (default: the whole suite, 37
fixed weights and 4 tuned settings, 20 seeds), resumable, and writes ``rows.csv``,
``regret.csv``, ``summary.csv``, ``report.md`` and the Pareto figures to ``DIR``.
Exit codes: 0 success, 1 run-time failure, 2 bad arguments.

For the ``mpctune`` command: :func:`add_arguments` fills a (sub-)parser, :func:`run`
executes parsed arguments; :func:`main` does both standalone.
"""

from __future__ import annotations

import argparse
import contextlib
import signal
import sys
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

# argparse value types shared with the main command
from mpctune.cli import _nonneg_float, _nonneg_int, _positive_float, _positive_int

__all__ = ["add_arguments", "main", "run"]

#: One line for ``mpctune --help``.
SUMMARY = "compare tuned settings with the best fixed weight: sweeps, Pareto fronts, regret"

DESCRIPTION = (
    "Is on-line tuning better than the best fixed weight? Run controller settings "
    "(fixed Qy = c I over a log grid, tuned laws) x scenarios x seeds on the Moving-Slide "
    "robot, locally or on a Dask cluster; finished cells are kept, so the same command "
    "resumes. Writes rows.csv (one row per run), regret.csv (medians over seeds, Pareto "
    "front of the fixed weights, regret of every setting), summary.csv, report.md and "
    "the figures to DIR."
)


def _names(text: str) -> list[str]:
    out = [n.strip() for n in text.split(",") if n.strip()]
    if not out:
        raise argparse.ArgumentTypeError("expected comma-separated names")
    return out


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the sweep's options to ``parser`` (a sub-command parser of ``mpctune``).

    Examples
    --------
    >>> import argparse
    >>> from mpctune.sweep.cli import add_arguments
    >>> p = argparse.ArgumentParser()
    >>> add_arguments(p)
    >>> p.parse_args(["--out", "s", "--seeds", "2"]).seeds
    2
    """
    parser.add_argument(
        "--out", required=True, type=Path, metavar="DIR", help="sweep directory (created)"
    )
    parser.add_argument(
        "--scenarios",
        type=_names,
        default=None,
        metavar="A,B",
        help="scenarios to run (default: all of the grid; see --list)",
    )
    parser.add_argument(
        "--settings",
        type=_names,
        default=None,
        metavar="A,B",
        help="settings to run, by name (default: all of the grid; see --list)",
    )
    parser.add_argument(
        "--seeds",
        type=_positive_int,
        default=None,
        metavar="K",
        help="run seeds S..S+K-1 (default: the grid's seeds, 0..19 for the default grid)",
    )
    parser.add_argument(
        "--seed0",
        type=_nonneg_int,
        default=0,
        metavar="S",
        help="first seed (with --seeds K, or as many seeds as the grid has)",
    )
    parser.add_argument(
        "--grid",
        type=Path,
        default=None,
        metavar="FILE.toml",
        help="grid file (TOML; see mpctune.sweep.grid.load_grid); default the built-in grid",
    )
    parser.add_argument(
        "--scheduler",
        default=None,
        metavar="ADDRESS",
        help="Dask scheduler address (tcp://host:8786), or 'local:N' for a LocalCluster of "
        "N worker processes; default local processes without Dask",
    )
    parser.add_argument(
        "--workers",
        type=_nonneg_int,
        default=None,
        metavar="N",
        help="local worker processes (default: the CPUs available; 0 = in this process)",
    )
    parser.add_argument(
        "--duration",
        type=_positive_float,
        default=None,
        metavar="SECONDS",
        help="override every scenario's simulated time (smoke tests)",
    )
    parser.add_argument("--no-plots", action="store_true", help="do not write the figures")
    parser.add_argument(
        "--require-front",
        metavar="SETTINGS",
        default=None,
        help="comma-separated tuned settings that must not be dominated by the fixed weights in "
        "any scenario (e_regret and du_regret <= --tolerance, no fixed point dominating, no "
        "failed run); exit 3 otherwise",
    )
    parser.add_argument(
        "--tolerance",
        type=_nonneg_float,
        default=0.03,
        help="regret tolerance of --require-front",
    )
    parser.add_argument(
        "--progress",
        choices=("auto", "always", "never"),
        default="auto",
        help="progress bar ('auto': on a TTY)",
    )
    parser.add_argument(
        "--list", action="store_true", help="list the grid's scenarios and settings and exit"
    )


@contextlib.contextmanager
def _terminate_as_interrupt() -> Iterator[None]:
    """Within the block, SIGTERM raises KeyboardInterrupt (so worker pools shut down)."""

    def handler(signum, frame):
        raise KeyboardInterrupt

    try:
        old = signal.signal(signal.SIGTERM, handler)
    except ValueError:  # not the main thread
        yield
        return
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, old)


@contextlib.contextmanager
def _executor(scheduler: str | None) -> Iterator[Any]:
    if scheduler is None:
        yield None, None
        return
    try:
        from dask.distributed import Client, LocalCluster
    except ImportError:
        raise RuntimeError(
            "--scheduler: needs dask.distributed (pip install 'mpctune[dask]')"
        ) from None
    if scheduler.startswith("local:"):
        n = int(scheduler.split(":", 1)[1])
        with (
            LocalCluster(
                n_workers=n, threads_per_worker=1, processes=True, dashboard_address=None
            ) as cluster,
            Client(cluster) as client,
        ):
            yield client.get_executor(), n
    else:
        with Client(scheduler) as client:
            n = max(
                1, sum(w.get("nthreads", 1) for w in client.scheduler_info()["workers"].values())
            )
            yield client.get_executor(), n


def _build_grid(args: argparse.Namespace):
    from mpctune.sweep import grid as _grid

    g = _grid.load_grid(args.grid) if args.grid is not None else _grid.default_grid()
    n_seeds = len(g.seeds) if args.seeds is None else args.seeds
    seeds = (
        None if args.seeds is None and args.seed0 == 0 else range(args.seed0, args.seed0 + n_seeds)
    )
    g = g.select(scenarios=args.scenarios, settings=args.settings, seeds=seeds)
    if args.duration is not None:
        g = g.with_overrides(duration=args.duration)
    return g


def run(args: argparse.Namespace) -> int:
    """Execute parsed arguments (see :func:`add_arguments`); returns the exit code.

    Examples
    --------
    >>> import argparse, contextlib, io, tempfile
    >>> from mpctune.sweep.cli import add_arguments, run
    >>> p = argparse.ArgumentParser()
    >>> add_arguments(p)
    >>> with contextlib.redirect_stdout(io.StringIO()) as printed:
    ...     rc = run(p.parse_args(["--out", tempfile.mkdtemp(), "--list"]))
    >>> rc, printed.getvalue().split()[:2]
    (0, ['scenario', 'paper'])
    """
    from mpctune.sweep import engine, pareto, report

    try:
        g = _build_grid(args)
    except (ValueError, TypeError, OSError, RuntimeError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if args.list:
        for s in g.scenarios:
            print(f"scenario  {s.name:14s} {s.description}")
        for st in g.settings:
            what = f"tuning={st.tuning}" if st.tuned else f"Qy = {st.qy:.4g} I"
            print(f"setting   {st.name:20s} {what}")
        return 0
    show = args.progress == "always" or (args.progress == "auto" and sys.stderr.isatty())
    try:
        with _terminate_as_interrupt(), _executor(args.scheduler) as (ex, n_remote):
            bar = None
            if show:
                from tqdm import tqdm

                bar = tqdm(total=g.n_cells, unit="run", desc="closed loops", file=sys.stderr)
            try:
                res = engine.run_sweep(
                    g,
                    args.out,
                    executor=ex,
                    workers=args.workers,
                    progress=None if bar is None else bar.update,
                )
            finally:
                if bar is not None:
                    bar.close()
        table = pareto.analyse(res.rows)
        report.write_tables(args.out, table)
        if not args.no_plots:
            report.write_figures(args.out, table)
    except KeyboardInterrupt:
        print(
            f"interrupted: the finished cells are kept in {Path(args.out) / 'parts'}; "
            "the same command resumes",
            file=sys.stderr,
        )
        return 130
    except (ValueError, RuntimeError, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    if n_remote:
        workers = n_remote
    elif args.workers is None:
        workers = engine._default_workers()
    else:
        workers = max(1, args.workers)
    oh = engine.overhead_per_cell(res, max(1, workers))
    print(report.format_report(table, title=f"Sweep: {args.out}"))
    msg = (
        f"{res.ran_cells} run(s), {res.skipped_cells} already done, "
        f"{res.wall_s:.1f} s wall on {workers} worker(s)"
    )
    if oh.get("cells"):
        msg += (
            f"; per cell: task CPU {oh['cpu_ms_per_cell']:.1f} ms, "
            f"closed loop {oh['loop_ms_per_cell']:.1f} ms wall, overhead "
            f"{oh['overhead_ms_per_cell']:.1f} ms "
            f"(in task {oh['task_overhead_ms_per_cell']:.1f} ms)"
        )
    print(msg)
    print(f"wrote {Path(args.out) / 'rows.csv'}, regret.csv, summary.csv, report.md")
    if args.require_front:
        names = [n.strip() for n in args.require_front.split(",") if n.strip()]
        bad = _dominated(table, names, args.tolerance)
        for line in bad:
            print(f"dominated: {line}", file=sys.stderr)
        if bad:
            return 3
        print(f"on or beyond the fixed-weight front everywhere: {args.require_front}")
    return 0


def _dominated(table: Sequence[dict[str, Any]], names: Sequence[str], tol: float) -> list[str]:
    """Why each of ``names`` fails to be on or beyond the front, one line per scenario."""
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
            if t.get("n_dominating"):
                why.append(f"{t['n_dominating']} fixed weight(s) dominate it")
            if why:
                out.append(f"{name} in {t['scenario']}: " + "; ".join(why))
    return out


def main(argv: Sequence[str] | None = None) -> int:
    """Standalone entry point: ``python -m mpctune.sweep``.

    Examples
    --------
    >>> import contextlib, io, tempfile
    >>> from mpctune.sweep.cli import main
    >>> argv = ["--out", tempfile.mkdtemp(), "--scenarios", "paper", "--settings", "fixed-1",
    ...         "--seeds", "1", "--duration", "0.2", "--no-plots", "--progress", "never"]
    >>> with contextlib.redirect_stdout(io.StringIO()) as printed:
    ...     rc = main(argv)
    >>> rc, "fixed-1" in printed.getvalue()
    (0, True)
    """
    parser = argparse.ArgumentParser(
        prog="python -m mpctune.sweep",
        description=DESCRIPTION,
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    add_arguments(parser)
    args = parser.parse_args(argv)
    return run(args)
