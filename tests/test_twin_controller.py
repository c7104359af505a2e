"""The Rust core (``mpctune``) against its NumPy twin (``mpctune.reference``) and oracles.

Every Rust-vs-reference comparison goes through the ``twin`` fixture (tests/conftest.py),
which asserts ``max|a − b| / max|b| <= rtol`` and records the largest deviation per
quantity; the ledger is printed in pytest's terminal summary.
"""

from __future__ import annotations

import itertools

import mpctune as mt
import numpy as np
import pytest
import scipy.linalg
from mpctune import reference as ref

RTOL = 1e-10  # Rust vs reference
STEPS = 40  # >= 30, so the tuning state matters
HORIZONS = (1, 2, 3, 5, 10, 20, 30)
SIZES = {"nu>ny": (5, 4, 3), "nu<ny": (5, 2, 3)}  # (nx, nu, ny)


def random_system(seed, nx, nu, ny, radius):
    """Random ``(A, B, C)`` with spectral radius ``radius``."""
    rng = np.random.default_rng(seed)
    a = rng.standard_normal((nx, nx))
    a *= radius / max(abs(np.linalg.eigvals(a)))
    return a, rng.standard_normal((nx, nu)), rng.standard_normal((ny, nx))


def spd(rng, n, scale=1.0):
    m = rng.standard_normal((n, n))
    return scale * (m @ m.T / n + 0.5 * np.eye(n))


def pair(a, b, c, horizon, qy, qu, *, tuning=None, **kw):
    """The same controller twice: (Rust, reference)."""
    out = []
    for lib in (mt, ref):
        tun = None if tuning is None else lib.CovarianceTuning(**tuning)
        out.append(lib.Controller(lib.LinearModel(a, b, c), horizon, 0.1, qy, qu, tuning=tun, **kw))
    return out


def compare_state(twin, rust, refc, tag="ctrl"):
    twin.close(f"{tag}.qy", rust.qy, refc.qy, RTOL)
    twin.close(f"{tag}.prediction", rust.prediction, refc.prediction, RTOL)
    twin.close(f"{tag}.prediction_error", rust.prediction_error, refc.prediction_error, RTOL)
    if refc.covariance is None:
        assert rust.covariance is None
    else:
        twin.close(f"{tag}.covariance", rust.covariance, refc.covariance, RTOL)
    assert rust.status == refc.status


def run_sequence(twin, rust, refc, a, b, seed, steps=STEPS, tag="ctrl", **step_kw):
    """Closed loop on the (noisy) linear plant, driven by the reference's input.

    Both controllers see exactly the same measurements; u, qy, covariance, prediction and
    prediction error are compared at every step. Returns the Rust inputs (steps, nu).
    """
    rng = np.random.default_rng(seed)
    nx, ny, n = rust.nx, rust.ny, rust.horizon
    x = rng.standard_normal(nx)
    us = []
    for _ in range(steps):
        w = rng.standard_normal((n, ny))
        u_rust = rust.step(x, w, **step_kw)
        u_ref = refc.step(x, w, **step_kw)
        twin.close(f"{tag}.u", u_rust, u_ref, RTOL)
        compare_state(twin, rust, refc, tag)
        us.append(u_rust)
        x = a @ x + b @ u_ref + 0.1 * rng.standard_normal(nx)
        norm = np.linalg.norm(x)
        if norm > 10.0:  # keep an unstable loop (short horizons) bounded
            x *= 10.0 / norm
    return np.array(us)


TUNINGS = {
    "untuned": None,
    "precision": {"forgetting": 0.9, "phi": 2.0, "law": "precision"},
    "factor": {"half_time": 6.0, "phi": 0.5, "initial_dispersion": 10.0, "law": "factor"},
    "power": {
        "forgetting": 0.9,
        "phi": 2.0,
        "law": "power",
        "exponent": 0.3,
        "level": 0.5,
        "attack_half_time": 1.0,
        "min_dispersion": 0.2,
        "max_dispersion": 50.0,
    },
}


