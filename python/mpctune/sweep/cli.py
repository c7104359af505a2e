"""Command line: ``python -m mpctune.sweep --out DIR`` (also ``mpctune sweep``).

Runs a grid of controller settings × scenarios × seeds (default: the whole suite, 37
fixed weights and 4 tuned settings, 20 seeds), resumable, and writes ``rows.csv``,
``regret.csv``, ``summary.csv``, ``report.md`` and the Pareto figures to ``DIR``, and
prints a short summary and the names of the files written. ``DIR`` is checked first
(:func:`check_sweep_folder`, as ``mpctune paper`` checks its folder); ``--list`` needs none.
Exit codes: 0 success, 1 run-time failure or an unusable ``--out``, 2 bad arguments,
3 a ``--require-front`` check failed, 130 interrupted.

For the ``mpctune`` command: :func:`add_arguments` fills a (sub-)parser, :func:`run`
executes parsed arguments; :func:`main` does both standalone.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import signal
import sys
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

# argparse value types and the --out checks shared with the main command
from mpctune.cli import (
    OutputFolderError,
    _check_ancestor,
    _nonneg_float,
    _nonneg_int,
    _positive_float,
    _positive_int,
    _writable,
)

__all__ = ["SWEEP_FILES", "add_arguments", "check_sweep_folder", "main", "run"]

#: Files a sweep writes into its folder, besides ``front_<scenario>.png`` and ``parts/``.
SWEEP_FILES = ("rows.csv", "regret.csv", "summary.csv", "report.md", "fronts.png")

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
        "--out",
        type=Path,
        default=None,
        metavar="DIR",
        help="sweep folder (required, except with --list): created if missing; a sweep's own "
        "folder is resumed (its finished cells are kept); it must hold nothing but a sweep's "
        "files",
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
        "--list",
        action="store_true",
        help="list the grid's scenarios and settings and exit (no --out needed)",
    )
    parser.add_argument(
        "--plants",
        type=_names,
        default=None,
        metavar="A,B|all",
        help="the plant study instead of the robot's suite (mpctune.sweep.plants): these plants "
        "of mpctune.plants, --scenarios as its kinds (calm, bursts, drift, load, model-error), "
        "seeds 300.. unless --seed0",
    )
    parser.set_defaults(_sweep_parser=parser)  # for run()'s "--out is required" usage error


def _own_name(name: str, *, in_parts: bool) -> bool:
    """Whether ``name`` is a file a sweep writes (``in_parts``: inside ``parts/``), or the
    temporary file of one (:func:`mpctune.metrics.atomic_write`'s ``.NAME.XXXXXXXX.tmp``,
    left behind only by a killed process)."""
    if name.startswith(".") and name.endswith(".tmp") and name.count(".") >= 3:
        name = name[1:-4].rsplit(".", 1)[0]
    if in_parts:
        return name.endswith(".json")
    return name in SWEEP_FILES or (name.startswith("front_") and name.endswith(".png"))


def check_sweep_folder(out: str | os.PathLike) -> Path:
    """Check, before any work, that ``out`` can be a sweep's folder; return it, absolute.

    ``out`` may be missing (it is created, with its parents, in a writable folder), empty,
    or a sweep's own folder (:data:`SWEEP_FILES`, ``front_<scenario>.png`` and ``parts/``
    of finished cells), which the sweep resumes. Anything else is refused, as ``mpctune
    paper`` refuses it (:func:`mpctune.cli.check_output_folder`): a file, a read-only
    folder, a folder holding other files. Unlike ``paper``, a sweep writes into the folder
    itself (nothing is swapped), so the current folder and a link to a folder are allowed.

    Parameters
    ----------
    out : path-like
        The ``--out`` argument.

    Returns
    -------
    Path
        ``out``, absolute.

    Raises
    ------
    OutputFolderError
        Naming the path and what is wrong with it, in words (a ``ValueError``).

    Examples
    --------
    >>> import os, tempfile
    >>> from mpctune.sweep.cli import check_sweep_folder
    >>> base = tempfile.mkdtemp()
    >>> check_sweep_folder(base) == check_sweep_folder(os.path.join(base, "."))
    True
    >>> with open(os.path.join(base, "notes.txt"), "w") as f:
    ...     _ = f.write("mine")
    >>> check_sweep_folder(base)  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    mpctune.cli.OutputFolderError: --out ...: ... not a sweep's (notes.txt); ...
    """
    given = Path(out)
    path = Path(os.path.abspath(given))
    label = f"--out {given}"
    if not path.exists():  # also a broken link: _check_ancestor names it
        _check_ancestor(path, label, start=path)
        return path
    if not path.is_dir():
        raise OutputFolderError(f"{label}: is a file, not a folder; choose another name")
    if not _writable(path):
        raise OutputFolderError(f"{label}: the folder is read-only (no write permission)")
    try:
        names = sorted(os.listdir(path))
        foreign = [n for n in names if n != "parts" and not _own_name(n, in_parts=False)]
        parts = path / "parts"
        if "parts" in names:
            if not parts.is_dir():
                foreign.append("parts (a file)")
            else:
                foreign += [
                    f"parts/{n}"
                    for n in sorted(os.listdir(parts))
                    if not _own_name(n, in_parts=True)
                ]
    except OSError as exc:
        raise OutputFolderError(f"{label}: cannot list the folder: {exc.strerror}") from None
    if foreign:
        shown = ", ".join(foreign[:5]) + (", ..." if len(foreign) > 5 else "")
        raise OutputFolderError(
            f"{label}: the folder holds files that are not a sweep's ({shown}); a sweep "
            "writes into its folder, so choose a new or empty folder, or a sweep's folder "
            "to resume it"
        )
    return path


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

    Prints a short summary (:func:`mpctune.sweep.report.format_summary`) and the names of
    the files written; the full report is ``report.md``. ``--out`` is checked first
    (:func:`check_sweep_folder`; refused: exit 1, nothing written).

    Examples
    --------
    >>> import argparse, contextlib, io
    >>> from mpctune.sweep.cli import add_arguments, run
    >>> p = argparse.ArgumentParser()
    >>> add_arguments(p)
    >>> with contextlib.redirect_stdout(io.StringIO()) as printed:
    ...     rc = run(p.parse_args(["--list"]))
    >>> rc, printed.getvalue().split()[:2]
    (0, ['scenario', 'paper'])
    """
    from mpctune.sweep import engine, pareto, report

    if getattr(args, "plants", None):
        return _plant_study(args)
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
    if args.out is None:
        parser = getattr(args, "_sweep_parser", None)
        if parser is not None:
            parser.error("the following arguments are required: --out (except with --list)")
        print("error: --out DIR is required (except with --list)", file=sys.stderr)
        return 2
    try:
        out = check_sweep_folder(args.out)
    except OutputFolderError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    created, had_parts = not out.exists(), (out / "parts").exists()
    show = args.progress == "always" or (args.progress == "auto" and sys.stderr.isatty())
    figures: list[Path] = []
    try:
        with _terminate_as_interrupt(), _executor(args.scheduler) as (ex, n_remote):
            bar = None
            if show:
                from tqdm import tqdm

                bar = tqdm(total=g.n_cells, unit="run", desc="closed loops", file=sys.stderr)
            try:
                res = engine.run_sweep(
                    g,
                    out,
                    executor=ex,
                    workers=args.workers,
                    progress=None if bar is None else bar.update,
                )
            finally:
                if bar is not None:
                    bar.close()
        table = pareto.analyse(res.rows)
        report.write_tables(out, table)
        if not args.no_plots:
            figures = report.write_figures(out, table)
    except KeyboardInterrupt:
        print(_interrupted(args.out, out, g, created=created, had_parts=had_parts), file=sys.stderr)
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
    grid_size = (
        f"{len(g.scenarios)} scenario(s) × {len(g.settings)} setting(s) × {len(g.seeds)} seed(s)"
    )
    print(report.format_summary(table, title=f"Sweep {args.out}: {grid_size}"), end="")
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
    names = ["rows.csv", "regret.csv", "summary.csv", "report.md", *(p.name for p in figures)]
    print(f"wrote {args.out}: " + ", ".join(names) + " (finished cells in parts/)")
    if args.require_front:
        names = [n.strip() for n in args.require_front.split(",") if n.strip()]
        bad = pareto.judge(table, names, args.tolerance)
        for line in bad:
            print(f"dominated: {line}", file=sys.stderr)
        if bad:
            return 3
        print(f"on or beyond the fixed-weight front everywhere: {args.require_front}")
    return 0


