"""``KalmanFilter`` (issue 15, output feedback): the core against its NumPy twin, against
python-control's ``dlqe`` (steady gain) and a hand-written textbook filter (time-varying), the
first-update rule, validation, rejected calls, a long soak, pickling and the doctests."""

from __future__ import annotations

import copy
import doctest
import pickle

import control
import mpctune as mt
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp
from mpctune import reference as ref

BACKENDS = [pytest.param(mt, id="core"), pytest.param(ref, id="reference")]


def oscillator(be=mt):
    """A lightly damped oscillator, ts = 0.05, measured by its position."""
    return be.LinearModel([[0.99, 0.05], [-0.4, 0.98]], [[0.001], [0.05]], [[1.0, 0.0]])


def mimo(be=mt):
    """Three states, two inputs, two outputs (random but fixed, stable)."""
    rng = np.random.default_rng(7)
    a = 0.9 * np.linalg.qr(rng.normal(size=(3, 3)))[0]
    return be.LinearModel(a, rng.normal(size=(3, 2)), rng.normal(size=(2, 3)))


class PyModel:
    """A state-dependent model in Python: a pendulum-like ``A(x)`` at ts = 0.05."""

    nx, nu, ny = 2, 1, 1
    c = np.array([[1.0, 0.0]])

    def linearize(self, x, ts):
        return (
            np.array([[1.0, ts], [-ts * np.cos(x[0]), 1.0 - 0.1 * ts]]),
            np.array([[0.0], [ts]]),
        )


def spd(n, seed, scale=1.0):
    g = np.random.default_rng(seed).normal(size=(n, n))
    return scale * (g @ g.T + n * np.eye(n)) / n


def measurements(ny, steps, seed=3):
    t = np.arange(steps)[:, None]
    rng = np.random.default_rng(seed)
    return np.sin(0.07 * t + np.arange(ny)) + 0.05 * rng.normal(size=(steps, ny))


def close(a, b, rel=1e-10):
    a, b = np.asarray(a), np.asarray(b)
    return np.max(np.abs(a - b), initial=0.0) <= rel * max(np.max(np.abs(b), initial=0.0), 1e-300)


def snapshot(kf):
    return (kf.x.copy(), kf.p.copy(), kf.innovation.copy(), kf.gain.copy(), kf.steps)


# ------------------------------------------------------------------ core vs twin
CASES = {
    "oscillator": lambda be: (oscillator(be), np.diag([1e-4, 1e-3]), [[1e-2]], {}),
    "mimo": lambda be: (mimo(be), spd(3, 1, 1e-3), spd(2, 2, 1e-2), {"x0": [0.1, -0.2, 0.3]}),
    "p0": lambda be: (oscillator(be), np.diag([1e-4, 1e-3]), [[1e-2]], {"p0": spd(2, 5)}),
    "steady": lambda be: (mimo(be), spd(3, 1, 1e-3), spd(2, 2, 1e-2), {"steady": True}),
    "python model": lambda be: (PyModel(), np.diag([1e-5, 1e-3]), [[1e-3]], {}),
}


@pytest.mark.parametrize("case", CASES)
def test_core_matches_the_twin_over_a_run(case):
    filters = []
    for be in (mt, ref):
        model, q, r, kw = CASES[case](be)
        filters.append(be.KalmanFilter(model, 0.05, q, r, **kw))
    core, twin = filters
    ys = measurements(core.ny, 300)
    for k, y in enumerate(ys):
        u = [np.cos(0.1 * k)] * core.nu
        x_core, x_twin = core.update(y, u), twin.update(y, u)
        assert close(x_core, x_twin), (k, x_core, x_twin)
        for name in ("p", "innovation", "gain"):
            assert close(getattr(core, name), getattr(twin, name)), (k, name)
    assert core.steps == twin.steps == 300


def test_robot_filter_matches_the_twin():
    """The robot re-linearised at the estimate; the twin calls the core robot's ``linearize``."""
    robot = mt.MovingSlide()
    q, r = np.diag([1e-10] * 3 + [1e-6] * 3), 4e-8 * np.eye(3)
    core = mt.KalmanFilter(robot, 0.02, q, r)
    twin = ref.KalmanFilter(robot, 0.02, q, r)
    t = 0.02 * np.arange(200)
    ys = np.column_stack([0.03 * np.sin(t), 0.01 * np.sin(2 * t), 0.0 * t])
    for k, y in enumerate(ys):
        u = [1.0, -1.0, 0.5, -0.5]
        assert close(core.update(y, u), twin.update(y, u), 1e-9), k
        assert close(core.p, twin.p, 1e-9), k


