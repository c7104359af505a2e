"""Output and state bounds, a control horizon, the box that always holds (DESIGN §2.12), in the
NumPy twin (:mod:`mpctune.reference`), against outside oracles.

The oracles never see the twin's matrices: every QP is condensed here from scratch (matrix
powers of ``A``, the criterion of §2.3 as ``½ uᵀ H u + qᵀ u``, the bound rows from the
predictions ``ŷ = F x + G u``) and solved by OSQP (polished, eps 1e-12) and DAQP; the control
horizon by the QP in the reduced variables ``u = T v`` built here; the softened problem
``J(u) + ρ Σ_r σ_r²`` (one slack per bound row, both sides sharing it) by DAQP on ``(u, σ)``,
its violation ``max σ_r``. First inputs agree to ``RTOL_QP`` (1e-7 relative).

The problem builders (:func:`hard_cases`, :func:`horizon_cases`, :func:`soft_cases`, each a
list of ``Case(name, model, kwargs, x, w, step)`` on any backend, and :data:`BAD_ARGS`) are
meant for a later core-vs-twin test too. Deterministic (fixed seeds), a few seconds.
"""

from __future__ import annotations

import copy
import pickle
from typing import Any, NamedTuple

import mpctune.reference as ref
import numpy as np
import osqp
import pytest
import scipy.linalg
import scipy.optimize
import scipy.sparse as sp
from mpctune import plants
from oracles import daqp_solve

RTOL_QP = 1e-7
RHO = ref.SOFT_WEIGHT


# --------------------------------------------------------------------------- problem builders
class Case(NamedTuple):
    """A controller set-up and one step: ``backend.Controller(model, **kwargs)``, then
    ``ctrl.step(x, w, **step)``."""

    name: str
    model: Any
    kwargs: dict
    x: np.ndarray
    w: np.ndarray
    step: dict


def _case(backend, name, abc, x, w, step=None, **kwargs):
    a, b, c = (np.asarray(m, dtype=float) for m in abc)
    w = np.asarray(w, dtype=float)
    if w.ndim == 1:
        w = np.tile(w, (kwargs["horizon"], 1))
    return Case(name, backend.LinearModel(a, b, c), kwargs, np.asarray(x, float), w, step or {})


def _double_integrator(ts=0.1):
    return [[1.0, ts], [0.0, 1.0]], [[0.5 * ts * ts], [ts]], [[1.0, 0.0]]


def _servo_torque():
    """The CTMS DC servo of the plant suite, discrete at its ``ts``, with the motor torque
    ``K i`` as a second output (weighted by zero)."""
    a, b, _ = plants.get("dc-servo").discrete_abc()
    return a, b, [[1.0, 0.0, 0.0], [0.0, 0.0, 0.0274]]


def _random_stable(seed, nx, nu, ny, radius=0.95):
    rng = np.random.default_rng(seed)
    a = rng.standard_normal((nx, nx))
    a *= radius / max(abs(np.linalg.eigvals(a)))
    return a, rng.standard_normal((nx, nu)), rng.standard_normal((ny, nx))


def hard_cases(backend=ref):
    """Bounded problems that some input sequence meets (the hard QP is feasible), each with
    at least one bound the unconstrained plan breaks."""
    servo = plants.get("dc-servo")
    afti = plants.get("afti16")
    di = _double_integrator()
    one = np.eye(1)
    return [
        _case(
            backend,
            "double-int-position",
            di,
            [0.0, 0.0],
            [1.0],
            horizon=20,
            ts=0.1,
            qy=one,
            qu=1e-2 * one,
            u_min=-1.0,
            u_max=1.0,
            y_max=0.8,
        ),
        _case(
            backend,
            "double-int-position-velocity",
            di,
            [-0.5, 0.3],
            [1.0],
            horizon=15,
            ts=0.1,
            qy=one,
            qu=1e-3 * one,
            x_min=[-np.inf, -0.4],
            x_max=[0.9, 0.5],
            du_max=0.5,
            qdu=1e-3 * one,
        ),
        _case(
            backend,
            "dc-servo-speed",
            servo.discrete_abc(),
            [0.0, 0.0, 0.0],
            [1.0],
            horizon=20,
            ts=servo.ts,
            qy=one,
            qu=1e-6 * one,
            u_min=-12.0,
            u_max=12.0,
            x_min=[-np.inf, -150.0, -np.inf],
            x_max=[np.inf, 150.0, np.inf],
        ),
        _case(
            backend,
            "dc-servo-torque",
            _servo_torque(),
            [0.0, 0.0, 0.0],
            [1.0, 0.0],
            horizon=20,
            ts=servo.ts,
            qy=np.diag([1.0, 0.0]),
            qu=1e-6 * one,
            y_min=[-np.inf, -0.05],
            y_max=[np.inf, 0.05],
        ),
        _case(
            backend,
            "afti16-attack",
            afti.discrete_abc(),
            np.zeros(4),
            [0.0, 10.0],
            horizon=10,
            ts=afti.ts,
            qy=np.diag([1.0, 1.0]),
            qu=0.01 * np.eye(2),
            u_min=-25.0,
            u_max=25.0,
            y_min=[-0.5, -np.inf],
            y_max=[0.5, np.inf],
        ),
        _case(
            backend,
            "random-rate-outputs",
            _random_stable(3, 4, 2, 2),
            [0.3, -0.2, 0.1, 0.2],
            [2.0, -1.0],
            horizon=12,
            ts=1.0,
            qy=np.eye(2),
            qu=0.05 * np.eye(2),
            qdu=0.1 * np.eye(2),
            u_min=[-1.0, -2.0],
            u_max=[1.0, 2.0],
            du_max=[0.4, 0.6],
            y_min=-1.0,
            y_max=[1.5, 1.0],
            step={"u_prev": np.array([0.2, -0.3])},
        ),
    ]


