"""Validation at the Python boundary (issue 6).

Every bad argument raises ValueError or TypeError whose message (or, for pyo3's own
argument-conversion TypeErrors, the exception's ``__notes__``) names the argument; a
rejected ``Controller.step`` leaves the controller bit-identically as it was.
"""

from __future__ import annotations

import mpctune as mt
import numpy as np
import pytest

I3 = np.eye(3)
QU = 1e-8 * np.eye(4)
NOT_SYM = I3 + np.triu(np.ones((3, 3)), 1)


def _text(exc: BaseException) -> str:
    return " ".join([str(exc), *getattr(exc, "__notes__", [])])


def check_raises(exc_type, fragment, fn, *args, **kwargs):
    """``fn(*args, **kwargs)`` raises ``exc_type`` mentioning ``fragment``; no panic."""
    try:
        fn(*args, **kwargs)
    except exc_type as exc:
        assert fragment in _text(exc), f"{fragment!r} not in {_text(exc)!r}"
        return exc
    except BaseException as exc:
        pytest.fail(f"expected {exc_type.__name__}, got {type(exc).__name__}: {exc}")
    pytest.fail(f"expected {exc_type.__name__} naming {fragment!r}, but the call succeeded")


# --------------------------------------------------------------------------- Controller
def _ctrl_kwargs(**over):
    kw = dict(model=mt.MovingSlide(), horizon=5, ts=0.02, qy=I3, qu=QU)
    kw.update(over)
    return kw


def _lin():
    return mt.LinearModel(np.eye(2), np.ones((2, 1)), np.ones((1, 2)))


CONTROLLER_CASES = [
    # (id, overrides, exception, fragment)
    ("horizon-0", dict(horizon=0), ValueError, "horizon"),
    ("horizon-neg", dict(horizon=-3), ValueError, "horizon"),
    ("horizon-float", dict(horizon=2.5), TypeError, "horizon"),
    ("horizon-str", dict(horizon="10"), TypeError, "horizon"),
    ("ts-0", dict(ts=0.0), ValueError, "ts"),
    ("ts-neg", dict(ts=-0.02), ValueError, "ts"),
    ("ts-nan", dict(ts=np.nan), ValueError, "ts"),
    ("ts-inf", dict(ts=np.inf), ValueError, "ts"),
    ("ts-str", dict(ts="0.02"), TypeError, "ts"),
    ("qy-shape", dict(qy=np.eye(2)), ValueError, "qy"),
    ("qy-1d", dict(qy=np.ones(3)), ValueError, "qy"),
    ("qy-scalar", dict(qy=1.0), ValueError, "qy"),
    ("qy-3d", dict(qy=np.ones((3, 3, 1))), ValueError, "qy"),
    ("qy-complex", dict(qy=I3.astype(complex)), TypeError, "qy"),
    ("qy-str", dict(qy=np.full((3, 3), "a")), TypeError, "qy"),
    ("qy-object", dict(qy=np.full((3, 3), object())), TypeError, "qy"),
    ("qy-none-obj", dict(qy=None), TypeError, "qy"),
    ("qy-nan", dict(qy=I3 * np.nan), ValueError, "qy"),
    ("qy-inf", dict(qy=np.where(I3 > 0, np.inf, 0.0)), ValueError, "qy"),
    ("qy-not-psd", dict(qy=-I3), ValueError, "qy"),
    ("qy-indefinite", dict(qy=np.diag([1.0, -1e-3, 1.0])), ValueError, "qy"),
    ("qy-not-symmetric", dict(qy=NOT_SYM), ValueError, "qy"),
    ("qu-shape", dict(qu=np.eye(3)), ValueError, "qu"),
    ("qu-complex", dict(qu=QU.astype(complex)), TypeError, "qu"),
    ("qu-str", dict(qu=np.full((4, 4), "x")), TypeError, "qu"),
    ("qu-nan", dict(qu=QU * np.nan), ValueError, "qu"),
    ("qu-zero", dict(qu=0 * QU), ValueError, "qu"),
    ("qu-psd-singular", dict(qu=np.diag([1.0, 1.0, 1.0, 0.0])), ValueError, "qu"),
    ("qu-neg", dict(qu=-QU), ValueError, "qu"),
    ("qu-not-symmetric", dict(qu=np.eye(4) + np.triu(np.ones((4, 4)), 1)), ValueError, "qu"),
    ("qf-shape", dict(qf=np.eye(5)), ValueError, "qf"),
    ("qf-not-psd", dict(qf=-np.eye(6)), ValueError, "qf"),
    ("qf-not-symmetric", dict(qf=np.eye(6) + np.triu(np.ones((6, 6)), 1)), ValueError, "qf"),
    ("qf-nan", dict(qf=np.eye(6) * np.nan), ValueError, "qf"),
    ("qf-complex", dict(qf=np.eye(6).astype(complex)), TypeError, "qf"),
    ("u_min>u_max", dict(u_min=1.0, u_max=0.0), ValueError, "u_min"),
    ("u_min>u_max-vec", dict(u_min=[0, 0, 2, 0], u_max=[1, 1, 1, 1]), ValueError, "u_min"),
    ("u_min-nan", dict(u_min=np.nan), ValueError, "u_min"),
    ("u_max-nan", dict(u_max=[0, np.nan, 0, 0]), ValueError, "u_max"),
    ("u_min-shape", dict(u_min=np.ones(3)), ValueError, "u_min"),
    ("u_max-shape", dict(u_max=np.ones((4, 1))), ValueError, "u_max"),
    ("u_max-str", dict(u_max="big"), TypeError, "u_max"),
    ("u_min-complex", dict(u_min=1j), TypeError, "u_min"),
    ("solver", dict(solver="lu"), ValueError, "solver"),
    ("solver-type", dict(solver=3), TypeError, "solver"),
    ("on_invalid", dict(on_invalid="ignore"), ValueError, "on_invalid"),
    ("on_invalid-type", dict(on_invalid=None), TypeError, "on_invalid"),
    ("tuning-type", dict(tuning=0.93), TypeError, "tuning"),
    ("model-type", dict(model="robot"), TypeError, "model"),
    ("model-none", dict(model=None), TypeError, "model"),
    ("linear-qy-shape", dict(model=_lin(), qy=I3, qu=np.eye(1)), ValueError, "qy"),
    ("linear-qu-shape", dict(model=_lin(), qy=np.eye(1), qu=QU), ValueError, "qu"),
    (
        "linear-qf-shape",
        dict(model=_lin(), qy=np.eye(1), qu=np.eye(1), qf=np.eye(3)),
        ValueError,
        "qf",
    ),
]


