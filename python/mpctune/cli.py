"""Command line: ``python -m mpctune paper --out DIR``.

Runs the paper's experiment (DESIGN §4), tuned vs untuned, prints the metrics table
and writes ``metrics.csv``, ``metrics.json`` and the figures to ``DIR`` (all atomically).
Exit codes: 0 success, 1 run-time failure, 2 bad arguments.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Sequence
from pathlib import Path

__all__ = ["build_parser", "main"]

_PROGRESS_MIN_SEEDS = 10


def _positive_int(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer but found {text!r}") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1 but found {v}")
    return v


def _nonneg_int(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer but found {text!r}") from None
    if v < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0 but found {v}")
    return v


def _positive_float(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number but found {text!r}") from None
    if not v > 0 or v == float("inf"):
        raise argparse.ArgumentTypeError(f"must be a finite number > 0 but found {text}")
    return v


def build_parser() -> argparse.ArgumentParser:
    """The ``mpctune`` argument parser (sub-command ``paper``)."""
    parser = argparse.ArgumentParser(
        prog="python -m mpctune",
        description="MPC with on-line tuning of the output penalisation Qy (after K. Belda).",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    p = sub.add_parser(
        "paper",
        help="run the paper's experiment: tuned vs untuned MPC on the Moving-Slide robot",
        description=(
            "Reproduce the paper's experiment (DESIGN §4): 20 s of a closed S-shaped "
            "(figure-eight) path on the "
            "Moving-Slide robot, Ts = 0.02 s, N = 10, with measurement-noise bursts (x10 for "
            "0.4 s from t = 4, 6, 14, 16 s); untuned Qy = I vs on-line tuned Qy (phi "
            "calibrated on nominal noise). Prints the metrics table and writes metrics.csv, "
            "metrics.json and the figures (PNG) to DIR."
        ),
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    p.add_argument(
        "--out",
        required=True,
        type=Path,
        metavar="DIR",
        help="output directory (created if missing)",
    )
    p.add_argument(
        "--seeds",
        type=_positive_int,
        default=1,
        metavar="K",
        help="Monte Carlo: number of noise seeds (mean ± sd of every metric)",
    )
    p.add_argument(
        "--seed0",
        type=_nonneg_int,
        default=0,
        metavar="S",
        help="first seed; seeds S .. S+K-1 are run",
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
        type=_positive_float,
        default=None,
        metavar="SECONDS",
        help="shorten the simulated time (smoke tests); default the full 20 s",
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
        help="compiled core, or the slow NumPy reference twin (for checking)",
    )
    p.add_argument(
        "--progress",
        choices=("auto", "always", "never"),
        default="auto",
        help=f"progress bar: 'auto' shows it for K >= {_PROGRESS_MIN_SEEDS} on a TTY",
    )
    return parser


def _make_progress(total: int, mode: str, n_seeds: int):
    show = mode == "always" or (
        mode == "auto" and n_seeds >= _PROGRESS_MIN_SEEDS and sys.stderr.isatty()
    )
    if not show:
        return None, None
    from tqdm import tqdm

    bar = tqdm(total=total, unit="run", desc="closed loops", file=sys.stderr)
    return bar, bar.update


def _paper(args: argparse.Namespace) -> int:
    from . import metrics, paper
    from .scenario import PaperScenario

    s = PaperScenario(law=args.law)
    if args.duration is not None:
        s = s.replace(duration=args.duration)
    seeds = list(range(args.seed0, args.seed0 + args.seeds))
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    bar, update = _make_progress(2 * len(seeds), args.progress, len(seeds))
    t0 = time.perf_counter()
    try:
        result = paper.run_paper(s, seeds, phi=args.phi, progress=update, backend=args.backend)
    finally:
        if bar is not None:
            bar.close()
    wall = time.perf_counter() - t0
    table = result.table()
    sys.stdout.write(table)
    data = result.to_dict()
    data["timing_s"]["wall"] = wall
    data["backend"] = args.backend
    metrics.write_csv(out / "metrics.csv", result.summary)
    metrics.write_json(out / "metrics.json", data)
    written = [out / "metrics.csv", out / "metrics.json"]
    if not args.no_plots:
        from . import plots

        written += plots.plot_all(result.logs, result.burst, out)
    sys.stdout.write(
        f"wall time {wall:.2f} s (calibration {result.timing['calibration']:.2f} s, "
        f"untuned {result.timing['untuned']:.2f} s, tuned {result.timing['tuned']:.2f} s)\n"
    )
    sys.stdout.write("wrote " + ", ".join(str(p) for p in written) + "\n")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point; returns the exit code (argparse exits with 2 on bad arguments)."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command == "paper":
        try:
            return _paper(args)
        except KeyboardInterrupt:
            sys.stderr.write("interrupted; no partial result files were left behind\n")
            return 130
        except (ValueError, OSError, ImportError) as exc:
            sys.stderr.write(f"mpctune paper: error: {exc}\n")
            return 1
    parser.print_help()  # pragma: no cover - sub-command is required
    return 2