def horizon_cases(backend=ref):
    """Control horizons ``Nc < N`` on some of :func:`hard_cases` (bounds, box and rate limits
    kept), one without any limit (the QP runs for the hold rows alone), one with
    ``limits="clip"`` (bound rows only, the input limits clipped afterwards)."""
    cases = {c.name: c for c in hard_cases(backend)}
    out = []
    for name, nc in (
        ("double-int-position", 4),
        ("double-int-position-velocity", 5),
        ("afti16-attack", 2),
        ("random-rate-outputs", 8),
        ("dc-servo-torque", 5),
        ("dc-servo-torque", 1),
    ):
        c = cases[name]
        out.append(c._replace(name=f"{name}-nc{nc}", kwargs={**c.kwargs, "control_horizon": nc}))
    free = {k: v for k, v in cases["random-rate-outputs"].kwargs.items()}
    for k in ("u_min", "u_max", "du_max", "y_min", "y_max"):
        del free[k]
    c = cases["random-rate-outputs"]
    out.append(c._replace(name="random-free-nc3", kwargs={**free, "control_horizon": 3}))
    c = cases["afti16-attack"]
    out.append(c._replace(name="afti16-attack-clip", kwargs={**c.kwargs, "limits": "clip"}))
    return out


def soft_cases(backend=ref):
    """Bounded problems that no input sequence meets (the hard QP is infeasible)."""
    di = _double_integrator()
    one = np.eye(1)
    cases = [
        _case(  # moving at 2 m/s, 0.1 m before the bound, ±1 m/s² to stop with
            backend,
            "double-int-overshoot",
            di,
            [0.9, 2.0],
            [0.5],
            horizon=10,
            ts=0.1,
            qy=one,
            qu=1e-2 * one,
            u_min=-1.0,
            u_max=1.0,
            y_max=1.0,
        ),
        _case(  # two outputs pulled apart by bounds the two inputs cannot both meet
            backend,
            "random-two-sided",
            _random_stable(5, 3, 2, 2, 0.9),
            [2.0, -1.0, 1.5],
            [0.0, 0.0],
            horizon=8,
            ts=1.0,
            qy=np.eye(2),
            qu=0.1 * np.eye(2),
            u_min=-0.05,
            u_max=0.05,
            y_min=[-0.1, -0.2],
            y_max=[0.1, 0.2],
            x_max=[np.inf, 0.5, np.inf],
        ),
    ]
    # The same with a wider box: the first input is inside it, and the per-row slacks (least
    # squares of the violations) move it by ~10 % from a shared ε's (least largest violation).
    wide = cases[1]
    for name, limit, extra in (
        ("random-two-sided-wide", 0.3, {}),
        ("random-two-sided-wider-nc3", 0.5, {"control_horizon": 3}),
    ):
        kwargs = {**wide.kwargs, "u_min": -limit, "u_max": limit, **extra}
        cases.append(wide._replace(name=name, kwargs=kwargs))
    return cases


# --------------------------------------------------------------------------- oracles
def _full(v, size, fill):
    if v is None:
        return np.full(size, fill)
    return np.broadcast_to(np.asarray(v, dtype=float), (size,)).copy()


class Condensed(NamedTuple):
    """``J(u) = ½ uᵀ H u + qᵀ u + const`` (the criterion of §2.3, sum of squares) and the rows
    ``lo ≤ rows u ≤ hi``: the first ``n_input`` are input rows, the rest bound rows."""

    h: np.ndarray
    q: np.ndarray
    rows: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    n_input: int
    fy: np.ndarray
    gy: np.ndarray
    fx: np.ndarray
    gx: np.ndarray


