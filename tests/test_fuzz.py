"""Property-based fuzzing of the Python API (issue 6).

Every call into :mod:`mpctune` with any shapes, dtypes and values (NaN, ±Inf, huge 1e300 and
tiny 1e-300 magnitudes, horizons N = 1 and N = 500) either returns finite output or raises
``ValueError``/``TypeError``. Anything else fails the test: pyo3's ``PanicException`` (a
``BaseException``), ``OverflowError``, ``SystemError``, a non-finite number in the output, or a
rejected ``Controller.step`` that changed the controller.

Run with ``pytest tests/test_fuzz.py --hypothesis-show-statistics`` for the example counts.
"""

from __future__ import annotations

import math
import os
import resource
import subprocess
import sys
import textwrap
import warnings

import mpctune as mt
import numpy as np
import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

# On a failing example hypothesis' pytest plugin imports its patch writer, which imports libcst,
# which triggers a DeprecationWarning inside mypy_extensions; under this repo's
# filterwarnings = error that turns every fuzz failure into a pytest INTERNALERROR. Import it
# once here with that warning silenced, so failures are reported as failures.
with warnings.catch_warnings():
    warnings.simplefilter("ignore", DeprecationWarning)
    try:
        import hypothesis.extra._patching  # noqa: F401
    except ImportError:
        pass

BIG = 1.7976931348623157e308
#: Values that stress the boundary: signed zeros, huge, tiny, subnormal, non-finite, and the
#: magnitudes whose squares overflow or underflow (1e±160).
SPECIAL = (
    0.0,
    -0.0,
    1e300,
    -1e300,
    1e-300,
    -1e-300,
    1e160,
    -1e160,
    1e-160,
    BIG,
    -BIG,
    5e-324,
    math.nan,
    math.inf,
    -math.inf,
)
#: Overall scales applied to whole arrays.
SCALES = (1.0, 1e-300, 1e300, 1e-160, 1e160, 1e-8, 1e8)

REJECTED = object()

#: Big arrays (N = 500) and slow examples are intended.
SLOW = [HealthCheck.too_slow, HealthCheck.data_too_large]


# --------------------------------------------------------------------------- helpers
def call(fn, *args, **kwargs):
    """``fn(*args, **kwargs)``, or :data:`REJECTED` if it raised ValueError/TypeError.

    Any other exception, including ``BaseException`` subclasses such as pyo3's
    ``PanicException``, fails the test.
    """
    try:
        return fn(*args, **kwargs)
    except (ValueError, TypeError):
        return REJECTED
    except BaseException as exc:  # PanicException is a BaseException
        if isinstance(exc, KeyboardInterrupt):
            raise
        raise AssertionError(
            f"{getattr(fn, '__qualname__', fn)} raised {type(exc).__module__}."
            f"{type(exc).__name__}: {exc}"
        ) from exc


def assert_finite(value, what="output"):
    """Every number in ``value`` (array, tuple, list, dict, scalar) is finite."""
    if value is None or isinstance(value, str):
        return
    if isinstance(value, dict):
        for k, v in value.items():
            assert_finite(v, f"{what}[{k!r}]")
        return
    if isinstance(value, (tuple, list)):
        for i, v in enumerate(value):
            assert_finite(v, f"{what}[{i}]")
        return
    arr = np.asarray(value)
    assert arr.dtype.kind in "biuf", f"{what}: unexpected dtype {arr.dtype}"
    assert np.all(np.isfinite(arr)), f"{what}: non-finite values {arr!r}"


def moderate(lo=-1.0, hi=1.0):
    return st.floats(lo, hi, allow_nan=False, allow_infinity=False, width=64)


def wild():
    """Any float64 at all, with the special values over-represented."""
    return st.one_of(st.sampled_from(SPECIAL), st.floats(width=64))


def scalar(lo, hi):
    """Mostly a number in ``[lo, hi]``, sometimes special or arbitrary."""
    return st.one_of(moderate(lo, hi), st.sampled_from(SPECIAL), st.floats(width=64))


@st.composite
def array_arg(draw, shape, lo=-1.0, hi=1.0, *, base=None, hostile=None):
    """An argument meant to be a float64 array of ``shape``.

    Values in ``[lo, hi]`` (or ``base`` plus a perturbation), sometimes scaled by a huge or tiny
    factor, sometimes passed as a list, Fortran-ordered or strided. ``hostile=True`` makes it
    wrong: another shape, another dtype, a non-array object, or NaN/Inf/extreme entries;
    ``hostile=None`` makes it wrong about one time in four.
    """
    if hostile is None:
        hostile = draw(st.integers(0, 3)) == 0
    kind = "ok"
    if hostile:
        kind = draw(st.sampled_from(["poison", "poison", "shape", "dtype", "object"]))
    if kind == "shape":
        ndim = draw(st.integers(0, 3))
        wrong = tuple(draw(st.lists(st.integers(0, 5), min_size=ndim, max_size=ndim)))
        shape = wrong if wrong != tuple(shape) else (*shape, 1)
    if kind == "object":
        return draw(
            st.sampled_from(
                [None, "abc", b"\x00", object(), [[1.0, 2.0], [3.0]], {"a": 1}, 1j, [1, "a"]]
            )
        )
    arr = draw(hnp.arrays(np.float64, shape, elements=moderate(lo, hi)))
    with np.errstate(all="ignore"):
        if base is not None and np.shape(base) == tuple(shape):
            arr = np.asarray(base, dtype=float) + 0.1 * arr
        scale = draw(st.sampled_from(SCALES)) if draw(st.integers(0, 4)) == 0 else 1.0
        arr = np.array(arr * scale, dtype=np.float64)
    if kind == "poison" and arr.size:
        for _ in range(draw(st.integers(1, 3))):
            idx = tuple(draw(st.integers(0, d - 1)) for d in arr.shape)
            arr[idx] = draw(wild())
    if kind == "dtype":
        dt = draw(st.sampled_from(["complex128", "float32", "int64", "bool", "U3", "O", "uint8"]))
        with np.errstate(all="ignore"):
            if dt in ("int64", "uint8"):
                arr = np.nan_to_num(arr, posinf=0.0, neginf=0.0)
                return np.clip(arr, -100, 100).astype(dt)
            return arr.astype(dt)
    layout = draw(st.sampled_from(["c", "c", "c", "list", "fortran", "strided"]))
    if arr.ndim == 0 or layout == "c":
        return arr
    if layout == "list":
        return arr.tolist()
    if layout == "fortran":
        return np.asfortranarray(arr)
    return np.repeat(arr, 2, axis=-1)[..., ::2]


