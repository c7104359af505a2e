"""One table of rejected calls, run on both backends: the core and its twin agree (issue 10).

Every row is ``(id, target, kwargs, exception class, message fragment)``: ``target(mt)`` gives
the callable on backend ``mt`` (``mpctune`` or ``mpctune.reference``), ``kwargs`` are passed to
it (a :class:`Make` value is built on the backend first), and the call must raise exactly
that class (``type(exc) is cls``, not a subclass) with the fragment, which names the argument,
in its message. The expectations are the same for both backends; a row that holds on one
only is a parity bug.

Also here: the public attributes of every class are the same on both backends, and so are
their values after a few steps, a ``reset()`` and a pickle round trip; the constants the twin
reads from the core are the core's.
"""

from __future__ import annotations

import pickle

import mpctune
import mpctune._core as core
import mpctune.reference as reference
import numpy as np
import pytest

BACKENDS = pytest.mark.parametrize("mt", [mpctune, mpctune.reference], ids=["core", "reference"])
MpctuneError, ShapeError = mpctune.MpctuneError, mpctune.ShapeError
I3 = np.eye(3)
QU = 1e-8 * np.eye(4)
NOT_SYM = I3 + np.triu(np.ones((3, 3)), 1)


class Make:
    """A keyword value built on the backend under test: ``Make(lambda mt: mt.MovingSlide())``."""

    def __init__(self, build):
        self.build = build


def _resolve(mt, kwargs):
    return {k: v.build(mt) if isinstance(v, Make) else v for k, v in kwargs.items()}


def _text(exc: BaseException) -> str:
    return " ".join([str(exc), *getattr(exc, "__notes__", [])])


# --------------------------------------------------------------------------- targets
def _lin(mt):
    return mt.LinearModel(np.eye(2), np.ones((2, 1)), np.ones((1, 2)))


LIN = Make(_lin)


class _Protocol:
    """A Python model ``x⁺ = x + u`` (nx = 2, nu = 1, ny = 1); keywords replace an attribute
    (``None``: the attribute is missing)."""

    def __init__(self, **over):
        attrs = {"nx": 2, "nu": 1, "c": np.ones((1, 2)), "linearize": self._linearize, **over}
        for k, v in attrs.items():
            if v is not None:
                setattr(self, k, v)

    @staticmethod
    def _linearize(x, ts):
        return np.eye(2), np.ones((2, 1))


def _controller(mt):
    """``Controller``; defaults: the robot, horizon 5, ts 0.02, ``Qy = I``, ``Qu = 1e-8 I``."""

    def make(**kw):
        kw = {"model": mt.MovingSlide(), "horizon": 5, "ts": 0.02, "qy": I3, "qu": QU, **kw}
        args = [kw.pop(k) for k in ("model", "horizon", "ts", "qy", "qu")]
        return mt.Controller(*args, **kw)

    return make


X_OK = np.array([0.01, -0.005, 0.002, 0.0, 0.0, 0.0])
W_OK = np.tile([0.012, -0.004, 0.0], (6, 1))
A6, B64 = mpctune.MovingSlide().linearize(X_OK, 0.02)


def _stepper(mt):
    """``step`` of a tuned, limited robot controller after two steps; ``x``, ``w`` default."""
    tuning = mt.CovarianceTuning(0.93, phi=2e5, initial_dispersion=100.0)
    ctrl = mt.Controller(
        mt.MovingSlide(), 6, 0.02, I3, QU, tuning=tuning, u_min=-300.0, u_max=300.0
    )
    ctrl.step(X_OK, W_OK)
    ctrl.step(X_OK * 1.01, W_OK)

    def step(**kw):
        return ctrl.step(kw.pop("x", X_OK), kw.pop("w", W_OK), **kw)

    return step


def _oscillator(mt):
    return mt.LinearModel([[0.99, 0.05], [-0.4, 0.98]], [[0.001], [0.05]], [[1.0, 0.0]])


def _kalman(mt):
    """``KalmanFilter`` on a two-state oscillator, ``ts = 0.05``; ``q``, ``r`` default."""

    def make(**kw):
        kw = {"model": _oscillator(mt), "ts": 0.05, "q": np.diag([1e-4, 1e-3]), "r": [[1e-2]], **kw}
        args = [kw.pop(k) for k in ("model", "ts", "q", "r")]
        return mt.KalmanFilter(*args, **kw)

    return make


def _update(mt):
    """``update`` of the oscillator's filter after two updates; ``y``, ``u_prev`` default."""
    kf = _kalman(mt)()
    kf.update([0.1], [0.0])
    kf.update([0.2], [0.5])

    def update(**kw):
        return kf.update(kw.pop("y", [0.1]), kw.pop("u_prev", [0.0]), **kw)

    return update


def _linear_model(mt):
    def make(**kw):
        kw = {"a": np.eye(2), "b": np.ones((2, 1)), "c": np.ones((1, 2)), **kw}
        return mt.LinearModel(kw.pop("a"), kw.pop("b"), kw.pop("c"), **kw)

    return make