def condensed(case, u_prev=None):
    """The case's first-step QP, condensed from scratch (no twin code): predictions from the
    powers of ``A``, the control horizon by ``u = T v`` (then ``u`` means ``v``)."""
    kw = case.kwargs
    m = case.model
    a, b, c = np.asarray(m.a), np.asarray(m.b), np.asarray(m.c)
    nx, nu = b.shape
    ny = c.shape[0]
    n = kw["horizon"]
    x, w = case.x, case.w.reshape(-1)
    u_min, u_max = _full(kw.get("u_min"), nu, -np.inf), _full(kw.get("u_max"), nu, np.inf)
    if u_prev is None:
        u_prev = case.step.get("u_prev", np.clip(np.zeros(nu), u_min, u_max))
    powers = [np.linalg.matrix_power(a, k) for k in range(n + 1)]
    fx = np.vstack([powers[i + 1] for i in range(n)])
    gx = np.zeros((n * nx, n * nu))
    for i in range(n):
        for j in range(i + 1):
            gx[i * nx : (i + 1) * nx, j * nu : (j + 1) * nu] = powers[i - j] @ b
    cbar = np.kron(np.eye(n), c)
    fy, gy = cbar @ fx, cbar @ gx
    qbar = np.kron(np.eye(n), np.asarray(kw["qy"], dtype=float))
    h = 2.0 * (gy.T @ qbar @ gy + np.kron(np.eye(n), np.asarray(kw["qu"], dtype=float)))
    q = 2.0 * gy.T @ qbar @ (fy @ x - w)
    diff = np.eye(n * nu) - np.eye(n * nu, k=-nu)
    first = np.zeros(n * nu)
    first[:nu] = u_prev
    if kw.get("qdu") is not None:
        qd = np.kron(np.eye(n), np.asarray(kw["qdu"], dtype=float))
        h += 2.0 * diff.T @ qd @ diff
        q -= 2.0 * diff.T @ qd @ first
    rows, lo, hi = [], [], []
    exact = kw.get("limits", "exact") == "exact"
    if exact and (kw.get("u_min") is not None or kw.get("u_max") is not None):
        rows.append(np.eye(n * nu))
        lo.append(np.tile(u_min, n))
        hi.append(np.tile(u_max, n))
    if exact and kw.get("du_max") is not None:
        du = np.tile(_full(kw["du_max"], nu, np.inf), n)
        rows.append(diff)
        lo.append(first - du)
        hi.append(first + du)
    n_input = sum(r.shape[0] for r in rows)
    for f, g, lo_name, hi_name, size in (
        (fy, gy, "y_min", "y_max", ny),
        (fx, gx, "x_min", "x_max", nx),
    ):
        if kw.get(lo_name) is None and kw.get(hi_name) is None:
            continue
        free = f @ x
        rows.append(g)
        lo.append(np.tile(_full(kw.get(lo_name), size, -np.inf), n) - free)
        hi.append(np.tile(_full(kw.get(hi_name), size, np.inf), n) - free)
    rows = np.vstack(rows) if rows else np.zeros((0, n * nu))
    lo, hi = np.concatenate(lo) if lo else np.zeros(0), np.concatenate(hi) if hi else np.zeros(0)
    keep = np.isfinite(lo) | np.isfinite(hi)
    n_input = int(np.count_nonzero(keep[:n_input]))
    cond = Condensed(h, q, rows[keep], lo[keep], hi[keep], n_input, fy, gy, fx, gx)
    nc = kw.get("control_horizon")
    return cond if nc is None or nc == n else held(cond, n, nc, nu)


def hold_map(n, nc, nu):
    """``u = T v``: ``u_i = v_{min(i, Nc−1)}``."""
    t = np.zeros((n, nc))
    t[np.arange(n), np.minimum(np.arange(n), nc - 1)] = 1.0
    return np.kron(t, np.eye(nu))


def held(cond, n, nc, nu):
    """The QP in the reduced variables ``v`` of ``u = T v``; rows that become zero (the rate
    rows of held stages) or repeat another (their box rows) are dropped."""
    t = hold_map(n, nc, nu)
    rows, lo, hi = cond.rows @ t, cond.lo, cond.hi
    inputs = np.arange(rows.shape[0]) < cond.n_input
    table = np.c_[rows, lo, hi]
    _, first = np.unique(table, axis=0, return_index=True)
    keep = np.zeros(rows.shape[0], bool)
    keep[first] = True
    keep &= np.any(rows != 0.0, axis=1)
    return cond._replace(
        h=t.T @ cond.h @ t,
        q=t.T @ cond.q,
        rows=rows[keep],
        lo=lo[keep],
        hi=hi[keep],
        n_input=int(np.count_nonzero(keep & inputs)),
        gy=cond.gy @ t,
        gx=cond.gx @ t,
    )


def osqp_solve(h, q, rows, lo, hi):
    """OSQP 1.1, polished, eps 1e-12, no scaling (as in tests/test_constrained.py)."""
    solver = osqp.OSQP()
    solver.setup(
        sp.csc_matrix(np.triu(h)),
        q,
        sp.csc_matrix(rows),
        lo,
        hi,
        eps_abs=1e-12,
        eps_rel=1e-12,
        polishing=True,
        max_iter=1_000_000,
        scaling=0,
        verbose=False,
    )
    res = solver.solve(raise_error=False)
    assert res.info.status == "solved", res.info.status
    return res.x