# ------------------------------------------------------------------ independent oracles
@pytest.mark.parametrize("be", BACKENDS)
@pytest.mark.parametrize("make", [oscillator, mimo], ids=["oscillator", "mimo"])
def test_steady_gain_matches_python_control_dlqe(be, make):
    model = make(be)
    q, r = (np.diag([1e-4, 1e-3]), [[1e-2]]) if model.nx == 2 else (spd(3, 1), spd(2, 2))
    kf = be.KalmanFilter(model, 0.05, q, r, steady=True)
    a, c = np.asarray(model.a), np.asarray(model.c)
    # dlqe: predictor gain L = A X Cᵀ (C X Cᵀ + R)⁻¹ with X the a-priori covariance.
    gain, x_prior, _ = control.dlqe(a, np.eye(model.nx), c, q, r)
    assert close(a @ kf.gain, gain, 1e-9)
    assert close(a @ kf.p @ a.T + q, x_prior, 1e-9)


def textbook(a, b, c, q, r, x0, p0, ys, us):
    """The filter as the textbooks write it: explicit inverse, P = (I − K C) P⁻; the input
    ``us[k − 1]`` drives the prediction to step ``k``."""
    x, p, out = np.array(x0, float), np.array(p0, float), []
    for k, y in enumerate(ys):
        if k > 0:
            x, p = a @ x + b @ us[k - 1], a @ p @ a.T + q
        gain = p @ c.T @ np.linalg.inv(c @ p @ c.T + r)
        x = x + gain @ (y - c @ x)
        p = (np.eye(len(x)) - gain @ c) @ p
        out.append((x, p, gain))
    return out


@pytest.mark.parametrize("be", BACKENDS)
def test_time_varying_filter_matches_the_textbook_filter(be):
    model = mimo(be)
    a, b, c = (np.asarray(m) for m in (model.a, model.b, model.c))
    q, r, x0, p0 = spd(3, 1, 1e-3), spd(2, 2, 1e-2), [0.1, -0.2, 0.3], spd(3, 4)
    ys, us = measurements(2, 200), np.cos(0.1 * np.arange(200))[:, None] * [[1.0, -0.5]]
    kf = be.KalmanFilter(model, 0.05, q, r, x0=x0, p0=p0)
    for k, (x, p, gain) in enumerate(textbook(a, b, c, q, r, x0, p0, ys, us)):
        assert close(kf.update(ys[k], us[k - 1] if k else us[0]), x, 1e-8), k
        assert close(kf.p, p, 1e-8) and close(kf.gain, gain, 1e-8), k


@pytest.mark.parametrize("be", BACKENDS)
def test_first_update_corrects_the_prior_only(be):
    model = oscillator(be)
    x0, p0, r = np.array([0.2, -0.1]), np.diag([2.0, 0.5]), np.array([[0.3]])
    c = np.asarray(model.c)
    want = x0 + p0 @ c.T @ np.linalg.solve(c @ p0 @ c.T + r, [1.0] - c @ x0)
    for u in ([0.0], [100.0]):  # u_prev is not used by the first update
        kf = be.KalmanFilter(model, 0.05, np.eye(2), r, x0=x0, p0=p0)
        assert np.allclose(kf.update([1.0], u), want, rtol=1e-13, atol=0)
        assert np.allclose(kf.innovation, [1.0 - 0.2], rtol=1e-13)


@pytest.mark.parametrize("be", BACKENDS)
def test_innovation_is_the_one_step_prediction_error(be):
    model = oscillator(be)
    kf = be.KalmanFilter(model, 0.05, np.diag([1e-4, 1e-3]), [[1e-2]])
    kf.update([0.3], [0.0])
    x_prev, u = kf.x, np.array([0.7])
    kf.update([0.4], u)
    y_pred = np.asarray(model.c) @ (np.asarray(model.a) @ x_prev + np.asarray(model.b) @ u)
    assert np.allclose(kf.innovation, 0.4 - y_pred, rtol=1e-13, atol=1e-16)


@pytest.mark.parametrize("be", BACKENDS)
def test_given_ab_replaces_the_model(be):
    model = oscillator(be)
    a, b = np.diag([0.5, 0.25]), np.array([[1.0], [0.0]])
    given = be.KalmanFilter(model, 0.05, np.eye(2), [[1.0]])
    changed = be.KalmanFilter(be.LinearModel(a, b, [[1.0, 0.0]]), 0.05, np.eye(2), [[1.0]])
    for y in ([0.1], [0.2], [0.3]):
        assert close(given.update(y, [1.0], a=a, b=b), changed.update(y, [1.0]), 1e-14)


