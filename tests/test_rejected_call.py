"""A rejected call leaves the controller exactly as it was (issue 6).

For the robot, a LinearModel and a model implemented in Python, with both solvers, tuned, with
input limits, in ``on_invalid="raise"`` and ``"hold"`` mode: every kind of bad ``step`` call
(wrong shape, wrong dtype, NaN/Inf in ``x`` or ``w``, bad ``u_prev``, bad ``a=``/``b=``, an
unreachable robot pose, a numerical failure inside the step, a Python model returning garbage)
is rejected with ValueError/TypeError, and the next 24 valid steps are bit-identical — ``u``,
``qy``, ``covariance``, ``prediction``, ``prediction_error``, ``last_input``, ``status`` and
``steps`` — to those of a twin controller that never saw the bad call. Bad calls are made
before the first step, mid-run, and several in a row.
"""

from __future__ import annotations

import mpctune as mt
import numpy as np
import pytest

STEPS = 24
#: Steps before which the bad call is made (9 three times in a row).
INJECT = {0: 1, 1: 1, 9: 3, 10: 1, 17: 1}
HORIZON = 8

A_LIN = np.array([[1.0, 0.1, 0.0], [0.0, 0.9, 0.1], [0.0, -0.2, 0.8]])
B_LIN = np.array([[0.0, 0.0], [0.1, 0.0], [0.05, 0.2]])
C_LIN = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])


NO_GARBAGE = object()


class PythonModel:
    """The model protocol implemented in Python (the LinearModel above, or garbage on demand)."""

    nx, nu, ny = 3, 2, 2
    c = C_LIN

    def __init__(self):
        self.garbage = NO_GARBAGE

    def linearize(self, x, ts):
        if self.garbage is not NO_GARBAGE:
            return self.garbage
        return A_LIN.copy(), B_LIN.copy()


def _robot_states(n=STEPS):
    """A wandering trajectory through the workspace, deterministic."""
    steps = mt.measurement_noise(np.tile([2e-3, 2e-3, 1e-3, 1e-2, 1e-2, 1e-2], (n, 1)), 11)
    x = np.array([0.01, -0.005, 0.002, 0.0, 0.0, 0.0])
    out = []
    for d in steps:
        x = x + d
        x[:3] = np.clip(x[:3], [-0.1, -0.08, -0.1], [0.1, 0.08, 0.1])
        out.append(x.copy())
    return out


def _linear_states(n=STEPS):
    return list(mt.measurement_noise(np.full((n, 3), 0.3), 12))


ROBOT_STATES = _robot_states()
LINEAR_STATES = _linear_states()


def _make(kind, solver, on_invalid):
    tuning = mt.CovarianceTuning(0.93, phi=2e5, initial_dispersion=100.0)
    if kind == "robot":
        model, qy, qu, lim = mt.MovingSlide(), np.eye(3), 1e-8 * np.eye(4), 300.0
    else:
        model = mt.LinearModel(A_LIN, B_LIN, C_LIN) if kind == "linear" else PythonModel()
        qy, qu, lim = np.diag([1.0, 0.5]), 1e-2 * np.eye(2), 5.0
    return mt.Controller(
        model,
        HORIZON,
        0.02,
        qy,
        qu,
        tuning=tuning,
        solver=solver,
        u_min=-lim,
        u_max=lim,
        on_invalid=on_invalid,
    )


def _valid_call(kind, k):
    """The k-th valid step: (x, w, kwargs); references change, u_prev is given now and then."""
    if kind == "robot":
        x = ROBOT_STATES[k]
        w = np.tile([0.01 * np.sin(0.3 * k), -0.004, 0.0], (HORIZON, 1))
        w[:, 0] += np.linspace(0.0, 0.002, HORIZON)
        nu = 4
    else:
        x = LINEAR_STATES[k]
        w = np.array([np.cos(0.2 * k), 0.1])
        nu = 2
    if k % 2:
        w = w if w.ndim == 1 else w[0]  # the (ny,) form, held over the horizon
    kw = {}
    if k % 5 == 3:
        kw["u_prev"] = np.linspace(-1.0, 1.0, nu)
    return x, w, kw


def snapshot(ctrl):
    cov = ctrl.covariance
    return dict(
        qy=ctrl.qy.tobytes(),
        covariance=None if cov is None else cov.tobytes(),
        prediction=ctrl.prediction.tobytes(),
        prediction_error=ctrl.prediction_error.tobytes(),
        last_input=ctrl.last_input.tobytes(),
        status=ctrl.status,
        steps=ctrl.steps,
    )


def _nan_at(a, i=0):
    a = np.array(a, dtype=float)
    a.flat[i] = np.nan
    return a


def _robot_ab(x):
    return mt.MovingSlide().linearize(x, 0.02)


