"""Constrained step benchmark of issue 13, in one process and one run, side by side.

On the paper's robot (DESIGN §4: nu = 4, Qy = I tuned on-line, Qu = 1e-8 I, Ts = 0.02 s) with
the drive forces limited to ±300 N (``u_min``/``u_max``, ``limits="exact"``):

* the full mpctune step ``Controller.step`` (model, prediction, tuning, QP), constrained and
  unconstrained, called from Python;
* the *same* condensed QP ``min ½ uᵀ H u + gᵀ u`` s.t. ``−F ≤ u_i ≤ F`` (built here in NumPy
  from the step's ``A_k``, ``B_k`` and tuned ``Qy``), solved alone by DAQP (``daqp.solve``, the
  box as simple bounds), OSQP (set up once, warm-started from the previous step's solution,
  ``eps_abs = eps_rel`` = 1e-8 and 1e-10, no polishing at 1e-8, polishing at 1e-10) and
  quadprog (``solve_qp``, Goldfarb–Idnani, cold);

for N = 10 (about 8 of the 40 bounds active) and N = 50, N = 100 (a few active).

The problem: step ``K`` of the paper's closed loop (nominal noise, before the first burst),
with the reference window moved by ``δ·(1, 0.5)`` m in position (a set-point jump; moving the
state instead would be answered by the tuning, which lowers ``Qy`` on a large prediction
error); ``δ`` is chosen by bisection so that the constrained step has the wanted number of
active bounds, which is printed. Each repetition steps a deep
copy of the controller as it was after step ``K − 1`` (so the warm start is the closed loop's:
the previous step's working set); only the ``step`` call is timed. Medians of per-call
``perf_counter_ns`` over ``--reps`` repetitions (default 2000), garbage collection off, BLAS on
one thread.

    python benches/constrained.py              # ~1-2 min on a 2-core box
    python benches/constrained.py --reps 500   # quicker
"""

from __future__ import annotations

import argparse
import copy
import gc
import os
import statistics
import sys
import time

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import numpy as np  # noqa: E402
from mpctune import paper as sc  # noqa: E402

FORCE = 300.0
#: Step of the paper's closed loop whose state the benchmark perturbs.
K = 150


def condensed(a, b, c, x, w, qy, qu):
    """``H``, ``g`` of the criterion (halved): ``½ uᵀ H u + gᵀ u``; stage-major ``u``."""
    n, (nx, nu) = w.shape[0], b.shape
    powers = [np.eye(nx)]
    for _ in range(n):
        powers.append(a @ powers[-1])
    free = np.vstack([c @ powers[i + 1] for i in range(n)])
    g_mat = np.zeros((n * c.shape[0], n * nu))
    for i in range(n):
        for j in range(i + 1):
            g_mat[i * c.shape[0] : (i + 1) * c.shape[0], j * nu : (j + 1) * nu] = (
                c @ powers[i - j] @ b
            )
    qbar = np.kron(np.eye(n), qy)
    h = g_mat.T @ qbar @ g_mat + np.kron(np.eye(n), qu)
    g = g_mat.T @ qbar @ (free @ x - w.reshape(-1))
    return 0.5 * (h + h.T), g


class Quiet:
    """Send the C libraries' stdout (OSQP's "Polishing not needed", TinyMPC's "Solver
    converged" lines) to /dev/null (also used by ``benches/peers.py``)."""

    def __enter__(self):
        sys.stdout.flush()
        self.saved = os.dup(1)
        null = os.open(os.devnull, os.O_WRONLY)
        os.dup2(null, 1)
        os.close(null)
        return self

    def __exit__(self, *exc):
        sys.stdout.flush()
        os.dup2(self.saved, 1)
        os.close(self.saved)


#: Repetitions stop early once this much time [s] was spent in the timed calls (and at least
#: ``MIN_REPS`` were made): only the slow baselines at N = 50 and 100 reach it.
BUDGET_S = 15.0
MIN_REPS = 50
#: Repetitions actually made per timed cell, printed under the table.
REPS: dict[str, int] = {}


def median_us(fn, reps, setup=None, name=""):
    """Median [µs] of ``fn(setup())`` over ``reps`` calls (only ``fn`` timed; see ``BUDGET_S``)."""
    clock = time.perf_counter_ns
    times = []
    gc.disable()
    try:
        for _ in range(reps):
            arg = setup() if setup is not None else None
            t0 = clock()
            fn(arg)
            times.append(clock() - t0)
            if len(times) >= MIN_REPS and sum(times) > BUDGET_S * 1e9:
                break
    finally:
        gc.enable()
    REPS[name] = len(times)
    return statistics.median(times) / 1e3