def soft_qp(cond, rho=RHO):
    """The softened problem of DESIGN §2.12 on ``(u, σ)``, one slack ``σ_r`` per bound row:
    ``J(u) + ρ Σ_r σ_r²`` (``½·2ρ σ_r²``), the input rows hard, each finite side of bound row
    ``r`` ``s·aᵀu − σ_r ≤ s·bound`` (both sides on the same ``σ_r``), and ``σ ≥ 0``."""
    nv = cond.h.shape[0]
    k = cond.n_input
    b_rows, b_lo, b_hi = cond.rows[k:], cond.lo[k:], cond.hi[k:]
    p = b_rows.shape[0]
    h = scipy.linalg.block_diag(cond.h, 2.0 * rho * np.eye(p))
    q = np.r_[cond.q, np.zeros(p)]
    slack = np.eye(p)
    rows = [np.c_[cond.rows[:k], np.zeros((k, p))]]
    lo, hi = [cond.lo[:k]], [cond.hi[:k]]
    up, down = np.isfinite(b_hi), np.isfinite(b_lo)
    rows += [np.c_[b_rows[up], -slack[up]], np.c_[b_rows[down], slack[down]]]
    lo += [np.full(up.sum(), -np.inf), b_lo[down]]
    hi += [b_hi[up], np.full(down.sum(), np.inf)]
    rows.append(np.c_[np.zeros((p, nv)), slack])
    lo.append(np.zeros(p))
    hi.append(np.full(p, np.inf))
    return h, q, np.vstack(rows), np.concatenate(lo), np.concatenate(hi)


def soft_violation(cond, z):
    """The violation of the soft optimum ``z = (u, σ)`` of :func:`soft_qp`: ``max σ_r``, checked
    to be the largest violation of a bound row by its ``u`` (at the optimum ``σ_r`` is the
    violation of row ``r``)."""
    nv = cond.h.shape[0]
    sigma = z[nv:]
    worst = bound_violation(cond, z[:nv])
    assert abs(np.max(sigma) - worst) <= 1e-9 * (1.0 + worst), (np.max(sigma), worst)
    return float(np.max(sigma))


def hard_feasible(cond):
    """Whether some ``u`` meets every row (an LP, HiGHS), independent of any QP."""
    a_ub = np.vstack([cond.rows[np.isfinite(cond.hi)], -cond.rows[np.isfinite(cond.lo)]])
    b_ub = np.r_[cond.hi[np.isfinite(cond.hi)], -cond.lo[np.isfinite(cond.lo)]]
    res = scipy.optimize.linprog(
        np.zeros(cond.h.shape[0]), A_ub=a_ub, b_ub=b_ub, bounds=(None, None), method="highs"
    )
    return res.status == 0


def rel(u, ref_u):
    return float(np.max(np.abs(u - ref_u)) / max(np.max(np.abs(ref_u)), 1e-300))


def run(case, backend=ref):
    """The controller of ``case`` after its one step: ``(ctrl, u)``."""
    ctrl = backend.Controller(case.model, **case.kwargs)
    return ctrl, ctrl.step(case.x, case.w, **case.step)


def bound_violation(cond, u):
    """Largest violation of the bound rows (not the input rows) at ``u``."""
    k = cond.n_input
    a, lo, hi = cond.rows[k:], cond.lo[k:], cond.hi[k:]
    if not a.shape[0]:
        return 0.0
    return float(max(0.0, np.max(a @ u - hi), np.max(lo - a @ u)))


def _ids(cases):
    return [c.name for c in cases]


HARD, HORIZON, SOFT = hard_cases(), horizon_cases(), soft_cases()


# --------------------------------------------------------------------------- hard problems
@pytest.mark.parametrize("case", HARD, ids=_ids(HARD))
def test_bounded_first_input_matches_osqp_and_daqp(case):
    cond = condensed(case)
    assert hard_feasible(cond)
    unconstrained = np.linalg.solve(cond.h, -cond.q)
    assert bound_violation(cond, unconstrained) > 1e-3, "the bounds must matter"
    u_d, flag = daqp_solve(cond.h, cond.q, cond.rows, cond.lo, cond.hi)
    assert flag == 1
    u_o = osqp_solve(cond.h, cond.q, cond.rows, cond.lo, cond.hi)
    ctrl, u = run(case)
    nu = u.size
    assert ctrl.status == "ok"
    assert rel(u, u_d[:nu]) <= RTOL_QP, rel(u, u_d[:nu])
    assert rel(u, u_o[:nu]) <= RTOL_QP, rel(u, u_o[:nu])
    # the whole plan too, read back through the prediction: ŷ of the oracle's sequence
    y_oracle = cond.fy @ case.x + cond.gy @ u_d
    scale = max(1.0, np.max(np.abs(y_oracle)))
    assert np.max(np.abs(ctrl.prediction.reshape(-1) - y_oracle)) <= RTOL_QP * scale
    # exact: the plan meets the bounds up to rounding
    assert 0.0 <= ctrl.violation <= 1e-9 * scale


@pytest.mark.parametrize("case", HARD, ids=_ids(HARD))
def test_active_bounds_are_named_by_stage_and_index(case):
    """Each active ``y_*``/``x_*`` entry ``(i, j, kind)`` is a bound the oracle's plan meets
    with equality at ``ŷ_{k+i+1}`` (or ``x_{k+i+1}``), output or state ``j``, on that side."""
    cond = condensed(case)
    u_d, _ = daqp_solve(cond.h, cond.q, cond.rows, cond.lo, cond.hi)
    ctrl, _ = run(case)
    kw = case.kwargs
    ny, nx = case.model.c.shape
    y = (cond.fy @ case.x + cond.gy @ u_d).reshape(-1, ny)
    x = (cond.fx @ case.x + cond.gx @ u_d).reshape(-1, nx)
    named = [e for e in ctrl.active_constraints if e[2][0] in "xy"]
    assert named, "some bound is active"
    for stage, j, kind in named:
        value = (y if kind[0] == "y" else x)[stage, j]
        size = ny if kind[0] == "y" else nx
        bound = _full(kw.get(kind), size, np.nan)[j]
        assert abs(value - bound) <= 1e-7 * (1 + abs(bound)), (stage, j, kind, value, bound)