@pytest.mark.parametrize(
    "over, exc, fragment", [c[1:] for c in CONTROLLER_CASES], ids=[c[0] for c in CONTROLLER_CASES]
)
def test_controller_rejects(over, exc, fragment):
    kw = _ctrl_kwargs(**over)
    args = [kw.pop(k) for k in ("model", "horizon", "ts", "qy", "qu")]
    check_raises(exc, fragment, mt.Controller, *args, **kw)


def test_controller_accepts_boundaries():
    r = mt.MovingSlide()
    # horizon 1, psd singular qy, infinite limits, scalar limits, equal limits
    mt.Controller(r, 1, 0.02, np.zeros((3, 3)), QU)
    mt.Controller(r, 3, 1e-6, np.diag([1.0, 0.0, 1.0]), QU, qf=np.zeros((6, 6)))
    c = mt.Controller(r, 3, 0.02, I3, QU, u_min=-np.inf, u_max=np.inf)
    assert np.all(np.isfinite(c.step(np.zeros(6), [0.01, 0, 0])))
    c = mt.Controller(r, 3, 0.02, I3, QU, u_min=5.0, u_max=5.0)
    assert np.array_equal(c.step(np.zeros(6), [0.01, 0, 0]), np.full(4, 5.0))


def test_huge_horizon_is_value_error_not_panic():
    # 2**62 makes faer's Mat::from_fn overflow its capacity computation without allocating.
    check_raises(ValueError, "horizon", mt.Controller, mt.MovingSlide(), 2**62, 0.02, I3, QU)


def test_horizon_beyond_i64_is_value_error():
    check_raises(ValueError, "horizon", mt.Controller, mt.MovingSlide(), 2**70, 0.02, I3, QU)