# ------------------------------------------------------------------ validation
# The rejected constructor and update arguments are rows of tests/test_parity.py.
Q_OK, R_OK = np.diag([1e-4, 1e-3]), [[1e-2]]


@pytest.mark.parametrize("be", BACKENDS)
def test_steady_is_refused_for_state_dependent_and_undetectable_models(be):
    for model in (mt.MovingSlide(), PyModel()):
        q, r = np.eye(model.nx), np.eye(model.ny)
        with pytest.raises(ValueError, match=r"^steady: steady=True needs"):
            be.KalmanFilter(model, 0.02, q, r, steady=True)
    unseen = be.LinearModel([[1.5, 0.0], [0.0, 0.5]], [[1.0], [1.0]], [[0.0, 1.0]])
    with pytest.raises(ValueError, match=r"^steady: the filter DARE has no stabilising"):
        be.KalmanFilter(unseen, 0.1, np.eye(2), [[1.0]], steady=True)


class Failing(PyModel):
    def linearize(self, x, ts):
        raise RuntimeError("model is down")


@pytest.mark.parametrize("be", BACKENDS)
def test_a_rejected_update_leaves_the_filter_unchanged(be):
    kf = be.KalmanFilter(oscillator(be), 0.05, Q_OK, R_OK)
    kf.update([0.1], [0.0])
    kf.update([0.2], [0.5])
    before = snapshot(kf)
    bad = [
        (([0.1, 0.2], [0.0]), {}),
        (([np.nan], [0.0]), {}),
        (([0.1], [np.inf]), {}),
        (([0.1], [0.0, 1.0]), {}),
        (([0.1], [0.0]), {"a": np.eye(2)}),
        (([0.1], [0.0]), {"a": np.eye(3), "b": np.ones((3, 1))}),
        (([0.1], [0.0]), {"a": np.full((2, 2), np.nan), "b": np.ones((2, 1))}),
        (([0.1], [0.0]), {"a": 1e200 * np.eye(2), "b": np.ones((2, 1))}),  # P⁻ overflows
    ]
    for args, kw in bad:
        with pytest.raises(ValueError):
            kf.update(*args, **kw)
        after = snapshot(kf)
        assert all(np.array_equal(x, y) for x, y in zip(before, after, strict=True)), (args, kw)
    flaky = be.KalmanFilter(Failing(), 0.05, np.eye(2), [[1.0]])
    flaky.update([0.1], [0.0])  # the first update does not call linearize
    before = snapshot(flaky)
    with pytest.raises(RuntimeError, match="model is down"):
        flaky.update([0.1], [0.0])
    assert all(np.array_equal(x, y) for x, y in zip(before, snapshot(flaky), strict=True))


# ------------------------------------------------------------------ long runs, state
def test_soak_keeps_p_symmetric_psd_and_finite():
    """10⁵ updates of a badly scaled filter (P₀ = 10⁶ I, r = 10⁻¹⁰): P stays symmetric, PSD
    and finite, and ends at the steady filter's covariance (an independent DARE solve)."""
    model, q, r = oscillator(), np.diag([1e-8, 1e-6]), [[1e-10]]
    kf = mt.KalmanFilter(model, 0.05, q, r, p0=1e6 * np.eye(2))
    ys = np.sin(0.013 * np.arange(100_000)) + 1e-5 * np.random.default_rng(0).normal(size=100_000)
    for k, y in enumerate(ys):
        kf.update([y], [0.0])
        if k % 5000 == 0:
            p = kf.p
            assert np.all(np.isfinite(p)) and np.array_equal(p, p.T), k
            assert np.linalg.eigvalsh(p)[0] >= -1e-12 * np.max(np.abs(p)), k
    assert kf.steps == 100_000
    a, c = model.a, model.c
    x = control.dlqe(a, np.eye(2), c, q, r)[1]  # a-priori covariance
    gain = x @ c.T @ np.linalg.inv(c @ x @ c.T + r)
    p_post = (np.eye(2) - gain @ c) @ x
    assert close(kf.p, p_post, 1e-6)


@pytest.mark.parametrize("be", BACKENDS)
def test_reset_restores_the_initial_state(be):
    kf = be.KalmanFilter(mimo(be), 0.05, spd(3, 1), spd(2, 2), x0=[1.0, 2.0, 3.0])
    start = snapshot(kf)
    for y in measurements(2, 5):
        kf.update(y, [0.1, 0.2])
    kf.reset()
    assert all(np.array_equal(x, y) for x, y in zip(start, snapshot(kf), strict=True))
    assert np.array_equal(kf.x, [1.0, 2.0, 3.0]) and np.array_equal(kf.p, np.eye(3))