# --------------------------------------------------------------------------- control horizon
@pytest.mark.parametrize("case", HORIZON, ids=_ids(HORIZON))
def test_control_horizon_matches_the_reduced_qp(case):
    cond = condensed(case)  # in the reduced variables v (u = T v), built here
    n, nu = case.kwargs["horizon"], case.model.nu
    nc = case.kwargs.get("control_horizon", n)
    if cond.rows.shape[0]:
        v, flag = daqp_solve(cond.h, cond.q, cond.rows, cond.lo, cond.hi)
        assert flag == 1
        v_o = osqp_solve(cond.h, cond.q, cond.rows, cond.lo, cond.hi)
        assert rel(v_o, v) <= RTOL_QP
    else:
        v = np.linalg.solve(cond.h, -cond.q)
    ctrl, u = run(case)
    expected = v[:nu]
    if case.kwargs.get("limits") == "clip":  # rate interval, then the box
        lo, hi = case.kwargs["u_min"], case.kwargs["u_max"]
        expected = np.clip(expected, lo, hi)
    assert ctrl.status == "ok"
    assert rel(u, expected) <= RTOL_QP, rel(u, expected)
    # the plan is held from Nc on: its prediction is the oracle's held sequence's
    y_oracle = cond.fy @ case.x + cond.gy @ v
    scale = max(1.0, np.max(np.abs(y_oracle)))
    assert np.max(np.abs(ctrl.prediction.reshape(-1) - y_oracle)) <= RTOL_QP * scale
    holds = sorted(e for e in ctrl.active_constraints if e[2] == "hold")
    assert holds == [(i, j, "hold") for i in range(nc, n) for j in range(nu)]


def test_control_horizon_n_is_the_default():
    case = HARD[-1]
    full = run(case._replace(kwargs={**case.kwargs, "control_horizon": case.kwargs["horizon"]}))
    plain = run(case)
    assert np.array_equal(full[1], plain[1])
    assert full[0].active_constraints == plain[0].active_constraints


# --------------------------------------------------------------------------- soft problems
@pytest.mark.parametrize("case", SOFT, ids=_ids(SOFT))
def test_infeasible_bounds_solve_the_soft_problem(case):
    cond = condensed(case)
    assert not hard_feasible(cond)
    h, q, rows, lo, hi = soft_qp(cond, case.kwargs.get("soft_weight", RHO))
    z, flag = daqp_solve(h, q, rows, lo, hi)
    assert flag == 1
    eps = soft_violation(cond, z)
    assert eps > 1e-3
    ctrl, u = run(case)
    nu = u.size
    assert ctrl.status == "soft"
    assert rel(u, z[:nu]) <= RTOL_QP, rel(u, z[:nu])
    assert abs(ctrl.violation - eps) <= RTOL_QP * eps, (ctrl.violation, eps)
    # the whole plan too: ŷ of the oracle's sequence
    y_oracle = cond.fy @ case.x + cond.gy @ z[: cond.h.shape[0]]
    scale = max(1.0, np.max(np.abs(y_oracle)))
    assert np.max(np.abs(ctrl.prediction.reshape(-1) - y_oracle)) <= RTOL_QP * scale
    # the input limits were kept hard
    kw = case.kwargs
    assert np.all(u >= kw["u_min"]) and np.all(u <= kw["u_max"])


@pytest.mark.parametrize("rho", [1e-3, 1e-2])
def test_soft_weight_trades_violation_against_the_criterion(rho):
    """A small ``ρ`` lets the criterion (tracking, input) buy a larger violation; each ``ρ``'s
    plan is the oracle's."""
    case = SOFT[0]
    case = case._replace(kwargs={**case.kwargs, "soft_weight": rho})
    cond = condensed(case)
    z, flag = daqp_solve(*soft_qp(cond, rho))
    assert flag == 1
    ctrl, u = run(case)
    assert ctrl.status == "soft"
    assert rel(u, z[: u.size]) <= RTOL_QP
    eps = soft_violation(cond, z)
    assert abs(ctrl.violation - eps) <= RTOL_QP * eps
    z_default, _ = daqp_solve(*soft_qp(cond, RHO))
    assert ctrl.violation > soft_violation(cond, z_default) + 1e-4


def test_violation_is_zero_without_bounds_and_before_a_step():
    case = HARD[0]
    kw = {k: v for k, v in case.kwargs.items() if k != "y_max"}
    ctrl = ref.Controller(case.model, **kw)
    assert ctrl.violation == 0.0
    ctrl.step([0.0, 0.0], np.full(kw["horizon"], 50.0)[:, None])
    assert ctrl.violation == 0.0
    soft, _ = run(SOFT[0])
    assert soft.violation > 0.0
    soft.reset()
    assert soft.violation == 0.0 and soft.status == "ok"