# ------------------------------------------------------------------ Rust vs reference
@pytest.mark.parametrize("solver", ["qr", "riccati"])
@pytest.mark.parametrize("horizon", HORIZONS)
@pytest.mark.parametrize("radius", [0.8, 1.2], ids=["stable", "unstable"])
@pytest.mark.parametrize("size", list(SIZES), ids=list(SIZES))
def test_linear_model_sequences(twin, size, radius, horizon, solver):
    nx, nu, ny = SIZES[size]
    seed = 1000 * horizon + int(10 * radius) + nu
    a, b, c = random_system(seed, nx, nu, ny, radius)
    rng = np.random.default_rng(seed + 1)
    qy, qu, qf = spd(rng, ny), spd(rng, nu, 0.1), spd(rng, nx, 0.5)
    for name, tuning in TUNINGS.items():
        for with_qf in (False, True):
            rust, refc = pair(
                a,
                b,
                c,
                horizon,
                qy,
                qu,
                tuning=tuning,
                solver=solver,
                qf=qf if with_qf else None,
            )
            run_sequence(twin, rust, refc, a, b, seed + 2, tag="ctrl")
            assert rust.solver == refc.solver == solver, name


@pytest.mark.parametrize("solver", ["qr", "riccati"])
def test_ltv_model_per_step(twin, solver):
    nx, nu, ny = 5, 4, 3
    a0, b0, c = random_system(7, nx, nu, ny, 1.0)
    rng = np.random.default_rng(8)
    # the constructor's model is deliberately different: a=, b= must win
    rust, refc = pair(
        0.5 * a0,
        b0,
        c,
        10,
        np.eye(ny),
        0.1 * np.eye(nu),
        tuning=TUNINGS["precision"],
        solver=solver,
    )
    x = rng.standard_normal(nx)
    for k in range(STEPS):
        ak = a0 + 0.1 * np.sin(0.3 * k) * rng.standard_normal((nx, nx))
        bk = b0 * (1.0 + 0.2 * np.cos(0.2 * k))
        w = rng.standard_normal((10, ny))
        u_rust = rust.step(x, w, a=ak, b=bk)
        u_ref = refc.step(x, w, a=ak, b=bk)
        twin.close("ltv.u", u_rust, u_ref, RTOL)
        compare_state(twin, rust, refc, "ltv")
        x = ak @ x + bk @ u_ref + 0.05 * rng.standard_normal(nx)
        x *= min(1.0, 10.0 / np.linalg.norm(x))


@pytest.mark.parametrize("solver", ["qr", "riccati"])
def test_u_prev_and_clipping(twin, solver):
    nx, nu, ny = 5, 4, 3
    a, b, c = random_system(11, nx, nu, ny, 1.2)
    u_min, u_max = np.array([-0.3, -0.2, -1.0, -0.1]), np.array([0.3, 0.5, 0.1, 0.1])
    rust, refc = pair(
        a,
        b,
        c,
        8,
        np.eye(ny),
        0.01 * np.eye(nu),
        tuning=TUNINGS["factor"],
        solver=solver,
        u_min=u_min,
        u_max=u_max,
    )
    rng = np.random.default_rng(12)
    x = rng.standard_normal(nx)
    clipped = 0
    u_last = np.zeros(nu)
    for k in range(STEPS):
        w = rng.standard_normal((8, ny))
        # the "actually applied" previous input (e.g. after an actuator fault)
        up = None if k == 0 else 0.7 * u_last + 0.01 * rng.standard_normal(nu)
        u_rust = rust.step(x, w, u_prev=up)
        u_ref = refc.step(x, w, u_prev=up)
        twin.close("clip.u", u_rust, u_ref, RTOL)
        compare_state(twin, rust, refc, "clip")
        assert np.all(u_rust >= u_min) and np.all(u_rust <= u_max)
        clipped += int(np.any(u_rust == u_min) or np.any(u_rust == u_max))
        u_last = u_rust
        x = a @ x + b @ (u_ref if up is None else up) + 0.05 * rng.standard_normal(nx)
        x *= min(1.0, 10.0 / np.linalg.norm(x))
    assert clipped > STEPS // 4  # the bounds were active


def test_scalar_bounds_broadcast(twin):
    a, b, c = random_system(13, 4, 3, 2, 0.8)
    rust, refc = pair(a, b, c, 5, np.eye(2), 1e-3 * np.eye(3), u_min=-0.05, u_max=0.05)
    run_sequence(twin, rust, refc, a, b, 14, tag="clip")


