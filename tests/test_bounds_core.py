"""The core's output and state bounds and control horizon against DAQP (DESIGN §2.12).

Random plants (seeded), a box on the inputs, bounds on the outputs or on the states tighter than
the unconstrained prediction, and a control horizon on every third case. The oracle is the
condensed QP built here from the stacked least squares, solved by DAQP: the hard problem where
it is feasible (the core must return ``"ok"`` and DAQP's first input to 1e-7), and, where DAQP
finds it infeasible, the soft problem of §2.12 with one slack per bound row (the core must
return ``"soft"``, the oracle's first input and its largest violation).
"""

from __future__ import annotations

import mpctune as mt
import numpy as np
import pytest
from oracles import daqp_solve

CASES = 240
RHO = 1e4


def condensed(a, b, n, qy, qu, x0, w, c):
    """``H``, ``g`` of ``J/2 = ½uᵀHu − gᵀu + const`` and the predictions ``x = F x0 + G u``."""
    nx, nu = b.shape
    f = np.zeros((n * nx, nx))
    g = np.zeros((n * nx, n * nu))
    p = np.eye(nx)
    for i in range(n):
        p = a @ p
        f[i * nx : (i + 1) * nx] = p
        for j in range(i + 1):
            g[i * nx : (i + 1) * nx, j * nu : (j + 1) * nu] = np.linalg.matrix_power(a, i - j) @ b
    cb = np.kron(np.eye(n), c)
    gy, fy = cb @ g, cb @ f @ x0
    qb = np.kron(np.eye(n), qy)
    h = gy.T @ qb @ gy + np.kron(np.eye(n), qu)
    return h, gy.T @ qb @ (w.reshape(-1) - fy), g, f @ x0, gy, fy


def case(k):
    """Case ``k``: the plant, the controller's keywords and the oracle's rows."""
    rng = np.random.default_rng([250, k])
    nx, nu, ny = int(rng.integers(2, 5)), int(rng.integers(1, 3)), int(rng.integers(1, 3))
    n = int(rng.integers(3, 15))
    a = rng.normal(size=(nx, nx))
    a /= max(1.0, np.abs(np.linalg.eigvals(a)).max()) / 1.02
    b, c = rng.normal(size=(nx, nu)), rng.normal(size=(ny, nx))
    qy, qu = np.eye(ny), 0.1 * np.eye(nu)
    x0, w = rng.normal(size=nx), np.ones((n, ny))
    h, g, gx, fx, gy, fy = condensed(a, b, n, qy, qu, x0, w, c)
    u_unc = np.linalg.solve(h, g)
    umax = np.full(nu, 2.0)
    kw = dict(u_min=-umax, u_max=umax)
    rows, lo, hi = [np.eye(n * nu)], [np.tile(-umax, n)], [np.tile(umax, n)]
    if k % 2 == 0:  # output bounds at 70 % of the unconstrained prediction's peak
        ymax = np.full(ny, 0.7 * np.abs(fy + gy @ u_unc).max())
        kw.update(y_min=-ymax, y_max=ymax)
        soft = (gy, np.tile(-ymax, n) - fy, np.tile(ymax, n) - fy)
    else:  # an upper bound on the first state, a lower one on the last
        xs = fx + gx @ u_unc
        x_max, x_min = np.full(nx, np.inf), np.full(nx, -np.inf)
        x_max[0] = 0.6 * xs[0::nx].max()
        x_min[-1] = 0.6 * xs[nx - 1 :: nx].min()
        kw.update(x_min=x_min, x_max=x_max)
        keep = np.isfinite(np.tile(x_min, n)) | np.isfinite(np.tile(x_max, n))
        soft = (gx[keep], (np.tile(x_min, n) - fx)[keep], (np.tile(x_max, n) - fx)[keep])
    if k % 3 == 0:
        nc = int(rng.integers(1, n + 1))
        kw["control_horizon"] = nc
        for i in range(nc, n):
            r = np.zeros((nu, n * nu))
            r[:, i * nu : (i + 1) * nu], r[:, (i - 1) * nu : i * nu] = np.eye(nu), -np.eye(nu)
            rows.append(r)
            lo.append(np.zeros(nu))
            hi.append(np.zeros(nu))
    hard_in = (np.vstack(rows), np.concatenate(lo), np.concatenate(hi))
    model = mt.LinearModel(a, b, c)
    return model, n, qy, qu, x0, w, kw, h, g, soft, hard_in, nu