def _method(name):
    """Method ``name`` of a default robot, called with ``args=`` positionally."""

    def target(mt):
        method = getattr(mt.MovingSlide(), name)
        return lambda args: method(*args)

    return target


def _ctor(name):
    return lambda mt: getattr(mt, name)


# --------------------------------------------------------------------------- the table
CONTROLLER = [
    ("horizon-0", dict(horizon=0), MpctuneError, "horizon"),
    ("horizon-neg", dict(horizon=-3), MpctuneError, "horizon"),
    ("horizon-float", dict(horizon=2.5), TypeError, "horizon"),
    ("horizon-str", dict(horizon="10"), TypeError, "horizon"),
    ("horizon-bool", dict(horizon=True), TypeError, "horizon"),
    ("horizon-huge", dict(horizon=2**62), MpctuneError, "horizon"),
    ("horizon-beyond-i64", dict(horizon=2**70), MpctuneError, "horizon"),
    ("ts-0", dict(ts=0.0), MpctuneError, "ts"),
    ("ts-neg", dict(ts=-0.02), MpctuneError, "ts"),
    ("ts-nan", dict(ts=np.nan), MpctuneError, "ts"),
    ("ts-inf", dict(ts=np.inf), MpctuneError, "ts"),
    ("ts-str", dict(ts="0.02"), TypeError, "ts"),
    ("ts-bool", dict(ts=True), TypeError, "ts"),
    ("qy-shape", dict(qy=np.eye(2)), ShapeError, "qy"),
    ("qy-1d", dict(qy=np.ones(3)), ShapeError, "qy"),
    ("qy-scalar", dict(qy=1.0), ShapeError, "qy"),
    ("qy-3d", dict(qy=np.ones((3, 3, 1))), ShapeError, "qy"),
    ("qy-complex", dict(qy=I3.astype(complex)), TypeError, "qy"),
    ("qy-str", dict(qy=np.full((3, 3), "a")), TypeError, "qy"),
    ("qy-object", dict(qy=np.full((3, 3), object())), TypeError, "qy"),
    ("qy-none", dict(qy=None), TypeError, "qy"),
    ("qy-nan", dict(qy=I3 * np.nan), MpctuneError, "qy"),
    ("qy-inf", dict(qy=np.where(I3 > 0, np.inf, 0.0)), MpctuneError, "qy"),
    ("qy-not-psd", dict(qy=-I3), MpctuneError, "qy"),
    ("qy-indefinite", dict(qy=np.diag([1.0, -1e-3, 1.0])), MpctuneError, "qy"),
    ("qy-not-symmetric", dict(qy=NOT_SYM), MpctuneError, "qy: must be symmetric"),
    ("qu-shape", dict(qu=np.eye(3)), ShapeError, "qu"),
    ("qu-complex", dict(qu=QU.astype(complex)), TypeError, "qu"),
    ("qu-str", dict(qu=np.full((4, 4), "x")), TypeError, "qu"),
    ("qu-nan", dict(qu=QU * np.nan), MpctuneError, "qu"),
    ("qu-zero", dict(qu=0 * QU), MpctuneError, "qu"),
    ("qu-psd-singular", dict(qu=np.diag([1.0, 1.0, 1.0, 0.0])), MpctuneError, "qu"),
    ("qu-neg", dict(qu=-QU), MpctuneError, "qu"),
    (
        "qu-not-symmetric",
        dict(qu=np.eye(4) + np.triu(np.ones((4, 4)), 1)),
        MpctuneError,
        "qu: must be symmetric",
    ),
    ("qf-shape", dict(qf=np.eye(5)), ShapeError, "qf"),
    ("qf-not-psd", dict(qf=-np.eye(6)), MpctuneError, "qf"),
    ("qf-not-symmetric", dict(qf=np.eye(6) + np.triu(np.ones((6, 6)), 1)), MpctuneError, "qf"),
    ("qf-nan", dict(qf=np.eye(6) * np.nan), MpctuneError, "qf"),
    ("qf-complex", dict(qf=np.eye(6).astype(complex)), TypeError, "qf"),
    ("qdu-shape", dict(qdu=np.eye(3)), ShapeError, "qdu"),
    ("qdu-not-psd", dict(qdu=-np.eye(4)), MpctuneError, "qdu"),
    ("u_min>u_max", dict(u_min=1.0, u_max=0.0), MpctuneError, "u_min"),
    ("u_min>u_max-vec", dict(u_min=[0, 0, 2, 0], u_max=[1, 1, 1, 1]), MpctuneError, "u_min"),
    ("u_min-nan", dict(u_min=np.nan), MpctuneError, "u_min"),
    ("u_max-nan", dict(u_max=[0, np.nan, 0, 0]), MpctuneError, "u_max"),
    ("u_max--inf", dict(u_max=-np.inf), MpctuneError, "u_max"),
    ("u_min-shape", dict(u_min=np.ones(3)), ShapeError, "u_min"),
    ("u_max-shape", dict(u_max=np.ones((4, 1))), ShapeError, "u_max"),
    ("u_max-str", dict(u_max="big"), TypeError, "u_max"),
    ("u_min-complex", dict(u_min=1j), TypeError, "u_min"),
    ("du_max-neg", dict(du_max=-1.0), MpctuneError, "du_max"),
    ("du_max-nan", dict(du_max=np.nan), MpctuneError, "du_max"),
    ("du_max-shape", dict(du_max=np.ones(3)), ShapeError, "du_max"),
    ("solver", dict(solver="lu"), MpctuneError, "solver"),
    ("solver-type", dict(solver=3), TypeError, "solver"),
    ("limits", dict(limits="soft"), MpctuneError, "limits"),
    ("limits-type", dict(limits=None), TypeError, "limits"),
    ("on_invalid", dict(on_invalid="ignore"), MpctuneError, "on_invalid"),
    ("on_invalid-type", dict(on_invalid=None), TypeError, "on_invalid"),
    ("tuning-type", dict(tuning=0.93), TypeError, "tuning"),
    ("model-type", dict(model="robot"), TypeError, "model"),
    ("model-none", dict(model=None), TypeError, "model"),
    (
        "model-no-linearize",
        dict(model=Make(lambda mt: _Protocol(linearize=None))),
        TypeError,
        "model",
    ),
    ("model-nx-0", dict(model=Make(lambda mt: _Protocol(nx=0))), MpctuneError, "model.nx"),
    ("model-nx-float", dict(model=Make(lambda mt: _Protocol(nx=2.0))), TypeError, "model.nx"),
    (
        "model-c-shape",
        dict(model=Make(lambda mt: _Protocol(c=np.ones((1, 3))))),
        ShapeError,
        "model.c",
    ),
    (
        "model-c-nan",
        dict(model=Make(lambda mt: _Protocol(c=np.full((1, 2), np.nan)))),
        MpctuneError,
        "model.c",
    ),
    ("linear-qy-shape", dict(model=LIN, qy=I3, qu=np.eye(1)), ShapeError, "qy"),
    ("linear-qu-shape", dict(model=LIN, qy=np.eye(1), qu=QU), ShapeError, "qu"),
    (
        "linear-qf-shape",
        dict(model=LIN, qy=np.eye(1), qu=np.eye(1), qf=np.eye(3)),
        ShapeError,
        "qf",
    ),
]