HOSTILE_INTS = (0, -1, -(2**63), 2**63, 2**64, 2**64 - 1, 2**70, -(2**70), True, False)
HOSTILE_INT_TYPES = (2.5, 3.0, "3", None, np.uint8(2), 1j, [1])


def int_arg(good, hostile=None):
    """An integer argument from ``good``, or (hostile) huge, negative or of the wrong type."""
    bad = st.one_of(st.sampled_from(HOSTILE_INTS), st.sampled_from(HOSTILE_INT_TYPES))
    if hostile is None:
        return st.one_of(good, bad)
    return bad if hostile else good


def psd(draw, n, scale):
    s = draw(hnp.arrays(np.float64, (n, n), elements=moderate()))
    with np.errstate(all="ignore"):
        return (s @ s.T + 0.1 * np.eye(n)) * scale


@st.composite
def weight_arg(draw, n, *, definite=False, hostile=False):
    """A weight matrix: SPD (or PSD unless ``definite``) at a huge/tiny/normal scale, or hostile."""
    if hostile:
        kind = draw(st.sampled_from(["any", "any", "indefinite", "asymmetric"]))
        if kind == "indefinite":
            return -psd(draw, n, draw(st.sampled_from(SCALES)))
        if kind == "asymmetric" and n > 1:
            return psd(draw, n, 1.0) + np.triu(np.ones((n, n)), 1)
        return draw(array_arg((n, n), hostile=True))
    kinds = ["spd", "spd", "diag"] + ([] if definite else ["zero", "singular"])
    kind = draw(st.sampled_from(kinds))
    scale = draw(st.sampled_from(SCALES))
    if kind == "spd":
        return psd(draw, n, scale)
    if kind == "diag":
        d = draw(hnp.arrays(np.float64, (n,), elements=moderate(0.05, 2.0)))
        with np.errstate(all="ignore"):
            return np.diag(d * scale)
    if kind == "zero":
        return np.zeros((n, n))
    v = draw(hnp.arrays(np.float64, (n, 1), elements=moderate()))
    with np.errstate(all="ignore"):
        return (v @ v.T) * scale


@st.composite
def tunings(draw, hostile=False):
    """None or a CovarianceTuning over extreme parameters; hostile: an object of another type."""
    if hostile:
        return draw(st.sampled_from([0.93, "tuning", object(), mt.MovingSlide()]))
    if draw(st.integers(0, 2)) == 0:
        return None
    kw = dict(
        forgetting=draw(st.one_of(moderate(1e-3, 0.999), st.sampled_from([1e-300, 1 - 1e-16]))),
        phi=draw(st.one_of(moderate(1e-3, 1e3), st.sampled_from([1e-300, 1e300, 1e7, 5e-324]))),
        initial_dispersion=draw(st.one_of(moderate(1e-3, 1e3), st.sampled_from([1e-300, 1e300]))),
        law=draw(st.sampled_from(["precision", "factor"])),
        min_dispersion=draw(st.sampled_from([0.0, 1e-9, 1e-300, 1e-3, 1e300])),
    )
    t = call(mt.CovarianceTuning, **kw)
    return None if t is REJECTED else t


def limit_arg(draw, nu, sign, hostile=False):
    """``u_min``/``u_max``: None, a scalar (possibly ±inf) or an (nu,) array; or hostile."""
    if hostile:
        return draw(array_arg(draw(st.sampled_from([(nu,), ()])), -400.0, 400.0, hostile=True))
    kind = draw(st.sampled_from(["none", "none", "scalar", "vector"]))
    if kind == "none":
        return None
    if kind == "scalar":
        return sign * draw(st.one_of(moderate(0.0, 400.0), st.sampled_from([0.0, math.inf, 1e300])))
    return sign * draw(hnp.arrays(np.float64, (nu,), elements=moderate(0.0, 400.0)))


ROBOT_MODEL = mt.MovingSlide()


class PyModel:
    """A model implementing the protocol in Python; ``linearize`` may return garbage."""

    def __init__(self, nx, nu, c, pair):
        self.nx, self.nu, self.c = nx, nu, c
        self.ny = np.shape(c)[0] if np.ndim(c) == 2 else 1
        self._pair = pair

    def linearize(self, x, ts):
        return self._pair

    def __repr__(self):
        pair = self._pair
        kinds = (
            [np.shape(p) if isinstance(p, np.ndarray) else p for p in pair]
            if isinstance(pair, tuple)
            else pair
        )
        return f"PyModel(nx={self.nx!r}, nu={self.nu!r}, c={np.shape(self.c)}, pair={kinds})"


def stable_linear(draw, nx, nu, ny):
    a = draw(hnp.arrays(np.float64, (nx, nx), elements=moderate()))
    norm = max(float(np.abs(a).sum(axis=1).max()), 1e-12)
    a = 0.95 * a / norm
    b = draw(hnp.arrays(np.float64, (nx, nu), elements=moderate()))
    c = draw(hnp.arrays(np.float64, (ny, nx), elements=moderate()))
    return a, b, c