class Case:
    """Controller after step ``K − 1`` of the closed loop, and the perturbed state of step K."""

    def __init__(self, horizon, phi):
        self.s = sc.PaperScenario(
            duration=(K + 1) * 0.02, horizon=horizon, saturate=True, limits="exact"
        )
        s = self.s
        (log,) = sc.simulate(s, sc.make_controller(s.replace(phi=phi), tuned=True), [0])
        self.ref = sc.reference_path(s)
        self.w0 = self.ref[K + 1 : K + 1 + horizon]
        self.w = self.w0
        self.x0 = log["x_meas"][K]
        self.x_prev, self.w_prev = log["x_meas"][K - 1], self.ref[K : K + horizon]
        self.ctrl = {}
        for limited in (True, False):
            t = s if limited else s.replace(saturate=False)
            ctrl = sc.make_controller(t.replace(phi=phi), tuned=True)
            for k in range(K):  # the same closed loop up to step K − 1
                ctrl.step(log["x_meas"][k], self.ref[k + 1 : k + 1 + horizon])
            self.ctrl[limited] = ctrl
        self.robot = sc.make_robot(s)

    def reference(self, delta):
        """The reference window of step ``K`` moved by ``δ·(1, 0.5)`` [m] in position."""
        return self.w0 + delta * np.array([1.0, 0.5, 0.0])

    def step(self, w, limited=True):
        ctrl = copy.deepcopy(self.ctrl[limited])
        u = ctrl.step(self.x0, w)
        return ctrl, u

    def choose(self, want):
        """``δ`` with ``want`` active bounds (bisection on the count; the closest found)."""
        lo, hi = 0.0, 0.01
        while len(self.step(self.reference(hi))[0].active_constraints) < want and hi < 100:
            lo, hi = hi, 2 * hi
        best = (abs(len(self.step(self.reference(hi))[0].active_constraints) - want), hi)
        for _ in range(40):
            mid = 0.5 * (lo + hi)
            count = len(self.step(self.reference(mid))[0].active_constraints)
            best = min(best, (abs(count - want), mid))
            if count == want:
                return mid
            lo, hi = (mid, hi) if count < want else (lo, mid)
        return best[1]