STEP = [
    ("x-short", dict(x=np.zeros(5)), ShapeError, "x: expected (6,) but found (5,)"),
    ("x-2d", dict(x=np.zeros((6, 1))), ShapeError, "x"),
    ("x-nan", dict(x=np.r_[np.nan, X_OK[1:]]), MpctuneError, "x: contains NaN or Inf"),
    ("x-inf", dict(x=np.r_[X_OK[:5], np.inf]), MpctuneError, "x"),
    ("x-complex", dict(x=X_OK.astype(complex)), TypeError, "x"),
    ("x-str", dict(x="abcdef"), TypeError, "x"),
    ("x-object", dict(x=np.array([object()] * 6)), TypeError, "x"),
    ("x-unreachable", dict(x=np.array([0.0, 0.6, 0.0, 0, 0, 0])), MpctuneError, "link 3"),
    ("w-shape", dict(w=np.zeros(4)), ShapeError, "w"),
    ("w-horizon", dict(w=np.zeros((5, 3))), ShapeError, "w"),
    ("w-3d", dict(w=np.zeros((6, 3, 1))), ShapeError, "w"),
    ("w-nan", dict(w=np.where(W_OK == W_OK[0, 0], np.nan, W_OK)), MpctuneError, "w"),
    ("w-inf", dict(w=np.array([np.inf, 0, 0])), MpctuneError, "w"),
    ("w-complex", dict(w=W_OK.astype(complex)), TypeError, "w"),
    ("a-only", dict(a=A6), MpctuneError, "b"),
    ("b-only", dict(b=B64), MpctuneError, "a"),
    ("a-shape", dict(a=np.eye(5), b=B64), ShapeError, "a"),
    ("b-shape", dict(a=A6, b=np.zeros((6, 3))), ShapeError, "b"),
    ("a-nan", dict(a=A6 * np.nan, b=B64), MpctuneError, "a"),
    ("b-inf", dict(a=A6, b=B64 * np.inf), MpctuneError, "b"),
    ("a-complex", dict(a=A6.astype(complex), b=B64), TypeError, "a"),
    ("u_prev-shape", dict(u_prev=np.zeros(3)), ShapeError, "u_prev"),
    ("u_prev-nan", dict(u_prev=np.full(4, np.nan)), MpctuneError, "u_prev"),
    ("u_prev-str", dict(u_prev="uuuu"), TypeError, "u_prev"),
    ("prediction_error-shape", dict(prediction_error=np.zeros(2)), ShapeError, "prediction_error"),
    (
        "prediction_error-nan",
        dict(prediction_error=np.full(3, np.nan)),
        MpctuneError,
        "prediction_error",
    ),
]