def soft_oracle(h, g, soft, hard_in):
    """The soft QP of §2.12 in ``(u, σ)``: ``J/2 + ½ρ Σσ²``, one slack per bound row."""
    (gs, slo, shi), (ain, lo_in, hi_in) = soft, hard_in
    nv, m = h.shape[0], gs.shape[0]
    hz = np.zeros((nv + m, nv + m))
    hz[:nv, :nv], hz[nv:, nv:] = h, RHO * np.eye(m)
    gz = np.concatenate([g, np.zeros(m)])
    big = np.full(m, 1e30)
    a = np.vstack(
        [
            np.hstack([gs, -np.eye(m)]),
            np.hstack([gs, np.eye(m)]),
            np.hstack([ain, np.zeros((ain.shape[0], m))]),
        ]
    )
    lo = np.concatenate([-big, np.where(np.isfinite(slo), slo, -1e30), lo_in])
    hi = np.concatenate([np.where(np.isfinite(shi), shi, 1e30), big, hi_in])
    return daqp_solve(hz, -gz, a, lo, hi)


@pytest.mark.parametrize("solver", ["qr", "riccati"])
def test_bounds_and_control_horizon_match_daqp(solver):
    kinds = {"ok": 0, "soft": 0}
    for k in range(CASES):
        model, n, qy, qu, x0, w, kw, h, g, soft, hard_in, nu = case(k)
        ctrl = mt.Controller(model, n, 1.0, qy, qu, solver=solver, soft_weight=RHO, **kw)
        u = np.asarray(ctrl.step(x0, w))
        gs, slo, shi = soft
        ain, lo_in, hi_in = hard_in
        z, flag = daqp_solve(
            h, -g, np.vstack([gs, ain]), np.concatenate([slo, lo_in]), np.concatenate([shi, hi_in])
        )
        if flag == 1:
            assert ctrl.status == "ok", (k, ctrl.status)
            assert ctrl.violation < 1e-8, (k, ctrl.violation)
        else:
            z, flag = soft_oracle(h, g, soft, hard_in)
            assert flag == 1, k
            assert ctrl.status == "soft", (k, ctrl.status)
            v = gs @ z[: h.shape[0]]
            worst = max(0.0, np.max(v - shi), np.max(slo - v))
            assert abs(ctrl.violation - worst) <= 1e-7 * (1 + worst), (k, ctrl.violation, worst)
        kinds[ctrl.status] += 1
        scale = 1.0 + np.abs(z[:nu]).max()
        assert np.abs(u - z[:nu]).max() <= 1e-7 * scale, (k, ctrl.status, u, z[:nu])
    # Both kinds are exercised in numbers.
    assert kinds["ok"] >= 100 and kinds["soft"] >= 30, kinds


def test_a_soft_working_set_larger_than_the_inputs_pickles():
    # In the soft phase every softened bound row may be active at once (25 here, against
    # N·nu = 10 inputs): the state keeps them all, and a pickled controller restores them and
    # continues bit-identically.
    import pickle

    model = mt.LinearModel.from_continuous([[0, 1], [0, 0]], [[0], [1]], [[1, 0]], 0.1)
    ctrl = mt.Controller(
        model,
        10,
        0.1,
        np.eye(1),
        1e-4 * np.eye(1),
        u_min=-0.5,
        u_max=0.5,
        x_min=[-0.1, -0.3],
        x_max=[0.1, 0.3],
    )
    x = np.array([0.5, 0.6])
    ctrl.step(x, np.ones(1))
    assert ctrl.status == "soft"
    assert len(ctrl.active_constraints) > 10
    copy = pickle.loads(pickle.dumps(ctrl))
    assert copy.active_constraints == ctrl.active_constraints
    for _ in range(3):
        assert np.array_equal(copy.step(x, np.ones(1)), ctrl.step(x, np.ones(1)))
