"""The NumPy reference (``mpctune.reference``) against outside oracles.

scipy.linalg.lstsq on the stacked least squares, python-control's ``dlqr`` and scipy's
DARE for the Riccati form, hand-written loops for the covariance filter.
"""

import control
import numpy as np
import pytest
import scipy.linalg
from hypothesis import given, settings
from hypothesis import strategies as st

try:
    from mpctune import reference as ref
except ImportError:  # extension not built yet
    import pathlib
    import sys

    sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1] / "python" / "mpctune"))
    import reference as ref


# ---------------------------------------------------------------------------- helpers
def random_model(rng, nx, nu, ny, radius):
    """Random (A, B, C) with spectral radius of A equal to ``radius``."""
    a = rng.standard_normal((nx, nx))
    a *= radius / max(abs(np.linalg.eigvals(a)))
    b = rng.standard_normal((nx, nu))
    c = rng.standard_normal((ny, nx))
    return a, b, c


def random_spd(rng, n, scale=1.0, shift=0.1):
    m = rng.standard_normal((n, n))
    return scale * (m @ m.T / n + shift * np.eye(n))


def random_problem(seed, nx, nu, ny, radius, horizon, with_qf):
    rng = np.random.default_rng(seed)
    a, b, c = random_model(rng, nx, nu, ny, radius)
    x = rng.standard_normal(nx)
    w = rng.standard_normal((horizon, ny))
    qy = random_spd(rng, ny)
    qu = random_spd(rng, nu, scale=0.1)
    qf = random_spd(rng, nx) if with_qf else None
    return a, b, c, x, w, qy, qu, qf


def criterion(a, b, c, x, w, qy, qu, qf, u):
    """J of DESIGN §2.3 (+ terminal) by direct simulation."""
    j, xi = 0.0, np.asarray(x, float)
    for i in range(u.shape[0]):
        j += u[i] @ qu @ u[i]
        xi = a @ xi + b @ u[i]
        r = c @ xi - w[i]
        j += r @ qy @ r
    if qf is not None:
        j += xi @ qf @ xi
    return j


def rel_err(u, v):
    return np.linalg.norm(u - v) / max(np.linalg.norm(v), 1e-300)


SHAPES = [(4, 3, 2), (5, 2, 3), (3, 1, 1), (6, 4, 3)]  # (nx, nu, ny): nu>ny and nu<ny


# ------------------------------------------------------------------ prediction matrices
@pytest.mark.parametrize("horizon", [1, 2, 7])
def test_prediction_matrices_match_simulation(horizon):
    rng = np.random.default_rng(1)
    a, b, c = random_model(rng, 4, 3, 2, 1.1)
    x = rng.standard_normal(4)
    u = rng.standard_normal((horizon, 3))
    phi, g = ref.prediction_matrices(a, b, c, horizon)
    assert phi.shape == (horizon * 2, 4) and g.shape == (horizon * 2, horizon * 3)
    xi, y = x, []
    for i in range(horizon):
        xi = a @ xi + b @ u[i]
        y.append(c @ xi)
    np.testing.assert_allclose(phi @ x + g @ u.ravel(), np.concatenate(y), rtol=1e-12, atol=1e-12)
    a_n, gamma = ref.terminal_matrices(a, b, horizon)
    np.testing.assert_allclose(a_n @ x + gamma @ u.ravel(), xi, rtol=1e-12, atol=1e-12)
    # block upper triangle is zero
    for i in range(horizon):
        for j in range(i + 1, horizon):
            assert not g[2 * i : 2 * i + 2, 3 * j : 3 * j + 3].any()