@pytest.mark.parametrize("solver", ["qr", "riccati"])
def test_hold_on_invalid_then_recover(twin, solver):
    nx, nu, ny = 5, 4, 3
    a, b, c = random_system(21, nx, nu, ny, 0.8)
    rust, refc = pair(
        a,
        b,
        c,
        6,
        np.eye(ny),
        0.1 * np.eye(nu),
        tuning=TUNINGS["precision"],
        solver=solver,
        on_invalid="hold",
    )
    rng = np.random.default_rng(22)
    x = rng.standard_normal(nx)
    for k in range(STEPS):
        w = rng.standard_normal((6, ny))
        xm = x.copy()
        if k in (15, 16):
            xm[2] = np.nan  # two invalid samples in the middle
        if k == 25:
            w[3, 1] = np.inf
        u_rust = rust.step(xm, w)
        u_ref = refc.step(xm, w)
        twin.close("hold.u", u_rust, u_ref, RTOL)
        compare_state(twin, rust, refc, "hold")
        expected = "held" if k in (15, 16, 25) else "ok"
        assert rust.status == expected, k
        if k in (17, 26):  # first valid step after a gap: no prediction error
            assert not rust.prediction_error.any()
        x = a @ x + b @ u_ref + 0.05 * rng.standard_normal(nx)
    with pytest.raises(ValueError, match=r"x"):
        pair(a, b, c, 6, np.eye(ny), 0.1 * np.eye(nu))[0].step(np.full(nx, np.nan), np.zeros(ny))


@pytest.mark.parametrize("solver", ["qr", "riccati"])
def test_reset(twin, solver):
    a, b, c = random_system(31, 5, 2, 3, 1.2)
    rust, refc = pair(
        a, b, c, 10, np.eye(3), 0.1 * np.eye(2), tuning=TUNINGS["precision"], solver=solver
    )
    first = run_sequence(twin, rust, refc, a, b, 32, steps=35, tag="reset")
    assert rust.status == "ok" and rust.prediction_error.any()
    for ctrl in (rust, refc):
        ctrl.reset()
    np.testing.assert_array_equal(rust.covariance, 100.0 * np.eye(3))
    np.testing.assert_array_equal(rust.qy, np.eye(3))
    assert not rust.prediction_error.any() and not rust.prediction.any()
    compare_state(twin, rust, refc, "reset")
    second = run_sequence(twin, rust, refc, a, b, 32, steps=35, tag="reset")
    np.testing.assert_array_equal(first, second)  # bit-identical replay


def test_constant_reference_row(twin):
    a, b, c = random_system(41, 5, 4, 3, 0.8)
    rust, refc = pair(a, b, c, 7, np.eye(3), 0.1 * np.eye(4), tuning=TUNINGS["factor"])
    rng = np.random.default_rng(42)
    for _ in range(5):
        x, w = rng.standard_normal(5), rng.standard_normal(3)
        twin.close("ctrl.u", rust.step(x, w), refc.step(x, w), RTOL)
        twin.close("ctrl.u", rust.step(x, np.tile(w, (7, 1))), refc.step(x, w), RTOL)
        compare_state(twin, rust, refc)


def test_calibrate_phi_twin(twin):
    e = np.random.default_rng(43).standard_normal((200, 3)) * [1e-3, 2e-3, 5e-4]
    twin.close("calibrate_phi", mt.calibrate_phi(e), ref.calibrate_phi(e), 1e-12)
    t1, t2 = mt.CovarianceTuning(half_time=9.55), ref.CovarianceTuning(half_time=9.55)
    twin.close("tuning.forgetting", t1.forgetting, t2.forgetting, 1e-15)
    twin.close("tuning.half_time", t1.half_time, t2.half_time, 1e-12)


# ------------------------------------------------------------ QR vs Riccati (Rust only)
@pytest.mark.parametrize("horizon", HORIZONS)
@pytest.mark.parametrize("radius", [0.8, 1.2], ids=["stable", "unstable"])
@pytest.mark.parametrize("size", list(SIZES), ids=list(SIZES))
def test_rust_qr_equals_riccati(twin, size, radius, horizon):
    nx, nu, ny = SIZES[size]
    a, b, c = random_system(500 + horizon, nx, nu, ny, radius)
    rng = np.random.default_rng(501 + horizon)
    qy, qu, qf = spd(rng, ny), spd(rng, nu, 0.1), spd(rng, nx, 0.5)
    for tuning in TUNINGS.values():
        for with_qf in (False, True):
            ctrls = [
                mt.Controller(
                    mt.LinearModel(a, b, c),
                    horizon,
                    0.1,
                    qy,
                    qu,
                    tuning=None if tuning is None else mt.CovarianceTuning(**tuning),
                    solver=solver,
                    qf=qf if with_qf else None,
                )
                for solver in ("qr", "riccati")
            ]
            x = rng.standard_normal(nx)
            for _ in range(30):
                w = rng.standard_normal((horizon, ny))
                u_qr, u_ric = (ctrl.step(x, w) for ctrl in ctrls)
                twin.close("oracle:rust qr vs riccati u", u_qr, u_ric, 1e-9)
                twin.close(
                    "oracle:rust qr vs riccati prediction",
                    ctrls[0].prediction,
                    ctrls[1].prediction,
                    1e-9,
                )
                twin.close("oracle:rust qr vs riccati qy", ctrls[0].qy, ctrls[1].qy, 1e-9)
                x = a @ x + b @ u_ric + 0.1 * rng.standard_normal(nx)
                x *= min(1.0, 10.0 / np.linalg.norm(x))


