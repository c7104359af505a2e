"""The core's ``closed_loop`` with output feedback and an input load (``estimator=``, ``load=``)
against the Python loop :func:`mpctune.loop.feedback_loop` on the DC servo of the plant suite,
with and without tuning and a disturbance model; ``closed_loop_many`` against single runs; the
arguments' errors."""

from __future__ import annotations

import copy

import mpctune as mt
import mpctune.plants as plants
import numpy as np
import pytest
from mpctune.loop import feedback_loop

SERVO = plants.get("dc-servo")
T = 300


def servo_setup(tuned, disturbance, offset_free=False):
    """The servo's model, controller (with ``disturbance="input"`` when ``offset_free``), a
    filter (with an input disturbance model when ``disturbance``), noise, a load step at T/3
    and the reference."""
    model = SERVO.model()
    tuning = mt.CovarianceTuning(half_time=10.0, phi=1.0 / SERVO.noise[0] ** 2) if tuned else None
    if offset_free:
        ctrl = mt.Controller(
            model, SERVO.horizon, SERVO.ts, np.eye(1), SERVO.qu * np.eye(1), tuning=tuning,
            disturbance="input",
        )  # fmt: skip
    else:
        ctrl = SERVO.controller(tuning=tuning)
    steady = SERVO.estimator()
    if disturbance:
        kf = mt.KalmanFilter(
            model, SERVO.ts, steady.q, steady.r, disturbance="input", qd=[[1.0]], p0=np.eye(4)
        )
    else:
        kf = mt.KalmanFilter(model, SERVO.ts, steady.q, steady.r)
    rng = np.random.default_rng(3)
    noise = SERVO.noise[0] * rng.standard_normal((T, 1))
    load = np.zeros((T, 1))
    load[T // 3 :] = SERVO.load[0]
    return model, ctrl, kf, noise, load, SERVO.reference()


def close(a, b, what):
    a, b = np.asarray(a), np.asarray(b)
    assert a.shape == b.shape, what
    scale = max(float(np.max(np.abs(b), initial=0.0)), 1e-300)
    err = float(np.max(np.abs(a - b), initial=0.0))
    assert err <= 1e-12 * scale, f"{what}: max |Δ| {err:e} vs max |·| {scale:e}"


CASES = [(False, False), (True, False), (True, True)]
CASE_IDS = ["plain-filter", "filter-with-d", "filter-and-controller-with-d"]


@pytest.mark.parametrize(("disturbance", "offset_free"), CASES, ids=CASE_IDS)
@pytest.mark.parametrize("tuned", [False, True], ids=["fixed", "tuned"])
def test_output_feedback_with_a_load_equals_feedback_loop(tuned, disturbance, offset_free):
    model, ctrl, kf, noise, load, reference = servo_setup(tuned, disturbance, offset_free)
    x0 = np.zeros(3)
    log = mt.closed_loop(model, ctrl, reference, noise, estimator=kf, load=load, x0=x0)
    want = feedback_loop(
        model, copy.deepcopy(ctrl), reference, noise, estimator=copy.deepcopy(kf), load=load, x0=x0
    )
    keys = ("t", "x", "u", "x_hat", "y", "qy", "covariance", "prediction_error", "w")
    for key in keys:
        close(log[key], want[key], key)
    if "d_hat" in want:  # feedback_loop logs the d given to the controller (DESIGN §2.11)
        close(log["d_hat"], want["d_hat"], "d_hat")
    np.testing.assert_array_equal(log["x_meas"], log["x_hat"])
    # The caller's objects are untouched.
    assert ctrl.steps == 0 and kf.steps == 0
    # d_hat: the d given to the controller, the filter's along the measurements and inputs.
    nd = 1 if offset_free else 0
    assert log["d_hat"].shape == (T, nd)
    replay = copy.deepcopy(kf)
    u_prev = np.zeros(1)
    for k in range(T):
        replay.update(log["x"][k] @ model.c.T + noise[k], u_prev)
        u_prev = log["u"][k]
        np.testing.assert_array_equal(log["x_hat"][k], replay.x)
        if offset_free:
            np.testing.assert_array_equal(log["d_hat"][k], replay.d)


def test_a_load_step_is_estimated_and_removed_noise_free():
    model, ctrl, kf, _, _, _ = servo_setup(False, True, offset_free=True)
    load = np.full((900, 1), SERVO.load[0])
    log = mt.closed_loop(
        model, ctrl, np.ones((1000, 1)), np.zeros((900, 1)), estimator=kf, load=load, x0=np.zeros(3)
    )
    assert np.max(np.abs(log["d_hat"][400:, 0] - SERVO.load[0])) <= 1e-6
    assert np.max(np.abs(log["y"][600:, 0] - 1.0)) <= 1e-6  # offset-free


@pytest.mark.parametrize("tuned", [False, True], ids=["fixed", "tuned"])
def test_state_feedback_with_a_load_equals_feedback_loop(tuned):
    model, ctrl, _, _, load, reference = servo_setup(tuned, False)
    noise = 1e-4 * np.random.default_rng(5).standard_normal((T, 3))
    x0 = np.zeros(3)
    log = mt.closed_loop(model, ctrl, reference, noise, load=load, x0=x0)
    want = feedback_loop(model, copy.deepcopy(ctrl), reference, noise, load=load, x0=x0)
    for key in ("x", "u", "x_hat", "qy", "covariance", "prediction_error"):
        close(log[key], want[key], key)
    np.testing.assert_array_equal(log["x_hat"], log["x_meas"])
    close(log["y"], log["x"][:-1] @ model.c.T, "y = C x")
    assert log["d_hat"].shape == (T, 0)


def test_without_estimator_and_load_the_log_is_the_old_one_plus_three_keys():
    model, ctrl, _, _, _, reference = servo_setup(True, False)
    noise = 1e-4 * np.random.default_rng(5).standard_normal((T, 3))
    a = mt.closed_loop(model, ctrl, reference, noise, x0=np.zeros(3))
    b = mt.closed_loop(
        model, ctrl, reference, noise, x0=np.zeros(3), estimator=None, load=np.zeros((T, 1))
    )
    for key in a:
        np.testing.assert_array_equal(a[key], b[key], err_msg=key)
    old = ["t", "x", "x_meas", "w", "u", "qy", "covariance", "prediction_error"]
    assert sorted(a) == sorted([*old, "y", "x_hat", "d_hat"])


@pytest.mark.parametrize(("disturbance", "offset_free"), CASES, ids=CASE_IDS)
def test_closed_loop_many_equals_single_runs(disturbance, offset_free):
    model, ctrl, kf, _, load, reference = servo_setup(True, disturbance, offset_free)
    std = np.full((T, 1), SERVO.noise[0])
    seeds = [0, 7, 2**40]
    logs = mt.closed_loop_many(
        model, ctrl, reference, std, seeds, estimator=kf, load=load, x0=np.zeros(3), threads=2
    )
    assert ctrl.steps == 0 and kf.steps == 0
    for seed, log in zip(seeds, logs, strict=True):
        one = mt.closed_loop(
            model,
            ctrl,
            reference,
            noise_std=std,
            seed=seed,
            estimator=kf,
            load=load,
            x0=np.zeros(3),
        )
        assert set(one) == set(log)
        for key in one:
            np.testing.assert_array_equal(log[key], one[key], err_msg=f"seed {seed}: {key}")
        np.testing.assert_array_equal(one["x_meas"], one["x_hat"])


def test_bad_estimator_and_load_are_named():
    model, ctrl, kf, noise, load, reference = servo_setup(False, False)
    x0 = np.zeros(3)
    with pytest.raises(mt.ShapeError, match=r"^noise:"):
        mt.closed_loop(model, ctrl, reference, np.zeros((T, 3)), estimator=kf, x0=x0)
    with pytest.raises(mt.ShapeError, match=r"^noise_std:"):
        mt.closed_loop_many(model, ctrl, reference, np.zeros((T, 3)), [0], estimator=kf, x0=x0)
    with pytest.raises(mt.ShapeError, match=r"^load:"):
        mt.closed_loop(model, ctrl, reference, noise, estimator=kf, load=load[:-1], x0=x0)
    with pytest.raises(mt.ShapeError, match=r"^load:"):
        mt.closed_loop(model, ctrl, reference, noise, estimator=kf, load=np.zeros((T, 2)), x0=x0)
    with pytest.raises(mt.MpctuneError, match=r"^load:"):
        mt.closed_loop(model, ctrl, reference, noise, estimator=kf, load=load * np.nan, x0=x0)
    with pytest.raises(TypeError, match=r"^estimator:"):
        mt.closed_loop(model, ctrl, reference, noise, estimator="kalman", x0=x0)
    small = mt.LinearModel(np.eye(2), np.ones((2, 1)), [[1.0, 0.0]])
    other = mt.KalmanFilter(small, 0.1, np.eye(2), [[1.0]])
    with pytest.raises(mt.MpctuneError, match=r"^estimator: has nx, nu, ny = 2, 1, 1"):
        mt.closed_loop(model, ctrl, reference, noise, estimator=other, x0=x0)
    _, dctrl, _, _, _, _ = servo_setup(False, False, offset_free=True)
    with pytest.raises(mt.MpctuneError, match=r"^estimator: the controller has a disturbance"):
        mt.closed_loop(model, dctrl, reference, noise, estimator=kf, x0=x0)
    with pytest.raises(mt.MpctuneError, match=r"^noise: too large"):
        mt.closed_loop(model, ctrl, reference, noise + 1.7e308, estimator=kf, x0=x0 + 1e308)
