"""Offset-free tracking in the core (issue 24, DESIGN §2.11): disturbance models, steady-state
targets, the Δu-only cost.

* (a) the targets vs an independent computation here (SciPy's null space and least squares);
* (b) the first input vs the whole-horizon stacked least squares built here from scratch
  (disturbance terms, ``u − u_s``, ``x_N − x_s``, ``Δu``), and vs OSQP under an input box;
* (c) the failures the issue reports: a plain model's offset under a load, a cart-pole told to
  hold 0.2 m with a DARE ``qf``, ``qu = 0`` refused; each now removed;
* (d) bad arguments name themselves; pickling continues bit-identically.
The closed loops with a Kalman filter estimating ``d`` are in ``tests/test_offset_free_loop.py``.
"""

from __future__ import annotations

import copy
import pickle

import mpctune as mt
import mpctune.plants
import numpy as np
import osqp
import pytest
import scipy.linalg
import scipy.sparse as sp

RTOL = 1e-9


# --------------------------------------------------------------------------- oracles
def targets_oracle(a, b, c, qy, bd, cd, d, wbar):
    """§2.11's rule by SciPy: equilibria, then the qy-nearest output, then the least norm."""
    nx, nu = b.shape
    e = np.hstack([a - np.eye(nx), b])
    rhs = -bd @ d
    zp = np.linalg.lstsq(e, rhs, rcond=None)[0]
    null = scipy.linalg.null_space(e, rcond=1e-10)
    sy = scipy.linalg.sqrtm(qy).real
    cz = np.hstack([c, np.zeros((c.shape[0], nu))])
    if null.shape[1]:
        theta = np.linalg.lstsq(sy @ cz @ null, sy @ (wbar - cd @ d - cz @ zp), rcond=1e-10)[0]
        z = zp + null @ theta
    else:
        z = zp
    return z[:nx], z[nx:]


def stacked_first_input(
    a, b, c, x, w, qy, qu, *, bd, cd, d, xs, us, qf=None, qdu=None, u_prev=None
):
    """The minimiser of §2.11's criterion as one least squares over the horizon (first input)."""
    n, (nx, nu) = w.shape[0], b.shape
    # x_{i+1} = A^{i+1} x + Σ_j A^{i-j} (B u_j + Bd d): affine in the stacked u.
    pw = [np.linalg.matrix_power(a, k) for k in range(n + 1)]
    lin = np.zeros((n * nx, n * nu))
    off = np.zeros(n * nx)
    for i in range(n):
        off[i * nx : (i + 1) * nx] = pw[i + 1] @ x + sum(pw[i - j] @ bd @ d for j in range(i + 1))
        for j in range(i + 1):
            lin[i * nx : (i + 1) * nx, j * nu : (j + 1) * nu] = pw[i - j] @ b
    rows, rhs = [], []

    def add(weight, m, v):  # ‖S (m u + v)‖², S a square root of weight
        s = scipy.linalg.sqrtm(weight).real
        rows.append(s @ m)
        rhs.append(-s @ v)

    for i in range(n):
        xi, oi = lin[i * nx : (i + 1) * nx], off[i * nx : (i + 1) * nx]
        add(qy, c @ xi, c @ oi + cd @ d - w[i])
        sel = np.zeros((nu, n * nu))
        sel[:, i * nu : (i + 1) * nu] = np.eye(nu)
        add(qu, sel, -us)
        if qdu is not None:
            prev = np.zeros((nu, n * nu))
            if i:
                prev[:, (i - 1) * nu : i * nu] = np.eye(nu)
            add(qdu, sel - prev, -(u_prev if i == 0 else np.zeros(nu)))
    if qf is not None:
        add(qf, lin[-nx:], off[-nx:] - xs)
    m, v = np.vstack(rows), np.concatenate(rhs)
    return m, v


def servo():
    """The CTMS DC-motor servo of :mod:`mpctune.plants` (discrete, 3 states, 1 in, 1 out)."""
    p = mt.plants.get("dc-servo")
    a, b, c = p.discrete_abc()
    return p, a, b, c