# ---------------------------------------------------------------- outside oracles
def stacked_lstsq(a, b, c, x, w, qy, qu, horizon):
    """``scipy.linalg.lstsq`` on ``[(I⊗Sy) G; I⊗Su] u ≈ [(I⊗Sy)(w − f); 0]`` (Cholesky)."""
    _nx, nu, ny = a.shape[0], b.shape[1], c.shape[0]
    f = np.concatenate([c @ np.linalg.matrix_power(a, i) @ x for i in range(1, horizon + 1)])
    g = np.zeros((horizon * ny, horizon * nu))
    for i in range(horizon):
        for j in range(i + 1):
            g[i * ny : (i + 1) * ny, j * nu : (j + 1) * nu] = (
                c @ np.linalg.matrix_power(a, i - j) @ b
            )
    sy = np.linalg.cholesky(qy).T  # upper: SyᵀSy = Qy
    su = np.linalg.cholesky(qu).T
    eye = np.eye(horizon)
    m = np.vstack([np.kron(eye, sy) @ g, np.kron(eye, su)])
    r = np.concatenate([np.kron(eye, sy) @ (w.reshape(-1) - f), np.zeros(horizon * nu)])
    u, *_ = scipy.linalg.lstsq(m, r)
    return u.reshape(horizon, nu), (f + g @ u).reshape(horizon, ny)


@pytest.mark.parametrize("solver", ["qr", "riccati"])
@pytest.mark.parametrize("horizon", HORIZONS)
@pytest.mark.parametrize("size", list(SIZES), ids=list(SIZES))
def test_first_step_against_lstsq(twin, size, horizon, solver):
    nx, nu, ny = SIZES[size]
    for radius in (0.8, 1.2):
        a, b, c = random_system(700 + horizon, nx, nu, ny, radius)
        rng = np.random.default_rng(701 + horizon)
        qy, qu = spd(rng, ny), spd(rng, nu, 0.1)
        x, w = rng.standard_normal(nx), rng.standard_normal((horizon, ny))
        u_seq, y_hat = stacked_lstsq(a, b, c, x, w, qy, qu, horizon)
        ctrl = mt.Controller(mt.LinearModel(a, b, c), horizon, 0.1, qy, qu, solver=solver)
        twin.close("oracle:lstsq u0", ctrl.step(x, w), u_seq[0], 1e-9)
        twin.close("oracle:lstsq prediction", ctrl.prediction, y_hat, 1e-9)
        # tuned first step: no error yet, Qy = C̃_0⁻¹ = I / d₀ ("precision")
        tuned = mt.Controller(
            mt.LinearModel(a, b, c),
            horizon,
            0.1,
            qy,
            qu,
            solver=solver,
            tuning=mt.CovarianceTuning(0.93, initial_dispersion=4.0),
        )
        u_seq, _ = stacked_lstsq(a, b, c, x, w, np.eye(ny) / 4.0, qu, horizon)
        twin.close("oracle:lstsq u0", tuned.step(x, w), u_seq[0], 1e-9)
        np.testing.assert_allclose(tuned.qy, np.eye(ny) / 4.0, rtol=1e-14)


def dlqr_case(seed, radius):
    control = pytest.importorskip("control")
    nx, nu, ny = 4, 2, 3
    a, b, c = random_system(seed, nx, nu, ny, radius)
    rng = np.random.default_rng(seed + 1)
    qy, qu = spd(rng, ny), spd(rng, nu, 0.1)
    q = c.T @ qy @ c
    k_lqr, p_dare, _ = control.dlqr(a, b, 0.5 * (q + q.T), qu)
    return a, b, c, qy, qu, np.asarray(k_lqr), np.asarray(p_dare)