def _eye(c, dtype=float):
    return np.eye(c.nx, dtype=dtype)


def _zb(c, extra=0):
    return np.zeros((c.nx, c.nu + extra))


#: (id, applies to, makes the bad call on ``ctrl`` given the valid (x, w) of this step)
#: "raise"-only calls are measurement faults that "hold" mode handles instead of rejecting.
BAD_CALLS = [
    ("x-short", "all", lambda c, x, w: c.step(x[:-1], w)),
    ("x-long", "all", lambda c, x, w: c.step(np.r_[x, 0.0], w)),
    ("x-2d", "all", lambda c, x, w: c.step(x[:, None], w)),
    ("x-empty", "all", lambda c, x, w: c.step(np.zeros(0), w)),
    ("x-complex", "all", lambda c, x, w: c.step(x.astype(complex), w)),
    ("x-str", "all", lambda c, x, w: c.step("x" * len(x), w)),
    ("x-none", "all", lambda c, x, w: c.step(None, w)),
    ("x-nan", "raise", lambda c, x, w: c.step(_nan_at(x, 1), w)),
    ("x-inf", "raise", lambda c, x, w: c.step(np.r_[x[:-1], np.inf], w)),
    ("w-rows", "all", lambda c, x, w: c.step(x, np.zeros((HORIZON - 1, c.ny)))),
    ("w-cols", "all", lambda c, x, w: c.step(x, np.zeros(c.ny + 1))),
    ("w-3d", "all", lambda c, x, w: c.step(x, np.zeros((HORIZON, c.ny, 1)))),
    ("w-complex", "all", lambda c, x, w: c.step(x, np.asarray(w, dtype=complex))),
    ("w-ragged", "all", lambda c, x, w: c.step(x, [[0.0, 1.0], [2.0]])),
    ("w-nan", "raise", lambda c, x, w: c.step(x, _nan_at(w, 1))),
    ("w-inf", "raise", lambda c, x, w: c.step(x, -np.inf * np.ones_like(w))),
    ("u_prev-short", "all", lambda c, x, w: c.step(x, w, u_prev=np.zeros(c.nu - 1))),
    ("u_prev-2d", "all", lambda c, x, w: c.step(x, w, u_prev=np.zeros((c.nu, 1)))),
    ("u_prev-nan", "all", lambda c, x, w: c.step(x, w, u_prev=_nan_at(np.zeros(c.nu)))),
    ("u_prev-inf", "all", lambda c, x, w: c.step(x, w, u_prev=np.full(c.nu, np.inf))),
    ("u_prev-str", "all", lambda c, x, w: c.step(x, w, u_prev="u")),
    ("a-only", "all", lambda c, x, w: c.step(x, w, a=_eye(c))),
    ("b-only", "all", lambda c, x, w: c.step(x, w, b=_zb(c))),
    ("a-shape", "all", lambda c, x, w: c.step(x, w, a=np.eye(c.nx + 1), b=_zb(c))),
    ("b-shape", "all", lambda c, x, w: c.step(x, w, a=_eye(c), b=_zb(c, 1))),
    ("a-nan", "all", lambda c, x, w: c.step(x, w, a=_nan_at(_eye(c)), b=_zb(c))),
    ("b-inf", "all", lambda c, x, w: c.step(x, w, a=_eye(c), b=_zb(c) + np.inf)),
    ("a-complex", "all", lambda c, x, w: c.step(x, w, a=_eye(c, complex), b=_zb(c))),
    # finite, right shapes, but the step fails numerically: rejected after work was done
    ("ab-overflow", "all", lambda c, x, w: c.step(x, w, a=_eye(c) + 1e300, b=_zb(c) + 1e300)),
    # the robot: poses its links cannot reach
    ("pose-unreachable-up", "robot", lambda c, x, w: c.step(np.r_[0.0, 0.6, 0.0, x[3:]], w)),
    ("pose-unreachable-down", "robot", lambda c, x, w: c.step(np.r_[x[0], -0.7, x[2:]], w)),
    ("pose-far", "robot", lambda c, x, w: c.step(np.r_[1e3, 1e3, 0.0, x[3:]], w)),
    ("pose-rotated", "robot", lambda c, x, w: c.step(np.r_[x[:2], 2.0, x[3:]], w)),
]

PY_GARBAGE = [
    ("py-none", None),
    ("py-one", (A_LIN,)),
    ("py-three", (A_LIN, B_LIN, C_LIN)),
    ("py-swapped", (B_LIN, A_LIN)),
    ("py-nan", (np.full_like(A_LIN, np.nan), B_LIN)),
    ("py-inf", (A_LIN, np.full_like(B_LIN, np.inf))),
    ("py-str", ("A", "B")),
    ("py-overflow", (A_LIN * 1e300, B_LIN * 1e300)),
]