@st.composite
def models(draw):
    """(model, nx, nu, ny, sensible state bounds) for the robot, a LinearModel or a PyModel."""
    kind = draw(st.sampled_from(["robot", "robot", "linear", "linear", "python"]))
    if kind == "robot":
        return ROBOT_MODEL, 6, 4, 3, (0.2, 1.0)
    nx, nu, ny = draw(st.integers(1, 4)), draw(st.integers(1, 3)), draw(st.integers(1, 3))
    a, b, c = stable_linear(draw, nx, nu, ny)
    if kind == "linear":
        model = call(mt.LinearModel, a, b, c)
        assert model is not REJECTED
        return model, nx, nu, ny, (1.0, 1.0)
    pair = (a, b)
    if draw(st.integers(0, 3)) == 0:
        nan_a, inf_b = np.full_like(a, np.nan), np.full_like(b, np.inf)
        garbage = [None, (a,), (a, b, c), (b.T, a), (nan_a, b), (a, inf_b), "ab", (a, "b")]
        pair = draw(st.sampled_from(garbage))
    return PyModel(nx, nu, c, pair), nx, nu, ny, (1.0, 1.0)


def snapshot(ctrl):
    """Everything observable of a controller, as bit patterns."""
    cov = ctrl.covariance
    return (
        ctrl.qy.tobytes(),
        None if cov is None else cov.tobytes(),
        ctrl.prediction.tobytes(),
        ctrl.prediction_error.tobytes(),
        ctrl.last_input.tobytes(),
        ctrl.status,
        ctrl.steps,
    )


def check_controller_state(ctrl):
    assert_finite(ctrl.qy, "qy")
    assert_finite(ctrl.covariance, "covariance")
    assert_finite(ctrl.prediction, "prediction")
    assert_finite(ctrl.prediction_error, "prediction_error")
    assert_finite(ctrl.last_input, "last_input")
    assert ctrl.status in ("ok", "held", "relaxed", "max_iter")
    if ctrl.status == "max_iter":
        # The constrained solve gave up (e.g. qu = 1e-301, where H⁻¹ overflows): the input it
        # returns is still inside the box (the fail-safe of DESIGN §2.9).
        lo = -np.inf if ctrl.u_min is None else ctrl.u_min
        hi = np.inf if ctrl.u_max is None else ctrl.u_max
        assert np.all(ctrl.last_input >= lo) and np.all(ctrl.last_input <= hi)
    assert ctrl.prediction.shape == (ctrl.horizon, ctrl.ny)


# --------------------------------------------------------------------------- Controller
HORIZONS = st.sampled_from([1, 1, 2, 3, 10, 500])
BAD_HORIZONS = st.sampled_from([0, -1, 2**62, 2**64 - 1, 2**64, 2**70, 10**9, True, 2.5, "3"])
CONTROLLER_ARGS = (
    "model", "horizon", "ts", "qy", "qu", "qf", "tuning", "solver", "u_min", "u_max", "on_invalid"
)  # fmt: skip


@settings(max_examples=1000, deadline=None, suppress_health_check=SLOW)
@given(data=st.data())
def test_controller_and_steps(data):
    """Construction with (at most) one hostile argument, then steps with hostile x, w, a=, b=,
    u_prev= now and then; every accepted output is finite, every rejection changes nothing."""
    bad = data.draw(st.sampled_from([None, None, None, None, *CONTROLLER_ARGS]), label="bad arg")
    model, nx, nu, ny, (pos, _) = data.draw(models(), label="model")
    if bad == "model":
        model = data.draw(st.sampled_from([None, "robot", np.eye(2), object()]), label="model")
    solver = data.draw(
        st.sampled_from(["lu", 3, None, "QR"] if bad == "solver" else ["qr", "riccati"]),
        label="solver",
    )
    horizon = data.draw(BAD_HORIZONS if bad == "horizon" else HORIZONS, label="horizon")
    if horizon == 500 and nx * nu * ny > 1 and solver != "riccati":
        horizon = 10  # the stacked QR at N = 500 takes seconds per step for the robot
    kwargs = dict(
        tuning=data.draw(tunings(hostile=bad == "tuning"), label="tuning"),
        solver=solver,
        qf=None
        if bad != "qf" and data.draw(st.booleans())
        else data.draw(weight_arg(nx, hostile=bad == "qf"), label="qf"),
        u_min=limit_arg(data.draw, nu, -1.0, hostile=bad == "u_min"),
        u_max=limit_arg(data.draw, nu, 1.0, hostile=bad == "u_max"),
        on_invalid=data.draw(
            st.sampled_from(
                ["ignore", None, "RAISE"] if bad == "on_invalid" else ["raise", "hold"]
            ),
            label="on_invalid",
        ),
    )
    ts = data.draw(
        st.sampled_from([0.0, -0.02, math.nan, math.inf, -math.inf, "0.02", None])
        if bad == "ts"
        else st.one_of(moderate(1e-3, 0.1), st.sampled_from([1e-300, 5e-324, 1e300, 1e3])),
        label="ts",
    )
    qy = data.draw(weight_arg(ny, hostile=bad == "qy"), label="qy")
    qu = data.draw(weight_arg(nu, definite=True, hostile=bad == "qu"), label="qu")
    ctrl = call(mt.Controller, model, horizon, ts, qy, qu, **kwargs)
    if ctrl is REJECTED:
        event(f"controller rejected ({bad or 'no'} hostile argument)")
        return
    event(f"controller built ({bad or 'no'} hostile argument)")
    event(f"controller built: N={ctrl.horizon}, {type(model).__name__}")
    assert_finite(ctrl.qy, "qy")
    assert (ctrl.nx, ctrl.nu, ctrl.ny) == (nx, nu, ny)
    n = ctrl.horizon
    for k in range(data.draw(st.integers(1, 4), label="steps")):
        bad_step = data.draw(st.sampled_from([None, None, None, "x", "w", "ab", "u_prev"]))
        x = data.draw(
            robot_state(hostile=bad_step == "x")
            if model is ROBOT_MODEL
            else array_arg((nx,), -pos, pos, hostile=bad_step == "x"),
            label=f"x[{k}]",
        )
        w_shape = data.draw(st.sampled_from([(n, ny), (ny,)]))
        w = data.draw(array_arg(w_shape, -pos, pos, hostile=bad_step == "w"), label=f"w[{k}]")
        kw = {}
        if bad_step == "ab" or data.draw(st.integers(0, 3)) == 0:
            hostile = bad_step == "ab"
            kw["a"] = data.draw(array_arg((nx, nx), base=np.eye(nx), hostile=hostile), label="a")
            kw["b"] = data.draw(array_arg((nx, nu), hostile=hostile), label="b")
            if hostile and data.draw(st.booleans()):
                kw.pop(data.draw(st.sampled_from(["a", "b"])))
        if bad_step == "u_prev" or data.draw(st.integers(0, 3)) == 0:
            kw["u_prev"] = data.draw(
                array_arg((nu,), -300.0, 300.0, hostile=bad_step == "u_prev"), label="u_prev"
            )
        before = snapshot(ctrl)
        held_input = ctrl.last_input
        u = call(ctrl.step, x, w, **kw)
        if u is REJECTED:
            event(f"step rejected ({bad_step or 'no'} hostile argument)")
            assert snapshot(ctrl) == before, "a rejected step changed the controller"
            continue
        event(f"step {ctrl.status} ({bad_step or 'no'} hostile argument)")
        assert isinstance(u, np.ndarray) and u.shape == (nu,)
        assert_finite(u, "u")
        check_controller_state(ctrl)
        if ctrl.status == "held":
            assert np.array_equal(u, held_input)
        if kwargs["u_min"] is not None:  # compared, not subtracted: limits can be ±1.8e308
            assert np.all(u >= kwargs["u_min"]), f"u = {u} below u_min = {kwargs['u_min']}"
        if kwargs["u_max"] is not None:
            assert np.all(u <= kwargs["u_max"]), f"u = {u} above u_max = {kwargs['u_max']}"
    ctrl.reset()
    assert ctrl.steps == 0 and ctrl.status == "ok"