def rust_gain(a, b, c, qy, qu, horizon, qf, solver):
    """``K_N`` of ``u_0 = −K_N x`` (w = 0), column by column from unit states."""
    nx, ny = a.shape[0], c.shape[0]
    cols = []
    for i in range(nx):
        ctrl = mt.Controller(mt.LinearModel(a, b, c), horizon, 0.1, qy, qu, qf=qf, solver=solver)
        cols.append(-ctrl.step(np.eye(nx)[i], np.zeros(ny)))
    return np.array(cols).T


@pytest.mark.parametrize("solver", ["qr", "riccati"])
@pytest.mark.parametrize("radius", [0.8, 1.2], ids=["stable", "unstable"])
def test_dlqr_with_dare_terminal(twin, radius, solver):
    a, b, c, qy, qu, k_lqr, p_dare = dlqr_case(800, radius)
    qf = p_dare - c.T @ qy @ c  # the stage cost at x_{k+N} is already in the criterion
    qf = 0.5 * (qf + qf.T)
    rng = np.random.default_rng(801)
    for horizon in HORIZONS:
        k_n = rust_gain(a, b, c, qy, qu, horizon, qf, solver)
        twin.close(f"oracle:dlqr K (DARE terminal, {solver})", k_n, k_lqr, 1e-8)
        ctrl = mt.Controller(mt.LinearModel(a, b, c), horizon, 0.1, qy, qu, qf=qf, solver=solver)
        x = rng.standard_normal(4)
        twin.close(
            f"oracle:dlqr u0 (DARE terminal, {solver})", ctrl.step(x, np.zeros(3)), -k_lqr @ x, 1e-8
        )


@pytest.mark.parametrize("solver", ["qr", "riccati"])
@pytest.mark.parametrize("radius", [0.8, 1.2], ids=["stable", "unstable"])
def test_gain_converges_to_dlqr_with_zero_terminal(radius, solver):
    a, b, c, qy, qu, k_lqr, _ = dlqr_case(900, radius)
    errs = [
        np.linalg.norm(rust_gain(a, b, c, qy, qu, n, None, solver) - k_lqr) / np.linalg.norm(k_lqr)
        for n in (1, 2, 5, 10, 20, 40, 80)
    ]
    assert errs[-1] < 1e-8, errs
    assert errs[-1] < 1e-3 * errs[0], errs
    # monotone up to round-off once the tail is geometric
    assert all(e2 <= e1 * 1.01 + 1e-12 for e1, e2 in itertools.pairwise(errs[2:])), errs


def test_memory_order_and_dtype_do_not_matter():
    """C order, F order, strided views, int and float32 arrays, lists: the same u bit for bit."""
    rng = np.random.default_rng(77)
    a, b, c = rng.standard_normal((4, 4)) * 0.4, rng.standard_normal((4, 2)), np.eye(4)[:3]
    qy, qu = np.diag([1.0, 2.0, 3.0]), np.diag([0.1, 0.2])
    x, w = rng.standard_normal(4), rng.standard_normal((5, 3))

    def run(conv):
        ctrl = mt.Controller(
            mt.LinearModel(conv(a), conv(b), conv(c)),
            5,
            0.1,
            conv(qy),
            conv(qu),
            tuning=mt.CovarianceTuning(0.9, phi=3.0),
        )
        return [ctrl.step(conv(x), conv(w)) for _ in range(3)]

    want = run(np.ascontiguousarray)
    for conv in (
        np.asfortranarray,
        lambda m: np.repeat(m, 2, axis=-1)[..., ::2],  # a strided view
        lambda m: m.tolist(),
    ):
        for got, ref_u in zip(run(conv), want, strict=True):
            assert np.array_equal(got, ref_u)
    ints = mt.Controller(
        mt.LinearModel(
            np.eye(2, dtype=int), np.ones((2, 1), dtype=np.int32), np.eye(2, dtype=np.float32)
        ),
        2,
        0.1,
        np.eye(2),
        np.eye(1),
    )
    floats = mt.Controller(
        mt.LinearModel(np.eye(2), np.ones((2, 1)), np.eye(2)), 2, 0.1, np.eye(2), np.eye(1)
    )
    assert np.array_equal(ints.step([1, 2], [0, 0]), floats.step([1.0, 2.0], [0.0, 0.0]))