# --------------------------------------------------------------------------- CovarianceTuning
TUNING_CASES = [
    ("forgetting-0", dict(forgetting=0.0), ValueError, "forgetting"),
    ("forgetting-1", dict(forgetting=1.0), ValueError, "forgetting"),
    ("forgetting-neg", dict(forgetting=-0.5), ValueError, "forgetting"),
    ("forgetting-gt1", dict(forgetting=1.5), ValueError, "forgetting"),
    ("forgetting-nan", dict(forgetting=np.nan), ValueError, "forgetting"),
    ("forgetting-inf", dict(forgetting=np.inf), ValueError, "forgetting"),
    ("forgetting-str", dict(forgetting="0.9"), TypeError, "forgetting"),
    ("forgetting-complex", dict(forgetting=0.9j), TypeError, "forgetting"),
    ("half_time-0", dict(half_time=0.0), ValueError, "half_time"),
    ("half_time-neg", dict(half_time=-1.0), ValueError, "half_time"),
    ("half_time-nan", dict(half_time=np.nan), ValueError, "half_time"),
    ("half_time-inf", dict(half_time=np.inf), ValueError, "half_time"),
    ("half_time-str", dict(half_time="9"), TypeError, "half_time"),
    ("both", dict(forgetting=0.9, half_time=9.55), ValueError, "half_time"),
    ("phi-0", dict(phi=0.0), ValueError, "phi"),
    ("phi-neg", dict(phi=-1.0), ValueError, "phi"),
    ("phi-nan", dict(phi=np.nan), ValueError, "phi"),
    ("phi-inf", dict(phi=np.inf), ValueError, "phi"),
    ("phi-str", dict(phi="1"), TypeError, "phi"),
    ("d0-0", dict(initial_dispersion=0.0), ValueError, "initial_dispersion"),
    ("d0-neg", dict(initial_dispersion=-100.0), ValueError, "initial_dispersion"),
    ("d0-nan", dict(initial_dispersion=np.nan), ValueError, "initial_dispersion"),
    ("d0-inf", dict(initial_dispersion=np.inf), ValueError, "initial_dispersion"),
    ("min_dispersion-neg", dict(min_dispersion=-1e-9), ValueError, "min_dispersion"),
    ("min_dispersion-nan", dict(min_dispersion=np.nan), ValueError, "min_dispersion"),
    ("min_dispersion-inf", dict(min_dispersion=np.inf), ValueError, "min_dispersion"),
    ("law", dict(law="covariance"), ValueError, "law"),
    ("law-type", dict(law=1), TypeError, "law"),
]


@pytest.mark.parametrize(
    "kw, exc, fragment", [c[1:] for c in TUNING_CASES], ids=[c[0] for c in TUNING_CASES]
)
def test_tuning_rejects(kw, exc, fragment):
    check_raises(exc, fragment, mt.CovarianceTuning, **kw)


def test_both_forgetting_and_half_time_names_forgetting():
    exc = check_raises(ValueError, "forgetting", mt.CovarianceTuning, 0.9, half_time=9.55)
    assert "half_time" in str(exc)


def test_tuning_accepts_boundaries():
    assert mt.CovarianceTuning(min_dispersion=0.0).min_dispersion == 0.0
    t = mt.CovarianceTuning(half_time=9.55)
    assert t.forgetting == pytest.approx(2 ** (-1 / 9.55))
    assert mt.CovarianceTuning().forgetting == 0.93


# --------------------------------------------------------------------------- MovingSlide
ROBOT_CASES = [
    ("platform_mass-0", dict(platform_mass=0.0), "platform_mass"),
    ("platform_mass-neg", dict(platform_mass=-6.0), "platform_mass"),
    ("platform_mass-nan", dict(platform_mass=np.nan), "platform_mass"),
    ("platform_mass-inf", dict(platform_mass=np.inf), "platform_mass"),
    ("platform_inertia-0", dict(platform_inertia=0.0), "platform_inertia"),
    ("slider_mass-neg", dict(slider_mass=-2.0), "slider_mass"),
    ("slider_mass-0", dict(slider_mass=0.0), "slider_mass"),
    ("slider_friction-neg", dict(slider_friction=-1.0), "slider_friction"),
    ("slider_friction-nan", dict(slider_friction=np.nan), "slider_friction"),
    ("force_limit-0", dict(force_limit=0.0), "force_limit"),
    ("force_limit-neg", dict(force_limit=-300.0), "force_limit"),
    ("force_limit-nan", dict(force_limit=np.nan), "force_limit"),
    ("rail_y-neg", dict(rail_y=-0.45), "rail_y"),
    ("rail_y-0", dict(rail_y=0.0), "rail_y"),
    ("link_length-0", dict(link_length=0.0), "link_length"),
    ("link_length-neg", dict(link_length=-0.6), "link_length"),
    ("link_length-nan", dict(link_length=np.nan), "link_length"),
    ("link-too-short", dict(link_length=0.30), "link 1"),
    ("rail-too-far", dict(rail_y=2.0), "link_length"),
    ("joints-shape", dict(joints=np.zeros((3, 2))), "joints"),
    ("joints-nan", dict(joints=[[np.nan, 0.0]] * 4), "joints"),
]