# --------------------------------------------------------------------------- the box wins
def _far_case(**extra):
    """Two inputs, box ±1 / ±0.5, rate limits 0.1 / 0.4, and a previous input far outside."""
    kw = dict(horizon=8, ts=1.0, qy=np.eye(1), qu=0.1 * np.eye(2))
    kw.update(u_min=[-1.0, -0.5], u_max=[1.0, 0.5], du_max=[0.1, 0.4], **extra)
    a = [[0.9, 0.2], [0.0, 0.8]]
    b = [[1.0, 0.3], [0.2, 1.0]]
    return _case(ref, "far", (a, b, [[1.0, 1.0]]), [0.5, -0.2], [3.0], **kw)


@pytest.mark.parametrize("limits", ["exact", "clip"])
def test_the_box_wins_over_the_rate_limit(limits):
    """``u_prev`` far outside the box: the stage-0 box and rate interval do not meet, the
    input is the box's end nearest ``u_prev`` and the rest of the plan is the oracle's QP with
    that first input."""
    case = _far_case(limits=limits)
    u_prev = np.array([5.0, -3.0])
    ctrl = ref.Controller(case.model, **case.kwargs)
    u = ctrl.step(case.x, case.w, u_prev=u_prev)
    assert np.array_equal(u, [1.0, -0.5])
    assert ctrl.status == ("relaxed" if limits == "exact" else "ok")
    if limits == "exact":
        cond = condensed(case, u_prev=u_prev)
        lo, hi = cond.lo.copy(), cond.hi.copy()
        lo[:2] = hi[:2] = [1.0, -0.5]  # the stage-0 box rows: the box end
        n, nu = case.kwargs["horizon"], 2
        keep = np.ones(cond.rows.shape[0], bool)
        keep[n * nu : n * nu + nu] = False  # the stage-0 rate rows (after the N·nu box rows)
        u_d, flag = daqp_solve(cond.h, cond.q, cond.rows[keep], lo[keep], hi[keep])
        assert flag == 1
        y = cond.fy @ case.x + cond.gy @ u_d
        assert np.max(np.abs(ctrl.prediction.reshape(-1) - y)) <= RTOL_QP * max(1, abs(y).max())
    # from inside the box, the rate limit holds again
    for _ in range(3):
        prev = ctrl.last_input
        u = ctrl.step(case.x, case.w)
        assert np.all(np.abs(u - prev) <= np.array([0.1, 0.4]) * (1 + 1e-12))
        assert np.all((u >= [-1.0, -0.5]) & (u <= [1.0, 0.5]))


def test_the_box_holds_on_max_iter():
    """At the iteration cap the first input of the last iterate is clipped into the rate
    interval and then into the box: the box holds."""
    case = _far_case(y_max=0.5)
    ctrl = ref.Controller(case.model, **case.kwargs)
    ctrl._max_iter = 1  # the caps, lowered: private knobs of the twin (its count is its own)
    ctrl._soft_max_iter = 1
    u = ctrl.step(case.x, case.w, u_prev=np.array([5.0, -3.0]))
    assert ctrl.status == "max_iter"
    assert np.all((u >= [-1.0, -0.5]) & (u <= [1.0, 0.5]))


def test_soft_bounds_keep_the_box_and_the_rate_limit():
    """Bounds no input can meet (``ŷ ≤ −100`` at once): status "soft", and the input limits
    still hold over the whole plan."""
    case = _far_case(y_max=-100.0)
    ctrl = ref.Controller(case.model, **case.kwargs)
    u = ctrl.step(case.x, case.w, u_prev=np.array([0.2, 0.1]))
    assert ctrl.status == "soft" and ctrl.violation > 90.0
    cond = condensed(case, u_prev=np.array([0.2, 0.1]))
    z, flag = daqp_solve(*soft_qp(cond))
    assert flag == 1
    assert rel(u, z[:2]) <= RTOL_QP
    eps = soft_violation(cond, z)
    assert abs(ctrl.violation - eps) <= RTOL_QP * eps
    assert np.all(np.abs(u - [0.2, 0.1]) <= [0.1, 0.4])


