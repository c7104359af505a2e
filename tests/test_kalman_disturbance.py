"""``KalmanFilter`` with a disturbance model (DESIGN §2.11, core): the filter on ``ξ = (x, d)``
against a plain filter on the augmented ``LinearModel``, the attributes, pickling (old payloads
load as no disturbance), and every bad new argument named by its error."""

from __future__ import annotations

import copy
import pickle

import mpctune as mt
import numpy as np
import pytest

A = np.array([[1.0, 0.0095], [0.0, 0.905]])
B = np.array([[0.00048], [0.095]])
C = np.array([[1.0, 0.0]])
Q = np.diag([1e-6, 1e-5])
R = np.array([[1e-4]])


def servo():
    """A DC servo (ts = 0.01) measured by its angle (an integrator)."""
    return mt.LinearModel(A, B, C)


def two_outputs():
    """An oscillator measured by two outputs."""
    a = [[0.99, 0.05], [-0.4, 0.98]]
    return mt.LinearModel(a, [[0.001], [0.05]], [[1.0, 0.0], [0.3, 1.0]])


def data(k):
    t = 0.01 * k
    return [0.4 * np.sin(1.3 * t)], [np.cos(2.0 * t)]


@pytest.mark.parametrize("steady", [False, True])
def test_input_disturbance_equals_the_plain_filter_on_the_augmented_model(steady):
    p0 = None if steady else np.diag([2.0, 1.0, 0.5])
    kf = mt.KalmanFilter(
        servo(), 0.01, Q, R, disturbance="input", qd=[[1e-3]], d0=[0.1], p0=p0, steady=steady
    )
    a_xi = np.block([[A, B], [np.zeros((1, 2)), np.eye(1)]])
    aug = mt.LinearModel(a_xi, np.vstack([B, [[0.0]]]), np.hstack([C, [[0.0]]]))
    plain = mt.KalmanFilter(
        aug, 0.01, np.diag([1e-6, 1e-5, 1e-3]), R, x0=[0, 0, 0.1], p0=p0, steady=steady
    )
    for k in range(200):
        y, u = data(k)
        kf.update(y, u)
        plain.update(y, u)
        np.testing.assert_allclose(np.r_[kf.x, kf.d], plain.x, rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(kf.p, plain.p, rtol=1e-12, atol=1e-18)
        np.testing.assert_allclose(kf.gain, plain.gain, rtol=1e-12, atol=1e-18)
        np.testing.assert_allclose(kf.innovation, plain.innovation, rtol=1e-12, atol=1e-18)
    assert (kf.nx, kf.nd, kf.p.shape, kf.gain.shape) == (2, 1, (3, 3), (3, 1))


def test_attributes_with_and_without_a_disturbance():
    kf = mt.KalmanFilter(servo(), 0.01, Q, R)
    assert kf.nd == 0 and kf.d.shape == (0,) and kf.disturbance is None
    assert kf.p.shape == (2, 2) and "nd=" not in repr(kf)
    kf = mt.KalmanFilter(servo(), 0.01, Q, R, disturbance="input", qd=[[1e-3]], d0=[0.5])
    assert kf.disturbance == "input" and kf.nd == 1 and kf.d.tolist() == [0.5]
    assert "nd=1" in repr(kf)
    bd, cd = np.array([[0.0], [0.2]]), np.array([[0.5], [0.0]])
    kf = mt.KalmanFilter(two_outputs(), 0.05, Q, np.eye(2), disturbance=(bd, cd), qd=[[1e-4]])
    got = kf.disturbance
    assert isinstance(got, tuple) and np.array_equal(got[0], bd) and np.array_equal(got[1], cd)
    got[0][:] = 7.0  # a copy
    assert np.array_equal(kf.disturbance[0], bd)
    kf = mt.KalmanFilter(two_outputs(), 0.05, Q, np.eye(2), disturbance="output", qd=np.eye(2))
    assert kf.nd == 2 and kf.disturbance == "output" and kf.p.shape == (4, 4)
    kf.update([0.1, 0.2], [0.0])
    kf.reset()
    assert kf.steps == 0 and kf.d.tolist() == [0.0, 0.0]


def test_pickle_and_copy_continue_bit_identically():
    kf = mt.KalmanFilter(servo(), 0.01, Q, R, disturbance="input", qd=[[1e-3]], d0=[0.1])
    for k in range(10):
        kf.update(*data(k))
    twins = [pickle.loads(pickle.dumps(kf)), copy.deepcopy(kf)]
    for twin in twins:
        assert twin.disturbance == "input" and twin.nd == 1
    for k in range(10, 20):
        want = kf.update(*data(k))
        for twin in twins:
            np.testing.assert_array_equal(twin.update(*data(k)), want)
            np.testing.assert_array_equal(twin.d, kf.d)
            np.testing.assert_array_equal(twin.p, kf.p)
    bd, cd = np.array([[0.0], [0.2]]), np.array([[0.5], [0.0]])
    k2 = mt.KalmanFilter(two_outputs(), 0.05, Q, np.eye(2), disturbance=(bd, cd), qd=[[1e-4]])
    k2.update([0.1, 0.3], [0.2])
    back = pickle.loads(pickle.dumps(k2))
    assert np.array_equal(back.disturbance[0], bd) and np.array_equal(back.d, k2.d)


def test_an_old_payload_without_the_new_keys_loads_as_no_disturbance():
    kf = mt.KalmanFilter(servo(), 0.01, Q, R)
    kf.update([0.1], [0.0])
    ctor, (payload,) = kf.__reduce__()
    for key in ("disturbance", "qd", "d0"):
        del payload[key]
    del payload["state"]["d"]
    old = ctor(payload)
    assert old.nd == 0 and old.disturbance is None and old.steps == 1
    np.testing.assert_array_equal(old.update([0.2], [1.0]), kf.update([0.2], [1.0]))


def bad(**kw):
    return lambda: mt.KalmanFilter(servo(), 0.01, Q, R, **kw)


QD = [[1e-3]]


@pytest.mark.parametrize(
    ("make", "exc", "start"),
    [
        (bad(disturbance="inputs", qd=QD), mt.MpctuneError, "disturbance: expected \"input\""),
        (bad(disturbance=3, qd=QD), TypeError, "disturbance: expected None"),
        (bad(disturbance=(B,), qd=QD), TypeError, "disturbance: expected None"),
        (bad(disturbance=(B, [0.0]), qd=QD), mt.ShapeError, "cd:"),
        (bad(disturbance=(np.zeros((3, 1)), [[0.0]]), qd=QD), mt.ShapeError, "disturbance:"),
        (bad(disturbance=(B, [[0.0, 0.0]]), qd=QD), mt.ShapeError, "disturbance:"),
        (bad(disturbance=(np.zeros((2, 0)), np.zeros((1, 0)))), mt.MpctuneError,
         "disturbance: nd = 0"),
        (bad(disturbance=([[np.nan], [0]], [[0.0]]), qd=QD), mt.MpctuneError, "disturbance:"),
        (bad(disturbance=(np.eye(2), np.zeros((1, 2))), qd=np.eye(2)), mt.MpctuneError,
         "disturbance: nd = 2 exceeds ny = 1"),
        (bad(disturbance="output", qd=QD), mt.MpctuneError,
         "disturbance: the disturbance is not observable"),
        (bad(disturbance="input"), mt.MpctuneError, "qd: required"),
        (bad(qd=QD), mt.MpctuneError, "qd: only with a disturbance model"),
        (bad(disturbance="input", qd=[[-1.0]]), mt.MpctuneError, "qd: must be symmetric positive"),
        (bad(disturbance="input", qd=[[np.nan]]), mt.MpctuneError, "qd:"),
        (bad(disturbance="input", qd=np.eye(2)), mt.ShapeError, "qd:"),
        (bad(disturbance="input", qd=[1.0]), mt.ShapeError, "qd:"),
        (bad(d0=[1.0]), mt.MpctuneError, "d0: only with a disturbance model"),
        (bad(disturbance="input", qd=QD, d0=[1.0, 2.0]), mt.ShapeError, "d0:"),
        (bad(disturbance="input", qd=QD, d0=[[1.0]]), mt.ShapeError, "d0:"),
        (bad(disturbance="input", qd=QD, d0=[np.inf]), mt.MpctuneError, "d0:"),
        (bad(disturbance="input", qd=QD, p0=np.eye(2)), mt.ShapeError, "p0:"),
    ],
)  # fmt: skip
def test_every_bad_new_argument_is_named(make, exc, start):
    with pytest.raises(exc) as info:
        make()
    assert str(info.value).startswith(start), str(info.value)
    assert issubclass(exc, TypeError) or isinstance(info.value, ValueError)


def test_a_rejected_update_changes_nothing():
    kf = mt.KalmanFilter(servo(), 0.01, Q, R, disturbance="input", qd=QD)
    kf.update([0.1], [0.0])
    before = (kf.x, kf.d, kf.p, kf.steps)
    with pytest.raises(mt.ShapeError):
        kf.update([0.1], [0.0], a=A, b=np.zeros((2, 2)))
    with pytest.raises(ValueError):
        kf.update([np.nan], [0.0])
    after = (kf.x, kf.d, kf.p, kf.steps)
    assert all(np.array_equal(u, v) for u, v in zip(before, after, strict=True))