def _plant_study(args: argparse.Namespace) -> int:
    """``--plants``: the plant study (:func:`mpctune.sweep.plants.main`) with these options."""
    from mpctune.sweep import plants

    if args.list:
        return plants.main(["--out", ".", "--list"])
    if args.out is None:
        print("error: --out DIR is required (except with --list)", file=sys.stderr)
        return 2
    argv = ["--out", str(args.out), "--plants", ",".join(args.plants)]
    if args.scenarios:
        argv += ["--kinds", ",".join(args.scenarios)]
    if args.seeds is not None:
        argv += ["--seeds", str(args.seeds)]
    if args.seed0:
        argv += ["--seed0", str(args.seed0)]
    if args.workers is not None:
        argv += ["--workers", str(args.workers)]
    if args.require_front:
        argv += ["--require-front", args.require_front, "--tolerance", str(args.tolerance)]
    return plants.main(argv)


def _interrupted(given: Path, out: Path, grid: Any, *, created: bool, had_parts: bool) -> str:
    """What an interrupted sweep leaves in ``out``, in words (true of the folder as it is).

    Cells of ``grid`` already in ``out/parts`` are kept and the same command resumes; if
    there are none, the folders this run made (``out`` itself, ``out/parts``) are removed
    again when empty.
    """
    from mpctune.sweep import engine
    from mpctune.sweep import results as _res

    parts = _res.parts_dir(out)
    done, _ = _res.load_parts(out)
    kept = grid.n_cells - sum(len(p[2]) for p in engine.plan(grid, set(done)))
    if kept == grid.n_cells:
        return (
            f"interrupted after every cell had finished ({kept} kept in {parts}), while "
            "writing the tables or figures; the same command writes them without running a "
            "cell again"
        )
    if kept:
        return (
            f"interrupted: {kept} of the {grid.n_cells} cells are finished and kept in "
            f"{parts}; the same command resumes"
        )
    for d, made in ((parts, not had_parts), (out, created)):
        if made:
            with contextlib.suppress(OSError):
                d.rmdir()  # only if empty
    if created and not out.exists():
        return f"interrupted before the first cell finished; nothing was written ({given})"
    return f"interrupted before the first cell finished; no cell of this sweep is kept in {given}"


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
