"""Offset-free tracking in closed loop (issue 24, DESIGN §2.11): a Kalman filter estimates the
disturbance and the controller removes its effect on the output.

The three cases of the issue, on the CTMS DC-motor servo (position measured, steady filter), each
leaving a steady-state error ≤ 1e-6 of the setpoint: a constant input load, a plant whose gain
is 30 % above the model's, and an output disturbance (a constant offset on the measured output;
on the servo's speed loop, since on the position servo it cannot be told from the position).
The plain model, run in the same loops, keeps an offset (the issue's failures). Core and twin
follow the same trajectories.
"""

from __future__ import annotations

import mpctune as mt
import mpctune.plants
import mpctune.reference as ref
import numpy as np
import pytest
from mpctune.loop import feedback_loop

SETPOINT = 1.0
T = 4000  # 8 s at 2 ms
LOAD = -0.2  # V at the input, from T/4


def servo(backend=mt, *, disturbance, gain=1.0, qu=1e-2, qdu=None):
    p = mt.plants.get("dc-servo")
    a, b, c = p.discrete_abc()
    model = backend.LinearModel(a, b, c)
    kw = {"qdu": qdu * np.eye(1)} if qdu else {}
    ctrl = backend.Controller(
        model, 30, p.ts, np.eye(1), qu * np.eye(1), disturbance=disturbance, **kw
    )
    nd = 0 if disturbance is None else 1
    fkw = {"disturbance": disturbance, "qd": 1e-4 * np.eye(nd)} if nd else {}
    kf = backend.KalmanFilter(
        model, p.ts, 1e-4 * (b @ b.T) + 1e-12 * np.eye(3), 1e-6 * np.eye(1), steady=True, **fkw
    )
    return (a, gain * b, c), ctrl, kf


def final_error(log):
    return abs(log["y"][-1, 0] - SETPOINT) / SETPOINT


def load_run(backend=mt, disturbance="input", gain=1.0, load=LOAD, **kw):
    plant, ctrl, kf = servo(backend, disturbance=disturbance, gain=gain, **kw)
    n = ctrl.horizon
    ld = np.zeros((T, 1))
    ld[T // 4 :] = load
    return feedback_loop(
        plant, ctrl, np.full((T + n + 1, 1), SETPOINT), np.zeros((T, 1)), estimator=kf, load=ld
    )


def speed_servo(backend, disturbance):
    """The servo's speed loop (current, speed; speed measured): an output disturbance needs a
    plant without an integrator, where it is observable (on the position servo it is not)."""
    p = mt.plants.get("dc-servo")
    a, b, _ = p.discrete_abc()
    a, b, c = a[1:, 1:], b[1:], np.array([[1.0, 0.0]])
    model = backend.LinearModel(a, b, c)
    ctrl = backend.Controller(model, 30, p.ts, np.eye(1), 1e-2 * np.eye(1), disturbance=disturbance)
    nd = 0 if disturbance is None else 1
    fkw = {"disturbance": disturbance, "qd": 1e-4 * np.eye(nd)} if nd else {}
    q = 1e-4 * (b @ b.T) + 1e-12 * np.eye(2)
    kf = backend.KalmanFilter(model, p.ts, q, 1e-6 * np.eye(1), steady=True, **fkw)
    return (a, b, c), ctrl, kf


def output_offset_run(backend=mt, disturbance="output", offset=0.1):
    """The measured speed is ``C x + offset`` from T/4: the output to bring to the setpoint."""
    (a, b, c), ctrl, kf = speed_servo(backend, disturbance)
    x, u = np.zeros(2), np.zeros(1)
    ys = []
    for k in range(T):
        y = c @ x + (offset if k >= T // 4 else 0.0)
        x_hat = kf.update(y, u)
        u = ctrl.step(x_hat, np.full(1, SETPOINT), **({"d": kf.d} if ctrl.nd else {}))
        ys.append(y[0])
        x = a @ x + b @ u
    return np.array(ys)


@pytest.mark.parametrize("qu, qdu", [(1e-2, None), (1.0, None), (0.0, 1e-2)])
def test_input_load_leaves_no_offset(qu, qdu):
    log = load_run(qu=qu, qdu=qdu)
    assert final_error(log) <= 1e-6, final_error(log)
    assert abs(log["d_hat"][-1, 0] - LOAD) <= 1e-6


def test_output_disturbance_leaves_no_offset():
    ys = output_offset_run()
    assert abs(ys[-1] - SETPOINT) <= 1e-6 * SETPOINT, ys[-1]


def test_gain_mismatch_leaves_no_offset():
    log = load_run(gain=1.3, load=LOAD)
    assert final_error(log) <= 1e-6, final_error(log)


def test_the_plain_model_keeps_an_offset():
    """The issue's failure, in the same loops without a disturbance model: 6 % and 1 % off."""
    assert final_error(load_run(disturbance=None)) > 0.03
    assert abs(output_offset_run(disturbance=None)[-1] - SETPOINT) > 3e-3


@pytest.mark.parametrize("case", ["load", "gain", "output"])
def test_core_and_twin_follow_the_same_trajectory(case):
    if case == "output":
        a, b = output_offset_run(mt), output_offset_run(ref)
        assert np.abs(a - b).max() <= 1e-9 * (1 + np.abs(b).max())
        return
    gain = 1.3 if case == "gain" else 1.0
    la, lb = load_run(mt, gain=gain), load_run(ref, gain=gain)
    for key in ("y", "u", "d_hat", "x_hat"):
        scale = 1 + np.abs(lb[key]).max()
        assert np.abs(la[key] - lb[key]).max() <= 1e-9 * scale, key


def test_the_robot_with_a_force_disturbance():
    """The robot (4 drives, 3 outputs): ``"input"`` has nd = 4 > ny = 3 and the filter refuses it;
    a generalised acceleration on the three degrees of freedom, ``bd = [0; Ts I]``, is observable
    from the pose and removes a constant drive-force load's offset (the core's loop, in Rust)."""
    robot, ts, n, t_len = mt.MovingSlide(), 0.02, 10, 400
    _, b = robot.linearize(np.zeros(6), ts)
    q, r = 1e-2 * (b @ b.T) + 1e-12 * np.eye(6), 1e-10 * np.eye(3)
    with pytest.raises(ValueError, match="disturbance"):
        mt.KalmanFilter(robot, ts, q, r, disturbance="input", qd=np.eye(4))
    dist = (np.vstack([np.zeros((3, 3)), ts * np.eye(3)]), np.zeros((3, 3)))
    w = np.tile([0.01, -0.01, 0.02], (t_len + n + 1, 1))
    load = np.zeros((t_len, 4))
    load[t_len // 3 :] = [20.0, -10.0, 15.0, 5.0]  # N
    noise = np.random.default_rng(0).normal(0, 1e-5, (t_len, 3))
    offsets = {}
    for name, d in (("plain", None), ("force", dist)):
        kw = {"disturbance": d, "qd": 1e-2 * np.eye(3)} if d else {}
        kf = mt.KalmanFilter(robot, ts, q, r, **kw)
        ctrl = mt.Controller(robot, n, ts, np.eye(3), 1e-8 * np.eye(4), disturbance=d)
        log = mt.closed_loop(robot, ctrl, w, noise, estimator=kf, load=load)
        offsets[name] = np.abs((log["y"][-50:] - w[t_len - 50 : t_len]).mean(axis=0)).max()
    assert offsets["plain"] > 3e-3, offsets  # 5.8 mm
    assert offsets["force"] < 1e-5, offsets  # 1.2 µm: the sensor noise's (10 µm) average