TUNING = [
    ("forgetting-0", dict(forgetting=0.0), MpctuneError, "forgetting"),
    ("forgetting-1", dict(forgetting=1.0), MpctuneError, "forgetting"),
    ("forgetting-neg", dict(forgetting=-0.5), MpctuneError, "forgetting"),
    ("forgetting-gt1", dict(forgetting=1.5), MpctuneError, "forgetting"),
    ("forgetting-nan", dict(forgetting=np.nan), MpctuneError, "forgetting"),
    ("forgetting-inf", dict(forgetting=np.inf), MpctuneError, "forgetting"),
    ("forgetting-str", dict(forgetting="0.9"), TypeError, "forgetting"),
    ("forgetting-bool", dict(forgetting=True), TypeError, "forgetting"),
    ("half_time-bool", dict(half_time=True), TypeError, "half_time"),
    ("level-bool", dict(level=False), TypeError, "level"),
    ("max_dispersion-bool", dict(max_dispersion=True), TypeError, "max_dispersion"),
    ("forgetting-complex", dict(forgetting=0.9j), TypeError, "forgetting"),
    ("half_time-0", dict(half_time=0.0), MpctuneError, "half_time"),
    ("half_time-neg", dict(half_time=-1.0), MpctuneError, "half_time"),
    ("half_time-nan", dict(half_time=np.nan), MpctuneError, "half_time"),
    ("half_time-inf", dict(half_time=np.inf), MpctuneError, "half_time"),
    ("half_time-str", dict(half_time="9"), TypeError, "half_time"),
    ("both", dict(forgetting=0.9, half_time=9.55), MpctuneError, "half_time"),
    ("phi-0", dict(phi=0.0), MpctuneError, "phi"),
    ("phi-neg", dict(phi=-1.0), MpctuneError, "phi"),
    ("phi-nan", dict(phi=np.nan), MpctuneError, "phi"),
    ("phi-inf", dict(phi=np.inf), MpctuneError, "phi"),
    ("phi-str", dict(phi="1"), TypeError, "phi"),
    ("phi-bool", dict(phi=True), TypeError, "phi"),
    ("d0-0", dict(initial_dispersion=0.0), MpctuneError, "initial_dispersion"),
    ("d0-neg", dict(initial_dispersion=-100.0), MpctuneError, "initial_dispersion"),
    ("d0-nan", dict(initial_dispersion=np.nan), MpctuneError, "initial_dispersion"),
    ("d0-inf", dict(initial_dispersion=np.inf), MpctuneError, "initial_dispersion"),
    ("min_dispersion-neg", dict(min_dispersion=-1e-9), MpctuneError, "min_dispersion"),
    ("min_dispersion-nan", dict(min_dispersion=np.nan), MpctuneError, "min_dispersion"),
    ("min_dispersion-inf", dict(min_dispersion=np.inf), MpctuneError, "min_dispersion"),
    ("law", dict(law="covariance"), MpctuneError, "law"),
    ("law-type", dict(law=1), TypeError, "law"),
    ("exponent-too-big", dict(law="power", exponent=9.0), MpctuneError, "exponent"),
]