# --------------------------------------------------------------------------- (a) targets
@pytest.mark.parametrize(
    "case", ["servo-input", "servo-output", "servo-matrices", "robot", "cart-pole", "tank"]
)
def test_targets_match_the_oracle(case):
    rng = np.random.default_rng(7)
    if case.startswith("servo"):
        p, a, b, c = servo()
        model = mt.LinearModel(a, b, c)
        ts = p.ts
    elif case == "cart-pole":
        p = mt.plants.get("cart-pole")
        a, b, c = p.discrete_abc()
        model, ts = mt.LinearModel(a, b, c), p.ts
    elif case == "tank":
        p = mt.plants.get("quad-tank-nmp")
        a, b, c = p.discrete_abc()
        model, ts = mt.LinearModel(a, b, c), p.ts
    else:
        robot = mt.MovingSlide()
        ts = 0.02
        x = np.array([0.01, 0.02, 0.03, 0.1, -0.1, 0.05])
        a, b = robot.linearize(x, ts)
        c = np.asarray(robot.c)
        model = robot
    nx, nu, ny = a.shape[0], b.shape[1], c.shape[0]
    kind = {"servo-output": "output", "servo-matrices": "matrices"}.get(case, "input")
    if kind == "input":
        bd, cd, dist = b, np.zeros((ny, nu)), "input"
    elif kind == "output":
        bd, cd, dist = np.zeros((nx, ny)), np.eye(ny), "output"
    else:
        bd, cd = rng.standard_normal((nx, 1)) * 0.01, np.array([[0.3]])
        dist = (bd, cd)
    nd = bd.shape[1]
    d = rng.standard_normal(nd) * 0.1
    w = rng.standard_normal(ny) * 0.2
    qy = np.diag(rng.uniform(0.5, 2.0, ny))
    ctrl = mt.Controller(model, 10, ts, qy, 1e-2 * np.eye(nu), disturbance=dist)
    x0 = np.zeros(nx) if case != "robot" else x
    ctrl.step(x0, w, d=d)
    xs, us = targets_oracle(a, b, c, qy, bd, cd, d, w)
    scale = 1.0 + np.abs(np.concatenate([xs, us])).max()
    assert np.abs(ctrl.x_target - xs).max() <= 1e-9 * scale, (ctrl.x_target, xs)
    assert np.abs(ctrl.u_target - us).max() <= 1e-9 * scale, (ctrl.u_target, us)
    # The target is an equilibrium of the model with d held.
    res = (a - np.eye(nx)) @ ctrl.x_target + b @ ctrl.u_target + bd @ d
    assert np.abs(res).max() <= 1e-10 * scale


def test_square_plant_meets_the_reference_exactly():
    p, a, b, c = servo()
    ctrl = mt.Controller(
        mt.LinearModel(a, b, c), 10, p.ts, np.eye(1), np.eye(1), disturbance="input"
    )
    ctrl.step(np.zeros(3), np.array([0.7]), d=np.array([0.4]))
    assert abs((c @ ctrl.x_target)[0] - 0.7) <= 1e-14
    # The servo's steady state holds the load with the opposite input.
    assert abs(ctrl.u_target[0] + 0.4) <= 1e-12


def test_robot_targets_are_the_least_norm_forces():
    """Four drives, three outputs: of the forces that hold the pose, the least-norm one."""
    robot = mt.MovingSlide()
    x = np.array([0.01, 0.02, 0.03, 0, 0, 0])
    ctrl = mt.Controller(robot, 10, 0.02, np.eye(3), 1e-8 * np.eye(4), disturbance="input")
    d = np.array([5.0, -3.0, 2.0, 1.0])
    ctrl.step(x, x[:3], d=d)
    _, b = robot.linearize(x, 0.02)
    # Every u_s + d in the null space of the force map B holds the pose; of those forces the
    # least-norm one, u_s = −B⁺B d (the internal force of d along B's null space is left alone).
    us = ctrl.u_target
    assert np.abs(b @ (us + d)).max() <= 1e-9 * np.abs(b @ d).max()
    least = -np.linalg.pinv(b, rcond=1e-10) @ b @ d
    assert np.abs(us - least).max() <= 1e-9 * np.abs(d).max(), (us, least)
    assert np.abs(us + d).max() > 1e-3  # d itself has a null-space part that u_s leaves alone