# ------------------------------------------------------------------ QR vs scipy lstsq
@pytest.mark.parametrize("with_qf", [False, True])
@pytest.mark.parametrize("shape", SHAPES)
def test_solve_qr_matches_scipy_lstsq(shape, with_qf):
    nx, nu, ny = shape
    horizon = 8
    a, b, c, x, w, qy, qu, qf = random_problem(3, nx, nu, ny, 1.05, horizon, with_qf)
    # Independent stacked system, built with Cholesky factors (SᵀS = Q, S = Lᵀ).
    sy = np.linalg.cholesky(qy).T
    su = np.linalg.cholesky(qu).T
    rows_m, rows_r = [], []
    xs = [np.linalg.matrix_power(a, i) for i in range(horizon + 1)]
    for i in range(1, horizon + 1):  # output ŷ_{k+i}
        row = np.zeros((ny, horizon * nu))
        for j in range(i):
            row[:, j * nu : (j + 1) * nu] = c @ xs[i - 1 - j] @ b
        rows_m.append(sy @ row)
        rows_r.append(sy @ (w[i - 1] - c @ xs[i] @ x))
    for j in range(horizon):
        row = np.zeros((nu, horizon * nu))
        row[:, j * nu : (j + 1) * nu] = su
        rows_m.append(row)
        rows_r.append(np.zeros(nu))
    if with_qf:
        sf = np.linalg.cholesky(qf).T
        gam = np.hstack([xs[horizon - 1 - j] @ b for j in range(horizon)])
        rows_m.append(sf @ gam)
        rows_r.append(-sf @ xs[horizon] @ x)
    u_ls = scipy.linalg.lstsq(np.vstack(rows_m), np.concatenate(rows_r))[0].reshape(horizon, nu)
    u_qr = ref.solve_qr(a, b, c, x, w, qy, qu, qf)
    assert u_qr.shape == (horizon, nu)
    assert rel_err(u_qr, u_ls) < 1e-9
    # and it is a minimum of J
    j0 = criterion(a, b, c, x, w, qy, qu, qf, u_qr)
    rng = np.random.default_rng(0)
    for _ in range(5):
        du = 1e-3 * rng.standard_normal(u_qr.shape)
        assert criterion(a, b, c, x, w, qy, qu, qf, u_qr + du) > j0


# ------------------------------------------------------------------- QR vs Riccati
@pytest.mark.parametrize("with_qf", [False, True])
@pytest.mark.parametrize("radius", [0.8, 1.1])
@pytest.mark.parametrize("shape", SHAPES)
@pytest.mark.parametrize("horizon", [1, 2, 3, 5, 10, 20, 30])
def test_qr_and_riccati_agree(horizon, shape, radius, with_qf):
    args = random_problem(horizon * 7 + len(shape), *shape, radius, horizon, with_qf)
    u_qr = ref.solve_qr(*args)
    u_ric = ref.solve_riccati(*args)
    assert rel_err(u_ric, u_qr) < 1e-9


def test_qr_and_riccati_agree_semidefinite_qy():
    a, b, c, x, w, qy, qu, qf = random_problem(11, 5, 2, 3, 1.05, 12, True)
    qy = np.diag([1.0, 0.0, 2.0])  # one output not penalised
    u_qr = ref.solve_qr(a, b, c, x, w, qy, qu, qf)
    u_ric = ref.solve_riccati(a, b, c, x, w, qy, qu, qf)
    assert rel_err(u_ric, u_qr) < 1e-9


@settings(max_examples=60, deadline=None)
@given(
    seed=st.integers(0, 2**31),
    nx=st.integers(1, 6),
    nu=st.integers(1, 4),
    ny=st.integers(1, 4),
    horizon=st.integers(1, 30),
    radius=st.floats(0.3, 1.15),
    with_qf=st.booleans(),
)
def test_qr_and_riccati_agree_property(seed, nx, nu, ny, horizon, radius, with_qf):
    args = random_problem(seed, nx, nu, ny, radius, horizon, with_qf)
    u_qr = ref.solve_qr(*args)
    u_ric = ref.solve_riccati(*args)
    assert rel_err(u_ric, u_qr) < 1e-9


