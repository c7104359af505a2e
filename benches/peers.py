"""Peers benchmark of issue 25: public MPC problems, mpctune against QP solvers, one process.

Each problem is a published MPC example with its data (see :func:`problems`):

* ``quadcopter``: OSQP's documented MPC example (linearised quadcopter, 12 states, 4 thrusts,
  N = 10, input box and the bounds on roll, pitch and the vertical velocity);
* ``cart-pole``: TinyMPC's cart-pole example (its ``A``, ``B``, ``Q``, ``R``, 20 knot points =
  19 inputs, input ±0.5, ``x0 = (0.5, 0, 0, 0)``), with TinyMPC's own terminal cost (the LQR
  cost-to-go of ``(Q + ρI, R + ρI)``, :func:`tinympc_terminal`) for every solver, so that all
  solve TinyMPC's problem (with ``Q`` as the terminal weight no bound is active);
* ``afti16``: the AFTI-16 aircraft of Bemporad's MPC examples (MATLAB MPC Toolbox ``afti16``:
  ``Ts = 0.05``, N = 10, Nc = 3, output weights 10, rate weights 0.1, inputs ±25°, attack angle
  ±0.5°, pitch reference 10°);
* ``dc-servo``: the DC servo with an elastic shaft of Bemporad's examples (MATLAB MPC Toolbox
  ``mpcmotor``), as scaled in LinearMPC.jl's ``mpc_examples("dcmotor")`` (N = 10, Nc = 2, voltage
  ±0.5 scaled = ±220 V, shaft torque ±0.5 scaled = ±78.5 N m on every stage, load angle to π);
* ``invpend``: LinearMPC.jl's inverted pendulum benchmark (``mpc_examples("invpend")``: Np = 50,
  Nc = 5, input ±2, rate weight 1), with a bound on the cart velocity added here (its state
  bound).

For each, the condensed QP over the free moves ``v`` (``u = T v``, move blocking ``T`` when
``Nc < N``) is built here in NumPy: ``min ½ vᵀ H v + fᵀ v`` s.t. the input box (simple bounds),
the rate rows, and the output/state bound rows ``lo − free ≤ G v ≤ hi − free`` on stages 1..N.
Solved, side by side in one process, with medians of per-call ``perf_counter_ns``:

* DAQP (``daqp.solve``, cold), OSQP (set up once; each solve cold from zero, ``eps = 1e-8``,
  polishing on), quadprog (``solve_qp``, cold);
* TinyMPC (its own ADMM on the sparse problem, ``setup`` untimed before each solve so that it
  starts cold; ``abs_pri_tol = abs_dua_tol = 1e-6``), only where it can state the problem: box
  bounds on inputs and states, no rate weight, no move blocking (quadcopter, cart-pole). On the
  quadcopter its terminal cost (its LQR cost-to-go) is not OSQP's ``QN = Q``: a different
  problem, and its ADMM fixed point moves with ``ρ``;
* mpctune ``Controller.step`` on a fresh deep copy of the controller (cold, no warm start), with
  the problem's keywords (DESIGN §2.12: ``y_min``, ``x_min``, ``control_horizon``, …); where the
  installed mpctune refuses one of them (``TypeError``), ``n/a (needs issue 25)``.

The first inputs are compared with DAQP's (max abs difference / max(1, ‖u_DAQP‖∞)).

``--saturation`` adds the robot table of issue 25: N = 10, ``Qy = 0.03 I`` (untuned),
``Qu = 1e-8 I``, the state of step 150 of the paper's closed loop, the box ``±F`` with ``F`` a
fraction of the largest unconstrained input, chosen so that 8, 17 and 33 of the 40 bounds are
active; full exact step, unconstrained step and DAQP's solve of the same condensed QP.

DAQP is required; OSQP and quadprog come with ``pip install 'mpctune[bench]'``. TinyMPC is not
in that extra: tinympc 0.0.8 requires ``scipy<1.12`` on Python < 3.13 (pip then downgrades SciPy
and NumPy), so install it beside them with ``pip install --no-deps tinympc`` (it runs with
NumPy 2.4 and SciPy 1.17); without it the column stays empty.

    python benches/peers.py                  # ~15 s on a 2-core box
    python benches/peers.py --reps 500 --saturation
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

import mpctune as mt  # noqa: E402
import numpy as np  # noqa: E402
from constrained import Quiet  # noqa: E402  (benches/ is the script's folder)
from mpctune import plants  # noqa: E402

INF = np.inf
#: Stand-in for an infinite bound where a solver wants finite numbers (DAQP).
BIG = 1e30
OSQP_EPS = 1e-8
TINY_TOL = 1e-6
TINY_RHO = 1.0
TINY_MAX_ITER = 20000
#: TinyMPC checks convergence every this many iterations; at 1 it stops after the first
#: iteration with u = 0 on the quadcopter (x0 = 0: its residuals start at zero).
TINY_CHECK = 2
#: A first input off DAQP's by more than this (relative) is flagged in the mpctune cell.
AGREE = 1e-6
#: Repetitions of a timed cell stop early after this much time [s] (at least ``MIN_REPS``).
BUDGET_S = 5.0
MIN_REPS = 30


def median_us(fn, reps, setup=None):
    """Median [µs] of ``fn(setup())`` over up to ``reps`` calls, only ``fn`` timed.

    Parameters
    ----------
    fn : callable
        The timed call, given what ``setup`` returned (or ``None``).
    reps : int
        Repetitions (fewer once :data:`BUDGET_S` is spent, but at least :data:`MIN_REPS`).
    setup : callable, optional
        Untimed preparation before each call.

    Returns
    -------
    float
        The median time per call [µs].
    """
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
    return statistics.median(times) / 1e3


def zoh(a, b, ts):
    """Zero-order hold of ``(A, B)`` at ``ts`` (by mpctune's ``LinearModel.from_continuous``)."""
    nx = a.shape[0]
    m = mt.LinearModel.from_continuous(a, b, np.eye(nx), ts)
    return np.array(m.a), np.array(m.b)


def tinympc_terminal(a, b, q, r, rho):
    """TinyMPC's terminal weight: the LQR cost-to-go of ``(Q + ρI, R + ρI)``.

    The same fixed-point iteration as ``tinympc.TinyMPC.compute_cache_terms`` (tinympc 0.0.8),
    written out here; TinyMPC's ADMM uses it as the cost of the last knot point.
    """
    q_rho, r_rho = q + rho * np.eye(q.shape[0]), r + rho * np.eye(r.shape[0])
    k, p = np.zeros((b.shape[1], a.shape[0])), q.copy()
    for _ in range(5000):
        k_prev = k
        k = np.linalg.solve(r_rho + b.T @ p @ b + 1e-8 * np.eye(b.shape[1]), b.T @ p @ a)
        p = q_rho + a.T @ p @ (a - b @ k)
        if np.linalg.norm(k - k_prev) < 1e-10:
            break
    return p


def problems():
    """The peer problems, each a dict of its data and its mpctune keywords.

    Returns
    -------
    list of dict
        Keys: ``name``, ``source``, ``a``, ``b`` (discrete), ``c`` (weighted outputs), ``ts``,
        ``n``, ``nc``, ``qy``, ``qu``, ``qdu``, ``u_min``, ``u_max``, ``y_min``/``y_max``
        (on ``c``'s outputs) and ``x_min``/``x_max`` (or ``None``), ``x0``, ``w`` (ny,),
        ``u_prev``, ``tiny`` (whether TinyMPC can state the problem), optionally ``qf`` (on
        ``x_N``, beside the stage weight of stage N).
    """
    out = []
    # OSQP documentation, "Model predictive control (MPC)": weights on the states, QN = Q.
    quad = plants.get("quadcopter")
    u0 = 10.5916
    x_min = np.full(12, -INF)
    x_max = np.full(12, INF)
    x_min[[0, 1]], x_max[[0, 1]] = -np.pi / 6, np.pi / 6
    x_min[5] = -1.0
    xr = np.zeros(12)
    xr[2] = 1.0
    out.append(
        dict(
            name="quadcopter",
            source="OSQP docs, MPC example",
            a=np.array(quad.a, float),
            b=np.array(quad.b, float),
            c=np.eye(12),
            ts=0.1,
            n=10,
            nc=10,
            qy=np.diag([0, 0, 10, 10, 10, 10, 0, 0, 0, 5, 5, 5.0]),
            qu=0.1 * np.eye(4),
            qdu=None,
            u_min=np.full(4, 9.6 - u0),
            u_max=np.full(4, 13.0 - u0),
            y_min=None,
            y_max=None,
            x_min=x_min,
            x_max=x_max,
            x0=np.zeros(12),
            w=xr,
            u_prev=np.zeros(4),
            tiny=True,
        )
    )
    # TinyMPC's cart-pole example (tinympc-python examples/cartpole_example_*.py).
    a_cp = np.array(
        [
            [1.0, 0.01, 0.0, 0.0],
            [0.0, 1.0, 0.039, 0.0],
            [0.0, 0.0, 1.002, 0.01],
            [0, 0, 0.458, 1.002],
        ]
    )
    b_cp = np.array([[0.0], [0.02], [0.0], [0.067]])
    q_cp, r_cp = np.diag([10.0, 1, 10, 1]), np.eye(1)
    out.append(
        dict(
            name="cart-pole",
            source="TinyMPC example, its terminal cost",
            a=a_cp,
            b=b_cp,
            c=np.eye(4),
            ts=0.01,
            n=19,
            nc=19,
            qy=q_cp,
            qu=r_cp,
            qf=tinympc_terminal(a_cp, b_cp, q_cp, r_cp, TINY_RHO) - q_cp,
            qdu=None,
            u_min=np.array([-0.5]),
            u_max=np.array([0.5]),
            y_min=None,
            y_max=None,
            x_min=None,
            x_max=None,
            x0=np.array([0.5, 0, 0, 0]),
            w=np.zeros(4),
            u_prev=np.zeros(1),
            tiny=True,
        )
    )
    # AFTI-16 (Kapasouris, Athans & Stein 1988) as in Bemporad's MPC examples / MATLAB MPC
    # Toolbox "afti16": weights are squared in the cost (10² on outputs, 0.1² on rates, 0 on u).
    afti = plants.get("afti16")
    a_af, b_af = zoh(np.array(afti.a, float), np.array(afti.b, float), 0.05)
    out.append(
        dict(
            name="afti16",
            source="Bemporad / MPC Toolbox afti16",
            a=a_af,
            b=b_af,
            c=np.array(afti.c, float),
            ts=0.05,
            n=10,
            nc=3,
            qy=100.0 * np.eye(2),
            qu=np.zeros((2, 2)),
            qdu=0.01 * np.eye(2),
            u_min=np.full(2, -25.0),
            u_max=np.full(2, 25.0),
            y_min=np.array([-0.5, -INF]),
            y_max=np.array([0.5, INF]),
            x_min=None,
            x_max=None,
            x0=np.zeros(4),
            w=np.array([0.0, 10.0]),
            u_prev=np.zeros(2),
            tiny=False,
        )
    )
    # DC servo with an elastic shaft (Bemporad; MPC Toolbox "mpcmotor"), LinearMPC.jl's scaling.
    tau = 78.5398
    a_dc = np.array([[0, 1.0, 0, 0], [-51.21, -1, 2.56, 0], [0, 0, 0, 1], [128, 0, -6.401, -10.2]])
    f_dc, g_dc = zoh(a_dc, np.array([[0.0], [0], [0], [1]]), 0.1)
    c_dc = np.array([[1, 0, 0, 0], [1280, 0, -64.01, 0]]) / np.array([[2 * np.pi], [2 * tau]])
    out.append(
        dict(
            name="dc-servo",
            source="Bemporad / MPC Toolbox mpcmotor (LinearMPC.jl scaling)",
            a=f_dc,
            b=440 * g_dc,
            c=c_dc,
            ts=0.1,
            n=10,
            nc=2,
            qy=np.diag([0.1**2, 0.0]),
            qu=np.zeros((1, 1)),
            qdu=np.array([[0.1**2]]),
            u_min=np.array([-0.5]),
            u_max=np.array([0.5]),
            y_min=np.array([-INF, -0.5]),
            y_max=np.array([INF, 0.5]),
            x_min=None,
            x_max=None,
            x0=np.zeros(4),
            w=np.array([np.pi / (2 * np.pi), 0.0]),
            u_prev=np.zeros(1),
            tiny=False,
        )
    )
    # LinearMPC.jl's inverted pendulum benchmark (Np = 50, Nc = 5), a cart-velocity bound added.
    a_ip = np.array(
        [[0, 1, 0, 0, 0], [0, -10, 9.81, 0, 0], [0, 0, 0, 1, 0], [0, -20, 39.24, 0, 2], [0] * 5],
        float,
    )
    f_ip, g_ip = zoh(a_ip, np.array([[0.0], [1], [0], [2], [0]]), 0.01)
    v_max = 0.5
    out.append(
        dict(
            name="invpend",
            source="LinearMPC.jl benchmark (+ |cart velocity| <= 0.5, ours)",
            a=f_ip,
            b=100 * g_ip,
            c=np.array([[1.0, 0, 0, 0, 0], [0, 0, 1.0, 0, 0]]),
            ts=0.01,
            n=50,
            nc=5,
            qy=np.diag([1.2**2, 1.0]),
            qu=np.zeros((1, 1)),
            qdu=np.eye(1),
            u_min=np.array([-2.0]),
            u_max=np.array([2.0]),
            y_min=None,
            y_max=None,
            x_min=np.array([-INF, -v_max, -INF, -INF, -INF]),
            x_max=np.array([INF, v_max, INF, INF, INF]),
            x0=np.zeros(5),
            w=np.array([1.0, 0.0]),
            u_prev=np.zeros(1),
            tiny=False,
        )
    )
    return out


def condensed(p):
    """The problem's condensed QP in the free moves ``v`` (``u = T v``).

    Parameters
    ----------
    p : dict
        A problem of :func:`problems`.

    Returns
    -------
    dict
        ``h`` (nv, nv), ``f`` (nv,), the simple bounds ``lb``, ``ub`` (nv,), the general rows
        ``g`` (m, nv) with ``glo``, ``ghi`` (m,; ±inf allowed), and ``nu``.
    """
    a, b, c, n, nc = p["a"], p["b"], p["c"], p["n"], p["nc"]
    nx, nu = b.shape
    # block T: u_i = v_min(i, nc-1)
    t = np.zeros((n * nu, nc * nu))
    for i in range(n):
        j = min(i, nc - 1)
        t[i * nu : (i + 1) * nu, j * nu : (j + 1) * nu] = np.eye(nu)
    powers = [np.eye(nx)]
    for _ in range(n):
        powers.append(a @ powers[-1])
    phi = np.zeros((n * nx, n * nu))
    free = np.zeros(n * nx)
    for i in range(n):
        free[i * nx : (i + 1) * nx] = powers[i + 1] @ p["x0"]
        for j in range(i + 1):
            phi[i * nx : (i + 1) * nx, j * nu : (j + 1) * nu] = powers[i - j] @ b
    gx = phi @ t  # states x_1..x_N in v
    cbar = np.kron(np.eye(n), c)
    gy, fy = cbar @ gx, cbar @ free
    qbar = np.kron(np.eye(n), p["qy"])
    wbar = np.tile(p["w"], n)
    h = gy.T @ qbar @ gy + t.T @ np.kron(np.eye(n), p["qu"]) @ t
    f = gy.T @ qbar @ (fy - wbar)
    if p.get("qf") is not None:
        g_n, f_n = gx[(n - 1) * nx :], free[(n - 1) * nx :]
        h = h + g_n.T @ p["qf"] @ g_n
        f = f + g_n.T @ p["qf"] @ f_n
    dmat = (np.eye(n * nu) - np.eye(n * nu, k=-nu)) @ t  # Δu in v
    if p["qdu"] is not None:
        rd = np.kron(np.eye(n), p["qdu"])
        e1 = np.zeros(n * nu)
        e1[:nu] = p["u_prev"]
        h = h + dmat.T @ rd @ dmat
        f = f - dmat.T @ rd @ e1
    rows, lo, hi = [], [], []
    for lo_b, hi_b, gm, fr in (
        (p["y_min"], p["y_max"], gy, fy),
        (p["x_min"], p["x_max"], gx, free),
    ):
        if lo_b is None:
            continue
        lo_t, hi_t = np.tile(lo_b, n), np.tile(hi_b, n)
        keep = np.isfinite(lo_t) | np.isfinite(hi_t)
        rows.append(gm[keep])
        lo.append((lo_t - fr)[keep])
        hi.append((hi_t - fr)[keep])
    g = np.vstack(rows) if rows else np.zeros((0, nc * nu))
    return dict(
        h=0.5 * (h + h.T),
        f=f,
        lb=np.tile(p["u_min"], nc),
        ub=np.tile(p["u_max"], nc),
        g=g,
        glo=np.concatenate(lo) if lo else np.zeros(0),
        ghi=np.concatenate(hi) if hi else np.zeros(0),
        nu=nu,
    )


def run_daqp(qp, reps):
    """DAQP: ``(time µs, u, flag)``."""
    import daqp

    h, f = np.ascontiguousarray(qp["h"]), np.ascontiguousarray(qp["f"])
    g = np.ascontiguousarray(qp["g"])
    ub = np.ascontiguousarray(np.clip(np.concatenate([qp["ub"], qp["ghi"]]), -BIG, BIG))
    lb = np.ascontiguousarray(np.clip(np.concatenate([qp["lb"], qp["glo"]]), -BIG, BIG))

    def solve(_):
        return daqp.solve(h, f, g, ub, lb, np.zeros(ub.size, dtype=np.intc))

    x, _, flag, _ = solve(None)
    return median_us(solve, reps), np.asarray(x), int(flag)


def run_osqp(qp, reps):
    """OSQP, cold from zero each solve, polished: ``(time µs, u, status)``."""
    import osqp
    import scipy.sparse as sp

    nv = qp["h"].shape[0]
    amat = sp.csc_matrix(np.vstack([np.eye(nv), qp["g"]]))
    lo = np.concatenate([qp["lb"], qp["glo"]])
    hi = np.concatenate([qp["ub"], qp["ghi"]])
    solver = osqp.OSQP()
    with Quiet():
        solver.setup(
            sp.csc_matrix(np.triu(qp["h"])),
            qp["f"],
            amat,
            lo,
            hi,
            eps_abs=OSQP_EPS,
            eps_rel=OSQP_EPS,
            polishing=True,
            max_iter=200000,
            verbose=False,
        )
        zeros_x, zeros_y = np.zeros(nv), np.zeros(lo.size)

        def cold():
            solver.warm_start(x=zeros_x, y=zeros_y)

        cold()
        res = solver.solve(raise_error=False)
        t = median_us(lambda _: solver.solve(raise_error=False), reps, cold)
    status = f"{res.info.status}, polish {res.info.status_polish}"
    return t, np.asarray(res.x), status


def run_quadprog(qp, reps):
    """quadprog (Goldfarb–Idnani, cold): ``(time µs, u, ok)``."""
    import quadprog

    nv = qp["h"].shape[0]
    cols, rhs = [np.eye(nv), -np.eye(nv)], [qp["lb"], -qp["ub"]]
    g = qp["g"]
    for sign, bound in ((1.0, qp["glo"]), (-1.0, -qp["ghi"])):
        keep = np.isfinite(bound)
        cols.append(sign * g[keep].T)
        rhs.append(bound[keep])
    cmat, bvec = np.hstack(cols), np.concatenate(rhs)

    def solve(_):
        return quadprog.solve_qp(qp["h"], -qp["f"], cmat, bvec)

    try:
        x = solve(None)[0]
    except ValueError as exc:  # "constraints are inconsistent", "matrix G is not positive definite"
        return None, None, str(exc)
    return median_us(solve, reps), np.asarray(x), "ok"


def run_tinympc(p, reps):
    """TinyMPC on the sparse problem (``N + 1`` knot points), cold: ``(µs, u, (iters, solved))``."""
    import tinympc

    n = p["n"]

    def make():
        prob = tinympc.TinyMPC()
        kw = {}
        if p["x_min"] is not None:
            kw = dict(
                x_min=np.clip(p["x_min"], -1e17, 1e17), x_max=np.clip(p["x_max"], -1e17, 1e17)
            )
        prob.setup(
            p["a"],
            p["b"],
            p["qy"],
            p["qu"],
            n + 1,
            rho=TINY_RHO,
            u_min=p["u_min"],
            u_max=p["u_max"],
            max_iter=TINY_MAX_ITER,
            abs_pri_tol=TINY_TOL,
            abs_dua_tol=TINY_TOL,
            check_termination=TINY_CHECK,
            **kw,
        )
        prob.set_x0(p["x0"])
        prob.set_x_ref(p["w"])
        return prob

    with Quiet():
        prob = make()
        sol = prob.solve()
        info = (int(prob._solver.solution.iter), bool(prob._solver.solution.solved))
        t = median_us(lambda s: s.solve(), min(reps, 300), make)
    return t, np.asarray(sol["controls"]), info


def mpctune_kwargs(p):
    """The mpctune keywords of a problem (DESIGN §2.9, §2.12): limits, bounds, Nc."""
    kw = dict(u_min=p["u_min"], u_max=p["u_max"], limits="exact")
    if p["qdu"] is not None:
        kw["qdu"] = p["qdu"]
    if p.get("qf") is not None:
        kw["qf"] = p["qf"]
    for key in ("y_min", "y_max", "x_min", "x_max"):
        if p[key] is not None:
            kw[key] = p[key]
    if p["nc"] < p["n"]:
        kw["control_horizon"] = p["nc"]
    return kw


def run_mpctune(p, reps):
    """``Controller.step`` on a fresh copy (cold): ``(µs, u, status)`` or ``None`` if refused."""
    model = mt.LinearModel(p["a"], p["b"], p["c"])
    try:
        ctrl = mt.Controller(model, p["n"], p["ts"], p["qy"], p["qu"], **mpctune_kwargs(p))
    except TypeError as exc:
        return None, None, str(exc)
    x0, w, u_prev = p["x0"], p["w"], p["u_prev"]
    c1 = copy.deepcopy(ctrl)
    u = np.array(c1.step(x0, w, u_prev=u_prev))
    t = median_us(lambda c: c.step(x0, w, u_prev=u_prev), reps, lambda: copy.deepcopy(ctrl))
    return t, u, c1.status


def first_diff(u, ref, nu):
    """``max|u − u_DAQP| / max(1, ‖u_DAQP‖∞)`` on the first input."""
    if u is None:
        return None
    r = ref[:nu]
    return float(np.abs(np.asarray(u)[:nu] - r).max() / max(1.0, np.abs(r).max()))


def active_count(qp, u, tol=1e-7):
    """Active rows (box and general) of DAQP's solution, for the table."""
    val = np.concatenate([u, qp["g"] @ u])
    lo = np.concatenate([qp["lb"], qp["glo"]])
    hi = np.concatenate([qp["ub"], qp["ghi"]])
    scale = (
        1.0
        + np.abs(np.where(np.isfinite(lo), lo, 0.0))
        + np.abs(np.where(np.isfinite(hi), hi, 0.0))
    )
    return int(np.sum((np.abs(val - lo) <= tol * scale) | (np.abs(val - hi) <= tol * scale)))


def optional(run, *args):
    """``run(*args)``, or ``(None, None, "not installed")`` when its solver is missing."""
    try:
        return run(*args)
    except ImportError as exc:
        print(f"{exc.name} not installed: its column is empty", file=sys.stderr)
        return None, None, "not installed"


def peers_table(reps):
    """Run every problem; print the table and the first-input differences."""
    fmt = lambda t: "—" if t is None else (f"{t:.1f} µs" if t < 1000 else f"{t / 1e3:.2f} ms")  # noqa: E731
    head = (
        "| problem | nx/nu | N/Nc | variables | rows | active (DAQP) | mpctune step | DAQP | "
        "OSQP polished | quadprog | TinyMPC | mpctune / DAQP |"
    )
    print(head)
    print("|" + "---|" * (head.count("|") - 1))
    notes = []
    for p in problems():
        qp = condensed(p)
        nu = qp["nu"]
        t_d, u_d, flag = run_daqp(qp, reps)
        t_o, u_o, st_o = optional(run_osqp, qp, reps)
        t_q, u_q, st_q = optional(run_quadprog, qp, reps)
        t_t, u_t, info_t = optional(run_tinympc, p, reps) if p["tiny"] else (None, None, None)
        t_m, u_m, st_m = run_mpctune(p, reps)
        n_rows = qp["h"].shape[0] + qp["g"].shape[0]
        mp = fmt(t_m) if t_m is not None else "n/a (needs issue 25)"
        d_m = first_diff(u_m, u_d, nu)
        if d_m is not None and d_m > AGREE:
            mp += f" (u₀ off by {d_m:.1e})"
        ratio = f"{t_m / t_d:.2f}" if t_m is not None else "—"
        print(
            f"| {p['name']} | {p['a'].shape[0]}/{nu} | {p['n']}/{p['nc']} | {qp['h'].shape[0]} | "
            f"{n_rows} | {active_count(qp, u_d)} | {mp} | {fmt(t_d)} | {fmt(t_o)} | {fmt(t_q)} | "
            f"{fmt(t_t) if p['tiny'] else 'n/a (rates/Nc)'} | {ratio} |"
        )
        diffs = {
            "OSQP": first_diff(u_o, u_d, nu),
            "quadprog": first_diff(u_q, u_d, nu),
            "TinyMPC": first_diff(u_t, u_d, nu),
            "mpctune": first_diff(u_m, u_d, nu),
        }
        text = ", ".join(f"{k} {v:.1e}" for k, v in diffs.items() if v is not None)
        extra = f"DAQP flag {flag}, OSQP {st_o}, quadprog {st_q}"
        if info_t is not None:
            extra += f", TinyMPC {info_t[0]} iterations solved={info_t[1]}"
        extra += f", mpctune {st_m if t_m is not None else 'refused: ' + st_m}"
        u0 = np.round(u_d[:nu], 6).tolist()
        notes.append(
            f"- {p['name']} ({p['source']}): u0 DAQP {u0}; first input vs DAQP: {text}; {extra}"
        )
    print()
    print("\n".join(notes))


def saturation_table(reps):
    """The robot at N = 10, ``Qy = 0.03 I``, the box at 8, 17 and 33 active bounds of 40."""
    import daqp
    from mpctune import paper as sc

    s = sc.PaperScenario(duration=151 * 0.02, horizon=10, saturate=False)
    phi = sc.calibrate_phi(sc.PaperScenario())
    (log,) = sc.simulate(s, sc.make_controller(s.replace(phi=phi), tuned=True), [0])
    ref = sc.reference_path(s)
    k = 150
    x = np.asarray(log["x_meas"][k])
    robot = sc.make_robot(s)
    w = ref[k + 1 : k + 11] + np.array([0.05, 0.025, 0.0])  # a set-point move, as constrained.py
    qy, qu = 0.03 * np.eye(3), 1e-8 * np.eye(4)
    a, b = (np.asarray(m) for m in robot.linearize(x, s.ts))
    c = np.asarray(robot.c)

    def ctrl(force):
        kw = {} if force is None else dict(u_min=-force, u_max=force, limits="exact")
        return mt.Controller(robot, 10, s.ts, qy, qu, **kw)

    # the unconstrained plan from the condensed QP (H u = −f), reference varying over N
    nx = a.shape[0]
    powers = [np.eye(nx)]
    for _ in range(10):
        powers.append(a @ powers[-1])
    gm = np.zeros((30, 40))
    for i in range(10):
        for j in range(i + 1):
            gm[3 * i : 3 * i + 3, 4 * j : 4 * j + 4] = c @ powers[i - j] @ b
    free = np.concatenate([c @ powers[i + 1] @ x for i in range(10)])
    qbar = np.kron(np.eye(10), qy)
    h = gm.T @ qbar @ gm + np.kron(np.eye(10), qu)
    f = gm.T @ qbar @ (free - w.reshape(-1))
    h = 0.5 * (h + h.T)
    u_unc = np.linalg.solve(h, -f)
    top = np.abs(u_unc).max()

    def active(force):
        cc = ctrl(force)
        cc.step(x, w)
        return len(cc.active_constraints)

    print(
        "\n| active bounds (of 40) | box ±F (F / max unconstrained) | full step | unconstrained "
        "step | DAQP solve | full / unconstrained | full / DAQP |"
    )
    print("|---|---|---|---|---|---|---|")
    notes = []
    base = ctrl(None)
    t_unc = median_us(lambda cc: cc.step(x, w), reps, lambda: copy.deepcopy(base))
    for want in (8, 17, 33):
        lo, hi = 0.0, 1.0  # fraction of top
        frac = None
        for _ in range(60):
            mid = 0.5 * (lo + hi)
            got = active(mid * top)
            if got == want:
                frac = mid
                break
            lo, hi = (mid, hi) if got > want else (lo, mid)
        if frac is None:
            frac = 0.5 * (lo + hi)
        force = frac * top
        cc = ctrl(force)
        first = copy.deepcopy(cc)
        u = np.array(first.step(x, w))
        got = active(force)
        t_full = median_us(lambda z: z.step(x, w), reps, lambda cc=cc: copy.deepcopy(cc))
        bound = np.full(40, force)
        args = (np.ascontiguousarray(h), np.ascontiguousarray(f), np.zeros((0, 40)), bound, -bound)
        sol, _, flag, _ = daqp.solve(*args, np.zeros(40, dtype=np.intc))
        t_d = median_us(lambda _, a=args: daqp.solve(*a, np.zeros(40, dtype=np.intc)), reps)
        err = np.abs(np.asarray(sol)[:4] - u).max() / max(1.0, np.abs(u).max())
        print(
            f"| {got} | ±{force:.4g} N ({frac:.3f}) | {t_full:.1f} µs | {t_unc:.1f} µs | "
            f"{t_d:.1f} µs | {t_full / t_unc:.2f} | {t_full / t_d:.2f} |"
        )
        notes.append(
            f"- {got} active: status {first.status}, {first.qp_iterations} QP iterations, "
            f"DAQP flag {flag}, first input vs DAQP {err:.1e}"
        )
    print()
    print("\n".join(notes))


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--reps", type=int, default=2000)
    parser.add_argument("--saturation", action="store_true", help="also the robot table")
    args = parser.parse_args(argv)
    print(f"mpctune {getattr(mt, '__version__', '?')}; medians over up to {args.reps} calls\n")
    peers_table(args.reps)
    if args.saturation:
        saturation_table(args.reps)


if __name__ == "__main__":
    main()