# --------------------------------------------------------------------------- (b) first input
@pytest.mark.parametrize("solver", ["qr", "riccati"])
@pytest.mark.parametrize("form", ["input", "output", "du-only", "qf"])
def test_first_input_matches_the_stacked_least_squares(solver, form):
    rng = np.random.default_rng(11)
    p, a, b, c = servo()
    nx = 3
    qy, qu = np.eye(1), 1e-2 * np.eye(1)
    kw, qdu, qf = {}, None, None
    if form == "output":
        dist, bd, cd = "output", np.zeros((nx, 1)), np.eye(1)
    else:
        dist, bd, cd = "input", b, np.zeros((1, 1))
    if form == "du-only":
        qu, qdu = np.zeros((1, 1)), 1e-1 * np.eye(1)
        kw["qdu"] = qdu
    if form == "qf":
        qf = scipy.linalg.solve_discrete_are(a, b, c.T @ qy @ c, qu)
        kw["qf"] = qf
    n = 15
    ctrl = mt.Controller(
        mt.LinearModel(a, b, c), n, p.ts, qy, qu, disturbance=dist, solver=solver, **kw
    )
    x = rng.standard_normal(nx) * 0.1
    d = np.array([0.3])
    w = np.linspace(0.5, 1.0, n).reshape(n, 1)
    u_prev = np.array([0.2])
    u = ctrl.step(x, w, d=d, u_prev=u_prev)
    xs, us = targets_oracle(a, b, c, qy, bd, cd, d, w[-1])
    m, v = stacked_first_input(
        a, b, c, x, w, qy, qu, bd=bd, cd=cd, d=d, xs=xs, us=us, qf=qf, qdu=qdu, u_prev=u_prev
    )
    u_ls = np.linalg.lstsq(m, v, rcond=None)[0]
    assert abs(u[0] - u_ls[0]) <= RTOL * (1 + abs(u_ls[0])), (u, u_ls[:1])
    # ŷ is the prediction of the augmented model in absolute terms.
    xi, yhat = x.copy(), []
    for i in range(n):
        xi = a @ xi + b @ u_ls[i : i + 1] + bd @ d
        yhat.append(c @ xi + cd @ d)
    assert np.allclose(ctrl.prediction, np.array(yhat), rtol=1e-8, atol=1e-9)


@pytest.mark.parametrize("qu_scale", [1e-3, 0.0])
@pytest.mark.parametrize("solver", ["qr", "riccati"])
def test_first_input_under_a_box_matches_osqp(solver, qu_scale):
    p, a, b, c = servo()
    n, qy, qu = 15, np.eye(1), qu_scale * np.eye(1)
    qdu = 1e-2 * np.eye(1)
    ctrl = mt.Controller(
        mt.LinearModel(a, b, c),
        n,
        p.ts,
        qy,
        qu,
        qdu=qdu,
        disturbance="input",
        solver=solver,
        u_min=-0.6,
        u_max=0.6,
    )
    x, d, w, u_prev = np.zeros(3), np.array([0.35]), np.ones((n, 1)), np.zeros(1)
    u = ctrl.step(x, w, d=d, u_prev=u_prev)
    xs, us = targets_oracle(a, b, c, qy, b, np.zeros((1, 1)), d, w[-1])
    m, v = stacked_first_input(
        a, b, c, x, w, qy, qu, bd=b, cd=np.zeros((1, 1)), d=d, xs=xs, us=us, qdu=qdu, u_prev=u_prev
    )
    h, q = m.T @ m, -m.T @ v
    solver_ = osqp.OSQP()
    solver_.setup(
        sp.csc_matrix(np.triu(h)),
        q,
        sp.identity(n, format="csc"),
        -0.6 * np.ones(n),
        0.6 * np.ones(n),
        eps_abs=1e-12,
        eps_rel=1e-12,
        polishing=True,
        verbose=False,
        max_iter=200000,
    )
    res = solver_.solve(raise_error=False)
    assert res.info.status == "solved"
    assert abs(u[0] - res.x[0]) <= 1e-7 * (1 + abs(res.x[0]))
    assert ctrl.status == "ok" and len(ctrl.active_constraints) > 0


