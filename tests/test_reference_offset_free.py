"""Offset-free tracking in the NumPy twin (DESIGN §2.11, issue 24), against outside oracles.

Every expected value here comes from somewhere else than the code under test: a KKT system
solved with ``numpy.linalg.solve``, ``scipy.linalg.null_space`` + ``scipy.linalg.lstsq``, the
stacked least squares of the whole horizon built by hand (condensed ``f + G u`` with ``Bd d``
and ``Cd d``), OSQP, the closed form of an equilibrium, a plain Kalman filter on the augmented
model written out by hand, and the plant itself (the steady-state error of a closed loop).
"""

from __future__ import annotations

import pickle
import re

import mpctune.plants as plants
import numpy as np
import osqp
import pytest
import scipy.linalg
import scipy.sparse
from mpctune import reference as ref
from mpctune.reference._validate import MpctuneError, ShapeError

SERVO = plants.get("dc-servo")
A_S, B_S, C_S = SERVO.discrete_abc()
SERVO_MODEL = ref.LinearModel(A_S, B_S, C_S)
# The servo without its position (the CTMS motor *speed* model): stable, no integrator, so an
# output disturbance is observable on it (on the servo it is not: see test_kf_refuses_...).
A_W, B_W, C_W = A_S[1:, 1:], B_S[1:], np.array([[1.0, 0.0]])
SPEED_MODEL = ref.LinearModel(A_W, B_W, C_W)


def _chol(q):
    """An upper square root ``S`` (``SᵀS = Q``) by Cholesky: not the twin's eigen-factor."""
    return np.linalg.cholesky(q).T


def _condensed(a, b, c, bd, cd, d, x, n):
    """``ŷ = f + G u`` over the horizon, ``ŷ_i = C x_i + Cd d``, ``x⁺ = A x + B u + Bd d``,
    written out by hand (no twin code)."""
    nu, ny = b.shape[1], c.shape[0]
    f = np.zeros(n * ny)
    g = np.zeros((n * ny, n * nu))
    xi = np.array(x, dtype=float)
    for i in range(n):
        xi = a @ xi + bd @ d
        f[i * ny : (i + 1) * ny] = c @ xi + cd @ d
        for j in range(i + 1):
            g[i * ny : (i + 1) * ny, j * nu : (j + 1) * nu] = (
                c @ np.linalg.matrix_power(a, i - j) @ b
            )
    return f, g


def _rate_ls(a, b, c, bd, cd, d, x, w, qy, qdu, u_prev):
    """The stacked least squares ``‖M u − r‖²`` of ``Σ‖ŷ − w‖²_Qy + Σ‖Δu‖²_Qdu`` (``qu = 0``)."""
    n, nu = w.shape[0], b.shape[1]
    f, g = _condensed(a, b, c, bd, cd, d, x, n)
    sy, sdu = np.kron(np.eye(n), _chol(qy)), np.kron(np.eye(n), _chol(qdu))
    diff = np.eye(n * nu) - np.eye(n * nu, k=-nu)
    rhs_du = np.zeros(n * nu)
    rhs_du[:nu] = _chol(qdu) @ u_prev
    m = np.vstack([sy @ g, sdu @ diff])
    r = np.concatenate([sy @ (w.reshape(-1) - f), rhs_du])
    return m, r, f, g


# ------------------------------------------------------------------ (a) the steady-state targets
def test_targets_square_case_match_the_kkt_solve():
    """nx = 2, nu = ny = 1, a stable A: ``[A − I, B; C, 0] z = [−Bd d; w̄ − Cd d]`` is square."""
    a = np.array([[0.9, 0.2], [-0.1, 0.7]])
    b = np.array([[0.3], [1.0]])
    c = np.array([[1.0, 0.5]])
    bd, cd = np.array([[0.4, 0.0], [0.1, 1.0]]), np.array([[0.2, -0.3]])
    d, w_bar = np.array([0.7, -0.4]), np.array([1.3])
    ctrl = ref.Controller(ref.LinearModel(a, b, c), 6, 0.1, [[2.0]], [[0.5]], disturbance=(bd, cd))
    assert ctrl.nd == 2
    w = np.vstack([np.zeros((5, 1)), w_bar])  # the target follows the last row, w_{k+N}
    ctrl.step(np.array([0.1, -0.2]), w, d=d)
    kkt = np.block([[a - np.eye(2), b], [c, np.zeros((1, 1))]])
    z = np.linalg.solve(kkt, np.concatenate([-bd @ d, w_bar - cd @ d]))
    np.testing.assert_allclose(ctrl.x_target, z[:2], rtol=0, atol=1e-12)
    np.testing.assert_allclose(ctrl.u_target, z[2:], rtol=0, atol=1e-12)