@pytest.mark.parametrize(
    "kw, fragment", [c[1:] for c in ROBOT_CASES], ids=[c[0] for c in ROBOT_CASES]
)
def test_robot_rejects(kw, fragment):
    check_raises(ValueError, fragment, mt.MovingSlide, **kw)


@pytest.mark.parametrize(
    "kw", [dict(platform_mass="6"), dict(joints="abc"), dict(joints=np.zeros((4, 2), complex))]
)
def test_robot_rejects_types(kw):
    check_raises(TypeError, next(iter(kw)), mt.MovingSlide, **kw)


def test_robot_link_too_short_names_the_link():
    # Only link 4's joint is moved far down: link 4 (rail −Y) is the one that fails.
    joints = np.array([[-0.15, 0.05], [0.15, 0.05], [-0.15, -0.05], [0.15, 0.35]])
    check_raises(ValueError, "link 4", mt.MovingSlide, joints=joints)


UNREACHABLE = [
    ("up", [0.0, 0.6, 0.0], "link 3"),
    ("down", [0.0, -0.6, 0.0], "link 1"),
    ("far-up", [0.0, 1e3, 0.0], "link"),
]


@pytest.mark.parametrize("method", ["inverse_kinematics", "jacobian", "mass_matrix"])
@pytest.mark.parametrize(
    "pose, fragment", [c[1:] for c in UNREACHABLE], ids=[c[0] for c in UNREACHABLE]
)
def test_unreachable_pose_names_link(method, pose, fragment):
    check_raises(ValueError, fragment, getattr(mt.MovingSlide(), method), np.array(pose))


def test_unreachable_pose_in_batch_names_link():
    poses = np.array([[0.0, 0.0, 0.0], [0.0, 0.6, 0.0]])
    check_raises(ValueError, "link 3", mt.MovingSlide().inverse_kinematics, poses)


def test_unreachable_state_in_dynamics_names_link():
    r = mt.MovingSlide()
    x = np.array([0.0, 0.6, 0.0, 0.0, 0.0, 0.0])
    check_raises(ValueError, "link 3", r.acceleration, x, np.zeros(4))
    check_raises(ValueError, "link 3", r.linearize, x, 0.02)
    check_raises(ValueError, "link 3", r.continuous, x)
    check_raises(ValueError, "link 3", r.simulate_step, x, np.zeros(4), 0.02)


ROBOT_METHOD_CASES = [
    ("ik-shape", "inverse_kinematics", (np.zeros(2),), ValueError, "pose"),
    ("ik-nan", "inverse_kinematics", (np.array([np.nan, 0, 0]),), ValueError, "pose"),
    ("ik-complex", "inverse_kinematics", (np.zeros(3, complex),), TypeError, "pose"),
    ("ik-str", "inverse_kinematics", ("abc",), TypeError, "pose"),
    ("jac-shape", "jacobian", (np.zeros((2, 4)),), ValueError, "pose"),
    ("jdot-vel-shape", "jacobian_dot", (np.zeros(3), np.zeros(2)), ValueError, "vel"),
    ("jdot-vel-nan", "jacobian_dot", (np.zeros(3), np.full(3, np.nan)), ValueError, "vel"),
    ("mass-shape", "mass_matrix", (np.zeros(4),), ValueError, "pose"),
    ("acc-x-shape", "acceleration", (np.zeros(5), np.zeros(4)), ValueError, "x"),
    ("acc-u-shape", "acceleration", (np.zeros(6), np.zeros(3)), ValueError, "u"),
    ("acc-u-inf", "acceleration", (np.zeros(6), np.full(4, np.inf)), ValueError, "u"),
    ("acc-batch-mismatch", "acceleration", (np.zeros((2, 6)), np.zeros((3, 4))), ValueError, "u"),
    ("cont-shape", "continuous", (np.zeros(7),), ValueError, "x"),
    ("lin-x-shape", "linearize", (np.zeros(5), 0.02), ValueError, "x"),
    ("lin-ts-0", "linearize", (np.zeros(6), 0.0), ValueError, "ts"),
    ("lin-ts-nan", "linearize", (np.zeros(6), np.nan), ValueError, "ts"),
    ("sim-ts-0", "simulate_step", (np.zeros(6), np.zeros(4), 0.0), ValueError, "ts"),
    ("sim-ts-neg", "simulate_step", (np.zeros(6), np.zeros(4), -0.02), ValueError, "ts"),
    (
        "sim-substeps-0",
        "simulate_step",
        (np.zeros(6), np.zeros(4), 0.02, 0),
        ValueError,
        "substeps",
    ),
    (
        "sim-substeps-neg",
        "simulate_step",
        (np.zeros(6), np.zeros(4), 0.02, -1),
        ValueError,
        "substeps",
    ),
    ("sim-x-nan", "simulate_step", (np.full(6, np.nan), np.zeros(4), 0.02), ValueError, "x"),
    ("sim-u-shape", "simulate_step", (np.zeros(6), np.zeros(5), 0.02), ValueError, "u"),
]