@st.composite
def robot_state(draw, hostile=None):
    """A robot state ``[x, y, ψ, ẋ, ẏ, ψ̇]`` inside or beyond the workspace, or hostile."""
    reach = draw(st.sampled_from([0.15, 0.15, 0.4]))
    x = draw(array_arg((6,), -reach, reach, hostile=hostile))
    if isinstance(x, np.ndarray) and x.shape == (6,) and x.dtype == np.float64:
        with np.errstate(all="ignore"):
            x = x * np.array([1.0, 1.0, 1.0, 5.0, 5.0, 5.0])
    return x


@settings(max_examples=200, deadline=None, suppress_health_check=SLOW)
@given(
    nx=st.one_of(st.integers(1, 3), st.sampled_from([0, -1, 2**64, 2**70, 2.0, "2", None, True])),
    nu=st.one_of(st.integers(1, 3), st.sampled_from([0, -1, 2**64, 2**70, 1.0, None])),
    ny=st.integers(0, 3),
    c_cols=st.integers(0, 4),
)
def test_python_model_sizes(nx, nu, ny, c_cols):
    """A Python model with hostile ``nx``/``nu`` attributes: ValueError/TypeError, no overflow."""
    c = np.ones((ny, c_cols))
    model = PyModel(nx, nu, c, (np.eye(c_cols), np.ones((c_cols, 1))))
    qu = np.eye(nu if isinstance(nu, int) and 0 <= nu <= 3 else 1)
    ctrl = call(mt.Controller, model, 2, 0.02, np.eye(ny), qu)
    if ctrl is REJECTED:
        event("rejected")
        return
    event("accepted")
    assert (ctrl.nx, ctrl.nu, ctrl.ny) == (nx, nu, ny)


# --------------------------------------------------------------------------- models
@settings(max_examples=400, deadline=None, suppress_health_check=SLOW)
@given(data=st.data())
def test_linear_model(data):
    nx, nu, ny = (data.draw(st.integers(0, 4)) for _ in range(3))
    a = data.draw(array_arg((nx, nx)), label="a")
    b = data.draw(array_arg((nx, nu)), label="b")
    c = data.draw(array_arg((ny, nx)), label="c")
    m = call(mt.LinearModel, a, b, c)
    if m is REJECTED:
        event("rejected")
        return
    event("accepted")
    for name in ("a", "b", "c"):
        assert_finite(getattr(m, name), name)
    assert m.a.shape == (m.nx, m.nx) and m.b.shape == (m.nx, m.nu) and m.c.shape == (m.ny, m.nx)
    assert_finite(m.linearize(), "linearize()")
    assert_finite(m.linearize(np.zeros(m.nx), 0.02), "linearize(x, ts)")


ROBOT_PARAMS = dict(
    rail_y=(0.3, 0.6),
    link_length=(0.55, 1.0),
    platform_mass=(0.1, 100.0),
    platform_inertia=(1e-3, 1.0),
    slider_mass=(0.1, 20.0),
    slider_friction=(0.0, 100.0),
    force_limit=(1.0, 1000.0),
)
DEFAULT_JOINTS = np.array([[-0.15, 0.05], [0.15, 0.05], [-0.15, -0.05], [0.15, -0.05]])