# ---------------------------------------------------------------- python-control dlqr
def _lqr_problem(seed, nx=4, nu=2, ny=2, radius=1.1):
    rng = np.random.default_rng(seed)
    a, b, c = random_model(rng, nx, nu, ny, radius)
    qy = random_spd(rng, ny)
    qu = random_spd(rng, nu, scale=0.5)
    q = c.T @ qy @ c
    q = 0.5 * (q + q.T)
    k, _, _ = control.dlqr(a, b, q, qu)
    p = scipy.linalg.solve_discrete_are(a, b, q, qu)
    p = 0.5 * (p + p.T)
    return a, b, c, qy, qu, np.asarray(k), p


@pytest.mark.parametrize("solver", ["qr", "riccati"])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_dare_terminal_gives_dlqr_gain_for_every_horizon(seed, solver):
    a, b, c, qy, qu, k, p = _lqr_problem(seed)
    qf = p - c.T @ qy @ c  # S_N such that Cᵀ Qy C + S_N = P_dare
    solve = ref.solve_qr if solver == "qr" else ref.solve_riccati
    x = np.random.default_rng(seed + 100).standard_normal(a.shape[0])
    for horizon in range(1, 21):
        w = np.zeros((horizon, c.shape[0]))
        u = solve(a, b, c, x, w, qy, qu, qf)
        np.testing.assert_allclose(u[0], -k @ x, rtol=1e-8, atol=1e-10)


@pytest.mark.parametrize("solver", ["qr", "riccati"])
def test_zero_terminal_gain_converges_to_dlqr(solver):
    a, b, c, qy, qu, k, _ = _lqr_problem(5, radius=1.05)
    solve = ref.solve_qr if solver == "qr" else ref.solve_riccati
    nx = a.shape[0]

    def gain(horizon):
        w = np.zeros((horizon, c.shape[0]))
        return -np.column_stack([solve(a, b, c, e, w, qy, qu)[0] for e in np.eye(nx)])

    errs = [np.linalg.norm(gain(n) - k) for n in (1, 5, 20, 80)]
    assert errs[-1] < 1e-8 * max(1.0, np.linalg.norm(k))
    assert errs[-1] < errs[1] < errs[0]


# ---------------------------------------------------------------- tuning: filter, laws
def test_filter_covariance_against_hand_loop():
    rng = np.random.default_rng(7)
    lam, phi, ny = 0.93, 2.5, 3
    cov = 100.0 * np.eye(ny)
    hand = [[100.0 if i == j else 0.0 for j in range(ny)] for i in range(ny)]
    for _ in range(50):
        e = rng.standard_normal(ny)
        cov = ref.filter_covariance(cov, e, lam, phi)
        hand = [
            [lam * hand[i][j] + (1 - lam) * phi * e[i] * e[j] for j in range(ny)] for i in range(ny)
        ]
    np.testing.assert_allclose(cov, np.array(hand), rtol=1e-13)


def test_controller_filter_against_hand_loop():
    """The tuned controller's C̃, e and Qy follow DESIGN §2.6 step by step."""
    rng = np.random.default_rng(8)
    a, b, c = random_model(rng, 4, 2, 2, 0.9)
    tuning = ref.CovarianceTuning(0.9, phi=3.0, initial_dispersion=50.0)
    ctrl = ref.Controller(
        ref.LinearModel(a, b, c), 5, 0.1, np.eye(2), 0.01 * np.eye(2), tuning=tuning
    )
    np.testing.assert_array_equal(ctrl.covariance, 50.0 * np.eye(2))
    cov, prev = 50.0 * np.eye(2), None
    x = rng.standard_normal(4)
    for _ in range(30):
        u = ctrl.step(x, np.zeros(2))
        if prev is None:
            e = np.zeros(2)
        else:
            e = c @ x - c @ (a @ prev[0] + b @ prev[1])
            cov = 0.9 * cov + 0.1 * 3.0 * np.outer(e, e)
        np.testing.assert_allclose(ctrl.prediction_error, e, atol=1e-14)
        np.testing.assert_allclose(ctrl.covariance, cov, rtol=1e-12)
        np.testing.assert_allclose(ctrl.qy, np.linalg.inv(cov), rtol=1e-9)
        prev = (x, u)
        x = a @ x + b @ u + 0.05 * rng.standard_normal(4)