@pytest.mark.parametrize(
    "method, args, exc, fragment",
    [c[1:] for c in ROBOT_METHOD_CASES],
    ids=[c[0] for c in ROBOT_METHOD_CASES],
)
def test_robot_methods_reject(method, args, exc, fragment):
    check_raises(exc, fragment, getattr(mt.MovingSlide(), method), *args)


# --------------------------------------------------------------------------- LinearModel, phi
LINEAR_CASES = [
    ("b-rows", (np.eye(2), np.ones((3, 1)), np.ones((1, 2))), ValueError, "b"),
    ("c-cols", (np.eye(2), np.ones((2, 1)), np.ones((1, 3))), ValueError, "c"),
    ("a-not-square", (np.ones((2, 3)), np.ones((2, 1)), np.ones((1, 3))), ValueError, "a"),
    ("a-empty", (np.zeros((0, 0)), np.ones((0, 1)), np.ones((1, 0))), ValueError, "a"),
    ("b-no-inputs", (np.eye(2), np.ones((2, 0)), np.ones((1, 2))), ValueError, "b"),
    ("c-no-outputs", (np.eye(2), np.ones((2, 1)), np.ones((0, 2))), ValueError, "c"),
    ("a-nan", (np.eye(2) * np.nan, np.ones((2, 1)), np.ones((1, 2))), ValueError, "a"),
    ("b-inf", (np.eye(2), np.full((2, 1), np.inf), np.ones((1, 2))), ValueError, "b"),
    ("c-nan", (np.eye(2), np.ones((2, 1)), np.full((1, 2), np.nan)), ValueError, "c"),
    ("a-1d", (np.ones(2), np.ones((2, 1)), np.ones((1, 2))), ValueError, "a"),
    ("a-complex", (np.eye(2, dtype=complex), np.ones((2, 1)), np.ones((1, 2))), TypeError, "a"),
    ("b-str", (np.eye(2), np.full((2, 1), "b"), np.ones((1, 2))), TypeError, "b"),
    ("c-object", (np.eye(2), np.ones((2, 1)), np.full((1, 2), object())), TypeError, "c"),
]


@pytest.mark.parametrize(
    "args, exc, fragment", [c[1:] for c in LINEAR_CASES], ids=[c[0] for c in LINEAR_CASES]
)
def test_linear_model_rejects(args, exc, fragment):
    check_raises(exc, fragment, mt.LinearModel, *args)


PHI_CASES = [
    ("zeros", np.zeros((5, 3)), ValueError),
    ("empty", np.zeros((0, 3)), ValueError),
    ("1d", np.ones(3), ValueError),
    ("nan", np.full((3, 3), np.nan), ValueError),
    ("inf", np.full((3, 3), np.inf), ValueError),
    ("complex", np.ones((3, 3), complex), TypeError),
    ("str", np.full((3, 3), "e"), TypeError),
]


@pytest.mark.parametrize("errors, exc", [c[1:] for c in PHI_CASES], ids=[c[0] for c in PHI_CASES])
def test_calibrate_phi_rejects(errors, exc):
    check_raises(exc, "errors", mt.calibrate_phi, errors)


# --------------------------------------------------------------------------- closed loop
def _loop_setup(steps=5, horizon=3):
    robot = mt.MovingSlide()
    ctrl = mt.Controller(robot, horizon, 0.02, I3, QU, tuning=mt.CovarianceTuning())
    ref = np.zeros((steps + horizon + 1, 3))
    return robot, ctrl, ref