def _cases():
    for kind in ("robot", "linear", "python"):
        for mode in ("raise", "hold"):
            for name, where, call in BAD_CALLS:
                if where == "raise" and mode == "hold":
                    continue
                if where in ("robot", "linear") and where != kind:
                    continue
                yield pytest.param(kind, mode, call, id=f"{kind}-{mode}-{name}")
            if kind == "python":
                for name, garbage in PY_GARBAGE:
                    yield pytest.param(kind, mode, garbage, id=f"{kind}-{mode}-{name}")


def _bad(ctrl, bad, x, w):
    """Makes the bad call; it must raise ValueError or TypeError and nothing else."""
    if callable(bad):
        fn = bad
    else:  # Python-model garbage: the model returns ``bad`` from linearize for this call

        def fn(c, x, w):
            c.model.garbage = bad
            try:
                return c.step(x, w)
            finally:
                c.model.garbage = NO_GARBAGE

    try:
        fn(ctrl, x, w)
    except (ValueError, TypeError):
        return
    except BaseException as exc:  # pyo3's PanicException is a BaseException
        pytest.fail(f"bad call raised {type(exc).__name__}: {exc}")
    pytest.fail("bad call was accepted")


@pytest.mark.parametrize("solver", ["qr", "riccati"])
@pytest.mark.parametrize("kind, mode, bad", list(_cases()))
def test_rejected_call_changes_nothing(kind, mode, bad, solver):
    victim, twin = _make(kind, solver, mode), _make(kind, solver, mode)
    for k in range(STEPS):
        x, w, kw = _valid_call(kind, k)
        for _ in range(INJECT.get(k, 0)):
            before = snapshot(victim)
            _bad(victim, bad, x, w)
            assert snapshot(victim) == before, f"step {k}: the rejected call changed the state"
        u1 = victim.step(x, w, **kw)
        u2 = twin.step(x, w, **kw)
        assert u1.tobytes() == u2.tobytes(), f"step {k}: u differs"
        s1, s2 = snapshot(victim), snapshot(twin)
        for key in s1:
            assert s1[key] == s2[key], f"step {k}: {key} differs"
    assert victim.steps == STEPS and victim.status == "ok"
    assert np.any(victim.prediction_error != 0.0)


@pytest.mark.parametrize("solver", ["qr", "riccati"])
@pytest.mark.parametrize("kind", ["robot", "linear"])
def test_rejected_call_with_caller_model_changes_nothing(kind, solver):
    """LTV use (a=, b= at every step): a bad call leaves the stored A_{k-1}, B_{k-1} intact, so
    the next prediction error — and everything after it — is the twin's."""
    victim, twin = _make(kind, solver, "raise"), _make(kind, solver, "raise")
    for k in range(STEPS):
        x, w, kw = _valid_call(kind, k)
        if kind == "robot":
            a, b = _robot_ab(x)
        else:
            a, b = A_LIN * (1.0 + 0.01 * k), B_LIN
        if k in INJECT:
            before = snapshot(victim)
            for bad_a, bad_b in (
                (a * np.nan, b),
                (a, b[:, :-1]),
                (a * 1e300, b * 1e300),
                (a.astype(complex), b),
            ):
                _bad(victim, lambda c, x, w, p=bad_a, q=bad_b: c.step(x, w, a=p, b=q), x, w)
            assert snapshot(victim) == before
        u1 = victim.step(x, w, a=a, b=b, **kw)
        u2 = twin.step(x, w, a=a, b=b, **kw)
        assert u1.tobytes() == u2.tobytes(), f"step {k}: u differs"
        assert snapshot(victim) == snapshot(twin), f"step {k}"


@pytest.mark.parametrize("solver", ["qr", "riccati"])
def test_hold_then_reject_then_resume(solver):
    """Hold steps (NaN measurement) interleaved with rejected calls: the victim still follows the
    twin exactly, status and held inputs included."""
    victim, twin = _make("robot", solver, "hold"), _make("robot", solver, "hold")
    nan_x = np.full(6, np.nan)
    for k in range(STEPS):
        x, w, kw = _valid_call("robot", k)
        if k in (6, 7, 15):
            x = nan_x  # sensor dropout: held by both
            kw = {}
        if k in INJECT or k == 7:
            before = snapshot(victim)
            _bad(victim, lambda c, x, w: c.step(x, w, u_prev=np.zeros(3)), x, w)
            _bad(victim, lambda c, x, w: c.step(np.zeros(5), w), x, w)
            assert snapshot(victim) == before
        u1 = victim.step(x, w, **kw)
        u2 = twin.step(x, w, **kw)
        assert u1.tobytes() == u2.tobytes(), f"step {k}: u differs"
        assert snapshot(victim) == snapshot(twin), f"step {k}"
        assert victim.status == ("held" if k in (6, 7, 15) else "ok")