ROBOT = [
    ("platform_mass-0", dict(platform_mass=0.0), MpctuneError, "platform_mass"),
    ("platform_mass-neg", dict(platform_mass=-6.0), MpctuneError, "platform_mass"),
    ("platform_mass-nan", dict(platform_mass=np.nan), MpctuneError, "platform_mass"),
    ("platform_mass-inf", dict(platform_mass=np.inf), MpctuneError, "platform_mass"),
    ("platform_mass-str", dict(platform_mass="6"), TypeError, "platform_mass"),
    ("platform_mass-bool", dict(platform_mass=True), TypeError, "platform_mass"),
    ("platform_inertia-0", dict(platform_inertia=0.0), MpctuneError, "platform_inertia"),
    ("slider_mass-neg", dict(slider_mass=-2.0), MpctuneError, "slider_mass"),
    ("slider_mass-0", dict(slider_mass=0.0), MpctuneError, "slider_mass"),
    ("slider_mass-inf", dict(slider_mass=np.inf), MpctuneError, "slider_mass"),
    ("slider_friction-neg", dict(slider_friction=-1.0), MpctuneError, "slider_friction"),
    ("slider_friction-nan", dict(slider_friction=np.nan), MpctuneError, "slider_friction"),
    ("slider_friction-inf", dict(slider_friction=np.inf), MpctuneError, "slider_friction"),
    ("force_limit-0", dict(force_limit=0.0), MpctuneError, "force_limit"),
    ("force_limit-neg", dict(force_limit=-300.0), MpctuneError, "force_limit"),
    ("force_limit-nan", dict(force_limit=np.nan), MpctuneError, "force_limit"),
    ("force_limit--inf", dict(force_limit=-np.inf), MpctuneError, "force_limit"),
    ("rail_y-neg", dict(rail_y=-0.45), MpctuneError, "rail_y"),
    ("rail_y-0", dict(rail_y=0.0), MpctuneError, "rail_y"),
    ("rail_y-inf", dict(rail_y=np.inf), MpctuneError, "rail_y"),
    ("rail_y-too-long", dict(rail_y=2e3, link_length=2e3), MpctuneError, "rail_y"),
    ("link_length-0", dict(link_length=0.0), MpctuneError, "link_length"),
    ("link_length-neg", dict(link_length=-0.6), MpctuneError, "link_length"),
    ("link_length-nan", dict(link_length=np.nan), MpctuneError, "link_length"),
    ("link_length-too-long", dict(link_length=1.5e3), MpctuneError, "link_length"),
    ("link-too-short", dict(link_length=0.30), MpctuneError, "link 1"),
    # The worst default joint is 0.5768 m from its rail: within the margin 0.1 L it needs
    # L >= 0.5768 / sqrt(1 - 0.1²) = 0.5797 m, so 0.578 reaches but without the margin.
    ("link-within-margin", dict(link_length=0.578), MpctuneError, "link_length"),
    ("rail-too-far", dict(rail_y=2.0), MpctuneError, "link_length"),
    (
        "link-4-too-short",
        dict(joints=[[-0.15, 0.05], [0.15, 0.05], [-0.15, -0.05], [0.15, 0.35]]),
        MpctuneError,
        "link 4",
    ),
    ("joints-shape", dict(joints=np.zeros((3, 2))), ShapeError, "joints"),
    ("joints-nan", dict(joints=[[np.nan, 0.0]] * 4), MpctuneError, "joints"),
    ("joints-too-far", dict(joints=[[2e3, 0.0]] * 4), MpctuneError, "joints"),
    ("joints-str", dict(joints="abc"), TypeError, "joints"),
    ("joints-complex", dict(joints=np.zeros((4, 2), complex)), TypeError, "joints"),
]

ROBOT_METHODS = [
    ("ik-shape", "inverse_kinematics", (np.zeros(2),), ShapeError, "pose"),
    ("ik-nan", "inverse_kinematics", (np.array([np.nan, 0, 0]),), MpctuneError, "pose"),
    ("ik-complex", "inverse_kinematics", (np.zeros(3, complex),), TypeError, "pose"),
    ("ik-str", "inverse_kinematics", ("abc",), TypeError, "pose"),
    ("ik-up", "inverse_kinematics", (np.array([0.0, 0.6, 0.0]),), MpctuneError, "link 3"),
    ("ik-down", "inverse_kinematics", (np.array([0.0, -0.6, 0.0]),), MpctuneError, "link 1"),
    ("ik-far-up", "inverse_kinematics", (np.array([0.0, 1e3, 0.0]),), MpctuneError, "link"),
    ("jac-shape", "jacobian", (np.zeros((2, 4)),), ShapeError, "pose"),
    ("jac-up", "jacobian", (np.array([0.0, 0.6, 0.0]),), MpctuneError, "link 3"),
    ("jdot-vel-shape", "jacobian_dot", (np.zeros(3), np.zeros(2)), ShapeError, "velocity"),
    ("jdot-vel-nan", "jacobian_dot", (np.zeros(3), np.full(3, np.nan)), MpctuneError, "velocity"),
    ("mass-shape", "mass_matrix", (np.zeros(4),), ShapeError, "pose"),
    ("mass-up", "mass_matrix", (np.array([0.0, 0.6, 0.0]),), MpctuneError, "link 3"),
    ("acc-x-shape", "acceleration", (np.zeros(5), np.zeros(4)), ShapeError, "x"),
    ("acc-u-shape", "acceleration", (np.zeros(6), np.zeros(3)), ShapeError, "u"),
    ("acc-u-inf", "acceleration", (np.zeros(6), np.full(4, np.inf)), MpctuneError, "u"),
    (
        "acc-batch-mismatch",
        "acceleration",
        (np.zeros((2, 6)), np.zeros((3, 4))),
        ShapeError,
        "u",
    ),
    ("cont-shape", "continuous", (np.zeros(7),), ShapeError, "x"),
    ("lin-x-shape", "linearize", (np.zeros(5), 0.02), ShapeError, "x"),
    ("lin-ts-0", "linearize", (np.zeros(6), 0.0), MpctuneError, "ts"),
    ("lin-ts-nan", "linearize", (np.zeros(6), np.nan), MpctuneError, "ts"),
    ("lin-ts-str", "linearize", (np.zeros(6), "0.02"), TypeError, "ts"),
    ("lin-ts-bool", "linearize", (np.zeros(6), True), TypeError, "ts"),
    ("sim-ts-bool", "simulate_step", (np.zeros(6), np.zeros(4), True), TypeError, "ts"),
    ("sim-ts-0", "simulate_step", (np.zeros(6), np.zeros(4), 0.0), MpctuneError, "ts"),
    ("sim-ts-neg", "simulate_step", (np.zeros(6), np.zeros(4), -0.02), MpctuneError, "ts"),
    (
        "sim-substeps-0",
        "simulate_step",
        (np.zeros(6), np.zeros(4), 0.02, 0),
        MpctuneError,
        "substeps",
    ),
    (
        "sim-substeps-neg",
        "simulate_step",
        (np.zeros(6), np.zeros(4), 0.02, -1),
        MpctuneError,
        "substeps",
    ),
    (
        "sim-substeps-float",
        "simulate_step",
        (np.zeros(6), np.zeros(4), 0.02, 2.5),
        TypeError,
        "substeps",
    ),
    ("sim-x-nan", "simulate_step", (np.full(6, np.nan), np.zeros(4), 0.02), MpctuneError, "x"),
    ("sim-u-shape", "simulate_step", (np.zeros(6), np.zeros(5), 0.02), ShapeError, "u"),
]