@settings(max_examples=400, deadline=None, suppress_health_check=SLOW)
@given(data=st.data())
def test_robot_construction(data):
    kw = {}
    for name, (lo, hi) in ROBOT_PARAMS.items():
        choice = data.draw(st.sampled_from(["default", "value", "value", "other"]), label=name)
        if choice == "value":
            kw[name] = data.draw(scalar(lo, hi), label=name)
        elif choice == "other":
            kw[name] = data.draw(st.sampled_from(["1", None, 1j, [1.0], np.float32(0.5), 2]))
    if data.draw(st.booleans()):
        kw["joints"] = data.draw(array_arg((4, 2), -0.2, 0.2, base=DEFAULT_JOINTS), label="joints")
    robot = call(mt.MovingSlide, **kw)
    if robot is REJECTED:
        event("rejected")
        return
    event("accepted")
    for name in ROBOT_PARAMS:
        value = getattr(robot, name)
        # +inf is a documented force_limit ("no limit"); everything else must be finite.
        if not (name == "force_limit" and value == math.inf):
            assert_finite(value, name)
    assert_finite(robot.joints, "joints")
    assert_finite(robot.c, "c")
    for method, args in (
        ("inverse_kinematics", (np.zeros(3),)),
        ("linearize", (np.zeros(6), 0.02)),
        ("simulate_step", (np.zeros(6), np.ones(4), 0.02)),
    ):
        out = call(getattr(robot, method), *args)
        if out is not REJECTED:
            assert_finite(out, method)


ROBOT = mt.MovingSlide()
HEAVY = mt.MovingSlide(platform_mass=9.0, slider_mass=3.0, platform_inertia=0.09)


@st.composite
def poses(draw, d=3, lo=-0.25, hi=0.25):
    """A single ``(d,)`` or a batch ``(M, d)`` argument (M may be 0)."""
    batch = draw(st.sampled_from([None, None, 0, 1, 3]))
    shape = (d,) if batch is None else (batch, d)
    return draw(array_arg(shape, lo, hi)), batch


def _rows(arg):
    """Rows of a batch argument, None for a single point or a non-array."""
    try:
        shape = np.shape(arg)
    except ValueError:  # ragged nested list
        return None
    return shape[0] if len(shape) >= 2 else None


@settings(max_examples=1500, deadline=None, suppress_health_check=SLOW)
@given(data=st.data())
def test_robot_methods(data):
    robot = data.draw(st.sampled_from([ROBOT, HEAVY]))
    method = data.draw(
        st.sampled_from(
            [
                "inverse_kinematics",
                "jacobian",
                "jacobian_dot",
                "mass_matrix",
                "acceleration",
                "continuous",
                "linearize",
                "simulate_step",
            ]
        ),
        label="method",
    )
    pose, batch = data.draw(poses(), label="pose")
    if method in ("inverse_kinematics", "jacobian", "mass_matrix"):
        args = (pose,)
    elif method == "jacobian_dot":
        vel = data.draw(array_arg((3,) if batch is None else (batch, 3), -2.0, 2.0))
        args = (pose, vel)
    else:
        x = data.draw(robot_state(), label="x")
        if method == "acceleration":
            if data.draw(st.booleans()):
                x, _ = data.draw(poses(6, -0.15, 0.15))
            rows = _rows(x)
            u = data.draw(array_arg((4,) if rows is None else (rows, 4), -300.0, 300.0))
            args = (x, u)
        elif method == "continuous":
            args = (x,)
        else:
            ts = data.draw(scalar(1e-4, 0.1), label="ts")
            if method == "linearize":
                args = (x, ts)
            else:
                u = data.draw(array_arg((4,), -300.0, 300.0), label="u")
                sub = data.draw(int_arg(st.integers(1, 20)), label="substeps")
                args = (x, u, ts) if sub is None else (x, u, ts, sub)
    out = call(getattr(robot, method), *args)
    if out is REJECTED:
        event(f"{method} rejected")
        return
    event(f"{method} ok")
    assert_finite(out, method)


# --------------------------------------------------------------------------- tuning, phi
@settings(max_examples=800, deadline=None, suppress_health_check=SLOW)
@given(data=st.data())
def test_covariance_tuning(data):
    kw = {}
    for name, (lo, hi) in dict(
        forgetting=(0.0, 1.0),
        half_time=(0.0, 100.0),
        phi=(0.0, 1e8),
        initial_dispersion=(0.0, 1e3),
        min_dispersion=(0.0, 1.0),
    ).items():
        choice = data.draw(st.sampled_from(["absent", "absent", "value", "value", "other"]))
        if choice == "value":
            kw[name] = data.draw(scalar(lo, hi), label=name)
        elif choice == "other":
            kw[name] = data.draw(st.sampled_from(["0.9", None, 1j, [0.5], 1, True]), label=name)
    if data.draw(st.booleans()):
        kw["law"] = data.draw(st.sampled_from(["precision", "factor", "covariance", "", None, 1]))
    t = call(mt.CovarianceTuning, **kw)
    if t is REJECTED:
        event("rejected")
        return
    event("accepted")
    for name in ("forgetting", "half_time", "phi", "initial_dispersion", "min_dispersion"):
        assert_finite(getattr(t, name), name)
    assert 0.0 < t.forgetting < 1.0 and t.half_time > 0.0 and t.phi > 0.0
    assert t.law in ("precision", "factor")
    changes = {k: v for k, v in kw.items() if data.draw(st.booleans())}
    t2 = call(t.replace, **changes)
    if t2 is not REJECTED:
        assert_finite(t2.half_time, "replace().half_time")
        assert t2 == call(mt.CovarianceTuning, t2.forgetting, **_tuning_fields(t2))


def _tuning_fields(t):
    return dict(
        phi=t.phi,
        initial_dispersion=t.initial_dispersion,
        law=t.law,
        min_dispersion=t.min_dispersion,
    )


@settings(max_examples=500, deadline=None, suppress_health_check=SLOW)
@given(data=st.data())
def test_calibrate_phi(data):
    rows, cols = data.draw(st.integers(0, 40)), data.draw(st.integers(0, 4))
    errors = data.draw(array_arg((rows, cols), -1e-3, 1e-3), label="errors")
    phi = call(mt.calibrate_phi, errors)
    if phi is REJECTED:
        event("rejected")
        return
    event("accepted")
    assert isinstance(phi, float)
    assert_finite(phi, "phi")
    assert phi > 0.0