def test_targets_more_outputs_than_inputs_are_the_weighted_least_squares():
    """ny = 2 > nu = 1: the output nearest ``w̄`` in the (untuned) ``qy`` norm, by KKT."""
    a = np.array([[0.8, 0.1], [0.0, 0.6]])
    b = np.array([[0.5], [1.0]])
    c = np.eye(2)
    qy = np.diag([1.0, 9.0])
    w_bar = np.array([1.0, -2.0])
    ctrl = ref.Controller(ref.LinearModel(a, b, c), 4, 0.1, qy, [[1.0]], disturbance="output")
    d = np.array([0.3, 0.1])
    ctrl.step(np.zeros(2), w_bar, d=d)
    # minimise ½‖C x + d − w̄‖²_Qy s.t. (A − I) x + B u = 0: the KKT system is square.
    cz = np.hstack([c, np.zeros((2, 1))])
    e = np.hstack([a - np.eye(2), b])
    kkt = np.block([[cz.T @ qy @ cz, e.T], [e, np.zeros((2, 2))]])
    rhs = np.concatenate([cz.T @ qy @ (w_bar - d), np.zeros(2)])
    z = np.linalg.solve(kkt, rhs)[:3]
    np.testing.assert_allclose(ctrl.x_target, z[:2], rtol=0, atol=1e-12)
    np.testing.assert_allclose(ctrl.u_target, z[2:], rtol=0, atol=1e-12)
    # and the weight matters: with qy = I the least squares lands elsewhere
    plain = ref.Controller(ref.LinearModel(a, b, c), 4, 0.1, np.eye(2), [[1.0]], targets=True)
    plain.step(np.zeros(2), w_bar - d)
    assert np.max(np.abs(plain.x_target - z[:2])) > 1e-3


def test_targets_more_inputs_than_outputs_are_the_least_norm_equilibrium():
    """nu = 2 > ny = 1 and an integrator (E rank-deficient): of the equilibria meeting w̄, the
    least ``‖(x_s, u_s)‖``, by ``scipy.linalg.null_space`` + ``lstsq`` and by the minimum-norm
    solution of the stacked equalities."""
    a = np.array([[1.0, 0.1, 0.0], [0.0, 0.9, 0.1], [0.0, 0.0, 0.5]])
    b = np.array([[0.0, 0.1], [0.2, 0.0], [1.0, 0.5]])
    c = np.array([[0.0, 1.0, 1.0]])
    ctrl = ref.Controller(ref.LinearModel(a, b, c), 5, 0.1, [[3.0]], np.eye(2), disturbance="input")
    d, w_bar = np.array([0.2, -0.1]), np.array([0.8])
    ctrl.step(np.zeros(3), w_bar, d=d)
    e = np.hstack([a - np.eye(3), b])
    cz = np.hstack([c, np.zeros((1, 2))])
    z_p = scipy.linalg.lstsq(e, -b @ d)[0]  # minimum norm (E is rank-deficient)
    nz = scipy.linalg.null_space(e)
    t = scipy.linalg.lstsq(cz @ nz, w_bar - cz @ z_p)[0]
    z = z_p + nz @ t
    np.testing.assert_allclose(np.concatenate([ctrl.x_target, ctrl.u_target]), z, atol=1e-12)
    stacked = scipy.linalg.lstsq(np.vstack([e, cz]), np.concatenate([-b @ d, w_bar]))[0]
    np.testing.assert_allclose(z, stacked, atol=1e-12)
    np.testing.assert_allclose(c @ ctrl.x_target, w_bar, atol=1e-12)  # offset-free


