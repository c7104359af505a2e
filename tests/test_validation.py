"""Validation at the Python boundary (issue 6): what the table of ``tests/test_parity.py`` lacks.

The rejected arguments of every constructor and ``step`` are rows of ``tests/test_parity.py``, run
on both backends; here: the boundaries the core accepts, the closed loop's arguments, and that a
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


def test_controller_accepts_boundaries():
    r = mt.MovingSlide()
    # horizon 1, psd singular qy, infinite limits, scalar limits, equal limits
    mt.Controller(r, 1, 0.02, np.zeros((3, 3)), QU)
    mt.Controller(r, 3, 1e-6, np.diag([1.0, 0.0, 1.0]), QU, qf=np.zeros((6, 6)))
    c = mt.Controller(r, 3, 0.02, I3, QU, u_min=-np.inf, u_max=np.inf)
    assert np.all(np.isfinite(c.step(np.zeros(6), [0.01, 0, 0])))
    c = mt.Controller(r, 3, 0.02, I3, QU, u_min=5.0, u_max=5.0)
    assert np.array_equal(c.step(np.zeros(6), [0.01, 0, 0]), np.full(4, 5.0))


# --------------------------------------------------------------------------- CovarianceTuning
# The rejected constructor and step arguments of every class are rows of tests/test_parity.py,
# run on both backends; here: what the core accepts, and what a rejected call leaves behind.
def test_both_forgetting_and_half_time_names_forgetting():
    exc = check_raises(ValueError, "forgetting", mt.CovarianceTuning, 0.9, half_time=9.55)
    assert "half_time" in str(exc)


def test_tuning_accepts_boundaries():
    assert mt.CovarianceTuning(min_dispersion=0.0).min_dispersion == 0.0
    t = mt.CovarianceTuning(half_time=9.55)
    assert t.forgetting == pytest.approx(2 ** (-1 / 9.55))
    assert mt.CovarianceTuning().forgetting == 0.93


# --------------------------------------------------------------------------- MovingSlide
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

# (id, kwargs of step, exception, fragment); raise-mode controller. The same calls are rows of
# tests/test_parity.py (both backends, exact classes); here they check that a rejected step
# changes nothing and that the hold mode still raises them.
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
