"""``step(prediction_error=)``: the tuning takes ``e_k`` from the caller (e.g. a Kalman filter's
innovation) instead of forming it from the measured state (issue 15)."""

from __future__ import annotations

import mpctune as mt
import numpy as np
import pytest
from mpctune import reference as ref

BACKENDS = pytest.mark.parametrize("be", [mt, ref], ids=["core", "twin"])


def _system(be):
    a = np.array([[1.0, 0.1], [0.0, 1.0]])
    b = np.array([[0.005], [0.1]])
    return be.LinearModel(a, b, np.array([[1.0, 0.0]]))


def _ctrl(be, **kw):
    tuning = be.CovarianceTuning(half_time=3.0, phi=1e4, initial_dispersion=10.0)
    return be.Controller(_system(be), 8, 0.1, np.eye(1), 1e-2 * np.eye(1), tuning=tuning, **kw)


@BACKENDS
def test_giving_the_controllers_own_error_changes_nothing(be):
    """From the second step on, passing the error the controller forms itself is bit-identical."""
    rng = np.random.default_rng(0)
    own, given = _ctrl(be), _ctrl(be)
    x = np.zeros(2)
    model = _system(be)
    for k in range(40):
        xm = x + rng.normal(0, 0.01, 2)
        u1 = own.step(xm, np.ones(1))
        u2 = given.step(xm, np.ones(1), prediction_error=own.prediction_error if k else None)
        assert np.array_equal(u1, u2)
        assert np.array_equal(own.covariance, given.covariance)
        x = model.a @ x + model.b @ u1


@BACKENDS
def test_a_given_error_drives_the_filter_from_the_first_step(be):
    ctrl = _ctrl(be)
    ctrl.step(np.zeros(2), np.ones(1), prediction_error=[0.0])
    # C̃_1 = λ d₀ (one step of forgetting with a zero error), not d₀ as without a given error
    lam = 2 ** (-1 / 3.0)
    assert ctrl.covariance[0, 0] == pytest.approx(lam * 10.0, rel=1e-14)
    big = _ctrl(be)
    big.step(np.zeros(2), np.ones(1), prediction_error=[1.0])
    assert big.covariance[0, 0] > ctrl.covariance[0, 0]
    assert big.qy[0, 0] < ctrl.qy[0, 0]


def test_core_and_twin_agree_with_a_kalman_innovation():
    """Output feedback: x̂ from the filter, e_k its innovation, core and twin to 1e-10."""
    rng = np.random.default_rng(3)
    noise = rng.normal(0, 0.01, (60, 1))
    noise[20:30] *= 10  # a burst
    out = {}
    for be in (mt, ref):
        model = _system(be)
        kf = be.KalmanFilter(model, 0.1, 1e-6 * np.eye(2), 1e-4 * np.eye(1))
        ctrl = _ctrl(be)
        x, u, us, qys = np.zeros(2), np.zeros(1), [], []
        for k in range(60):
            x_hat = kf.update(model.c @ x + noise[k], u)
            u = ctrl.step(x_hat, np.ones(1), prediction_error=kf.innovation)
            us.append(u.copy())
            qys.append(ctrl.qy[0, 0])
            x = model.a @ x + model.b @ u
        out[be.__name__] = (np.array(us), np.array(qys))
    (u_c, q_c), (u_t, q_t) = out["mpctune"], out["mpctune.reference"]
    assert np.allclose(u_c, u_t, rtol=1e-10, atol=1e-13)
    assert np.allclose(q_c, q_t, rtol=1e-10)
    assert q_c[29] < 0.2 * q_c[19]  # the burst in the innovations lowers Qy


@BACKENDS
def test_bad_prediction_error(be):
    ctrl = _ctrl(be)
    ctrl.step(np.zeros(2), np.ones(1))
    before = (ctrl.covariance.copy(), ctrl.prediction_error.copy())
    with pytest.raises(ValueError, match="prediction_error"):
        ctrl.step(np.zeros(2), np.ones(1), prediction_error=[0.0, 1.0])
    with pytest.raises(ValueError, match="prediction_error"):
        ctrl.step(np.zeros(2), np.ones(1), prediction_error=[np.nan])
    assert np.array_equal(ctrl.covariance, before[0])
    assert np.array_equal(ctrl.prediction_error, before[1])
    held = _ctrl(be, on_invalid="hold")
    held.step(np.zeros(2), np.ones(1))
    held.step(np.zeros(2), np.ones(1), prediction_error=[np.inf])
    assert held.status == "held"