LINEAR = [
    ("b-rows", dict(b=np.ones((3, 1))), ShapeError, "b"),
    ("c-cols", dict(c=np.ones((1, 3))), ShapeError, "c"),
    ("a-not-square", dict(a=np.ones((2, 3)), c=np.ones((1, 3))), ShapeError, "a"),
    ("a-empty", dict(a=np.zeros((0, 0)), b=np.ones((0, 1)), c=np.ones((1, 0))), MpctuneError, "a"),
    ("b-no-inputs", dict(b=np.ones((2, 0))), MpctuneError, "b"),
    ("c-no-outputs", dict(c=np.ones((0, 2))), MpctuneError, "c"),
    ("a-nan", dict(a=np.eye(2) * np.nan), MpctuneError, "a"),
    ("b-inf", dict(b=np.full((2, 1), np.inf)), MpctuneError, "b"),
    ("c-nan", dict(c=np.full((1, 2), np.nan)), MpctuneError, "c"),
    ("a-1d", dict(a=np.ones(2)), ShapeError, "a"),
    ("a-complex", dict(a=np.eye(2, dtype=complex)), TypeError, "a"),
    ("b-str", dict(b=np.full((2, 1), "b")), TypeError, "b"),
    ("c-object", dict(c=np.full((1, 2), object())), TypeError, "c"),
]

KALMAN = [
    ("q-shape", dict(q=np.eye(3)), ShapeError, "q:"),
    ("q-asymmetric", dict(q=[[1.0, 0.5], [0.0, 1.0]]), MpctuneError, "q: must be symmetric"),
    (
        "q-indefinite",
        dict(q=[[1.0, 0.0], [0.0, -1e-3]]),
        MpctuneError,
        "q: must be symmetric positive",
    ),
    ("q-nan", dict(q=[[np.nan, 0.0], [0.0, 1.0]]), MpctuneError, "q:"),
    ("r-singular", dict(r=[[0.0]]), MpctuneError, "r: must be symmetric positive definite"),
    ("r-inf", dict(r=[[np.inf]]), MpctuneError, "r:"),
    ("r-shape", dict(r=np.eye(2)), ShapeError, "r:"),
    ("x0-shape", dict(x0=[1.0, 2.0, 3.0]), ShapeError, "x0:"),
    ("x0-nan", dict(x0=[np.nan, 0.0]), MpctuneError, "x0:"),
    ("p0-indefinite", dict(p0=-np.eye(2)), MpctuneError, "p0: must be symmetric positive"),
    ("ts-zero", dict(ts=0.0), MpctuneError, "ts:"),
    ("ts-nan", dict(ts=np.nan), MpctuneError, "ts:"),
    ("ts-str", dict(ts="0.1"), TypeError, "ts"),
    ("steady-with-p0", dict(steady=True, p0=np.eye(2)), MpctuneError, "p0:"),
    ("steady-str", dict(steady="yes"), TypeError, "steady"),
    (
        "steady-robot",
        dict(model=Make(lambda mt: mt.MovingSlide()), q=np.eye(6), r=I3, steady=True),
        MpctuneError,
        "steady: steady=True needs",
    ),
    ("model-object", dict(model=object()), TypeError, "model"),
]

UPDATE = [
    ("y-shape", dict(y=[0.1, 0.2]), ShapeError, "y"),
    ("y-nan", dict(y=[np.nan]), MpctuneError, "y"),
    ("u_prev-inf", dict(u_prev=[np.inf]), MpctuneError, "u_prev"),
    ("u_prev-shape", dict(u_prev=[0.0, 1.0]), ShapeError, "u_prev"),
    ("a-only", dict(a=np.eye(2)), MpctuneError, "b"),
    ("a-shape", dict(a=np.eye(3), b=np.ones((3, 1))), ShapeError, "a"),
    ("a-nan", dict(a=np.full((2, 2), np.nan), b=np.ones((2, 1))), MpctuneError, "a"),
]

