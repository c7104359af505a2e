"""A Python model with ``continuous = True``: ``linearize`` returns ``(A_c, B_c)`` and the
controller and the Kalman filter discretise them (exact zero-order hold), in core and twin
(issue 15)."""

from __future__ import annotations

import mpctune as mt
import numpy as np
import pytest
from mpctune import reference as ref

A_C = np.array([[0.0, 1.0], [-2.0, -0.3]])
B_C = np.array([[0.0], [1.0]])
C = np.array([[1.0, 0.0]])


class Linear:
    """The continuous linear system as a Python model."""

    nx, nu, ny, c, continuous = 2, 1, 1, C, True

    def linearize(self, x, ts):
        return A_C, B_C


class Pendulum:
    """A damped pendulum θ'' = −(g/l) sin θ − d θ' + u, linearised at the current state."""

    nx, nu, ny, c, continuous = 2, 1, 1, C, True

    def linearize(self, x, ts):
        return np.array([[0.0, 1.0], [-9.81 * np.cos(x[0]), -0.2]]), B_C


@pytest.mark.parametrize("be", [mt, ref], ids=["core", "twin"])
def test_a_continuous_python_model_equals_from_continuous(be):
    disc = be.LinearModel.from_continuous(A_C, B_C, C, 0.1)
    c1 = be.Controller(disc, 10, 0.1, np.eye(1), 1e-2 * np.eye(1))
    c2 = be.Controller(Linear(), 10, 0.1, np.eye(1), 1e-2 * np.eye(1))
    x = np.array([0.3, -0.1])
    for _ in range(20):
        u1, u2 = c1.step(x, np.ones(1)), c2.step(x, np.ones(1))
        assert np.allclose(u1, u2, rtol=1e-12, atol=1e-14)
        x = disc.a @ x + disc.b @ u1


def test_a_discrete_python_model_is_not_discretised_again():
    class Discrete(Linear):
        continuous = False

        def linearize(self, x, ts):
            return np.eye(2), 0.1 * B_C

    ctrl = mt.Controller(Discrete(), 5, 0.1, np.eye(1), 1e-2 * np.eye(1))
    same = mt.Controller(
        mt.LinearModel(np.eye(2), 0.1 * B_C, C), 5, 0.1, np.eye(1), 1e-2 * np.eye(1)
    )
    x = np.array([0.1, 0.0])
    assert np.array_equal(ctrl.step(x, np.ones(1)), same.step(x, np.ones(1)))


def test_core_and_twin_agree_on_a_nonlinear_continuous_model():
    us = {}
    for be in (mt, ref):
        kf = be.KalmanFilter(Pendulum(), 0.05, 1e-6 * np.eye(2), 1e-4 * np.eye(1))
        ctrl = be.Controller(Pendulum(), 15, 0.05, np.eye(1), 1e-3 * np.eye(1), u_min=-3, u_max=3)
        x, u, out = np.array([0.5, 0.0]), np.zeros(1), []
        rng = np.random.default_rng(1)
        for _ in range(40):
            x_hat = kf.update(C @ x + rng.normal(0, 0.01, 1), u)
            u = ctrl.step(x_hat, np.array([np.pi / 4]))
            out.append(u.copy())
            # the plant: the pendulum itself, one explicit Euler sub-step of 5 ms ten times
            for _ in range(10):
                x = x + 0.005 * np.array([x[1], -9.81 * np.sin(x[0]) - 0.2 * x[1] + u[0]])
        us[be.__name__] = np.array(out)
    assert np.allclose(us["mpctune"], us["mpctune.reference"], rtol=1e-9, atol=1e-12)
    assert np.all(np.abs(us["mpctune"]) <= 3.0)


def test_a_method_named_continuous_does_not_count():
    """The robot classes have a ``continuous(x)`` method: only the bool ``True`` switches the
    discretisation on (the twin robot as a Python model in the core controller)."""
    robot = ref.MovingSlide()
    x = np.zeros(6)
    c1 = mt.Controller(robot, 5, 0.02, np.eye(3), 1e-8 * np.eye(4))
    c2 = mt.Controller(mt.MovingSlide(), 5, 0.02, np.eye(3), 1e-8 * np.eye(4))
    w = np.array([0.01, 0.0, 0.0])
    assert np.allclose(c1.step(x, w), c2.step(x, w), rtol=1e-9)