# --------------------------------------------------------------------------- closed loop
def _robot_controller(draw, horizon):
    tuning = draw(tunings())
    if not isinstance(tuning, mt.CovarianceTuning):
        tuning = None
    lim = draw(st.sampled_from([None, 300.0, 1.0]))
    kw = {} if lim is None else dict(u_min=-lim, u_max=lim)
    return mt.Controller(
        ROBOT,
        horizon,
        0.02,
        np.eye(3),
        draw(st.sampled_from([1e-8, 1e-4, 1.0])) * np.eye(4),
        tuning=tuning,
        solver=draw(st.sampled_from(["qr", "riccati"])),
        on_invalid=draw(st.sampled_from(["raise", "hold"])),
        **kw,
    )


def _check_log(log, steps, ctrl):
    assert isinstance(log, dict)
    assert_finite(log, "log")
    nx, nu, ny = ctrl.nx, ctrl.nu, ctrl.ny
    assert log["x"].shape == (steps + 1, nx)
    assert log["u"].shape == (steps, nu)
    assert log["qy"].shape == (steps, ny, ny)
    assert ctrl.steps == 0, "closed_loop must not advance the caller's controller"


@settings(max_examples=400, deadline=None, suppress_health_check=SLOW)
@given(data=st.data())
def test_closed_loop(data):
    horizon = data.draw(st.integers(1, 5), label="horizon")
    ctrl = _robot_controller(data.draw, horizon)
    steps = data.draw(st.integers(1, 8), label="steps")
    rows = steps + horizon + 1 + data.draw(st.sampled_from([0, 0, 3, -1]))
    reference = data.draw(array_arg((rows, 3), -0.05, 0.05), label="reference")
    plant = data.draw(st.sampled_from([ROBOT, HEAVY, "plant"]))
    kw = {}
    mode = data.draw(st.sampled_from(["noise", "std", "both", "neither"]))
    if mode in ("noise", "both"):
        noise = data.draw(array_arg((steps, 6), -1e-3, 1e-3), label="noise")
    if mode in ("std", "both"):
        kw["noise_std"] = data.draw(array_arg((steps, 6), 0.0, 1e-3), label="noise_std")
        kw["seed"] = data.draw(int_arg(st.integers(0, 2**64 - 1)), label="seed")
    if data.draw(st.booleans()):
        kw["x0"] = data.draw(robot_state(), label="x0")
    if data.draw(st.booleans()):
        kw["substeps"] = data.draw(int_arg(st.integers(1, 20)), label="substeps")
    args = (plant, ctrl, reference) + ((noise,) if mode in ("noise", "both") else ())
    log = call(mt.closed_loop, *args, **kw)
    if log is REJECTED:
        event("rejected")
        return
    event("accepted")
    _check_log(log, steps, ctrl)


@settings(max_examples=250, deadline=None, suppress_health_check=SLOW)
@given(data=st.data())
def test_closed_loop_many(data):
    horizon = data.draw(st.integers(1, 4), label="horizon")
    ctrl = _robot_controller(data.draw, horizon)
    steps = data.draw(st.integers(1, 6), label="steps")
    reference = data.draw(array_arg((steps + horizon + 1, 3), -0.05, 0.05), label="reference")
    std = data.draw(array_arg((steps, 6), 0.0, 1e-3), label="noise_std")
    seeds = data.draw(
        st.one_of(
            st.lists(st.integers(0, 2**64 - 1), max_size=4),
            st.lists(int_arg(st.integers(0, 100)), max_size=3),
            st.sampled_from([None, 3, "1", (1, 2), np.arange(3)]),
        ),
        label="seeds",
    )
    kw = {}
    if data.draw(st.booleans()):
        kw["threads"] = data.draw(int_arg(st.integers(1, 4)), label="threads")
    logs = call(mt.closed_loop_many, ROBOT, ctrl, reference, std, seeds, **kw)
    if logs is REJECTED:
        event("rejected")
        return
    event("accepted")
    assert len(logs) == len(seeds)
    for log in logs:
        _check_log(log, steps, ctrl)


@settings(max_examples=800, deadline=None, suppress_health_check=SLOW)
@given(data=st.data())
def test_measurement_noise(data):
    rows, cols = data.draw(st.integers(0, 30)), data.draw(st.integers(0, 7))
    std = data.draw(array_arg((rows, cols), 0.0, 1.0), label="noise_std")
    seed = data.draw(int_arg(st.integers(0, 2**64 - 1)), label="seed")
    out = call(mt.measurement_noise, std, seed)
    if out is REJECTED:
        event("rejected")
        return
    event("accepted")
    assert out.shape == np.shape(std)
    assert_finite(out, "noise")


# --------------------------------------------------------------------------- found by fuzzing
def _linear(a=0.5, b=1.0):
    return mt.LinearModel(np.array([[a]]), np.array([[b]]), np.eye(1))


def _steps(ctrl, *calls):
    """Run ``ctrl.step(x, w, **kw)`` for each ``(x, w, kw)``; return the controller."""
    for x, w, kw in calls:
        ctrl.step(x, w, **kw)
    return ctrl


def _ctrl_outputs(ctrl):
    return dict(
        last_input=ctrl.last_input,
        qy=ctrl.qy,
        covariance=ctrl.covariance,
        prediction=ctrl.prediction,
        prediction_error=ctrl.prediction_error,
    )