# --------------------------------------------------------------------------- targets
def test_bounds_hold_on_the_deviations_with_targets():
    """An input disturbance on the double integrator: the target solves the square system
    ``[A − I, B; C, 0] (x_s, u_s) = (−Bd d, w̄)`` (built here), the bounds become
    ``y_max − y_s``, ``x_max − x_s`` on the deviations, and the oracle QP in deviation variables
    gives ``u = ũ + u_s``."""
    a, b, c = (np.array(m) for m in _double_integrator())
    d = np.array([0.3])
    w_bar = np.array([1.0])
    kw = dict(
        horizon=15,
        ts=0.1,
        qy=np.eye(1),
        qu=1e-2 * np.eye(1),
        disturbance="input",
        u_min=-1.0,
        u_max=1.0,
        y_max=0.8,
        x_max=[np.inf, 0.6],
    )
    x = np.array([0.0, 0.2])
    square = np.block([[a - np.eye(2), b], [c, np.zeros((1, 1))]])
    z = np.linalg.solve(square, np.r_[-(b @ d), w_bar])
    x_s, u_s = z[:2], z[2:]
    y_s = c @ x_s
    case = _case(
        ref,
        "targets",
        (a, b, c),
        x - x_s,
        w_bar - y_s,
        **{
            **{k: v for k, v in kw.items() if k != "disturbance"},
            "u_min": -1.0 - u_s,
            "u_max": 1.0 - u_s,
            "y_max": 0.8 - y_s,
            "x_max": np.array([np.inf, 0.6]) - x_s,
        },
    )
    cond = condensed(case, u_prev=np.clip(np.zeros(1), -1.0, 1.0) - u_s)
    assert bound_violation(cond, np.linalg.solve(cond.h, -cond.q)) > 1e-3
    ut, flag = daqp_solve(cond.h, cond.q, cond.rows, cond.lo, cond.hi)
    assert flag == 1
    ctrl = ref.Controller(ref.LinearModel(a, b, c), **kw)
    u = ctrl.step(x, w_bar, d=d)
    assert ctrl.status == "ok"
    assert np.allclose(ctrl.u_target, u_s, rtol=0, atol=1e-12)
    assert rel(u, ut[:1] + u_s) <= RTOL_QP
    y = cond.fy @ case.x + cond.gy @ ut + y_s  # absolute ŷ
    assert np.max(np.abs(ctrl.prediction.reshape(-1) - y)) <= RTOL_QP
    assert ctrl.violation <= 1e-9
    assert np.max(ctrl.prediction) <= 0.8 + 1e-9


# --------------------------------------------------------------------------- validation
#: Bad arguments of §2.12 with the core's error class and the argument named
#: (``Controller::new``: ``check_limits``, ``check_order``, ``control_horizon`` in 1..=N,
#: ``soft_weight`` finite > 0), on the two-output, four-state ``random-rate-outputs`` case.
BAD_ARGS = [
    ("y_min-nan", dict(y_min=np.nan), ref.MpctuneError, "y_min"),
    ("y_max-nan-entry", dict(y_max=[1.0, np.nan]), ref.MpctuneError, "y_max"),
    ("y_min-+inf", dict(y_min=np.inf), ref.MpctuneError, "y_min"),
    ("y_max--inf", dict(y_max=[0.0, -np.inf]), ref.MpctuneError, "y_max"),
    ("y_min>y_max", dict(y_min=[0.0, 2.0], y_max=[1.0, 1.0]), ref.MpctuneError, "y_min"),
    ("y_min-shape", dict(y_min=np.zeros(3)), ref.ShapeError, "y_min"),
    ("y_max-shape-2d", dict(y_max=np.zeros((2, 1))), ref.ShapeError, "y_max"),
    ("y_max-str", dict(y_max="high"), TypeError, "y_max"),
    ("x_min-nan", dict(x_min=[0.0, np.nan, 0.0, 0.0]), ref.MpctuneError, "x_min"),
    ("x_max--inf", dict(x_max=-np.inf), ref.MpctuneError, "x_max"),
    ("x_min-+inf", dict(x_min=np.inf), ref.MpctuneError, "x_min"),
    ("x_min>x_max", dict(x_min=1.0, x_max=0.0), ref.MpctuneError, "x_min"),
    ("x_max-shape", dict(x_max=np.zeros(2)), ref.ShapeError, "x_max"),
    ("control_horizon-0", dict(control_horizon=0), ref.MpctuneError, "control_horizon"),
    ("control_horizon-beyond", dict(control_horizon=13), ref.MpctuneError, "control_horizon"),
    ("control_horizon-float", dict(control_horizon=2.5), TypeError, "control_horizon"),
    ("control_horizon-bool", dict(control_horizon=True), TypeError, "control_horizon"),
    ("soft_weight-0", dict(soft_weight=0.0), ref.MpctuneError, "soft_weight"),
    ("soft_weight-neg", dict(soft_weight=-1.0), ref.MpctuneError, "soft_weight"),
    ("soft_weight-inf", dict(soft_weight=np.inf), ref.MpctuneError, "soft_weight"),
    ("soft_weight-nan", dict(soft_weight=np.nan), ref.MpctuneError, "soft_weight"),
    ("soft_weight-str", dict(soft_weight="big"), TypeError, "soft_weight"),
]


@pytest.mark.parametrize(
    "kwargs, cls, name", [r[1:] for r in BAD_ARGS], ids=[r[0] for r in BAD_ARGS]
)
def test_bad_arguments_name_themselves(kwargs, cls, name):
    case = HARD[-1]
    with pytest.raises(BaseException) as info:
        ref.Controller(case.model, **{**case.kwargs, **kwargs})
    assert type(info.value) is cls, f"{type(info.value).__name__}: {info.value}"
    assert str(info.value).startswith(f"{name}:"), str(info.value)
    assert issubclass(cls, TypeError) or isinstance(info.value, ValueError)


