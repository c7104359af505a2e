"""Python-level benchmarks of issue 5, in one process and one run, side by side.

* median per-step time of ``mpctune.Controller.step`` (solvers "qr" and "riccati") against
  ``mpctune.reference.Controller.step`` on the paper setup (DESIGN §4: robot, N = 10,
  Ts = 0.02 s, Qy = I, Qu = 1e-8 I, tuned with λ = 0.93, d₀ = 100, φ calibrated), replaying the
  measured states and reference windows of a 20 s closed-loop run;
* OSQP (optional extra ``bench``; skipped with a message when ``osqp`` is missing) solving the
  same unconstrained QP ``min ½ uᵀ H u + gᵀ u``, ``H = GᵀQG + Q̄u``, ``g = GᵀQ(f − w)``, with the
  dense upper triangle of ``H`` and ``g`` passed to ``update(Px=..., q=...)`` every step (no
  re-setup: the sparsity pattern is fixed), warm-started, and its ``u_k`` checked against
  mpctune's;
* the 20 s closed-loop run (1000 steps, RK4 plant with 10 sub-steps), ``mpctune.closed_loop``
  against ``mpctune.reference.closed_loop`` with the same noise;
* the binding's call floor: ``mpctune._core._noop`` (``Controller.step``'s signature, empty body)
  timed the same way, interleaved with the step rounds (issue 14);
* per-step time of ``mpctune.Controller.step`` against N ∈ {5, 10, 20, 50, 100, 200} for both
  solvers: a log-log plot.

Timing: median of per-call ``perf_counter_ns`` (garbage collection off; the ~50 ns timer cost is
included). BLAS is pinned to one thread unless ``OPENBLAS_NUM_THREADS`` / ``OMP_NUM_THREADS`` /
``MKL_NUM_THREADS`` are set by the caller (see ``BLAS_ENV``).

Outputs (written atomically into ``--out``, default ``bench-results``): ``compare.json``,
``scaling.png``; the table is printed.

    python benches/compare.py            # full run, ~30 s on a 2-core box
    python benches/compare.py --quick    # ~15 s
"""

from __future__ import annotations

import argparse
import gc
import json
import math
import os
import platform
import statistics
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

# One BLAS thread unless the caller says otherwise: the Rust core runs on one core, and on a small
# shared box OpenBLAS's default threading makes the NumPy reference step ~10x slower (inflating
# every ratio). Must be set before NumPy loads.
BLAS_ENV = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")
for _var in BLAS_ENV:
    os.environ.setdefault(_var, "1")

import mpctune as mt  # noqa: E402
import numpy as np  # noqa: E402
from mpctune import paper as sc  # noqa: E402

HORIZONS = (5, 10, 20, 50, 100, 200)
SOLVERS = ("qr", "riccati")