PHI = [
    ("zeros", dict(errors=np.zeros((5, 3))), MpctuneError, "errors"),
    ("empty", dict(errors=np.zeros((0, 3))), MpctuneError, "errors"),
    ("1d", dict(errors=np.ones(3)), ShapeError, "errors"),
    ("nan", dict(errors=np.full((3, 3), np.nan)), MpctuneError, "errors"),
    ("inf", dict(errors=np.full((3, 3), np.inf)), MpctuneError, "errors"),
    ("complex", dict(errors=np.ones((3, 3), complex)), TypeError, "errors"),
    ("str", dict(errors=np.full((3, 3), "e")), TypeError, "errors"),
]


def _rows():
    """All rows as ``(id, target, kwargs, cls, fragment)``."""
    for group, target, rows in (
        ("Controller", _controller, CONTROLLER),
        ("step", _stepper, STEP),
        ("CovarianceTuning", _ctor("CovarianceTuning"), TUNING),
        ("MovingSlide", _ctor("MovingSlide"), ROBOT),
        ("LinearModel", _linear_model, LINEAR),
        ("KalmanFilter", _kalman, KALMAN),
        ("update", _update, UPDATE),
        ("calibrate_phi", _ctor("calibrate_phi"), PHI),
    ):
        for name, kwargs, cls, fragment in rows:
            yield f"{group}:{name}", target, kwargs, cls, fragment
    for name, method, args, cls, fragment in ROBOT_METHODS:
        yield f"MovingSlide.{method}:{name}", _method(method), {"args": args}, cls, fragment


TABLE = list(_rows())


@BACKENDS
@pytest.mark.parametrize(
    "target, kwargs, cls, fragment", [r[1:] for r in TABLE], ids=[r[0] for r in TABLE]
)
def test_rejects_alike(mt, target, kwargs, cls, fragment):
    call = target(mt)
    with pytest.raises(BaseException) as info:
        call(**_resolve(mt, kwargs))
    exc = info.value
    assert type(exc) is cls, f"expected {cls.__name__}, got {type(exc).__name__}: {exc}"
    assert fragment in _text(exc), f"{fragment!r} not in {_text(exc)!r}"


def test_table_ids_are_unique():
    ids = [r[0] for r in TABLE]
    assert len(ids) == len(set(ids))


# --------------------------------------------------------------------------- attributes
def public(obj):
    return {n for n in dir(obj) if not n.startswith("_")}


def _objects(mt):
    """One of each class on backend ``mt``, the stateful ones after a few calls."""
    lin = mt.LinearModel([[1.0, 0.1], [0.0, 1.0]], [[0.005], [0.1]], [[1.0, 0.0]])
    tuning = mt.CovarianceTuning(half_time=3.0, phi=1e2, initial_dispersion=10.0)
    ctrl = mt.Controller(
        lin,
        8,
        0.1,
        np.eye(1),
        1e-2 * np.eye(1),
        tuning=tuning,
        u_min=-0.4,
        u_max=0.4,
        on_invalid="hold",
        du_max=0.3,
    )
    kf = mt.KalmanFilter(lin, 0.1, 1e-4 * np.eye(2), [[1e-2]])
    x, u = np.array([0.3, -0.1]), np.zeros(1)
    for k in range(6):
        y = lin.c @ x + 0.01 * np.sin(k + 1.0)
        x_hat = kf.update(y, u)
        u = ctrl.step(x_hat, np.ones(1)) if k != 3 else ctrl.step(np.full(2, np.nan), np.ones(1))
        x = lin.a @ x + lin.b @ u
    return {
        "Controller": ctrl,
        "KalmanFilter": kf,
        "LinearModel": lin,
        "MovingSlide": mt.MovingSlide(link_length=0.62, slider_friction=0.0),
        "CovarianceTuning": tuning,
    }


#: Attributes whose values differ by design: the twin's primal active-set QP counts its own
#: iterations (the core's is a dual method), and the models are each backend's own object.
BY_DESIGN = {"qp_iterations", "model", "tuning"}

# Issue 25's Controller attributes are in the core's binding; the twin gains them in its own
# change. Until it has all of them its Controller is expected to differ (strictly: once it has
# them, the mark lifts itself and the Controller cases must pass).
ISSUE_25 = {"y_min", "y_max", "x_min", "x_max", "control_horizon", "soft_weight", "violation"}
CLASSES = [
    pytest.param(
        "Controller",
        marks=pytest.mark.xfail(
            not ISSUE_25 <= set(dir(reference.Controller)),
            reason="the twin does not have issue 25's attributes yet",
            strict=True,
        ),
    ),
    "KalmanFilter",
    "LinearModel",
    "MovingSlide",
    "CovarianceTuning",
]