def test_good_arguments_are_accepted_and_broadcast():
    case = HARD[-1]
    kw = {**case.kwargs, "y_min": -np.inf, "y_max": np.inf, "x_min": -5, "x_max": [5, 5, 5, 5]}
    ctrl = ref.Controller(case.model, **kw, control_horizon=12, soft_weight=3)
    u = ctrl.step(case.x, case.w, **case.step)
    _, u_plain = run(case._replace(kwargs={**case.kwargs, "y_min": None, "y_max": None}))
    assert np.allclose(u, u_plain, rtol=1e-9, atol=1e-12)  # the bounds do not bind
    assert ctrl.violation == 0.0


# --------------------------------------------------------------------------- pickling
def _stepped(case, steps=3):
    ctrl, _ = run(case)
    for k in range(steps):
        ctrl.step(case.x * (0.9 - 0.1 * k), case.w)
    return ctrl


@pytest.mark.parametrize("case", [HORIZON[2], SOFT[1]], ids=["horizon", "soft"])
@pytest.mark.parametrize("how", ["pickle", "deepcopy"])
def test_pickle_carries_the_bounds_and_continues_bit_identically(case, how):
    ctrl = _stepped(case)
    other = pickle.loads(pickle.dumps(ctrl)) if how == "pickle" else copy.deepcopy(ctrl)
    for attr in ("status", "violation", "active_constraints", "qp_iterations"):
        assert getattr(other, attr) == getattr(ctrl, attr), attr
    for k in range(4):
        x = case.x * (0.5 + 0.2 * k)
        assert np.array_equal(ctrl.step(x, case.w), other.step(x, case.w)), k
        assert ctrl.active_constraints == other.active_constraints
        assert ctrl.violation == other.violation and ctrl.status == other.status


@pytest.mark.parametrize(
    "name, ny_b, nx_b",
    [("double-int-position-velocity-nc5", 0, 2), ("afti16-attack-nc2", 2, 0)],
)
def test_payload_layout_is_the_core_s(name, ny_b, nx_b):
    """Configuration keys are the parameter names; the state holds ``violation``; active rows
    are codes ``±(row + 1)`` in the stage-major layout of ``2·nu + ny_b + nx_b`` rows a stage
    (box, rate or hold, output bounds, state bounds), ``+`` for upper sides and holds."""
    case = {c.name: c for c in HORIZON}[name]
    ctrl = _stepped(case, 0)
    payload = ctrl.__reduce__()[1][0]
    cfg, st = payload["config"], payload["state"]
    for key in ("y_min", "y_max", "x_min", "x_max", "soft_weight"):
        assert np.array_equal(cfg[key], case.kwargs.get(key, RHO if key[0] == "s" else None))
    assert cfg["control_horizon"] == case.kwargs["control_horizon"]
    assert st["violation"] == ctrl.violation
    nu = case.model.nu
    offsets = {"upper": 0, "rate_up": nu, "hold": nu, "y_max": 2 * nu, "x_max": 2 * nu + ny_b}
    offsets |= {"lower": 0, "rate_down": nu, "y_min": 2 * nu, "x_min": 2 * nu + ny_b}
    per_stage = 2 * nu + ny_b + nx_b
    expected = []
    for stage, j, kind in ctrl.active_constraints:
        sign = -1 if kind in ("lower", "rate_down", "y_min", "x_min") else 1
        expected.append(sign * (stage * per_stage + offsets[kind] + j + 1))
    assert sorted(st["active"]) == sorted(expected)
    kinds = {e[2] for e in ctrl.active_constraints}
    assert "hold" in kinds and kinds & {"y_max", "y_min", "x_max", "x_min"}


def test_old_payloads_mean_no_bounds():
    """A payload written before §2.12 (no such keys, or None) restores with no bounds, ``Nc =
    N``, ``ρ = SOFT_WEIGHT`` and no violation."""
    case = HARD[-1]
    kw = {k: v for k, v in case.kwargs.items() if k not in ("y_min", "y_max")}
    ctrl = ref.Controller(case.model, **kw)
    ctrl.step(case.x, case.w, **case.step)
    func, args = ctrl.__reduce__()[:2]
    expected = copy.deepcopy(ctrl).step(case.x, case.w)
    for absent in ("missing", "none"):
        payload = copy.deepcopy(args[0])
        for key in ("y_min", "y_max", "x_min", "x_max", "control_horizon", "soft_weight"):
            if absent == "missing":
                del payload["config"][key]
            else:
                payload["config"][key] = None
        del payload["state"]["violation"]
        back = func(payload)
        assert back.violation == 0.0
        assert back.__reduce__()[1][0]["config"]["soft_weight"] == RHO
        assert back.__reduce__()[1][0]["config"]["control_horizon"] is None
        assert np.array_equal(back.step(case.x, case.w), expected)


@pytest.mark.parametrize("bad", [-1.0, np.nan, np.inf, "x"])
def test_a_corrupt_violation_is_refused(bad):
    ctrl = _stepped(SOFT[1], 0)
    func, args = ctrl.__reduce__()[:2]
    payload = copy.deepcopy(args[0])
    payload["state"]["violation"] = bad
    with pytest.raises(ValueError, match="violation"):
        func(payload)