LOOP_CASES = [
    ("ref-short", lambda r, c, ref: ((r, c, ref[:3], np.zeros((5, 6))), {}), "reference"),
    ("ref-nan", lambda r, c, ref: ((r, c, ref * np.nan, np.zeros((5, 6))), {}), "reference"),
    ("ref-cols", lambda r, c, ref: ((r, c, np.zeros((9, 2)), np.zeros((5, 6))), {}), "reference"),
    ("noise-nan", lambda r, c, ref: ((r, c, ref, np.full((5, 6), np.nan)), {}), "noise"),
    ("noise-cols", lambda r, c, ref: ((r, c, ref, np.zeros((5, 5))), {}), "noise"),
    (
        "noise-and-std",
        lambda r, c, ref: ((r, c, ref, np.zeros((5, 6))), dict(noise_std=np.zeros((5, 6)), seed=1)),
        "noise",
    ),
    ("std-no-seed", lambda r, c, ref: ((r, c, ref), dict(noise_std=np.zeros((5, 6)))), "noise"),
    (
        "std-neg",
        lambda r, c, ref: ((r, c, ref), dict(noise_std=-np.ones((5, 6)), seed=1)),
        "noise_std",
    ),
    ("x0-shape", lambda r, c, ref: ((r, c, ref, np.zeros((5, 6))), dict(x0=np.zeros(5))), "x0"),
    (
        "x0-nan",
        lambda r, c, ref: ((r, c, ref, np.zeros((5, 6))), dict(x0=np.full(6, np.nan))),
        "x0",
    ),
    ("substeps-0", lambda r, c, ref: ((r, c, ref, np.zeros((5, 6))), dict(substeps=0)), "substeps"),
    ("plant-type", lambda r, c, ref: (("plant", c, ref, np.zeros((5, 6))), {}), "plant"),
    ("controller-type", lambda r, c, ref: ((r, "ctrl", ref, np.zeros((5, 6))), {}), "controller"),
]


@pytest.mark.parametrize(
    "make, fragment", [c[1:] for c in LOOP_CASES], ids=[c[0] for c in LOOP_CASES]
)
def test_closed_loop_rejects(make, fragment):
    args, kw = make(*_loop_setup())
    try:
        mt.closed_loop(*args, **kw)
    except (ValueError, TypeError) as exc:
        assert fragment in _text(exc), _text(exc)
    else:
        pytest.fail("closed_loop accepted bad input")


def test_closed_loop_controller_wrong_size():
    lin = mt.LinearModel(np.eye(2), np.ones((2, 1)), np.ones((1, 2)))
    ctrl = mt.Controller(lin, 3, 0.02, np.eye(1), np.eye(1))
    check_raises(
        ValueError,
        "controller",
        mt.closed_loop,
        mt.MovingSlide(),
        ctrl,
        np.zeros((9, 1)),
        np.zeros((5, 2)),
    )


def test_closed_loop_many_rejects():
    r, c, ref = _loop_setup()
    # T is the rows of noise_std (issue 10: the core's and the twin's rule); 5 columns for 6 states
    check_raises(ValueError, "noise_std", mt.closed_loop_many, r, c, ref, np.zeros((5, 5)), [1])
    check_raises(ValueError, "reference", mt.closed_loop_many, r, c, ref, np.zeros((7, 6)), [1])
    check_raises(
        ValueError, "noise_std", mt.closed_loop_many, r, c, ref, np.full((5, 6), np.nan), [1]
    )
    check_raises(ValueError, "reference", mt.closed_loop_many, r, c, ref[:2], np.zeros((5, 6)), [1])


def test_measurement_noise_rejects():
    check_raises(ValueError, "noise_std", mt.measurement_noise, np.full((3, 6), np.nan), 1)
    check_raises(ValueError, "noise_std", mt.measurement_noise, -np.ones((3, 6)), 1)
    check_raises(TypeError, "noise_std", mt.measurement_noise, np.ones((3, 6), complex), 1)


@pytest.mark.parametrize("fn", ["closed_loop", "closed_loop_many", "measurement_noise"])
def test_negative_seed_is_value_error(fn):
    r, c, ref = _loop_setup()
    std = np.zeros((5, 6))
    call = {
        "closed_loop": lambda: mt.closed_loop(r, c, ref, noise_std=std, seed=-1),
        "closed_loop_many": lambda: mt.closed_loop_many(r, c, ref, std, [-1]),
        "measurement_noise": lambda: mt.measurement_noise(std, -1),
    }[fn]
    check_raises(ValueError, "seed", call)


# --------------------------------------------------------------------------- step
def _ctrl(solver="qr", on_invalid="raise", tuned=True, **kw):
    tuning = mt.CovarianceTuning(0.93, phi=2e5, initial_dispersion=100.0) if tuned else None
    return mt.Controller(
        mt.MovingSlide(),
        6,
        0.02,
        I3,
        QU,
        tuning=tuning,
        solver=solver,
        on_invalid=on_invalid,
        u_min=-300.0,
        u_max=300.0,
        **kw,
    )