def run(horizon, want, reps, phi):
    case = Case(horizon, phi)
    delta = case.choose(want)
    case.w = case.reference(delta)
    x = case.x0
    ctrl, u = case.step(case.w)
    active = len(ctrl.active_constraints)
    n_var = horizon * 4
    a, b = (np.asarray(m) for m in case.robot.linearize(x, case.s.ts))
    h, g = condensed(a, b, np.asarray(case.robot.c), x, case.w, ctrl.qy, case.s.qu * np.eye(4))
    row = {"N": horizon, "variables": n_var, "active": active, "status": ctrl.status}
    row["delta"] = delta
    row["qp_iterations"] = ctrl.qp_iterations
    row["step"] = median_us(
        lambda c: c.step(x, case.w), reps, lambda: copy.deepcopy(case.ctrl[True]), f"{horizon} step"
    )
    row["step_unc"] = median_us(
        lambda c: c.step(x, case.w),
        reps,
        lambda: copy.deepcopy(case.ctrl[False]),
        f"{horizon} step_unc",
    )
    # the previous step's QP (for OSQP's warm start), and the solutions of the others
    prev_ctrl = case.ctrl[True]
    x_prev = case.x_prev
    a_p, b_p = (np.asarray(m) for m in case.robot.linearize(x_prev, case.s.ts))
    errors = {}
    bound = np.full(n_var, FORCE)
    try:
        import daqp

        args = (
            np.ascontiguousarray(h),
            np.ascontiguousarray(g),
            np.zeros((0, n_var)),
            bound,
            -bound,
        )
        sol, _, flag, _ = daqp.solve(*args, np.zeros(n_var, dtype=np.intc))
        errors["daqp"] = np.abs(sol[:4] - u).max() / np.abs(u).max()
        row["daqp"] = median_us(
            lambda _: daqp.solve(*args, np.zeros(n_var, dtype=np.intc)),
            reps,
            None,
            f"{horizon} daqp",
        )
        row["daqp_flag"] = flag
    except ImportError:
        print("daqp not installed: skipped", file=sys.stderr)
    try:
        import osqp
        import scipy.sparse as sp

        quiet = Quiet()
        quiet.__enter__()
        h_prev, g_prev = condensed(
            a_p,
            b_p,
            np.asarray(case.robot.c),
            x_prev,
            case.w_prev,
            prev_ctrl.qy,
            case.s.qu * np.eye(4),
        )
        for eps in (1e-8, 1e-10):
            solver = osqp.OSQP()
            solver.setup(
                sp.csc_matrix(np.triu(h)),
                g,
                sp.eye(n_var, format="csc"),
                -bound,
                bound,
                eps_abs=eps,
                eps_rel=eps,
                polishing=eps < 1e-9,
                max_iter=100000,
                verbose=False,
            )
            # the previous step's solution, as a closed loop would warm start
            warm = osqp.OSQP()
            warm.setup(
                sp.csc_matrix(np.triu(h_prev)),
                g_prev,
                sp.eye(n_var, format="csc"),
                -bound,
                bound,
                eps_abs=eps,
                eps_rel=eps,
                polishing=eps < 1e-9,
                verbose=False,
            )
            res_prev = warm.solve(raise_error=False)

            def setup(solver=solver, res_prev=res_prev):
                solver.warm_start(x=res_prev.x, y=res_prev.y)

            res = solver.solve(raise_error=False)
            errors[f"osqp {eps:g}"] = np.abs(res.x[:4] - u).max() / np.abs(u).max()
            row[f"osqp_{eps:g}"] = median_us(
                lambda _, s=solver: s.solve(raise_error=False),
                reps,
                setup,
                f"{horizon} osqp_{eps:g}",
            )
        quiet.__exit__()
    except ImportError:
        print("osqp not installed: skipped", file=sys.stderr)
    try:
        import quadprog

        cmat = np.hstack([np.eye(n_var), -np.eye(n_var)])
        bvec = np.concatenate([-bound, -bound])
        sol = quadprog.solve_qp(h, -g, cmat, bvec)[0]
        errors["quadprog"] = np.abs(sol[:4] - u).max() / np.abs(u).max()
        row["quadprog"] = median_us(
            lambda _: quadprog.solve_qp(h, -g, cmat, bvec), reps, None, f"{horizon} quadprog"
        )
    except ImportError:
        print("quadprog not installed: skipped", file=sys.stderr)
    row["errors"] = errors
    return row


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--reps", type=int, default=2000)
    args = parser.parse_args(argv)
    phi = sc.calibrate_phi(sc.PaperScenario())
    rows = [run(10, 8, args.reps, phi), run(50, 6, args.reps, phi), run(100, 6, args.reps, phi)]
    cols = [
        ("step", "mpctune step, exact limits"),
        ("step_unc", "mpctune step, unconstrained"),
        ("daqp", "DAQP solve"),
        ("osqp_1e-08", "OSQP 1e-8 (warm)"),
        ("osqp_1e-10", "OSQP 1e-10 (warm, polished)"),
        ("quadprog", "quadprog solve"),
    ]
    print(f"\nmedian µs per call over {args.reps} repetitions; box ±{FORCE:g} N on the robot\n")
    print("| N | variables | active bounds | " + " | ".join(c[1] for c in cols) + " |")
    print("|---|---|---|" + "---|" * len(cols))
    for r in rows:
        cells = [f"{r[k]:.1f}" if k in r else "—" for k, _ in cols]
        print(f"| {r['N']} | {r['variables']} | {r['active']} | " + " | ".join(cells) + " |")
    short = {k: v for k, v in REPS.items() if v < args.reps}
    if short:
        cut = ", ".join(f"{k} {v}" for k, v in short.items())
        print(f"\nfewer repetitions (time budget {BUDGET_S:g} s per cell): {cut}")
    print()
    for r in rows:
        ratio = r["step"] / r["step_unc"]
        errs = ", ".join(f"{k} {v:.1e}" for k, v in r["errors"].items())
        print(
            f"N={r['N']}: reference moved by {r['delta']:.4f} m, status {r['status']}, "
            f"{r['qp_iterations']} QP iterations, "
            f"constrained/unconstrained step {ratio:.2f}x; first input vs mpctune: {errs}"
        )


if __name__ == "__main__":
    main()