def assert_same_values(core_obj, ref_obj, where):
    """Every public non-callable attribute of the two objects agrees (arrays to 1e-10)."""
    for name in sorted(public(core_obj)):
        a = getattr(core_obj, name)
        if callable(a) or name in BY_DESIGN:
            continue
        b = getattr(ref_obj, name)
        if name == "active_constraints":
            a, b = sorted(a), sorted(b)
        if a is None or b is None or isinstance(a, str | bool | list | tuple):
            assert a == b, f"{where}.{name}: {a!r} vs {b!r}"
        elif isinstance(a, dict) or type(a).__name__ == "mappingproxy":
            assert dict(a) == dict(b), f"{where}.{name}"
        else:
            a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
            assert a.shape == b.shape, f"{where}.{name}: {a.shape} vs {b.shape}"
            assert np.array_equal(np.isfinite(a), np.isfinite(b)), f"{where}.{name}"
            assert np.array_equal(a[~np.isfinite(a)], b[~np.isfinite(b)]), f"{where}.{name}"
            a, b = np.where(np.isfinite(a), a, 0.0), np.where(np.isfinite(b), b, 0.0)
            scale = max(1.0, float(np.max(np.abs(b), initial=0.0)))
            err = float(np.max(np.abs(a - b), initial=0.0))
            assert err <= 1e-10 * scale, f"{where}.{name}: deviation {err:.3e}"


@pytest.fixture(scope="module")
def objects():
    return _objects(mpctune), _objects(reference)


@pytest.mark.parametrize("cls", CLASSES)
def test_public_attributes_are_the_same(objects, cls):
    core_obj, ref_obj = objects[0][cls], objects[1][cls]
    assert public(core_obj) == public(ref_obj)
    assert public(getattr(mpctune, cls)) == public(getattr(reference, cls))


@pytest.mark.parametrize("cls", CLASSES)
def test_values_agree_after_steps_reset_and_pickle(cls):
    core_obj, ref_obj = _objects(mpctune)[cls], _objects(reference)[cls]
    assert_same_values(core_obj, ref_obj, cls)
    core_back, ref_back = pickle.loads(pickle.dumps(core_obj)), pickle.loads(pickle.dumps(ref_obj))
    assert_same_values(core_back, ref_back, f"{cls} (unpickled)")
    assert_same_values(core_back, core_obj, f"{cls} (core round trip)")
    if hasattr(core_obj, "reset"):
        core_obj.reset()
        ref_obj.reset()
        assert_same_values(core_obj, ref_obj, f"{cls} (after reset)")


def test_controller_counts_steps_and_keeps_its_model():
    for mt in (mpctune, reference):
        ctrl = _objects(mt)["Controller"]
        assert ctrl.steps == 6  # the held step counts
        assert isinstance(ctrl.model, mt.LinearModel)
        assert pickle.loads(pickle.dumps(ctrl)).steps == 6
        ctrl.reset()
        assert ctrl.steps == 0


def test_the_twin_has_the_core_module_names():
    missing = public(core) - public(reference) - {"__version__"}
    assert not missing, sorted(missing)


CONSTANTS = [n for n in dir(core) if n.isupper() and not n.startswith("_")]


@pytest.mark.parametrize("name", CONSTANTS)
def test_constants_are_the_core_s(name):
    assert getattr(reference, name) == getattr(core, name)


def test_tuning_defaults_are_the_core_s():
    """``CovarianceTuning.DEFAULTS`` is the Rust ``Default``; a tuning left to its defaults has
    those values on both backends, and ``None`` means "the default"."""
    d = dict(mpctune.CovarianceTuning.DEFAULTS)
    assert dict(reference.CovarianceTuning.DEFAULTS) == d
    assert (d["forgetting"], d["phi"], d["initial_dispersion"], d["law"]) == (
        0.93,
        1.0,
        100.0,
        "precision",
    )  # the paper's set-up (DESIGN §4)
    for mt in (mpctune, reference):
        for t in (
            mt.CovarianceTuning(),
            mt.CovarianceTuning(**{k: None for k in d if k != "power_exponent"}),
        ):
            for name, value in d.items():
                if name != "power_exponent":
                    assert getattr(t, name) == value, (mt.__name__, name)
        assert mt.CovarianceTuning(law="power").exponent == d["power_exponent"]
    with pytest.raises(TypeError):
        mpctune.CovarianceTuning.DEFAULTS["phi"] = 2.0  # read-only


def test_robot_defaults_are_the_core_s():
    """``MovingSlide.DEFAULTS`` is the Rust ``Default``; both backends build the same robot."""
    d = dict(mpctune.MovingSlide.DEFAULTS)
    assert dict(reference.MovingSlide.DEFAULTS) == d
    assert set(d) == set(mpctune.MovingSlide()._params())
    for mt in (mpctune, reference):
        robot = mt.MovingSlide()
        for name, value in d.items():
            assert np.array_equal(getattr(robot, name), np.asarray(value)), name
        assert mt.MovingSlide(**{k: None for k in d})._params().keys() == d.keys()
    with pytest.raises(TypeError):
        mpctune.MovingSlide.DEFAULTS["rail_y"] = 1.0  # read-only