X_OK = np.array([0.01, -0.005, 0.002, 0.0, 0.0, 0.0])
W_OK = np.tile([0.012, -0.004, 0.0], (6, 1))
A6, B64 = mt.MovingSlide().linearize(X_OK, 0.02)

# (id, kwargs of step, exception, fragment); raise-mode controller
STEP_CASES = [
    ("x-short", dict(x=np.zeros(5)), ValueError, "x"),
    ("x-2d", dict(x=np.zeros((6, 1))), ValueError, "x"),
    ("x-nan", dict(x=np.r_[np.nan, X_OK[1:]]), ValueError, "x"),
    ("x-inf", dict(x=np.r_[X_OK[:5], np.inf]), ValueError, "x"),
    ("x-complex", dict(x=X_OK.astype(complex)), TypeError, "x"),
    ("x-str", dict(x="abcdef"), TypeError, "x"),
    ("x-object", dict(x=np.array([object()] * 6)), TypeError, "x"),
    ("x-unreachable", dict(x=np.array([0.0, 0.6, 0.0, 0, 0, 0])), ValueError, "link 3"),
    ("w-shape", dict(w=np.zeros(4)), ValueError, "w"),
    ("w-horizon", dict(w=np.zeros((5, 3))), ValueError, "w"),
    ("w-3d", dict(w=np.zeros((6, 3, 1))), ValueError, "w"),
    ("w-nan", dict(w=np.where(W_OK == W_OK[0, 0], np.nan, W_OK)), ValueError, "w"),
    ("w-inf", dict(w=np.array([np.inf, 0, 0])), ValueError, "w"),
    ("w-complex", dict(w=W_OK.astype(complex)), TypeError, "w"),
    ("a-only", dict(a=A6), ValueError, "a"),
    ("b-only", dict(b=B64), ValueError, "b"),
    ("a-shape", dict(a=np.eye(5), b=B64), ValueError, "a"),
    ("b-shape", dict(a=A6, b=np.zeros((6, 3))), ValueError, "b"),
    ("a-nan", dict(a=A6 * np.nan, b=B64), ValueError, "a"),
    ("b-inf", dict(a=A6, b=B64 * np.inf), ValueError, "b"),
    ("a-complex", dict(a=A6.astype(complex), b=B64), TypeError, "a"),
    ("u_prev-shape", dict(u_prev=np.zeros(3)), ValueError, "u_prev"),
    ("u_prev-nan", dict(u_prev=np.full(4, np.nan)), ValueError, "u_prev"),
    ("u_prev-str", dict(u_prev="uuuu"), TypeError, "u_prev"),
    # valid shapes, but the numbers overflow inside the step (numerical failure, atomic)
    ("huge-model", dict(a=A6 * 1e300, b=B64 * 1e300), ValueError, ""),
]


def _bad_call(ctrl, kw):
    kw = dict(kw)
    x = kw.pop("x", X_OK)
    w = kw.pop("w", W_OK)
    return ctrl.step(x, w, **kw)


@pytest.mark.parametrize(
    "kw, exc, fragment", [c[1:] for c in STEP_CASES], ids=[c[0] for c in STEP_CASES]
)
def test_step_rejects(kw, exc, fragment):
    ctrl = _ctrl()
    ctrl.step(X_OK, W_OK)
    ctrl.step(X_OK * 1.01, W_OK)
    check_raises(exc, fragment, _bad_call, ctrl, kw)


HOLD_STILL_RAISES = [c for c in STEP_CASES if c[0] not in ("x-nan", "x-inf", "w-nan", "w-inf")]


@pytest.mark.parametrize(
    "kw, exc, fragment", [c[1:] for c in HOLD_STILL_RAISES], ids=[c[0] for c in HOLD_STILL_RAISES]
)
def test_hold_mode_still_rejects_non_measurement_errors(kw, exc, fragment):
    ctrl = _ctrl(on_invalid="hold")
    ctrl.step(X_OK, W_OK)
    ctrl.step(X_OK * 1.01, W_OK)
    check_raises(exc, fragment, _bad_call, ctrl, kw)
    assert ctrl.status == "ok"


def _trajectory(k):
    rng = np.random.default_rng(7)
    xs = []
    x = X_OK.copy()
    for _ in range(k):
        x = x + rng.normal(0, [2e-3, 2e-3, 1e-3, 1e-2, 1e-2, 1e-2])
        x[:3] = np.clip(x[:3], [-0.1, -0.08, -0.1], [0.1, 0.08, 0.1])
        xs.append(x.copy())
    return xs