def test_half_time_forgetting_equivalence():
    t = ref.CovarianceTuning(0.93)
    assert t.half_time == pytest.approx(9.5513, abs=1e-3)
    assert t.forgetting**t.half_time == pytest.approx(0.5, rel=1e-12)
    h = ref.CovarianceTuning(half_time=9.55)
    assert h.forgetting == pytest.approx(0.93, abs=1e-4)
    assert h.forgetting == pytest.approx(2.0 ** (-1 / 9.55), rel=1e-15)
    assert h.half_time == pytest.approx(9.55, rel=1e-12)
    assert ref.CovarianceTuning().forgetting == 0.93
    r = ref.CovarianceTuning(half_time=t.half_time)
    assert r.forgetting == pytest.approx(0.93, rel=1e-12)


@pytest.mark.parametrize("law", ["precision", "factor"])
def test_qy_spd_and_bounded_under_floor_with_zero_error(law):
    dmin = 1e-6
    tuning = ref.CovarianceTuning(0.93, law=law, min_dispersion=dmin)
    bound = 1.0 / dmin if law == "precision" else 1.0 / dmin**2
    # functions directly
    cov = 100.0 * np.eye(3)
    for _ in range(1000):
        cov = ref.filter_covariance(cov, np.zeros(3), 0.93, 1.0)
        qy = ref.penalisation(cov, law, dmin)
        ev = np.linalg.eigvalsh(qy)
        assert np.all(np.isfinite(qy)) and ev[0] > 0 and ev[-1] <= bound * (1 + 1e-12)
    assert np.all(np.diag(cov) < dmin)  # the floor did not alter C̃ itself
    np.testing.assert_allclose(cov, 100 * 0.93**1000 * np.eye(3), rtol=1e-10)
    # through the controller: A = B = 0 and x = 0 give e = 0 exactly
    model = ref.LinearModel(np.zeros((4, 4)), np.zeros((4, 2)), np.eye(3, 4))
    ctrl = ref.Controller(model, 3, 0.1, np.eye(3), np.eye(2), tuning=tuning)
    for _ in range(1000):
        ctrl.step(np.zeros(4), np.ones(3))
        ev = np.linalg.eigvalsh(ctrl.qy)
        assert ev[0] > 0 and ev[-1] <= bound * (1 + 1e-12)
    assert not ctrl.prediction_error.any()
    np.testing.assert_allclose(ctrl.qy, bound * np.eye(3), rtol=1e-12)


def test_laws_factor_is_precision_squared():
    rng = np.random.default_rng(9)
    for dmin in (0.0, 1e-9, 0.5):
        m = rng.standard_normal((3, 3))
        cov = m @ m.T + 0.01 * np.eye(3)
        cov[0, 1] += 0.2
        cov[1, 0] += 0.2
        qp = ref.penalisation(cov, "precision", dmin)
        qf = ref.penalisation(cov, "factor", dmin)
        np.testing.assert_allclose(qf, qp @ qp, rtol=1e-10)
        if dmin == 0.0:
            np.testing.assert_allclose(qp, np.linalg.inv(cov), rtol=1e-9)
        assert abs(qp[0, 1]) > 0  # full matrix, off-diagonals tuned


def test_calibrate_phi():
    rng = np.random.default_rng(10)
    e = rng.standard_normal((500, 3)) * [1e-3, 2e-3, 3e-3]
    phi = ref.calibrate_phi(e)
    assert phi == pytest.approx(3 / np.mean(np.sum(e**2, axis=1)), rel=1e-14)
    # with this phi the filtered covariance has unit mean eigenvalue
    cov = np.eye(3)
    for ek in e:
        cov = ref.filter_covariance(cov, ek, 0.99, phi)
    assert np.trace(cov) / 3 == pytest.approx(1.0, rel=0.3)