def test_servo_targets_have_the_closed_form():
    """The servo (integrator) with an input load ``d``: ``x_s = (w̄, 0, 0)``, ``u_s = −d``."""
    ctrl = ref.Controller(SERVO_MODEL, 10, SERVO.ts, np.eye(1), np.eye(1), disturbance="input")
    np.testing.assert_array_equal(ctrl.x_target, np.zeros(3))  # before the first step
    np.testing.assert_array_equal(ctrl.u_target, np.zeros(1))
    ctrl.step(np.zeros(3), [0.7], d=[0.5])
    np.testing.assert_allclose(ctrl.x_target, [0.7, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(ctrl.u_target, [-0.5], atol=1e-12)


# ------------------------------------------------------------------ (b) the first input
CASES = {
    # model, disturbance argument, (Bd, Cd) written out, d, x
    "servo-input": (SERVO_MODEL, "input", (B_S, np.zeros((1, 1))), [0.4], [0.2, -1.0, 0.5]),
    "speed-output": (SPEED_MODEL, "output", (np.zeros((2, 1)), np.eye(1)), [0.3], [1.5, 0.2]),
    "speed-matrix": (
        SPEED_MODEL,
        (np.array([[0.5], [-0.2]]), np.array([[0.7]])),
        (np.array([[0.5], [-0.2]]), np.array([[0.7]])),
        [-0.6],
        [0.4, 0.1],
    ),
}


def _case(name, n=8):
    model, dist, (bd, cd), d, x = CASES[name]
    t = np.arange(1, n + 1)[:, None]
    w = 1.0 + 0.1 * np.sin(t)  # a moving reference over the horizon
    return model, dist, bd, cd, np.array(d), np.array(x), w


@pytest.mark.parametrize("solver", ["qr", "riccati"])
@pytest.mark.parametrize("name", sorted(CASES))
def test_delta_u_only_first_input_is_the_stacked_least_squares(name, solver):
    """``qu = 0``, ``qdu > 0``: ``u_k`` and ``ŷ`` equal the hand-built least squares."""
    model, dist, bd, cd, d, x, w = _case(name)
    a, b, c = np.asarray(model.a), np.asarray(model.b), np.asarray(model.c)
    qy, qdu, u_prev = np.array([[4.0]]), np.array([[0.3]]), np.array([0.2])
    ctrl = ref.Controller(
        model, w.shape[0], 0.01, qy, np.zeros((1, 1)), qdu=qdu, disturbance=dist, solver=solver
    )
    u = ctrl.step(x, w, d=d, u_prev=u_prev)
    m, r, f, g = _rate_ls(a, b, c, bd, cd, d, x, w, qy, qdu, u_prev)
    u_ls = np.linalg.lstsq(m, r, rcond=None)[0]
    scale = 1.0 + np.max(np.abs(u_ls))
    np.testing.assert_allclose(u, u_ls[:1], rtol=0, atol=1e-9 * scale)
    np.testing.assert_allclose(ctrl.prediction.reshape(-1), f + g @ u_ls, rtol=0, atol=1e-9)


@pytest.mark.parametrize("name", sorted(CASES))
def test_first_input_under_a_box_matches_osqp(name):
    """Exact limits with a disturbance model: the first input of OSQP's solution."""
    model, dist, bd, cd, d, x, w = _case(name)
    a, b, c = np.asarray(model.a), np.asarray(model.b), np.asarray(model.c)
    qy, qu, qdu, u_prev = np.array([[50.0]]), np.array([[0.01]]), np.array([[0.3]]), np.zeros(1)
    n = w.shape[0]
    m, r, _, _ = _rate_ls(a, b, c, bd, cd, d, x, w, qy, qdu, u_prev)
    # the Qu term on u − u_s: u_s from the equilibrium written out (exact for these cases)
    u_unc = np.linalg.lstsq(m, r, rcond=None)[0]
    hi = 0.5 * float(np.max(u_unc)) + 0.5 * float(np.min(u_unc))  # cuts the unconstrained one
    ctrl = ref.Controller(
        model, n, 0.01, qy, qu, qdu=qdu, disturbance=dist, u_max=hi, limits="exact"
    )
    u = ctrl.step(x, w, d=d, u_prev=u_prev)
    u_s = ctrl.u_target
    # check u_s independently: an equilibrium of the augmented model with C x_s + Cd d = w̄
    x_s = ctrl.x_target
    np.testing.assert_allclose(a @ x_s + b @ u_s + bd @ d, x_s, atol=1e-12)
    np.testing.assert_allclose(c @ x_s + cd @ d, w[-1], atol=1e-12)
    su = np.kron(np.eye(n), _chol(qu))
    m_full = np.vstack([m, su])
    r_full = np.concatenate([r, su @ np.tile(u_s, n)])
    prob = osqp.OSQP()
    prob.setup(
        P=scipy.sparse.csc_matrix(2.0 * m_full.T @ m_full),
        q=-2.0 * m_full.T @ r_full,
        A=scipy.sparse.csc_matrix(np.eye(n)),
        l=np.full(n, -np.inf),
        u=np.full(n, hi),
        eps_abs=1e-12,
        eps_rel=1e-12,
        max_iter=200000,
        polishing=True,
        verbose=False,
    )
    res = prob.solve(raise_error=False)
    assert res.info.status == "solved"
    assert np.any(res.x >= hi - 1e-9)  # the box is active somewhere on the horizon
    np.testing.assert_allclose(u, res.x[:1], rtol=0, atol=1e-6 * (1.0 + abs(hi)))
    assert ctrl.status == "ok"


def test_clip_limits_clip_the_absolute_input():
    """``limits="clip"``: the unconstrained absolute ``u_0`` clipped into the box (the
    unconstrained one from the hand-built least squares, with a zero ``qu``)."""
    model, dist, bd, cd, d, x, w = _case("servo-input")
    a, b, c = (np.asarray(m) for m in (model.a, model.b, model.c))
    qy, qdu, u_prev = np.array([[4.0]]), np.array([[0.3]]), np.array([0.2])
    m, r, _, _ = _rate_ls(a, b, c, bd, cd, d, x, w, qy, qdu, u_prev)
    u0 = np.linalg.lstsq(m, r, rcond=None)[0][0]
    kw = dict(qdu=qdu, disturbance=dist, limits="clip")
    for lo, hi in ((u0 + 0.1, u0 + 1.0), (u0 - 1.0, u0 - 0.1), (u0 - 1.0, u0 + 1.0)):
        ctrl = ref.Controller(model, 8, 0.01, qy, [[0.0]], u_min=lo, u_max=hi, **kw)
        u = ctrl.step(x, w, d=d, u_prev=u_prev)
        np.testing.assert_allclose(u, [min(max(u0, lo), hi)], rtol=0, atol=1e-9)
    ctrl = ref.Controller(model, 8, 0.01, qy, [[0.0]], du_max=0.01, **kw)
    u = ctrl.step(x, w, d=d, u_prev=u_prev)
    assert abs(u0 - u_prev[0]) > 0.01
    np.testing.assert_allclose(u, u_prev + np.sign(u0 - u_prev) * 0.01, rtol=0, atol=1e-15)


# ------------------------------------------------------------------ (c) closed loops: no offset
T_LOOP, N_LOOP = 300, 10


def _servo_loop(plant_b, disturbance, load_size=0.5, output_offset=0.0, model=SERVO_MODEL, qd=1e-2):
    """The twin's output-feedback loop (zero noise, setpoint 1) with a step from halfway: an
    input load at the plant or an offset on the measured output; the last measured output."""
    a, b = np.asarray(model.a), np.asarray(model.b)
    nx = a.shape[0]
    plant = ref.LinearModel(a, plant_b, model.c)
    ctrl = ref.Controller(
        model, N_LOOP, SERVO.ts, 100.0 * np.eye(1), np.eye(1), disturbance=disturbance
    )
    kw = {} if disturbance is None else dict(disturbance=disturbance, qd=[[qd]])
    kf = ref.KalmanFilter(
        model, SERVO.ts, 1e-2 * b @ b.T + 1e-9 * np.eye(nx), [[1e-6]], steady=True, **kw
    )
    half = T_LOOP // 2
    load = np.zeros((T_LOOP, 1))
    load[half:] = load_size
    noise = np.zeros((T_LOOP, 1))
    noise[half:] = output_offset
    log = ref.closed_loop(
        plant,
        ctrl,
        np.ones((T_LOOP + N_LOOP, 1)),
        noise,
        estimator=kf,
        load=load,
        x0=np.zeros(nx),
    )
    assert log["y"].shape == (T_LOOP, 1) and log["x_hat"].shape == (T_LOOP, nx)
    assert log["d_hat"].shape == (T_LOOP, kf.nd)
    # the measured output at the end (the plant's, after the last input)
    return float((np.asarray(model.c) @ log["x"][-1])[0] + output_offset), log


def test_input_load_leaves_no_offset_with_an_input_disturbance_model():
    y_end, log = _servo_loop(B_S, "input")
    assert abs(y_end - 1.0) <= 1e-6
    np.testing.assert_allclose(log["d_hat"][-1], [0.5], atol=1e-6)  # the filter found the load
    np.testing.assert_allclose(log["u"][-1], [-0.5], atol=1e-6)  # and the controller cancels it


def test_input_load_leaves_an_offset_without_a_disturbance_model():
    """The failure issue 24 reports: the plain model settles away from the setpoint."""
    y_end, log = _servo_loop(B_S, None)
    assert log["d_hat"].shape == (T_LOOP, 0)
    assert abs(y_end - 1.0) > 0.01


def test_output_offset_leaves_no_offset_with_an_output_disturbance_model():
    """A constant offset on the measured output of the (stable) speed plant."""
    kw = dict(load_size=0.0, output_offset=0.2, model=SPEED_MODEL, qd=1.0)
    y_end, log = _servo_loop(B_W, "output", **kw)
    assert abs(y_end - 1.0) <= 1e-6
    np.testing.assert_allclose(log["d_hat"][-1], [0.2], atol=1e-6)
    y_plain, _ = _servo_loop(B_W, None, **kw)
    assert abs(y_plain - 1.0) > 0.01


def test_gain_mismatch_and_load_leave_no_offset_with_an_input_disturbance_model():
    """The plant's B is 1.3 × the model's (and the load still comes at halfway)."""
    y_end, _ = _servo_loop(1.3 * B_S, "input")
    assert abs(y_end - 1.0) <= 1e-6
    y_speed, _ = _servo_loop(1.3 * B_W, "input", load_size=0.1, model=SPEED_MODEL)
    assert abs(y_speed - 1.0) <= 1e-6
    y_plain, _ = _servo_loop(1.3 * B_W, None, load_size=0.1, model=SPEED_MODEL)
    assert abs(y_plain - 1.0) > 0.01


def test_closed_loop_many_is_closed_loop_per_seed_with_an_estimator():
    model = SERVO_MODEL
    b = np.asarray(model.b)
    ctrl = ref.Controller(model, 5, SERVO.ts, np.eye(1), np.eye(1), disturbance="input")
    kf = ref.KalmanFilter(
        model,
        SERVO.ts,
        1e-2 * b @ b.T + 1e-9 * np.eye(3),
        [[1e-6]],
        disturbance="input",
        qd=[[1e-2]],
    )
    std, w, load = np.full((20, 1), 1e-3), np.ones((25, 1)), np.full((20, 1), 0.1)
    logs = ref.closed_loop_many(model, ctrl, w, std, [3, 4], estimator=kf, load=load)
    one = ref.closed_loop(model, ctrl, w, noise_std=std, seed=4, estimator=kf, load=load)
    for key in one:
        np.testing.assert_array_equal(logs[1][key], one[key])
    assert kf.steps == 0 and ctrl.steps == 0  # both untouched (copies were driven)
    # the loop's equations, replayed by hand on fresh copies
    kf2, c2 = pickle.loads(pickle.dumps(kf)), pickle.loads(pickle.dumps(ctrl))
    noise = ref.measurement_noise(std, 4)
    x, u = np.array(one["x"][0]), np.zeros(1)
    for k in range(20):
        x_hat = kf2.update(np.asarray(model.c) @ x + noise[k], u)
        u = c2.step(x_hat, w[k + 1 : k + 6], d=kf2.d, prediction_error=kf2.innovation)
        np.testing.assert_array_equal(one["u"][k], u)
        np.testing.assert_array_equal(one["d_hat"][k], kf2.d)
        x = np.asarray(model.a) @ x + np.asarray(model.b) @ (u + load[k])
        np.testing.assert_array_equal(one["x"][k + 1], x)


@pytest.mark.parametrize("dist", [None, "input"])
def test_closed_loop_with_an_estimator_is_the_feedback_loop(dist):
    """The twin's loop and :func:`mpctune.loop.feedback_loop` (written apart) on the same
    twin objects: output feedback, a tuned controller, an input load, a disturbance model."""
    from mpctune.loop import feedback_loop

    b = np.asarray(SERVO_MODEL.b)
    tuning = ref.CovarianceTuning(0.5, phi=1e3)
    ctrl = ref.Controller(
        SERVO_MODEL, 6, SERVO.ts, np.eye(1), np.eye(1), tuning=tuning, disturbance=dist
    )
    kw = {} if dist is None else dict(disturbance=dist, qd=[[1e-2]])
    q = 1e-2 * b @ b.T + 1e-9 * np.eye(3)
    kf = ref.KalmanFilter(SERVO_MODEL, SERVO.ts, q, [[1e-6]], **kw)
    t_len = 30
    noise = 1e-3 * np.random.default_rng(8).standard_normal((t_len, 1))
    load = np.zeros((t_len, 1))
    load[10:] = 0.3
    w = np.ones((t_len + 7, 1))
    mine = ref.closed_loop(SERVO_MODEL, ctrl, w, noise, estimator=kf, load=load, x0=np.zeros(3))
    theirs = feedback_loop(SERVO_MODEL, ctrl, w, noise, estimator=kf, load=load)
    assert mine["d_hat"].shape == (t_len, ctrl.nd)
    keys = ("x", "u", "y", "x_hat", "qy", "covariance", "prediction_error", "d_hat")
    for key in keys if "d_hat" in theirs else keys[:-1]:
        np.testing.assert_allclose(mine[key], theirs[key], rtol=0, atol=1e-13, err_msg=key)
    if dist is not None:
        assert np.any(mine["d_hat"] != 0.0)


def test_a_filter_disturbance_is_not_passed_to_a_controller_without_one():
    """As :func:`mpctune.loop.feedback_loop`: the filter's ``d̂`` is then unused."""
    kf = _kf(disturbance="input", qd=np.eye(1))
    log = ref.closed_loop(
        SERVO_MODEL, _ctrl(), np.ones((10, 1)), np.zeros((6, 1)), estimator=kf, x0=np.zeros(3)
    )
    assert log["d_hat"].shape == (6, 0)


# ------------------------------------------------------------------ (d) targets and a DARE qf
def test_cart_pole_holds_the_cart_with_targets_and_a_dare_terminal_weight():
    cp = plants.get("cart-pole")
    a, b, c = cp.discrete_abc()
    model = ref.LinearModel(a, b, c)
    qy, qu, n, t_len = 100.0 * np.eye(2), np.eye(1), 20, 400
    qf = scipy.linalg.solve_discrete_are(a, b, c.T @ qy @ c, qu)
    w = np.tile([0.2, 0.0], (t_len + n, 1))
    ends = {}
    for targets in (True, False):
        ctrl = ref.Controller(model, n, cp.ts, qy, qu, qf=qf, targets=targets)
        log = ref.closed_loop(model, ctrl, w, np.zeros((t_len, 4)), x0=np.zeros(4))
        ends[targets] = log["x"][-1]
    assert abs(ends[True][0] - 0.2) <= 1e-6
    assert abs(ends[True][2]) <= 1e-6  # the pendulum upright
    assert abs(ends[False][0] - 0.2) > 1e-2  # the terminal weight pulls the cart to 0


# ------------------------------------------------------------------ (e) the augmented filter
def _augmented(a, b, c, bd, cd):
    nx, nu = b.shape
    nd = bd.shape[1]
    return ref.LinearModel(
        np.block([[a, bd], [np.zeros((nd, nx)), np.eye(nd)]]),
        np.vstack([b, np.zeros((nd, nu))]),
        np.hstack([c, cd]),
    )


@pytest.mark.parametrize("steady", [False, True])
@pytest.mark.parametrize("which", ["input", "matrix"])
def test_kalman_with_a_disturbance_is_the_filter_on_the_augmented_model(which, steady):
    a, b, c = A_S, B_S, C_S
    if which == "input":
        dist, bd, cd = "input", b, np.zeros((1, 1))
    else:
        bd, cd = np.array([[0.0], [0.3], [1.0]]), np.array([[0.5]])
        dist = (bd, cd)
    q, qd, r = 1e-2 * b @ b.T + 1e-6 * np.eye(3), np.array([[1e-3]]), np.array([[1e-4]])
    x0, d0 = np.array([0.1, 0.0, -0.2]), np.array([0.05])
    p0 = None if steady else np.diag([1.0, 2.0, 0.5, 3.0])
    kf = ref.KalmanFilter(
        SERVO_MODEL, SERVO.ts, q, r, x0=x0, p0=p0, steady=steady, disturbance=dist, qd=qd, d0=d0
    )
    plain = ref.KalmanFilter(
        _augmented(a, b, c, bd, cd),
        SERVO.ts,
        scipy.linalg.block_diag(q, qd),
        r,
        x0=np.concatenate([x0, d0]),
        p0=p0,
        steady=steady,
    )
    assert kf.nd == 1
    if isinstance(dist, str):
        assert kf.disturbance == dist
    else:
        assert all(np.array_equal(g, m) for g, m in zip(kf.disturbance, dist, strict=True))
    np.testing.assert_allclose(kf.gain, plain.gain, rtol=0, atol=1e-12)
    rng = np.random.default_rng(5)
    for _ in range(25):
        y, u = rng.normal(size=1), rng.normal(size=1)
        x_hat = kf.update(y, u)
        xi = plain.update(y, u)
        np.testing.assert_allclose(x_hat, xi[:3], rtol=0, atol=1e-12)
        np.testing.assert_allclose(kf.x, xi[:3], rtol=0, atol=1e-12)
        np.testing.assert_allclose(kf.d, xi[3:], rtol=0, atol=1e-12)
        np.testing.assert_allclose(kf.p, plain.p, rtol=0, atol=1e-12)
        np.testing.assert_allclose(kf.gain, plain.gain, rtol=0, atol=1e-12)
        np.testing.assert_allclose(kf.innovation, plain.innovation, rtol=0, atol=1e-12)
    again = pickle.loads(pickle.dumps(kf))
    y, u = np.array([0.3]), np.array([-0.1])
    np.testing.assert_array_equal(again.update(y, u), kf.update(y, u))
    np.testing.assert_array_equal(again.d, kf.d)


def test_kalman_without_a_disturbance_has_an_empty_d():
    kf = ref.KalmanFilter(SERVO_MODEL, SERVO.ts, np.eye(3), [[1.0]])
    assert kf.nd == 0 and kf.disturbance is None and kf.d.shape == (0,)
    assert kf.p.shape == (3, 3) and kf.gain.shape == (3, 1)


# ------------------------------------------------------------------ internal prediction error
def test_internal_prediction_error_is_the_augmented_models():
    """``e_k = C (x_k − A x_{k−1} − B u_{k−1} − Bd d_{k−1}) + Cd (d_k − d_{k−1})``, written out."""
    bd, cd = np.array([[0.5], [-0.2]]), np.array([[0.7]])
    tuning = ref.CovarianceTuning(0.9)
    ctrl = ref.Controller(
        SPEED_MODEL, 4, 0.01, np.eye(1), np.eye(1), tuning=tuning, disturbance=(bd, cd)
    )
    x0, d0, x1, d1 = np.array([0.3, -0.1]), np.array([0.2]), np.array([0.1, 0.4]), np.array([-0.5])
    u0 = ctrl.step(x0, [1.0], d=d0)
    ctrl.step(x1, [1.0], d=d1)
    e = C_W @ (x1 - A_W @ x0 - B_W @ u0 - bd @ d0) + cd @ (d1 - d0)
    np.testing.assert_allclose(ctrl.prediction_error, e, rtol=0, atol=1e-14)
    lam, phi = tuning.forgetting, tuning.phi
    cov = lam * tuning.initial_dispersion * np.eye(1) + (1 - lam) * phi * np.outer(e, e)
    np.testing.assert_allclose(ctrl.covariance, cov, rtol=1e-14)


# ------------------------------------------------------------------ pickling
def test_pickle_round_trip_continues_bit_identically():
    ctrl = ref.Controller(
        SERVO_MODEL, 6, SERVO.ts, np.eye(1), [[0.0]], qdu=[[1.0]], disturbance="input", u_max=2.0
    )
    for k in range(3):
        ctrl.step(np.array([0.1 * k, 0.0, 0.0]), [1.0], d=[0.3])
    again = pickle.loads(pickle.dumps(ctrl))
    assert again.disturbance == "input" and again.nd == 1
    np.testing.assert_array_equal(again.u_target, ctrl.u_target)
    np.testing.assert_array_equal(again.x_target, ctrl.x_target)
    x, d = np.array([0.5, 0.1, 0.0]), [0.35]
    np.testing.assert_array_equal(again.step(x, [1.0], d=d), ctrl.step(x, [1.0], d=d))
    np.testing.assert_array_equal(again.prediction_error, ctrl.prediction_error)


def test_old_payloads_load_without_a_disturbance_model():
    ctrl = ref.Controller(SERVO_MODEL, 6, SERVO.ts, np.eye(1), np.eye(1))
    ctrl.step(np.zeros(3), [1.0])
    fn, (payload,) = ctrl.__reduce__()
    for key in ("disturbance", "targets"):
        del payload["config"][key]
    for key in ("d_prev", "x_target", "u_target"):
        del payload["state"][key]
    old = fn(payload)
    assert old.disturbance is None and old.nd == 0
    np.testing.assert_array_equal(old.x_target, np.zeros(3))
    x = np.array([0.2, 0.1, 0.0])
    np.testing.assert_array_equal(old.step(x, [1.0]), ctrl.step(x, [1.0]))
    kf = ref.KalmanFilter(SERVO_MODEL, SERVO.ts, np.eye(3), [[1.0]])
    kf.update([0.1], [0.0])
    fn, (payload,) = kf.__reduce__()
    for key in ("disturbance", "qd", "d0"):
        del payload[key]
    del payload["state"]["d"]
    old_kf = fn(payload)
    np.testing.assert_array_equal(old_kf.update([0.2], [0.1]), kf.update([0.2], [0.1]))


# ------------------------------------------------------------------ (f) errors naming the argument
def _ctrl(**kw):
    return ref.Controller(SERVO_MODEL, 4, SERVO.ts, np.eye(1), kw.pop("qu", np.eye(1)), **kw)


QU_MESSAGE = re.escape(
    "qu: must be positive definite (or positive semi-definite with a positive definite qdu)"
)
CTOR_ERRORS = [
    ("dist-unknown", dict(disturbance="state"), MpctuneError, "disturbance"),
    ("dist-type", dict(disturbance=3), TypeError, "disturbance"),
    ("dist-triple", dict(disturbance=(B_S, np.zeros((1, 1)), 0)), TypeError, "disturbance"),
    ("dist-list", dict(disturbance=[B_S, np.zeros((1, 1))]), TypeError, "disturbance"),
    (
        "dist-bd-shape",
        dict(disturbance=(np.zeros((2, 1)), np.zeros((1, 1)))),
        ShapeError,
        "disturbance",
    ),
    (
        "dist-cd-shape",
        dict(disturbance=(np.zeros((3, 1)), np.zeros((1, 2)))),
        ShapeError,
        "disturbance",
    ),
    (
        "dist-nd-0",
        dict(disturbance=(np.zeros((3, 0)), np.zeros((1, 0)))),
        MpctuneError,
        "disturbance",
    ),
    (
        "dist-nan",
        dict(disturbance=(np.full((3, 1), np.nan), np.zeros((1, 1)))),
        MpctuneError,
        "disturbance",
    ),
    ("targets-off", dict(disturbance="input", targets=False), MpctuneError, "targets"),
    ("targets-type", dict(targets="yes"), TypeError, "targets"),
    ("qu-zero", dict(qu=np.zeros((1, 1))), MpctuneError, QU_MESSAGE),
    ("qu-zero-qdu-zero", dict(qu=np.zeros((1, 1)), qdu=np.zeros((1, 1))), MpctuneError, QU_MESSAGE),
    ("qu-neg-qdu", dict(qu=-np.eye(1), qdu=np.eye(1)), MpctuneError, "qu: must be positive"),
]


@pytest.mark.parametrize(
    "kw, cls, match", [c[1:] for c in CTOR_ERRORS], ids=[c[0] for c in CTOR_ERRORS]
)
def test_constructor_errors_name_the_argument(kw, cls, match):
    with pytest.raises(cls, match=f"^{match}"):
        _ctrl(**kw)


def test_attributes_without_and_with_a_disturbance_model():
    plain = _ctrl()
    assert plain.disturbance is None and plain.nd == 0 and plain.targets is False
    plain.step(np.array([0.3, 0.0, 0.0]), [1.0])
    np.testing.assert_array_equal(plain.x_target, np.zeros(3))  # no targets: x_s = 0, u_s = 0
    np.testing.assert_array_equal(plain.u_target, np.zeros(1))
    assert _ctrl(targets=True).targets is True and _ctrl(targets=True).nd == 0
    bd, cd = np.ones((3, 2)), np.zeros((1, 2))
    ctrl = _ctrl(disturbance=(bd, cd))
    assert ctrl.targets is True and ctrl.nd == 2
    got = ctrl.disturbance
    got[0][0, 0] = 7.0  # a copy
    np.testing.assert_array_equal(ctrl.disturbance[0], bd)
    assert _ctrl(disturbance="output").nd == 1 and _ctrl(disturbance="input").nd == 1


def test_zero_qu_with_a_definite_qdu_is_accepted():
    ctrl = _ctrl(qu=np.zeros((1, 1)), qdu=np.eye(1))
    assert np.all(np.isfinite(ctrl.step(np.zeros(3), [1.0])))


@pytest.mark.parametrize(
    "kw, d, cls",
    [
        (dict(), [0.1], MpctuneError),  # no disturbance model
        (dict(disturbance="input"), [0.1, 0.2], ShapeError),
        (dict(disturbance="input"), [np.nan], MpctuneError),
        (dict(disturbance="input"), "x", TypeError),
    ],
    ids=["no-model", "shape", "nan", "type"],
)
def test_step_d_errors_change_nothing(kw, d, cls):
    ctrl = _ctrl(**kw)
    ctrl.step(np.zeros(3), [1.0])
    before = pickle.dumps(ctrl)
    with pytest.raises(cls, match=r"^d"):
        ctrl.step(np.ones(3), [1.0], d=d)
    assert pickle.dumps(ctrl) == before


def test_step_nan_d_is_an_invalid_measurement():
    ctrl = _ctrl(disturbance="input", on_invalid="hold")
    u0 = ctrl.step(np.zeros(3), [1.0], d=[0.1])
    held = ctrl.step(np.zeros(3), [1.0], d=[np.nan])
    assert ctrl.status == "held"
    np.testing.assert_array_equal(held, u0)


def _kf(**kw):
    return ref.KalmanFilter(
        kw.pop("model", SERVO_MODEL), SERVO.ts, np.eye(kw.pop("nx", 3)), [[1.0]], **kw
    )


KF_ERRORS = [
    ("qd-missing", dict(disturbance="input"), MpctuneError, "qd"),
    ("qd-shape", dict(disturbance="input", qd=np.eye(2)), ShapeError, "qd"),
    ("qd-neg", dict(disturbance="input", qd=-np.eye(1)), MpctuneError, "qd"),
    ("qd-no-model", dict(qd=np.eye(1)), MpctuneError, "qd"),
    ("d0-shape", dict(disturbance="input", qd=np.eye(1), d0=[0.0, 0.0]), ShapeError, "d0"),
    ("d0-no-model", dict(d0=[0.0]), MpctuneError, "d0"),
    ("p0-not-augmented", dict(disturbance="input", qd=np.eye(1), p0=np.eye(3)), ShapeError, "p0"),
    ("dist-unknown", dict(disturbance="state", qd=np.eye(1)), MpctuneError, "disturbance"),
    # an output integrator on an integrating plant: the outputs cannot tell it from the position
    ("dist-unobservable", dict(disturbance="output", qd=np.eye(1)), MpctuneError, "disturbance"),
    (
        "dist-nd-above-ny",
        dict(disturbance=(np.zeros((3, 2)), np.eye(1, 2)), qd=np.eye(2)),
        MpctuneError,
        "disturbance",
    ),
]


@pytest.mark.parametrize(
    "kw, cls, match", [c[1:] for c in KF_ERRORS], ids=[c[0] for c in KF_ERRORS]
)
def test_kalman_errors_name_the_argument(kw, cls, match):
    with pytest.raises(cls, match=f"^{match}"):
        _kf(**kw)


def test_kalman_rank_test_accepts_the_observable_models():
    assert _kf(disturbance="input", qd=np.eye(1)).nd == 1
    assert _kf(model=SPEED_MODEL, nx=2, disturbance="output", qd=np.eye(1)).nd == 1


@pytest.mark.parametrize(
    "kw, cls, match",
    [
        (dict(load=np.zeros((5, 2))), ShapeError, "load"),
        (dict(load=np.zeros((4, 1))), ShapeError, "load"),
        (dict(load=np.full((5, 1), np.nan)), MpctuneError, "load"),
        (dict(estimator="kf"), TypeError, "estimator"),
        (dict(estimator="speed"), MpctuneError, "estimator"),
        (dict(estimator="nd"), MpctuneError, "estimator"),
        (dict(estimator="plain", noise=np.zeros((5, 3))), ShapeError, "noise"),
    ],
    ids=["load-cols", "load-rows", "load-nan", "est-type", "est-sizes", "est-nd", "noise-ny"],
)
def test_closed_loop_errors_name_the_argument(kw, cls, match):
    ctrl = _ctrl(disturbance="input") if kw.get("estimator") == "nd" else _ctrl()
    estimators = {
        "kf": "kf",
        "speed": _kf(model=SPEED_MODEL, nx=2),
        "nd": _kf(),  # the controller has a disturbance model, the filter none
        "plain": _kf(),
    }
    if "estimator" in kw:
        kw["estimator"] = estimators[kw["estimator"]]
    noise = kw.pop("noise", np.zeros((5, 3 if "estimator" not in kw else 1)))
    with pytest.raises(cls, match=f"^{match}"):
        ref.closed_loop(SERVO_MODEL, ctrl, np.ones((10, 1)), noise, x0=np.zeros(3), **kw)