@pytest.mark.parametrize("be", BACKENDS)
@pytest.mark.parametrize("case", ["oscillator", "steady", "python model"])
def test_pickle_and_deepcopy_continue_bit_identically(be, case):
    model, q, r, kw = CASES[case](be)
    kf = be.KalmanFilter(model, 0.05, q, r, **kw)
    ys = measurements(kf.ny, 40)
    for y in ys[:20]:
        kf.update(y, [0.3] * kf.nu)
    clones = [pickle.loads(pickle.dumps(kf)), copy.deepcopy(kf)]
    for y in ys[20:]:
        want = kf.update(y, [0.3] * kf.nu)
        for c in clones:
            assert np.array_equal(c.update(y, [0.3] * kf.nu), want)
            assert np.array_equal(c.p, kf.p) and c.steps == kf.steps


@pytest.mark.parametrize("be", BACKENDS)
def test_a_corrupt_pickle_is_a_value_error(be):
    kf = be.KalmanFilter(oscillator(be), 0.05, Q_OK, R_OK)
    restore, (state,) = kf.__reduce__()
    for bad in (
        {**state, "format": "mpctune.Controller"},
        {**state, "version": 99},
        {k: v for k, v in state.items() if k != "q"},
        {**state, "state": {**state["state"], "x": [1.0, 2.0, 3.0]}},
        {**state, "state": {**state["state"], "steps": -1}},
    ):
        with pytest.raises(ValueError, match=r"^cannot restore"):
            restore(bad)


def test_python_model_is_linearised_at_the_previous_estimate():
    seen = []

    class Spy(PyModel):
        def linearize(self, x, ts):
            seen.append((np.array(x), ts))
            return super().linearize(x, ts)

    kf = mt.KalmanFilter(Spy(), 0.05, np.eye(2), [[1.0]])
    kf.update([0.5], [0.0])
    assert seen == []
    x1 = kf.x
    kf.update([0.6], [0.0])
    assert len(seen) == 1 and np.array_equal(seen[0][0], x1) and seen[0][1] == 0.05


@pytest.mark.parametrize(
    "obj",
    [mt.KalmanFilter, mt.KalmanFilter.update, ref.KalmanFilter, ref.KalmanFilter.update],
    ids=["core", "core.update", "reference", "reference.update"],
)
def test_docstring_examples_run(obj):
    finder = doctest.DocTestFinder(recurse=False)
    runner = doctest.DocTestRunner(optionflags=doctest.ELLIPSIS)
    tests = finder.find(obj, obj.__qualname__, globs={})
    assert tests and any(t.examples for t in tests)
    for t in tests:
        runner.run(t)
    assert runner.summarize(verbose=False).failed == 0


# ------------------------------------------------------------------ fuzz: no panic
SPECIAL = [0.0, -0.0, 1e300, -1e300, 1e-300, 1e160, -1e160, 5e-324, np.nan, np.inf, -np.inf]
values = st.one_of(st.sampled_from(SPECIAL), st.floats(-10, 10))


def _matrices(n):
    """Any shape, any (n, n), or a valid diagonal covariance with special magnitudes."""
    positive = st.one_of(st.sampled_from([1e300, 1e-300, 1e160, 5e-324]), st.floats(1e-6, 10))
    return st.one_of(
        hnp.arrays(
            np.float64, hnp.array_shapes(min_dims=1, max_dims=3, max_side=3), elements=values
        ),
        hnp.arrays(np.float64, (n, n), elements=values),
        st.lists(positive, min_size=n, max_size=n).map(np.diag),
    )


@settings(max_examples=200, deadline=None, derandomize=True)
@given(
    q=_matrices(2),
    r=_matrices(1),
    ys=hnp.arrays(np.float64, (4, 1), elements=values),
    us=hnp.arrays(np.float64, (4, 1), elements=values),
    steady=st.booleans(),
)
def test_any_arguments_give_a_filter_or_a_value_or_type_error(q, r, ys, us, steady):
    """Whatever the covariances and data (shapes, NaN, ±Inf, 1e±300): a filter or a
    ValueError/TypeError at construction; then finite estimates or a ValueError per update,
    which leaves the filter unchanged (pyo3's PanicException is no Exception: it fails this)."""
    for be in (mt, ref):
        try:
            kf = be.KalmanFilter(oscillator(be), 0.05, q, r, steady=steady)
        except (ValueError, TypeError):
            continue
        for y, u in zip(ys, us, strict=True):
            before = snapshot(kf)
            try:
                x = kf.update(y, u)
            except ValueError:
                after = snapshot(kf)
                assert all(np.array_equal(a, b) for a, b in zip(before, after, strict=True))
                continue
            assert np.all(np.isfinite(x)) and np.all(np.isfinite(kf.p))