# --------------------------------------------------------------------------- helpers
def cpu_model() -> str:
    """``model name`` of /proc/cpuinfo (what ``lscpu`` shows), else ``platform.processor()``."""
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as fh:
            for line in fh:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def write_atomic(path: Path, write: Callable[[str], None]) -> None:
    """Call ``write(tmp)`` for a temporary file next to ``path``, then ``os.replace`` it."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    mask = os.umask(0)
    os.umask(mask)
    try:
        write(tmp)
        os.chmod(tmp, 0o666 & ~mask)  # mkstemp creates 0600; give the usual permissions
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


class NoGC:
    """Garbage collection off inside the block (as ``timeit`` does)."""

    def __enter__(self) -> None:
        self.was = gc.isenabled()
        gc.disable()

    def __exit__(self, *exc: object) -> None:
        if self.was:
            gc.enable()


def timer_overhead() -> float:
    """Median cost [s] of one ``perf_counter_ns`` pair (included in every per-step figure)."""
    clock = time.perf_counter_ns
    samples = []
    for _ in range(2000):
        t0 = clock()
        samples.append(clock() - t0)
    return statistics.median(samples) * 1e-9


def us(seconds: float | None) -> str:
    if seconds is None or not math.isfinite(seconds):
        return "-"
    return f"{seconds * 1e6:,.2f}"


# --------------------------------------------------------------------------- the paper run
class Paper:
    """The paper scenario with φ calibrated once (Rust backend), a recorded 20 s tuned run and
    its per-step inputs: measured states ``xs[k]`` and reference windows ``w(k, n)``."""

    def __init__(self) -> None:
        base = sc.PaperScenario()
        t0 = time.perf_counter()
        self.phi = sc.calibrate_phi(base)
        self.calibration_s = time.perf_counter() - t0
        self.s = base.replace(phi=self.phi)
        self.steps = sc.steps(self.s)
        # Long enough for the longest horizon: the path is the same, only more rows.
        self.reference = sc.reference_path(self.s.replace(horizon=max(HORIZONS)))
        std = sc.noise_std(self.s)
        # One noise record shared by both backends (NumPy generator, seed 0).
        self.noise = np.random.default_rng(0).standard_normal(std.shape) * std
        ctrl = self.controller("qr", mt)
        log = mt.closed_loop(self.plant(mt), ctrl, self.loop_reference(), self.noise, substeps=10)
        self.x_meas = np.asarray(log["x_meas"], dtype=float)
        self.xs = [np.ascontiguousarray(r) for r in self.x_meas]

    def controller(self, solver: str, backend: Any, horizon: int | None = None):
        s = self.s.replace(solver=solver)
        if horizon is not None:
            s = s.replace(horizon=horizon)
        return sc.make_controller(s.replace(phi=self.phi), tuned=True, backend=backend)

    def loop_reference(self) -> np.ndarray:
        """The ``(T + N + 1, 3)`` reference of the N = 10 closed loop (its length sets T)."""
        return self.reference[: self.steps + self.s.horizon + 1]

    def plant(self, backend: Any):
        return sc.make_plant(self.s, backend)

    def windows(self, n: int) -> list[np.ndarray]:
        return [np.ascontiguousarray(self.reference[k + 1 : k + 1 + n]) for k in range(self.steps)]


def step_times(ctrl: Any, xs: list[np.ndarray], ws: list[np.ndarray], count: int, warm: int):
    """Reset, run ``warm`` untimed steps, then time ``count`` steps one by one (cycling over the
    run). Returns the per-step wall times [s] and the returned inputs."""
    ctrl.reset()
    t_len = len(xs)
    step = ctrl.step
    for k in range(warm):
        step(xs[k % t_len], ws[k % t_len])
    clock = time.perf_counter_ns
    times, u_out = [], []
    with NoGC():
        for k in range(warm, warm + count):
            x, w = xs[k % t_len], ws[k % t_len]
            t0 = clock()
            u = step(x, w)
            t1 = clock()
            times.append((t1 - t0) * 1e-9)
            u_out.append(u)
    return times, np.array(u_out)


class Noop:
    """Stands in for a controller in :func:`step_times`: ``step`` is the empty pyo3 function."""

    def __init__(self) -> None:
        self.step = mt._core._noop

    def reset(self) -> None:
        pass


# --------------------------------------------------------------------------- OSQP
def osqp_peer(paper: Paper, count: int) -> dict[str, Any]:
    """OSQP on the same unconstrained QP, matrices updated every step; ``u_k`` checked."""
    try:
        import osqp
        import scipy.sparse as sp
    except ImportError as exc:
        print(f"OSQP: skipped ({exc}); install the optional extra: pip install 'mpctune[bench]'")
        return {"skipped": str(exc)}
    s = paper.s
    n, nu, ny = s.horizon, 4, 3
    nz = n * nu
    robot = sc.make_robot(s, mt)
    c = np.asarray(robot.c, dtype=float)
    ctrl = paper.controller("qr", mt)
    ws = paper.windows(n)
    qu_bar = np.kron(np.eye(n), s.qu * np.eye(nu))
    scale = 1.0 / s.qu  # objective scaled by 1/qu: same minimiser, tolerances meaningful
    rows, cols = np.triu_indices(nz)
    order = np.lexsort((rows, cols))  # CSC order of the upper triangle: by column, then row
    rows, cols = rows[order], cols[order]

    def qp(x: np.ndarray, w: np.ndarray, qy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        a, b = robot.linearize(x, s.ts)
        g = np.zeros((n * ny, nz))
        ca = c
        f = np.empty(n * ny)
        markov = []
        for i in range(n):
            markov.append(ca @ b)
            ca = ca @ a
            f[i * ny : (i + 1) * ny] = ca @ x
        for i in range(n):
            for j in range(i + 1):
                g[i * ny : (i + 1) * ny, j * nu : (j + 1) * nu] = markov[i - j]
        qg = np.kron(np.eye(n), qy) @ g
        h = (g.T @ qg + qu_bar) * scale
        grad = (qg.T @ (f - w.ravel())) * scale
        return h, grad

    ctrl.reset()
    ctrl.step(paper.xs[0], ws[0])
    h, grad = qp(paper.xs[0], ws[0], np.asarray(ctrl.qy))
    prob = osqp.OSQP()
    prob.setup(
        sp.csc_matrix((h[rows, cols], (rows, cols)), shape=(nz, nz)),
        grad,
        sp.csc_matrix((0, nz)),
        np.zeros(0),
        np.zeros(0),
        verbose=False,
        eps_abs=1e-9,
        eps_rel=1e-9,
        max_iter=20000,
        polishing=False,
        warm_starting=True,
    )
    solve_t, total_t, errs, iters = [], [], [], []
    clock = time.perf_counter_ns
    with NoGC():
        for k in range(1, min(count + 1, paper.steps)):
            x, w = paper.xs[k], ws[k]
            u_ref = np.asarray(ctrl.step(x, w))
            qy = np.asarray(ctrl.qy)  # the Qy mpctune's tuning chose for this step
            t0 = clock()
            h, grad = qp(x, w, qy)
            t1 = clock()
            prob.update(Px=h[rows, cols], q=grad)
            res = prob.solve()
            t2 = clock()
            solve_t.append((t2 - t1) * 1e-9)
            total_t.append((t2 - t0) * 1e-9)
            iters.append(int(res.info.iter))
            errs.append(float(np.linalg.norm(res.x[:nu] - u_ref) / np.linalg.norm(u_ref)))
    return {
        "version": getattr(osqp, "__version__", "?"),
        "how": "update(Px=upper-triangle data, q=...) every step, no re-setup; warm start; "
        "eps_abs = eps_rel = 1e-9 on the objective scaled by 1/qu; no constraints (m = 0)",
        "steps": len(solve_t),
        "update_solve_s": statistics.median(solve_t),
        "build_update_solve_s": statistics.median(total_t),
        "median_iterations": statistics.median(iters),
        "max_rel_err_u": max(errs),
        "median_rel_err_u": statistics.median(errs),
    }


# --------------------------------------------------------------------------- closed loop
def closed_loops(paper: Paper, reps_rust: int, reps_ref: int) -> dict[str, Any]:
    out: dict[str, Any] = {}
    ref_rows = paper.loop_reference()
    logs = {}
    for solver in SOLVERS:
        ctrl = paper.controller(solver, mt)
        plant = paper.plant(mt)
        times = []
        for _ in range(reps_rust):
            t0 = time.perf_counter()
            log = mt.closed_loop(plant, ctrl, ref_rows, paper.noise, substeps=paper.s.substeps)
            times.append(time.perf_counter() - t0)
        logs[solver] = log
        out[f"rust_{solver}_s"] = statistics.median(times)
        out[f"rust_{solver}_runs"] = len(times)
    ctrl = paper.controller("qr", mt.reference)
    plant = paper.plant(mt.reference)
    times = []
    for _ in range(reps_ref):
        t0 = time.perf_counter()
        ref_log = mt.reference.closed_loop(
            plant, ctrl, ref_rows, paper.noise, substeps=paper.s.substeps
        )
        times.append(time.perf_counter() - t0)
    out["reference_qr_s"] = statistics.median(times)
    out["reference_qr_runs"] = len(times)
    u_rust, u_ref = np.asarray(logs["qr"]["u"]), np.asarray(ref_log["u"])
    out["max_abs_diff_u_N"] = float(np.max(np.abs(u_rust - u_ref)))
    out["max_abs_u_N"] = float(np.max(np.abs(u_ref)))
    out["ratio_qr"] = out["reference_qr_s"] / out["rust_qr_s"]
    return out


# --------------------------------------------------------------------------- scaling
def scaling(paper: Paper, budget_s: float) -> dict[str, dict[int, dict[str, float]]]:
    out: dict[str, dict[int, dict[str, float]]] = {s: {} for s in SOLVERS}
    for n in HORIZONS:
        ws = paper.windows(n)
        for solver in SOLVERS:
            ctrl = paper.controller(solver, mt, horizon=n)
            # Size the run from one probe step: ~budget_s of timed steps, 10..1000 of them.
            probe = step_times(ctrl, paper.xs, ws, 1, 1)[0][0]
            count = int(min(1000, max(10, budget_s / max(probe, 1e-7))))
            warm = min(20, count)
            times, _ = step_times(ctrl, paper.xs, ws, count, warm)
            out[solver][n] = {"median_s": statistics.median(times), "steps": len(times)}
    return out


def plot(scal: dict[str, dict[int, dict[str, float]]], path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.6), dpi=120)
    for solver, marker in zip(SOLVERS, "os", strict=True):
        ns = sorted(scal[solver])
        ax.loglog(ns, [scal[solver][n]["median_s"] * 1e6 for n in ns], marker=marker, label=solver)
    n0 = 10
    for solver, slope, style in (("riccati", 1, ":"), ("qr", 3, "--")):
        if n0 in scal[solver]:
            t0 = scal[solver][n0]["median_s"] * 1e6
            ns = np.array(HORIZONS, dtype=float)
            ax.loglog(
                ns, t0 * (ns / n0) ** slope, style, color="grey", lw=0.8, label=f"∝ N^{slope}"
            )
    ax.set_xlabel("horizon N")
    ax.set_ylabel("median Controller.step time [µs]")
    ax.set_title(title, fontsize=9)
    ax.grid(True, which="both", lw=0.3)
    ax.legend()
    fig.tight_layout()
    write_atomic(path, lambda tmp: fig.savefig(tmp, format="png"))
    plt.close(fig)


# --------------------------------------------------------------------------- main
def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="fewer repetitions (< ~1 min)")
    ap.add_argument("--out", default="bench-results", help="output directory")
    args = ap.parse_args(argv)
    out_dir = Path(args.out)
    quick = args.quick
    t_start = time.perf_counter()

    # reps: Rust steps timed per solver, reference steps, OSQP steps, closed-loop runs
    rounds, ref_steps = (3, 100) if quick else (7, 1000)
    osqp_steps = 300 if quick else 999
    loops_rust, loops_ref = (5, 1) if quick else (30, 3)
    budget = 0.15 if quick else 1.0

    paper = Paper()
    ws10 = paper.windows(paper.s.horizon)
    overhead = timer_overhead()
    steps: dict[str, Any] = {}
    u_by: dict[str, np.ndarray] = {}
    # Rounds of one pass over the run each, the solvers interleaved, so that a burst of load on
    # the shared box hits both; the median is over every timed step, the spread over rounds.
    ctrls = {solver: paper.controller(solver, mt) for solver in SOLVERS}
    samples: dict[str, list[float]] = {solver: [] for solver in SOLVERS}
    round_medians: dict[str, list[float]] = {solver: [] for solver in SOLVERS}
    noop: list[float] = []
    for _ in range(rounds):
        for solver in SOLVERS:
            times, u_by[solver] = step_times(ctrls[solver], paper.xs, ws10, paper.steps, 20)
            samples[solver] += times
            round_medians[solver].append(statistics.median(times))
        noop += step_times(Noop(), paper.xs, ws10, paper.steps, 20)[0]
    steps["noop"] = {"median_s": statistics.median(noop), "steps": len(noop)}
    for solver in SOLVERS:
        steps[f"mpctune_{solver}"] = {
            "median_s": statistics.median(samples[solver]),
            "steps": len(samples[solver]),
            "round_medians_s": round_medians[solver],
        }
    times, u_ref = step_times(paper.controller("qr", mt.reference), paper.xs, ws10, ref_steps, 20)
    steps["reference_qr"] = {"median_s": statistics.median(times), "steps": len(times)}
    m = len(u_ref)
    for solver in SOLVERS:
        d = np.abs(u_by[solver][:m] - u_ref)
        steps[f"mpctune_{solver}"]["max_abs_diff_u_vs_reference_N"] = float(d.max())
    osqp_res = osqp_peer(paper, osqp_steps)
    loops = closed_loops(paper, loops_rust, loops_ref)
    scal = scaling(paper, budget)
    ref_t = steps["reference_qr"]["median_s"]

    rows = [
        ("mpctune.Controller.step  qr", steps["mpctune_qr"]["median_s"]),
        ("mpctune.Controller.step  riccati", steps["mpctune_riccati"]["median_s"]),
        ("mpctune.reference step   qr", ref_t),
    ]
    if "skipped" not in osqp_res:
        rows += [
            ("OSQP update+solve", osqp_res["update_solve_s"]),
            ("OSQP NumPy build+update+solve", osqp_res["build_update_solve_s"]),
        ]
    lines = [
        f"mpctune {mt.__version__} · Python {platform.python_version()} · NumPy "
        f"{np.__version__} · {cpu_model()} · {os.cpu_count()} CPUs · quick={quick}",
        f"paper setup: N={paper.s.horizon}, Ts={paper.s.ts}, tuned, phi={paper.phi:.6g}; "
        f"timer overhead {overhead * 1e9:.0f} ns/call (included); "
        f"OPENBLAS_NUM_THREADS={os.environ.get('OPENBLAS_NUM_THREADS')}",
        "",
        f"{'per control step (N = 10)':<36}{'median µs':>12}{'ref / this':>12}{'this / qr':>11}",
    ]
    qr_t = steps["mpctune_qr"]["median_s"]
    for name, t in rows:
        lines.append(f"{name:<36}{us(t):>12}{ref_t / t:>12.1f}{t / qr_t:>11.2f}")
    noop_t = steps["noop"]["median_s"]
    lines.append(
        f"call floor: _core._noop(x, w) (step's signature, empty) {us(noop_t)} µs; "
        f"step - noop: qr {us(qr_t - noop_t)}, riccati "
        f"{us(steps['mpctune_riccati']['median_s'] - noop_t)} µs"
    )
    if "skipped" in osqp_res:
        lines.append("OSQP: skipped (not installed)")
    else:
        lines.append(
            f"  OSQP {osqp_res['version']}: median {osqp_res['median_iterations']} iterations, "
            f"u_k vs mpctune: max rel err {osqp_res['max_rel_err_u']:.1e} "
            f"(median {osqp_res['median_rel_err_u']:.1e})"
        )
    spread = ", ".join(
        f"{solver} {us(min(steps[f'mpctune_{solver}']['round_medians_s']))}–"
        f"{us(max(steps[f'mpctune_{solver}']['round_medians_s']))}"
        for solver in SOLVERS
    )
    lines.append(f"  mpctune per-round medians ({rounds} × {paper.steps} steps), µs: {spread}")
    for solver in SOLVERS:
        d = steps[f"mpctune_{solver}"]["max_abs_diff_u_vs_reference_N"]
        lines.append(f"  u_k mpctune {solver} vs reference (replay): max |Δ| = {d:.2e} N")
    lines += [
        "",
        f"{'20 s closed loop (1000 steps, RK4)':<36}{'median ms':>12}{'ref / this':>12}",
        f"{'mpctune.closed_loop  qr':<36}{loops['rust_qr_s'] * 1e3:>12.2f}"
        f"{loops['reference_qr_s'] / loops['rust_qr_s']:>12.1f}",
        f"{'mpctune.closed_loop  riccati':<36}{loops['rust_riccati_s'] * 1e3:>12.2f}"
        f"{loops['reference_qr_s'] / loops['rust_riccati_s']:>12.1f}",
        f"{'mpctune.reference.closed_loop  qr':<36}{loops['reference_qr_s'] * 1e3:>12.2f}"
        f"{1.0:>12.1f}",
        f"  u logs rust vs reference: max |Δ| = {loops['max_abs_diff_u_N']:.2e} N "
        f"(max |u| = {loops['max_abs_u_N']:.3g} N)",
        "",
        f"{'Controller.step vs N (median µs)':<36}" + "".join(f"{n:>10}" for n in HORIZONS),
    ]
    for solver in SOLVERS:
        lines.append(
            f"{solver:<36}" + "".join(f"{us(scal[solver][n]['median_s']):>10}" for n in HORIZONS)
        )
    r10, r100 = scal["riccati"][10]["median_s"], scal["riccati"][100]["median_s"]
    lines.append(f"  riccati N=100 / N=10 = {r100 / r10:.2f}")
    table = "\n".join(lines)
    print(table)

    result = {
        "machine": {
            "cpu": cpu_model(),
            "cpus": os.cpu_count(),
            "platform": platform.platform(),
            "python": sys.version.split()[0],
            "numpy": np.__version__,
            "mpctune": mt.__version__,
            "blas_threads_env": {v: os.environ.get(v) for v in BLAS_ENV},
        },
        "quick": quick,
        "setup": {
            "scenario": paper.s.to_dict(),
            "phi": paper.phi,
            "timing": "median of per-call perf_counter_ns, gc off, replaying the measured "
            "states and reference windows of a 20 s tuned closed-loop run",
            "timer_overhead_s": overhead,
        },
        "step": steps,
        "ratio_reference_over": {
            k: ref_t / v["median_s"] for k, v in steps.items() if k != "reference_qr"
        },
        "osqp": osqp_res,
        "closed_loop": loops,
        "scaling": {s: {str(n): v for n, v in d.items()} for s, d in scal.items()},
        "riccati_n100_over_n10": r100 / r10,
        "table": table,
        "wall_s": time.perf_counter() - t_start,
    }

    def dump(tmp: str) -> None:
        with open(tmp, "w", encoding="utf-8") as fh:
            json.dump(result, fh, indent=2)
            fh.write("\n")

    write_atomic(out_dir / "compare.json", dump)
    plot(scal, out_dir / "scaling.png", f"mpctune Controller.step, robot, tuned · {cpu_model()}")
    print(
        f"\nwrote {out_dir / 'compare.json'}, {out_dir / 'scaling.png'} "
        f"({time.perf_counter() - t_start:.1f} s)"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