#: Deterministic reproducers of what the fuzz tests above found, so that CI exercises them
#: whatever hypothesis happens to draw. Each returns the outputs to check for finiteness.
EDGE_CASES = {
    # squares underflow to a subnormal mean: phi = ny / 3e-320 overflows
    "calibrate_phi-subnormal-mean": lambda: mt.calibrate_phi(np.full((3, 3), 1e-160)),
    # z * std overflows for |z| > 1
    "measurement_noise-max-float-std": lambda: mt.measurement_noise(np.full((4, 6), BIG), 0),
    "jacobian_dot-max-float-velocity": lambda: mt.MovingSlide().jacobian_dot(
        np.zeros(3), np.array([0.0, BIG, 0.0])
    ),
    # u_max = -inf (no u_min) is accepted, and returned as the input
    "u_max-minus-inf": lambda: mt.Controller(
        mt.MovingSlide(), 1, 0.02, np.eye(3), np.eye(4), u_max=-np.inf
    ).step(np.zeros(6), np.zeros(3)),
    "u_min-plus-inf": lambda: mt.Controller(
        mt.MovingSlide(), 1, 0.02, np.eye(3), np.eye(4), u_min=np.inf
    ).step(np.zeros(6), np.zeros(3)),
    # law="factor": Qy = d0^-2 overflows although d0 > 0 is valid
    "factor-law-tiny-d0": lambda: _ctrl_outputs(
        _steps(
            mt.Controller(
                mt.LinearModel(np.eye(1), np.zeros((1, 1)), np.eye(1)),
                3,
                0.02,
                np.eye(1),
                np.eye(1),
                tuning=mt.CovarianceTuning(
                    0.5, initial_dispersion=1e-160, law="factor", min_dispersion=0.0
                ),
            ),
            ([0.0], [0.0], {}),
        )
    ),
    # one finite outlier (1e160): e eᵀ overflows, C̃ = inf and Qy = 0 from then on
    "finite-outlier-poisons-covariance": lambda: _ctrl_outputs(
        _steps(
            mt.Controller(
                _linear(), 2, 0.02, np.eye(1), 0.1 * np.eye(1), tuning=mt.CovarianceTuning()
            ),
            ([0.0], [0.0], {}),
            ([1e160], [0.0], {}),
            ([0.1], [0.0], {}),
        )
    ),
    # qy = 0: the solve ignores the outputs, the roll-out A x overflows
    "qy-zero-prediction-overflow": lambda: _ctrl_outputs(
        _steps(
            mt.Controller(_linear(1e300, 0.0), 1, 0.02, np.zeros((1, 1)), 0.1 * np.eye(1)),
            ([1e300], [0.0], {}),
        )
    ),
}


@pytest.mark.parametrize("case", list(EDGE_CASES))
def test_edge_case_finite_or_error(case):
    out = call(EDGE_CASES[case])
    if out is not REJECTED:
        assert_finite(out, case)


@pytest.mark.parametrize("solver", ["qr", "riccati"])
def test_one_finite_outlier_does_not_brick_the_robot_controller(solver):
    """A finite but absurd measurement (ẋ = 1e300 m/s) may be accepted; e_k of the next steps
    against it overflows. Never a silent infinite C̃: with "raise" the next step fails loudly,
    naming x and reset(), and after reset() valid steps run; with "hold" the bad sample is held
    over and the valid steps after it run."""
    kw = dict(tuning=mt.CovarianceTuning(0.93, phi=2e5), solver=solver, u_min=-300.0, u_max=300.0)
    held = mt.Controller(
        mt.MovingSlide(), 8, 0.02, np.eye(3), 1e-8 * np.eye(4), on_invalid="hold", **kw
    )
    ctrl = mt.Controller(mt.MovingSlide(), 8, 0.02, np.eye(3), 1e-8 * np.eye(4), **kw)
    ctrl.step(np.zeros(6), np.zeros(3))
    outlier = np.array([0.0, 0.0, 0.0, 1e300, 0.0, 0.0])
    if call(ctrl.step, outlier, np.zeros(3)) is REJECTED:
        return  # rejecting the outlier itself is fine
    try:
        assert_finite(ctrl.step(np.zeros(6), np.zeros(3)))
    except ValueError as exc:
        assert str(exc).startswith("x:") and "reset()" in str(exc), exc
        ctrl.reset()
    for k in range(5):
        u = call(ctrl.step, np.zeros(6), np.zeros(3))
        assert u is not REJECTED, f"valid step {k} after reset() was rejected"
        assert_finite(u)
        check_controller_state(ctrl)
    held.step(np.zeros(6), np.zeros(3))
    if call(held.step, outlier, np.zeros(3)) is REJECTED:
        return
    for k in range(5):
        u = call(held.step, np.zeros(6), np.zeros(3))
        assert u is not REJECTED, f"hold mode: valid step {k} after the outlier was rejected"
        assert_finite(u)
        check_controller_state(held)


def test_held_input_before_the_first_step_respects_the_limits():
    """With limits that exclude 0, an invalid first measurement in "hold" mode has no last input
    to hold: what it returns must still lie within [u_min, u_max]."""
    ctrl = mt.Controller(
        mt.MovingSlide(), 1, 0.02, np.eye(3), np.eye(4), u_min=1.0, u_max=2.0, on_invalid="hold"
    )
    u = ctrl.step(np.zeros(6), [np.nan, 0.0, 0.0])
    assert ctrl.status == "held"
    assert np.all((u >= 1.0) & (u <= 2.0)), u


def test_python_model_with_negative_size_is_value_error():
    model = PyModel(1, -1, np.ones((1, 1)), (np.eye(1), np.ones((1, 1))))
    assert call(mt.Controller, model, 2, 0.02, np.eye(1), np.eye(1)) is REJECTED


# --------------------------------------------------------------------------- sizes
_HUGE_NX = textwrap.dedent(
    """
    import numpy as np, mpctune as mt

    class Model:  # a Python model: the core allocates nx x nx workspaces for it
        nx, nu = 30000, 1
        c = np.ones((1, 30000))

        def linearize(self, x, ts):
            return np.eye(self.nx), np.ones((self.nx, 1))

    try:
        mt.Controller(Model(), 1, 0.02, np.eye(1), np.eye(1))
        print("accepted")
    except (ValueError, TypeError) as exc:
        print("rejected", type(exc).__name__, exc)
    except BaseException as exc:
        print("FAILED", type(exc).__module__, type(exc).__name__, str(exc)[:200])
    """
)