# ------------------------------------------------------------------- (c) the failures
def _servo_load_run(dist, qu, qdu=None, steps=2500, load=-0.2):
    p, a, b, c = servo()
    kw = {"qdu": qdu * np.eye(1)} if qdu else {}
    ctrl = mt.Controller(
        mt.LinearModel(a, b, c), 30, p.ts, np.eye(1), qu * np.eye(1), disturbance=dist, **kw
    )
    x = np.zeros(3)
    for k in range(steps):
        dk = np.array([load if k >= steps // 4 else 0.0])
        u = ctrl.step(x, np.ones(1), **({"d": dk} if dist else {}))
        x = a @ x + b @ (u + dk)
    return (c @ x)[0] - 1.0


def test_plain_model_leaves_an_offset_under_a_load():
    """The issue's first failure: kept as the contrast to the disturbance model below."""
    assert abs(_servo_load_run(None, 1e-2)) > 1e-2


@pytest.mark.parametrize("qu", [1e-2, 1.0, 100.0])
def test_known_load_is_rejected_whatever_qu(qu):
    """``qu`` weighs ``u − u_s``: a large one slows the loop but leaves no offset."""
    assert abs(_servo_load_run("input", qu, steps=20000)) <= 1e-6


def test_du_only_cost():
    """``qu = 0`` with ``qdu > 0`` (refused before) tracks without offset."""
    assert abs(_servo_load_run("input", 0.0, qdu=1e-2)) <= 1e-6
    p, a, b, c = servo()
    with pytest.raises(ValueError, match="qu"):
        mt.Controller(mt.LinearModel(a, b, c), 10, p.ts, np.eye(1), np.zeros((1, 1)))


def test_cart_pole_holds_the_cart_at_the_target_with_a_dare_qf():
    p = mt.plants.get("cart-pole")
    a, b, c = p.discrete_abc()
    ny = c.shape[0]
    qy, qu = np.eye(ny), p.qu * np.eye(1)
    qf = scipy.linalg.solve_discrete_are(a, b, c.T @ qy @ c, qu)
    w = np.zeros(ny)
    w[0] = 0.2
    finals = {}
    for targets in (False, True):
        ctrl = mt.Controller(
            mt.LinearModel(a, b, c), p.horizon, p.ts, qy, qu, qf=qf, targets=targets
        )
        x = np.zeros(a.shape[0])
        for _ in range(3000):
            x = a @ x + b @ ctrl.step(x, w)
        finals[targets] = (c @ x)[0]
    assert abs(finals[True] - 0.2) <= 1e-6 * 0.2
    assert abs(finals[False] - 0.2) > 1e-3  # the issue: 0.1948


# --------------------------------------------------------------------------- (d) errors, pickling
def _servo_ctrl(**kw):
    p, a, b, c = servo()
    return mt.Controller(mt.LinearModel(a, b, c), 10, p.ts, np.eye(1), np.eye(1), **kw)


@pytest.mark.parametrize(
    "kw, name",
    [
        ({"disturbance": "inputs"}, "disturbance"),
        ({"disturbance": 3}, "disturbance"),
        ({"disturbance": (np.zeros((2, 1)), np.zeros((1, 1)))}, "bd"),
        ({"disturbance": (np.zeros((3, 1)), np.zeros((2, 1)))}, "cd"),
        ({"disturbance": (np.zeros((3, 0)), np.zeros((1, 0)))}, "disturbance"),
        ({"disturbance": (np.full((3, 1), np.nan), np.zeros((1, 1)))}, "bd"),
        ({"disturbance": "input", "targets": False}, "targets"),
    ],
)
def test_bad_disturbance_arguments_name_themselves(kw, name):
    with pytest.raises((ValueError, TypeError), match=name):
        _servo_ctrl(**kw)


def test_bad_d_names_itself_and_changes_nothing():
    ctrl = _servo_ctrl(disturbance="input")
    ctrl.step(np.zeros(3), np.ones(1), d=np.array([0.1]))
    before = pickle.dumps(ctrl)
    with pytest.raises(ValueError, match="d"):
        ctrl.step(np.zeros(3), np.ones(1), d=np.zeros(2))
    assert pickle.dumps(ctrl) == before
    with pytest.raises(ValueError, match="d: the controller has no disturbance model"):
        _servo_ctrl().step(np.zeros(3), np.ones(1), d=np.zeros(1))
    held = _servo_ctrl(disturbance="input", on_invalid="hold")
    held.step(np.zeros(3), np.ones(1), d=np.array([np.nan]))
    assert held.status == "held"


@pytest.mark.parametrize("how", ["pickle", "deepcopy"])
def test_pickle_continues_bit_identically(how):
    ctrl = _servo_ctrl(disturbance="output", qdu=np.eye(1), u_min=-1, u_max=1)
    rng = np.random.default_rng(3)
    for _ in range(5):
        ctrl.step(rng.standard_normal(3) * 0.1, np.ones(1), d=rng.standard_normal(1) * 0.1)
    twin = pickle.loads(pickle.dumps(ctrl)) if how == "pickle" else copy.deepcopy(ctrl)
    assert twin.disturbance == "output" and twin.targets and twin.nd == 1
    np.testing.assert_array_equal(twin.x_target, ctrl.x_target)
    for _ in range(5):
        x, d = rng.standard_normal(3) * 0.1, rng.standard_normal(1) * 0.1
        np.testing.assert_array_equal(ctrl.step(x, np.ones(1), d=d), twin.step(x, np.ones(1), d=d))


def test_attributes_without_a_disturbance_model():
    ctrl = _servo_ctrl()
    assert ctrl.disturbance is None and ctrl.nd == 0 and not ctrl.targets
    ctrl.step(np.zeros(3), np.ones(1))
    assert not ctrl.x_target.any() and not ctrl.u_target.any()
    pair = _servo_ctrl(disturbance=(np.ones((3, 1)), np.zeros((1, 1))))
    bd, cd = pair.disturbance
    assert bd.shape == (3, 1) and cd.shape == (1, 1) and pair.nd == 1
