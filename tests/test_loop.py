"""``mpctune.loop.feedback_loop``: the loop a user runs, against the core's own closed loop."""

from __future__ import annotations

import mpctune as mt
import numpy as np
import pytest
from mpctune.loop import feedback_loop, loop_metrics


def model():
    return mt.LinearModel([[1.0, 0.1], [0.0, 1.0]], [[0.005], [0.1]], [[1.0, 0.0]])


def test_state_feedback_equals_the_cores_closed_loop():
    m, n = model(), 10
    tuning = mt.CovarianceTuning(level=2.0, law="power", exponent=0.125, phi=1e4, half_time=1.0)
    ctrl = mt.Controller(m, n, 0.1, np.eye(1), 1e-2 * np.eye(1), tuning=tuning, u_max=2.0)
    w = np.sign(np.sin(0.05 * np.arange(200 + n + 1)))[:, None]
    noise = np.asarray(mt.measurement_noise(np.full((200, 2), 0.01), 3))
    ours = feedback_loop(m, ctrl, w, noise)
    core = mt.closed_loop(m, ctrl, w, noise, x0=np.zeros(2))
    for key in ("x", "u", "qy", "covariance", "prediction_error", "w", "t"):
        np.testing.assert_allclose(ours[key], core[key], rtol=1e-13, atol=1e-15, err_msg=key)
    np.testing.assert_allclose(ours["x_hat"], core["x_meas"], rtol=1e-13)
    e, du = loop_metrics(ours)
    assert (e, du) == loop_metrics(core, c=m.c)


def test_output_feedback_runs_the_filter_and_feeds_its_innovation():
    m, n = model(), 10
    tuning = mt.CovarianceTuning(level=2.0, law="power", exponent=0.125, phi=1e4, half_time=1.0)
    ctrl = mt.Controller(m, n, 0.1, np.eye(1), 1e-2 * np.eye(1), tuning=tuning)
    kf = mt.KalmanFilter(m, 0.1, 1e-4 * np.eye(2), [[1e-4]], steady=True)
    w = np.ones((60 + n + 1, 1))
    noise = np.asarray(mt.measurement_noise(np.full((60, 1), 0.01), 4))
    log = feedback_loop(m, ctrl, w, noise, estimator=kf)
    # the same by hand
    c2 = mt.Controller(m, n, 0.1, np.eye(1), 1e-2 * np.eye(1), tuning=tuning)
    f2 = mt.KalmanFilter(m, 0.1, 1e-4 * np.eye(2), [[1e-4]], steady=True)
    x, u_prev = np.zeros(2), np.zeros(1)
    for k in range(60):
        x_hat = f2.update(m.c @ x + noise[k], u_prev)
        u = c2.step(x_hat, w[k + 1 : k + 1 + n], prediction_error=f2.innovation)
        np.testing.assert_array_equal(log["u"][k], u)
        np.testing.assert_array_equal(log["prediction_error"][k], f2.innovation)
        x, u_prev = m.a @ x + m.b @ u, u
    np.testing.assert_array_equal(log["x"][-1], x)


def test_a_load_enters_the_plant_input():
    m, n = model(), 5
    ctrl = mt.Controller(m, n, 0.1, np.eye(1), 1e-2 * np.eye(1))
    w = np.zeros((30 + n + 1, 1))
    load = np.full((30, 1), 0.5)
    log = feedback_loop(m, ctrl, w, np.zeros((30, 2)), load=load)
    x = log["x"]
    np.testing.assert_allclose(x[1:], x[:-1] @ m.a.T + (log["u"] + load) @ m.b.T, rtol=1e-14)


def test_bad_arguments_name_themselves():
    m, n = model(), 5
    ctrl = mt.Controller(m, n, 0.1, np.eye(1), 1e-2 * np.eye(1))
    w = np.zeros((20, 1))
    with pytest.raises(ValueError, match=r"^noise: expected \(T, 2\)"):
        feedback_loop(m, ctrl, w, np.zeros((10, 1)))
    with pytest.raises(ValueError, match=r"^load: expected \(10, 1\)"):
        feedback_loop(m, ctrl, w, np.zeros((10, 2)), load=np.zeros((9, 1)))
    with pytest.raises(ValueError, match=r"^reference: needs T \+ N \+ 1 = 16"):
        feedback_loop(m, ctrl, w[:12], np.zeros((10, 2)))
    with pytest.raises(ValueError, match=r"^plant: has nx, nu, ny = 1, 1, 1"):
        feedback_loop(([[1.0]], [[1.0]], [[1.0]]), ctrl, w, np.zeros((10, 1)))
    with pytest.raises(ValueError, match=r"^plant: the state diverged"):
        unstable = ([[1e80, 0.0], [0.0, 1e80]], m.b, m.c)
        feedback_loop(unstable, ctrl, w, np.zeros((10, 2)), x0=np.ones(2))