def test_python_model_with_huge_state_is_rejected_not_a_panic():
    """nx = 30000 asks for 7.2 GB per nx × nx workspace: a ValueError, not an allocation panic.

    Run in a child process with a 3 GiB address-space limit so that it cannot exhaust memory.
    """

    def limit():
        resource.setrlimit(resource.RLIMIT_AS, (3 << 30, 3 << 30))

    out = subprocess.run(
        [sys.executable, "-c", _HUGE_NX],
        capture_output=True,
        text=True,
        timeout=120,
        preexec_fn=limit,
        check=False,
        env={"RUST_BACKTRACE": "0", "PATH": "/usr/bin:/bin"},
    )
    # MpctuneError is a ValueError subclass (the workspace-size limit is an invalid argument)
    assert out.stdout.startswith("rejected MpctuneError"), (out.returncode, out.stdout, out.stderr)


@pytest.mark.parametrize("solver", ["qr", "riccati"])
def test_horizon_500_on_the_robot(solver):
    """N = 500 on the robot: finite output with both solvers (and a (500, 3) reference)."""
    ctrl = mt.Controller(ROBOT, 500, 0.02, np.eye(3), 1e-8 * np.eye(4), solver=solver)
    w = np.tile([0.01, -0.01, 0.0], (500, 1))
    u = ctrl.step(np.zeros(6), w)
    assert_finite(u)
    check_controller_state(ctrl)


# --------------------------------------------------------------------------- issue 9
@pytest.mark.parametrize("on_invalid", ["raise", "hold"])
def test_closed_loop_noise_overflowing_the_measured_state_is_rejected(on_invalid):
    """Found by test_closed_loop: x0 with ẋ = 1e300 and a noise entry 1.8e308 on it. Both are
    finite, their sum is not. The noise is the bad argument (as infinite noise is): the call
    must raise ValueError naming ``noise``, in either ``on_invalid`` mode, instead of logging an
    infinite ``x_meas`` (what "hold" used to do) or blaming the controller (what "raise" did)."""
    ctrl = mt.Controller(ROBOT, 2, 0.02, np.eye(3), 1e-8 * np.eye(4), on_invalid=on_invalid)
    reference = np.zeros((4, 3))  # T = 1 step
    noise = np.zeros((1, 6))
    noise[0, 3] = BIG
    x0 = np.array([0.0, 0.0, 0.0, 1e300, 0.0, 0.0])
    with pytest.raises(ValueError, match=r"^noise: .*overflows"):
        mt.closed_loop(ROBOT, ctrl, reference, noise, x0=x0)
    assert ctrl.steps == 0


_DRAW_TEST = textwrap.dedent(
    """
    import os
    from hypothesis import given, strategies as st

    @given(st.floats(), st.integers())
    def test_draw(x, n):
        with open(os.environ["DRAWS_FILE"], "a", encoding="utf-8") as f:
            f.write(f"{x!r} {n}\\n")
    """
)


def _draws_of_a_fresh_pytest(tmp_path, out, **env_extra):
    """Run pytest on ``tmp_path`` in a fresh process (this repository's conftest, no
    MPCTUNE_EXPLORE), its test writing its draws to ``out``; returns them."""
    env = {k: v for k, v in os.environ.items() if k not in ("MPCTUNE_EXPLORE",)}
    env.update(DRAWS_FILE=str(out), **env_extra)
    proc = subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", str(tmp_path)],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return out.read_text(encoding="utf-8")


def test_property_tests_draw_the_same_examples_on_every_run(tmp_path):
    """Issue 9: the README's ``python -m pytest`` is deterministic by default. Two fresh pytest
    processes with this repository's conftest (and no MPCTUNE_EXPLORE) draw the same examples."""
    import pathlib
    import shutil

    shutil.copy(pathlib.Path(__file__).with_name("conftest.py"), tmp_path / "conftest.py")
    (tmp_path / "test_draw.py").write_text(_DRAW_TEST, encoding="utf-8")
    draws = [_draws_of_a_fresh_pytest(tmp_path, tmp_path / f"draws{run}.txt") for run in range(2)]
    assert len(draws[0].splitlines()) >= 50
    assert draws[0] == draws[1]


_POOL_TEST = textwrap.dedent(
    """
    import os
    from hypothesis import given, settings, strategies as st

    if os.environ.get("IMPORT_POOL"):
        import pool  # noqa: F401  (a local module: hypothesis harvests its literals)

    @settings(max_examples=200)
    @given(st.integers(0, 10**6), st.floats(0.0, 1.0))
    def test_draw(n, x):
        with open(os.environ["DRAWS_FILE"], "a", encoding="utf-8") as f:
            f.write(f"{n} {x!r}\\n")
    """
)


def test_draws_do_not_depend_on_the_local_modules_imported(tmp_path):
    """Hypothesis mixes literals from the source of the local modules loaded so far into its
    draws; tests/conftest.py switches that off in the deterministic profile, because it made
    test_controller_and_steps draw other (some minutes-long) cases after other tests had
    imported more of mpctune, or after an edit of it. Here: importing a local module full of
    literals that the draws could take must not change them."""
    import pathlib
    import shutil

    shutil.copy(pathlib.Path(__file__).with_name("conftest.py"), tmp_path / "conftest.py")
    (tmp_path / "test_pool.py").write_text(_POOL_TEST, encoding="utf-8")
    literals = ", ".join(f"{123_457 + 7919 * k}, {0.5 + k / 1e4!r}" for k in range(100))
    (tmp_path / "pool.py").write_text(f"LITERALS = [{literals}]\n", encoding="utf-8")
    draws = [
        _draws_of_a_fresh_pytest(tmp_path, tmp_path / f"draws{run}.txt", IMPORT_POOL=pool)
        for run, pool in enumerate(("", "1"))
    ]
    assert len(draws[0].splitlines()) >= 100
    assert draws[0] == draws[1], "the draws changed when a local module was imported"