def _snapshot(ctrl):
    return dict(
        qy=ctrl.qy,
        covariance=ctrl.covariance,
        prediction=ctrl.prediction,
        prediction_error=ctrl.prediction_error,
        last_input=ctrl.last_input,
        status=ctrl.status,
        steps=ctrl.steps,
    )


def _assert_same(s1, s2, where):
    for key in s1:
        a, b = s1[key], s2[key]
        if isinstance(a, np.ndarray):
            assert np.array_equal(a, b), f"{where}: {key} differs"
        else:
            assert a == b, f"{where}: {key} differs ({a} vs {b})"


@pytest.mark.parametrize("solver", ["qr", "riccati"])
@pytest.mark.parametrize(
    "kw, exc, fragment", [c[1:] for c in STEP_CASES], ids=[c[0] for c in STEP_CASES]
)
def test_rejected_step_changes_nothing(solver, kw, exc, fragment):
    xs = _trajectory(8)
    victim, twin = _ctrl(solver), _ctrl(solver)
    k_before = 4
    for i, x in enumerate(xs):
        if i == k_before:
            before = _snapshot(victim)
            check_raises(exc, fragment, _bad_call, victim, kw)
            _assert_same(before, _snapshot(victim), "right after the rejected call")
        up = None if i % 3 else np.full(4, 10.0)  # exercise u_prev too
        u1 = victim.step(x, W_OK, u_prev=up)
        u2 = twin.step(x, W_OK, u_prev=up)
        assert np.array_equal(u1, u2), f"step {i}: u differs"
        _assert_same(_snapshot(victim), _snapshot(twin), f"step {i}")
    assert np.all(victim.prediction_error != 0.0)


@pytest.mark.parametrize("solver", ["qr", "riccati"])
def test_rejected_step_with_caller_model_changes_nothing(solver):
    """LTV use (a=, b= every step): a bad a= leaves the stored A_{k-1}, B_{k-1} intact."""
    robot = mt.MovingSlide()
    xs = _trajectory(7)
    victim, twin = _ctrl(solver), _ctrl(solver)
    for i, x in enumerate(xs):
        a, b = robot.linearize(x, 0.02)
        if i == 3:
            check_raises(ValueError, "a", victim.step, x, W_OK, a=a * np.nan, b=b)
            check_raises(ValueError, "", victim.step, x, W_OK, a=a * 1e300, b=b * 1e300)
        u1 = victim.step(x, W_OK, a=a, b=b)
        u2 = twin.step(x, W_OK, a=a, b=b)
        assert np.array_equal(u1, u2)
        _assert_same(_snapshot(victim), _snapshot(twin), f"step {i}")


@pytest.mark.parametrize("solver", ["qr", "riccati"])
def test_hold_returns_last_input_and_freezes_tuning(solver):
    xs = _trajectory(6)
    ctrl = _ctrl(solver, on_invalid="hold")
    for x in xs[:3]:
        u = ctrl.step(x, W_OK)
    qy, cov = ctrl.qy, ctrl.covariance
    held = ctrl.step(np.full(6, np.nan), W_OK)
    assert ctrl.status == "held"
    assert np.array_equal(held, u)
    assert np.array_equal(ctrl.qy, qy) and np.array_equal(ctrl.covariance, cov)
    held = ctrl.step(xs[3], np.array([np.inf, 0, 0]))
    assert ctrl.status == "held" and np.array_equal(held, u)
    ctrl.step(xs[4], W_OK)
    assert ctrl.status == "ok"
    # no prediction error across the gap: C̃ is not filtered on the first step after it
    assert np.array_equal(ctrl.prediction_error, np.zeros(3))
    assert np.array_equal(ctrl.covariance, cov)


def test_clipped_input_enters_next_prediction_error():
    """e_{k+1} uses the clipped u_k: equal to a controller told u_prev=clipped explicitly."""
    xs = _trajectory(4)
    lim = 1.0
    c1 = mt.Controller(
        mt.MovingSlide(),
        6,
        0.02,
        I3,
        QU,
        tuning=mt.CovarianceTuning(),
        u_min=-lim,
        u_max=lim,
        limits="clip",
    )
    c2 = mt.Controller(mt.MovingSlide(), 6, 0.02, I3, QU, tuning=mt.CovarianceTuning())
    for x in xs:
        u1 = c1.step(x, W_OK)
        assert np.all(np.abs(u1) <= lim)
        u2 = c2.step(x, W_OK, u_prev=np.clip(c2.last_input, -lim, lim) if c2.steps else None)
        assert np.array_equal(c1.prediction_error, c2.prediction_error)
        assert np.array_equal(u1, np.clip(u2, -lim, lim))
