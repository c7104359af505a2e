"""Command line: ``mpctune paper --out DIR`` (also ``python -m mpctune paper --out DIR``).

``paper`` runs the paper's experiment (DESIGN §4), tuned vs untuned, prints the metrics
table and writes ``metrics.csv``, ``metrics.json`` and the figures to ``DIR``. The folder's
results are replaced as a whole or not at all: everything is written into a temporary
sibling folder which is then swapped in, so that an interrupted or failed run leaves the
previous results exactly as they were (see :func:`replace_folder`).

A ``sweep`` sub-command is added when :mod:`mpctune.sweep.cli` is installed: that module's
``add_arguments(parser)`` declares its options and ``run(args)`` runs it.

Exit codes: 0 success, 1 run-time failure, 2 bad arguments, 130 interrupted.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import math
import os
import shutil
import signal
import stat
import sys
import tempfile
import threading
import time
import uuid
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from types import ModuleType
from typing import Any

__all__ = ["OutputFolderError", "build_parser", "check_output_folder", "main", "result_files"]

_PROGRESS_MIN_SEEDS = 10
#: The CLI's sub-command module for parameter sweeps (optional).
SWEEP_MODULE = "mpctune.sweep.cli"


def result_files() -> frozenset[str]:
    """Names ``paper`` may write; a folder holding anything else is not replaced.

    Returns
    -------
    frozenset of str

    Examples
    --------
    >>> from mpctune.cli import result_files
    >>> sorted(result_files())[:3]
    ['fig2_xy_path.png', 'fig3_6_kinematics.png', 'fig4_7_errors_controls.png']
    """
    from .plots import FIGURES, MONTE_CARLO  # imports matplotlib: only when needed

    return frozenset({"metrics.csv", "metrics.json", *FIGURES, MONTE_CARLO})


def _version() -> str:
    try:
        from ._core import __version__
    except ImportError:  # pragma: no cover - extension not built
        return "unknown (the compiled core is missing)"
    return str(__version__)


# --------------------------------------------------------------------------- arguments
def _number(kind: type, ok: Callable[[Any], bool], rule: str) -> Callable[[str], Any]:
    """An argparse ``type``: ``kind(text)``, refused unless ``ok(value)`` ("must be ``rule``")."""
    what = "an integer" if kind is int else "a number"

    def parse(text: str) -> Any:
        try:
            v = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {what} but found {text!r}") from None
        if not ok(v):
            found = v if kind is int else text
            raise argparse.ArgumentTypeError(f"must be {rule} but found {found}")
        return v

    return parse


_positive_int = _number(int, lambda v: v >= 1, ">= 1")
_nonneg_int = _number(int, lambda v: v >= 0, ">= 0")
_positive_float = _number(float, lambda v: 0 < v < math.inf, "a finite number > 0")
_nonneg_float = _number(float, lambda v: 0 <= v < math.inf, "a finite number >= 0")


def _duration(text: str) -> float:
    from .paper import PaperScenario

    v = _positive_float(text)
    ts = PaperScenario().ts
    if round(v / ts) < 2:
        raise argparse.ArgumentTypeError(
            f"must cover at least 2 steps of {ts:g} s (>= {2 * ts:g} s) but found {text}"
        )
    return v


class _HelpFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """Shows ``(default: ...)`` only where there is a default worth showing: not for
    required options, switches, or options whose absence means "automatic"."""

    def _get_help_string(self, action: argparse.Action) -> str | None:
        if (
            action.required
            or action.default is None
            or action.default is argparse.SUPPRESS
            or isinstance(action.default, bool)
        ):
            return action.help
        return super()._get_help_string(action)


def _add_paper(sub: argparse._SubParsersAction) -> None:
    from .paper import PaperScenario

    s = PaperScenario()
    p = sub.add_parser(
        "paper",
        help="run the paper's experiment: tuned vs untuned MPC on the Moving-Slide robot",
        description=(
            "Reproduce the paper's experiment (DESIGN §4): 20 s of a closed S-shaped "
            "(figure-eight) path on the Moving-Slide robot, Ts = 0.02 s, N = 10, with "
            "measurement-noise bursts (x10 for 0.4 s from t = 4, 6, 14, 16 s); untuned Qy = I "
            "vs on-line tuned Qy (phi calibrated on nominal noise). Prints the metrics table "
            "and writes metrics.csv, metrics.json and the figures (PNG) to DIR. DIR's previous "
            "results are replaced as a whole, only once the new ones are complete."
        ),
        formatter_class=_HelpFormatter,
    )
    p.add_argument(
        "--out",
        required=True,
        type=Path,
        metavar="DIR",
        help="results folder (required; created if missing, else its previous results are "
        "replaced; it must hold nothing but mpctune results)",
    )
    p.add_argument(
        "--seeds",
        type=_positive_int,
        default=1,
        metavar="K",
        help="Monte Carlo: number of noise seeds (mean ± sd of every metric, and a figure of "
        "the per-seed ratios for K >= 2)",
    )
    p.add_argument(
        "--seed0",
        type=_nonneg_int,
        default=0,
        metavar="S",
        help="first seed; seeds S .. S+K-1 are run, the figures show seed S",
    )
    p.add_argument(
        "--law",
        choices=("precision", "factor"),
        default="precision",
        help="tuning law: Qy = C^-1 ('precision') or C^-1 as square-root weight ('factor')",
    )
    p.add_argument("--no-plots", action="store_true", help="do not write the figures")
    p.add_argument(
        "--duration",
        type=_duration,
        default=None,
        metavar="SECONDS",
        help=f"shorten the simulated time (at least 2 steps, {2 * s.ts:g} s); "
        f"default the full {s.duration:g} s",
    )
    p.add_argument(
        "--phi",
        type=_positive_float,
        default=None,
        help="fixed phi instead of the automatic calibration on nominal noise",
    )
    p.add_argument(
        "--backend",
        choices=("rust", "reference"),
        default="rust",
        help="compiled core, or the slow NumPy reference twin (same noise, same numbers)",
    )
    p.add_argument(
        "--progress",
        choices=("auto", "always", "never"),
        default="auto",
        help=f"progress bar: 'auto' shows it for K >= {_PROGRESS_MIN_SEEDS} on a TTY",
    )
    p.set_defaults(_run=_paper_main)


def _sweep_module() -> ModuleType | None:
    """:mod:`mpctune.sweep.cli` if installed, else None (imported only when the parser is
    built, so that ``import mpctune.cli`` stays cheap)."""
    try:
        return importlib.import_module(SWEEP_MODULE)
    except ModuleNotFoundError as exc:
        if exc.name in ("mpctune.sweep", SWEEP_MODULE):
            return None
        raise  # the sweep module exists but is broken: say so, do not hide it


def _add_sweep(sub: argparse._SubParsersAction, mod: ModuleType) -> None:
    doc = (mod.__doc__ or "").strip()
    summary = getattr(mod, "SUMMARY", None) or (doc.splitlines()[0] if doc else "parameter sweep")
    description = getattr(mod, "DESCRIPTION", None) or doc or None
    p = sub.add_parser(
        "sweep", help=summary, description=description, formatter_class=_HelpFormatter
    )
    mod.add_arguments(p)
    p.set_defaults(_run=mod.run)


def build_parser(prog: str = "mpctune") -> argparse.ArgumentParser:
    """The ``mpctune`` argument parser: sub-commands ``paper`` (and ``sweep`` if installed).

    Parameters
    ----------
    prog : str
        Program name in the usage line (``python -m mpctune`` passes its own).

    Returns
    -------
    argparse.ArgumentParser

    Examples
    --------
    >>> from mpctune.cli import build_parser
    >>> args = build_parser().parse_args(["paper", "--out", "results", "--seeds", "3"])
    >>> args.command, str(args.out), args.seeds
    ('paper', 'results', 3)
    """
    parser = argparse.ArgumentParser(
        prog=prog,
        description="MPC with on-line tuning of the output penalisation Qy (after K. Belda).",
    )
    parser.add_argument("--version", action="version", version=f"mpctune {_version()}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    _add_paper(sub)
    mod = _sweep_module()
    if mod is not None:
        _add_sweep(sub, mod)
    return parser


# --------------------------------------------------------------------------- the folder
class OutputFolderError(ValueError):
    """``--out`` cannot receive the results; the message names the path and the reason.

    A ``ValueError``; raised by :func:`check_output_folder`.

    Examples
    --------
    >>> import os
    >>> from mpctune.cli import OutputFolderError, check_output_folder
    >>> try:
    ...     check_output_folder(os.getcwd())
    ... except OutputFolderError as e:
    ...     print(isinstance(e, ValueError))
    True
    """


def _writable(path: Path) -> bool:
    """Write and search permission for us, and (even for root) a write bit in its mode: a
    folder someone made read-only (``chmod a-w``) is not written into."""
    try:
        mode = path.stat().st_mode
    except OSError:
        return False
    return os.access(path, os.W_OK | os.X_OK) and bool(mode & (stat.S_IWUSR | stat.S_IWGRP))


def check_output_folder(out: str | os.PathLike) -> Path:
    """Check, before any work, that ``out`` can receive a results folder; return its
    absolute path.

    ``out`` may be missing (it is created, with its parents) or a folder holding nothing but
    mpctune results (:func:`result_files`), and neither the current folder nor one that
    contains it (the swap would pull the folder from under the shell). The results are
    written into a new sibling folder and swapped in, so the folder that will hold ``out``
    must be writable.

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
        Naming the path and what is wrong with it, in words.

    Examples
    --------
    >>> import os, tempfile
    >>> from mpctune.cli import check_output_folder
    >>> base = tempfile.mkdtemp()
    >>> str(check_output_folder(os.path.join(base, "new"))) == os.path.join(base, "new")
    True
    >>> with open(os.path.join(base, "notes.txt"), "w") as f:
    ...     _ = f.write("mine")
    >>> check_output_folder(base)  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    mpctune.cli.OutputFolderError: --out ...
    """
    given = Path(out)
    path = Path(os.path.abspath(given))
    label = f"--out {given}"
    if path.parent == path:
        raise OutputFolderError(f"{label}: is the file-system root; choose a folder inside it")
    cwd = Path(os.path.abspath(os.getcwd()))
    if path == cwd or path in cwd.parents:
        raise OutputFolderError(
            f"{label}: is the current folder or contains it; the results folder is replaced "
            "as a whole, so name a folder below the current one (e.g. --out results)"
        )
    if path.exists() or path.is_symlink():
        if path.is_symlink():
            raise OutputFolderError(
                f"{label}: is a symbolic link; give the folder it points to, or a new name"
            )
        if not path.is_dir():
            raise OutputFolderError(f"{label}: is a file, not a folder; choose another name")
        if not _writable(path):
            raise OutputFolderError(f"{label}: the folder is read-only (no write permission)")
        try:
            names = sorted(os.listdir(path))
        except OSError as exc:
            raise OutputFolderError(f"{label}: cannot list the folder: {exc.strerror}") from None
        known = result_files()
        foreign = [n for n in names if n not in known]
        if foreign:
            shown = ", ".join(foreign[:5]) + (", ..." if len(foreign) > 5 else "")
            raise OutputFolderError(
                f"{label}: the folder holds files that are not mpctune results ({shown}); "
                "its results are replaced as a whole, so choose a new or empty folder"
            )
    _check_ancestor(path, label, start=path.parent)
    return path


def _check_ancestor(path: Path, label: str, *, start: Path) -> None:
    """The nearest existing folder at or above ``start`` must be a writable folder (the
    results folder, or its staging sibling, is created there); else :class:`OutputFolderError`
    naming it."""
    anc = start
    while not anc.exists():
        if anc.is_symlink():  # dangling link
            raise OutputFolderError(f"{label}: {anc} is a broken symbolic link")
        anc = anc.parent
    if not anc.is_dir():
        raise OutputFolderError(f"{label}: {anc} is a file, not a folder")
    if not _writable(anc):
        what = "put the results folder" if anc == path.parent else "create the folder"
        raise OutputFolderError(
            f"{label}: cannot {what} in {anc}: that folder is read-only (no write permission)"
        )


@contextlib.contextmanager
def _sigint_deferred() -> Iterator[None]:
    """Hold back SIGINT (Ctrl-C) for the duration; a Ctrl-C received meanwhile is raised as
    KeyboardInterrupt at the end. Only the main thread can do this; elsewhere a no-op."""
    if (
        threading.current_thread() is not threading.main_thread()
        or signal.getsignal(signal.SIGINT) is signal.SIG_IGN  # e.g. `nohup ... &`: stays so
    ):
        yield
        return
    pending: list[object] = []
    old = signal.signal(signal.SIGINT, lambda signum, frame: pending.append(signum))
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, old)
    if pending:
        raise KeyboardInterrupt


def _default_mode(path: Path, mode: int) -> None:
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(path, mode & ~umask)


def _fsync_dir(path: Path) -> None:
    with contextlib.suppress(OSError):
        fd = os.open(path, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def replace_folder(staged: Path, out: Path) -> None:
    """Swap the complete folder ``staged`` in as ``out`` (same parent).

    Rename ``out`` away, rename ``staged`` in, remove the old one; should the second rename
    fail, the old folder is renamed back. Call it with Ctrl-C held back
    (:func:`_sigint_deferred`), so that ``out`` is never missing or mixed.
    """
    if not out.exists():
        os.rename(staged, out)
        _fsync_dir(out.parent)
        return
    old = Path(tempfile.mkdtemp(prefix=f".{out.name}.old-", dir=out.parent))
    os.rmdir(old)  # a free name for the rename
    os.rename(out, old)
    try:
        os.rename(staged, out)
    except BaseException:
        os.rename(old, out)
        raise
    _fsync_dir(out.parent)
    shutil.rmtree(old, ignore_errors=True)


# --------------------------------------------------------------------------- paper
def _make_progress(total: int, mode: str, n_seeds: int):
    show = mode == "always" or (
        mode == "auto" and n_seeds >= _PROGRESS_MIN_SEEDS and sys.stderr.isatty()
    )
    if not show:
        return None, None
    from tqdm import tqdm

    bar = tqdm(total=total, unit="run", desc="closed loops", file=sys.stderr)
    return bar, bar.update


def _write_results(result, args: argparse.Namespace, wall: float, folder: Path) -> list[str]:
    """Every result file into ``folder`` (the staging folder); returns their names."""
    from . import metrics, plots

    run_id = uuid.uuid4().hex
    data = result.to_dict()
    data["run_id"] = run_id
    data["timing_s"]["wall"] = wall
    data["backend"] = args.backend
    metrics.write_csv(folder / "metrics.csv", result.summary)
    metrics.write_json(folder / "metrics.json", data)
    names = ["metrics.csv", "metrics.json"]
    if not args.no_plots:
        paths = plots.plot_all(
            result.logs,
            result.burst,
            folder,
            caption=result.figure_caption(),
            per_seed=result.per_seed,
            metadata={"Source": f"mpctune paper run {run_id}"},
        )
        names += [p.name for p in paths]
    return names


def _paper(args: argparse.Namespace, *, report: Callable[[str], None]) -> int:
    staged: Path | None = None
    swapped = False
    try:
        from . import paper

        s = paper.PaperScenario(law=args.law, phi=args.phi)  # phi None: calibrated
        if args.duration is not None:
            s = s.replace(duration=args.duration)
        out = check_output_folder(args.out)
        out.parent.mkdir(parents=True, exist_ok=True)
        staged = Path(tempfile.mkdtemp(prefix=f".{out.name}.new-", dir=out.parent))
        _default_mode(staged, 0o777)  # mkdtemp's 0700 would hide the results from others
        seeds = list(range(args.seed0, args.seed0 + args.seeds))
        bar, update = _make_progress(2 * len(seeds), args.progress, len(seeds))
        t0 = time.perf_counter()
        try:
            result = paper.run_paper(s, seeds, progress=update, backend=args.backend)
        finally:
            if bar is not None:
                bar.close()
        wall = time.perf_counter() - t0
        try:
            names = _write_results(result, args, wall, staged)
        except OSError as exc:  # name the results folder, not the hidden staging folder
            reason = exc.strerror or str(exc)
            raise OSError(exc.errno, f"cannot write the results to {args.out}: {reason}") from exc
        with _sigint_deferred():  # a Ctrl-C now waits until the swap is done
            replace_folder(staged, out)
            swapped = True
        sys.stdout.write(result.table())
        sys.stdout.write(
            f"wall time {wall:.2f} s (calibration {result.timing['calibration']:.2f} s, "
            f"untuned {result.timing['untuned']:.2f} s, tuned {result.timing['tuned']:.2f} s)\n"
        )
        sys.stdout.write(f"wrote {args.out}: " + ", ".join(names) + "\n")
    except (KeyboardInterrupt, ImportError) as exc:
        if isinstance(exc, ImportError) and not _INTERRUPTS:
            raise  # a real import failure, reported by the caller
        # A Ctrl-C that lands inside a compiled module's initialisation (matplotlib's pybind11
        # modules) surfaces as ImportError("initialization failed"): it is an interrupt.
        if swapped:
            report(f"interrupted; the new results in {args.out} are complete")
        else:
            report(f"interrupted before the results were complete; {args.out} was not changed")
        raise KeyboardInterrupt from exc
    finally:
        if staged is not None and not swapped:
            shutil.rmtree(staged, ignore_errors=True)
    return 0


def _paper_main(args: argparse.Namespace) -> int:
    def report(text: str) -> None:
        sys.stderr.write(text + "\n")

    try:
        return _paper(args, report=report)
    except KeyboardInterrupt:
        return 130
    except (ValueError, OSError, ImportError) as exc:
        sys.stderr.write(f"mpctune paper: error: {_describe(exc)}\n")
        return 1


def _describe(exc: BaseException) -> str:
    if isinstance(exc, OSError) and exc.strerror:
        where = f" ({exc.filename})" if exc.filename else ""
        return f"{exc.strerror}{where}"
    return str(exc)


def main(argv: Sequence[str] | None = None, *, prog: str = "mpctune") -> int:
    """Entry point; returns the exit code (argparse exits with 2 on bad arguments).

    Parameters
    ----------
    argv : sequence of str, optional
        Default ``sys.argv[1:]``.
    prog : str
        Program name for the usage line.

    Returns
    -------
    int
        0 on success, 1 on a run error, 2 on bad arguments (through argparse), 3 when a
        sweep's ``--require-front`` check fails, 130 after Ctrl-C.

    Examples
    --------
    >>> import os, tempfile
    >>> from mpctune.cli import main
    >>> out = os.path.join(tempfile.mkdtemp(), "r")
    >>> main(["paper", "--out", out, "--duration", "0.2", "--no-plots"])  # doctest: +ELLIPSIS
    mpctune paper: mpctune ..., law=precision, ...
    0
    >>> sorted(os.listdir(out))
    ['metrics.csv', 'metrics.json']
    """
    _INTERRUPTS.clear()
    previous = signal.getsignal(signal.SIGINT)
    watching = (
        previous is signal.default_int_handler
        and threading.current_thread() is threading.main_thread()
    )
    if watching:  # as Python's own handler, but remember that a Ctrl-C came
        signal.signal(signal.SIGINT, _on_sigint)
    try:
        args = build_parser(prog).parse_args(argv)
        return int(args._run(args))
    except KeyboardInterrupt:
        sys.stderr.write("interrupted\n")
        return 130
    finally:
        if watching:
            signal.signal(signal.SIGINT, previous)


#: Ctrl-C signals received during :func:`main` (see :func:`_on_sigint`).
_INTERRUPTS: list[int] = []


def _on_sigint(signum: int, frame: Any) -> None:
    _INTERRUPTS.append(signum)
    raise KeyboardInterrupt


def console_main() -> None:
    """The ``mpctune`` command and ``python -m mpctune``: :func:`main`, then exit.

    After a Ctrl-C the process leaves with ``os._exit`` once its output is flushed: an
    interrupt inside a compiled module's initialisation can leave that module unable to
    finalise (seen: matplotlib's pybind11 modules abort the interpreter at exit), and every
    result file is already complete or removed by then.
    """
    code = main(prog="python -m mpctune" if sys.argv[0].endswith("__main__.py") else "mpctune")
    if _INTERRUPTS:
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)
    sys.exit(code)
