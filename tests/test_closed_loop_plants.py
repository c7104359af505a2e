"""``closed_loop`` / ``closed_loop_many`` for any plant (issue 10): the robot, a ``LinearModel``
(exact step) or a Python object with ``step(x, u, ts)``; the same semantics in the core and the
twin — a copy of the controller is driven, the shape rules and errors are the same, and the
twin draws the core's noise (ChaCha8) bit for bit."""

from __future__ import annotations

import mpctune
import mpctune.reference
import numpy as np
import pytest

BACKENDS = pytest.mark.parametrize("mt", [mpctune, mpctune.reference], ids=["core", "twin"])

A = np.array([[1.0, 0.1, 0.0], [0.0, 1.0, 0.1], [0.0, 0.0, 0.95]])
B = np.array([[0.0, 0.0], [0.005, 0.0], [0.1, 0.05]])
C = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
TS, N, T = 0.1, 6, 30


def model(mt):
    return mt.LinearModel(A, B, C)


def controller(mt, m=None):
    return mt.Controller(
        model(mt) if m is None else m,
        N,
        TS,
        np.eye(2),
        1e-2 * np.eye(2),
        tuning=mt.CovarianceTuning(half_time=3.0, phi=1e4, initial_dispersion=100.0),
    )


def reference(rows=T + N):
    k = np.arange(rows)
    return np.column_stack([np.sin(0.2 * k), 0.1 * np.cos(0.1 * k)])


STD = np.full((T, 3), 1e-3)
X0 = np.array([0.2, -0.1, 0.0])


class StepPlant:
    """A Python plant: the same linear dynamics, slightly mismatched (a 2 % larger ``B``)."""

    calls = 0

    def step(self, x, u, ts):
        self.calls += 1
        assert ts == TS and x.shape == (3,) and u.shape == (2,)
        return A @ x + 1.02 * (B @ u)


class Garbage:
    """A Python plant returning ``out`` from ``step``."""

    def __init__(self, out):
        self.out = out

    def step(self, x, u, ts):
        return self.out


class Boom(Exception):
    """An exception only user code raises."""


class Raising:
    def step(self, x, u, ts):
        raise Boom("the plant is down")


class PyModel:
    """The linear model as a Python model object (in the controller)."""

    nx, nu, ny, c = 3, 2, 2, C

    def linearize(self, x, ts):
        return A, B


def snapshot(ctrl):
    keys = ("qy", "prediction", "prediction_error", "covariance")
    out = {k: np.array(getattr(ctrl, k)).tobytes() for k in keys}
    if hasattr(ctrl, "steps"):
        out["steps"] = ctrl.steps
    return out


def close(a, b, tol=1e-10):
    return all(
        np.allclose(a[k], b[k], rtol=tol, atol=tol) and a[k].shape == b[k].shape for k in a
    ) and set(a) == set(b)


# ------------------------------------------------------------------ core against twin
@pytest.mark.parametrize("kind", ["linear", "python"])
def test_core_and_twin_agree_for_a_linear_and_a_python_plant(kind):
    logs = {}
    for mt in (mpctune, mpctune.reference):
        plant = model(mt) if kind == "linear" else StepPlant()
        logs[mt.__name__] = mt.closed_loop(
            plant, controller(mt), reference(), noise_std=STD, seed=11, x0=X0
        )
    core, twin = logs["mpctune"], logs["mpctune.reference"]
    assert close(core, twin), {k: float(np.max(np.abs(core[k] - twin[k]))) for k in core}
    assert np.any(core["covariance"] != 0.0) and np.any(core["prediction_error"][1:] != 0.0)


def test_the_linear_plant_is_the_exact_step():
    """``x[k+1] = A x[k] + B u[k]`` on the logged states and inputs (core, native plant)."""
    log = mpctune.closed_loop(model(mpctune), controller(mpctune), reference(), STD, x0=X0)
    want = log["x"][:-1] @ A.T + log["u"] @ B.T
    assert np.allclose(log["x"][1:], want, rtol=1e-14, atol=1e-15)
    assert np.array_equal(log["x_meas"], log["x"][:-1] + STD)


@BACKENDS
def test_a_python_plant_is_called_once_per_step(mt):
    plant = StepPlant()
    log = mt.closed_loop(plant, controller(mt), reference(), np.zeros((T, 3)), x0=X0)
    assert plant.calls == T
    assert np.allclose(log["x"][1:], log["x"][:-1] @ A.T + 1.02 * log["u"] @ B.T, atol=1e-15)


@BACKENDS
def test_a_python_model_in_the_controller_runs_in_the_loop(mt):
    """A controller on a Python model object gives the loop of the same LinearModel."""
    ctrl = controller(mt, PyModel())
    log = mt.closed_loop(model(mt), ctrl, reference(), noise_std=STD, seed=3, x0=X0)
    same = mt.closed_loop(model(mt), controller(mt), reference(), noise_std=STD, seed=3, x0=X0)
    assert close(log, same, 1e-13)


@BACKENDS
def test_closed_loop_many_is_closed_loop_per_seed(mt):
    ctrl = controller(mt)
    logs = mt.closed_loop_many(model(mt), ctrl, reference(), STD, [5, 6], x0=X0, threads=2)
    for seed, log in zip([5, 6], logs, strict=True):
        one = mt.closed_loop(model(mt), ctrl, reference(), noise_std=STD, seed=seed, x0=X0)
        assert all(np.array_equal(log[k], one[k]) for k in one)
    assert not np.array_equal(logs[0]["x_meas"], logs[1]["x_meas"])
    assert mt.closed_loop_many(model(mt), ctrl, reference(), STD, [], x0=X0) == []


def test_closed_loop_many_agrees_between_core_and_twin():
    out = [
        mt.closed_loop_many(StepPlant(), controller(mt), reference(), STD, [1, 2], x0=X0)
        for mt in (mpctune, mpctune.reference)
    ]
    for core, twin in zip(*out, strict=True):
        assert close(core, twin)


# ------------------------------------------------------------------ the given controller
@BACKENDS
@pytest.mark.parametrize("many", [False, True], ids=["closed_loop", "closed_loop_many"])
def test_the_given_controller_is_left_untouched(mt, many):
    ctrl = controller(mt)
    x = X0.copy()
    for k in range(3):  # a controller with a history: covariance and errors not at their start
        u = ctrl.step(x + 1e-3 * k, reference()[k + 1 : k + 1 + N])
        x = A @ x + B @ u
    before = snapshot(ctrl)
    if many:
        mt.closed_loop_many(model(mt), ctrl, reference(), STD, [0, 1], x0=X0)
    else:
        mt.closed_loop(model(mt), ctrl, reference(), noise_std=STD, seed=0, x0=X0)
    assert snapshot(ctrl) == before
    # and the run did not start from the given controller's state: it is reset first
    fresh = mt.closed_loop(model(mt), controller(mt), reference(), noise_std=STD, seed=0, x0=X0)
    again = mt.closed_loop(model(mt), ctrl, reference(), noise_std=STD, seed=0, x0=X0)
    assert all(np.array_equal(fresh[k], again[k]) for k in fresh)


# ------------------------------------------------------------------ shape rules
@BACKENDS
def test_the_reference_needs_t_plus_n_rows_and_extra_rows_are_unused(mt):
    runs = [
        mt.closed_loop(model(mt), controller(mt), reference(rows), STD, x0=X0)
        for rows in (T + N, T + N + 1, T + N + 4)
    ]
    for log in runs:
        assert log["x"].shape == (T + 1, 3) and log["u"].shape == (T, 2)
        assert all(np.array_equal(log[k], runs[0][k]) for k in log)
    with pytest.raises(mpctune.ShapeError, match=r"^reference: expected at least T\+N = 36"):
        mt.closed_loop(model(mt), controller(mt), reference(T + N - 1), STD, x0=X0)


def _ctrl_1x2(mt):
    """One state, two outputs: no default x0."""
    m = mt.LinearModel([[0.9]], [[1.0]], [[1.0], [0.5]])
    return m, mt.Controller(m, N, TS, np.eye(2), np.eye(1))


# name -> (call, exception class, match)
ERRORS = {
    "noise-and-std": (
        lambda mt: mt.closed_loop(
            model(mt), controller(mt), reference(), STD, noise_std=STD, seed=1
        ),
        mpctune.MpctuneError,
        "^noise: give either noise, or noise_std and seed",
    ),
    "neither": (
        lambda mt: mt.closed_loop(model(mt), controller(mt), reference()),
        mpctune.MpctuneError,
        "^noise:",
    ),
    "std-without-seed": (
        lambda mt: mt.closed_loop(model(mt), controller(mt), reference(), noise_std=STD),
        mpctune.MpctuneError,
        "^noise:",
    ),
    "noise-columns": (
        lambda mt: mt.closed_loop(model(mt), controller(mt), reference(), np.zeros((T, 2))),
        mpctune.ShapeError,
        r"^noise: expected \(T, 3\) but found \(30, 2\)",
    ),
    "noise-1d": (
        lambda mt: mt.closed_loop(model(mt), controller(mt), reference(), np.zeros(3)),
        mpctune.ShapeError,
        r"^noise: expected \(T, 3\) but found \(3,\)",
    ),
    "noise-nan": (
        lambda mt: mt.closed_loop(model(mt), controller(mt), reference(), STD * np.nan),
        mpctune.MpctuneError,
        "^noise: contains NaN or Inf",
    ),
    "noise-std-negative": (
        lambda mt: mt.closed_loop(model(mt), controller(mt), reference(), noise_std=-STD, seed=0),
        mpctune.MpctuneError,
        "^noise_std: must be >= 0",
    ),
    "reference-columns": (
        lambda mt: mt.closed_loop(model(mt), controller(mt), np.zeros((T + N, 3)), STD),
        mpctune.ShapeError,
        r"^reference: expected \(T, 2\) but found \(36, 3\)",
    ),
    "reference-nan": (
        lambda mt: mt.closed_loop(model(mt), controller(mt), reference() * np.nan, STD),
        mpctune.MpctuneError,
        "^reference: contains NaN or Inf",
    ),
    "x0-shape": (
        lambda mt: mt.closed_loop(model(mt), controller(mt), reference(), STD, x0=np.zeros(2)),
        mpctune.ShapeError,
        r"^x0: expected \(3,\) but found \(2,\)",
    ),
    "x0-needed": (
        lambda mt: mt.closed_loop(*_ctrl_1x2(mt), reference(), np.zeros((T, 1))),
        mpctune.MpctuneError,
        "^x0: required when nx < ny",
    ),
    "plant-sizes": (
        lambda mt: mt.closed_loop(mt.MovingSlide(), controller(mt), reference(), STD, x0=X0),
        mpctune.MpctuneError,
        "^plant: has 6 states and 4 inputs but the controller 3 and 2",
    ),
    "plant-kind": (
        lambda mt: mt.closed_loop("plant", controller(mt), reference(), STD),
        TypeError,
        '^plant: expected .* str has no "step"',
    ),
    "plant-returns-a-wrong-shape": (
        lambda mt: mt.closed_loop(Garbage(np.zeros(2)), controller(mt), reference(), STD),
        mpctune.ShapeError,
        r"^plant: step 0 failed: plant.step\(\): expected \(3,\) but found \(2,\)",
    ),
    "plant-returns-nan": (
        lambda mt: mt.closed_loop(Garbage(np.full(3, np.nan)), controller(mt), reference(), STD),
        mpctune.MpctuneError,
        r"^plant: step 0 failed: plant.step\(\): contains NaN or Inf",
    ),
    "linear-plant-diverges": (
        lambda mt: mt.closed_loop(
            mt.LinearModel(1e300 * A, B, C),
            controller(mt),
            reference(),
            np.zeros((T, 3)),
            x0=1e10 * X0,
        ),
        mpctune.NumericalError,
        "^plant: step 0 failed: numerical failure: linear plant: the state is not finite",
    ),
    "substeps": (
        lambda mt: mt.closed_loop(model(mt), controller(mt), reference(), STD, substeps=0),
        mpctune.MpctuneError,
        r"^substeps: must be an integer in \[1, 1048576\] but found 0",
    ),
    "substeps-float": (
        lambda mt: mt.closed_loop(model(mt), controller(mt), reference(), STD, substeps=2.5),
        TypeError,
        "^substeps: expected an integer, found float",
    ),
    "seed": (
        lambda mt: mt.closed_loop(model(mt), controller(mt), reference(), noise_std=STD, seed=-1),
        mpctune.MpctuneError,
        "^seed: must be an integer in",
    ),
    "seeds-not-iterable": (
        lambda mt: mt.closed_loop_many(model(mt), controller(mt), reference(), STD, 3),
        TypeError,
        "^seeds: expected an iterable of integers",
    ),
    "seeds-bool": (
        lambda mt: mt.closed_loop_many(model(mt), controller(mt), reference(), STD, [True]),
        TypeError,
        "^seeds: expected an integer, found bool",
    ),
    "threads": (
        lambda mt: mt.closed_loop_many(model(mt), controller(mt), reference(), STD, [1], threads=0),
        mpctune.MpctuneError,
        r"^threads: must be an integer in \[1, 1024\] but found 0",
    ),
    "many-noise-std-shape": (
        lambda mt: mt.closed_loop_many(model(mt), controller(mt), reference(), STD[:, :2], [1]),
        mpctune.ShapeError,
        r"^noise_std: expected \(T, 3\)",
    ),
    "many-short-reference": (
        lambda mt: mt.closed_loop_many(model(mt), controller(mt), reference(T), STD, [1]),
        mpctune.ShapeError,
        "^reference: expected at least T",
    ),
}


@BACKENDS
@pytest.mark.parametrize("case", sorted(ERRORS))
def test_the_same_bad_call_fails_the_same_way(mt, case):
    call, cls, match = ERRORS[case]
    with pytest.raises(cls, match=match) as info:
        call(mt)
    if cls is not TypeError:
        assert type(info.value) is cls, f"{type(info.value).__name__}: {info.value}"


@BACKENDS
def test_a_plant_exception_propagates_as_it_is(mt):
    with pytest.raises(Boom, match=r"^the plant is down") as info:
        mt.closed_loop(Raising(), controller(mt), reference(), STD, x0=X0)
    assert "plant: step 0 failed" in getattr(info.value, "__notes__", [])


@BACKENDS
def test_a_model_exception_in_the_loop_propagates_as_it_is(mt):
    with pytest.raises(Boom, match=r"^the model is down") as info:
        mt.closed_loop(model(mt), controller(mt, Down()), reference(), STD, x0=X0)
    assert "controller: step 0 failed" in info.value.__notes__


@BACKENDS
def test_a_wrong_model_result_in_the_loop_names_the_step(mt):
    class Wrong(PyModel):
        def linearize(self, x, ts):
            return A[:2], B

    with pytest.raises(mpctune.ShapeError, match=r"^controller: step 0 failed: model.linearize"):
        mt.closed_loop(model(mt), controller(mt, Wrong()), reference(), STD, x0=X0)


# ------------------------------------------------------------------ the noise
@pytest.mark.parametrize("shape", [(1, 1), (7, 3), (1000, 6), (3, 5)])
@pytest.mark.parametrize("seed", [0, 1, 7, 123456789, 2**64 - 1])
def test_the_twin_draws_the_cores_noise_bit_for_bit(shape, seed):
    std = np.linspace(0.0, 2.0, shape[0] * shape[1]).reshape(shape)
    core = mpctune.measurement_noise(std, seed)
    twin = mpctune.reference.measurement_noise(std, seed)
    assert twin.shape == shape and twin.tobytes() == core.tobytes()


def test_the_noise_is_standard_normal_scaled():
    """Statistics of 10⁵ draws (independent of the implementation): mean 0, std σ."""
    n = mpctune.reference.measurement_noise(np.full((50_000, 2), 0.5), 42)
    assert abs(n.mean()) < 0.01 and abs(n.std() - 0.5) < 0.005
    assert abs(np.corrcoef(n[:, 0], n[:, 1])[0, 1]) < 0.02


@BACKENDS
@pytest.mark.parametrize(
    "args, cls, match",
    [
        ((np.full((3, 2), -1.0), 0), mpctune.MpctuneError, "^noise_std: must be >= 0"),
        ((np.full((3, 2), np.inf), 0), mpctune.MpctuneError, "^noise_std: contains NaN or Inf"),
        # |z| > 1.06 somewhere among 2000 normal draws overflows 1.7e308·z
        ((np.full((1000, 2), 1.7e308), 0), mpctune.MpctuneError, "^noise_std: too large"),
        ((np.ones(3), 0), mpctune.ShapeError, r"^noise_std: expected \(T, nx\) but found \(3,\)"),
        ((np.ones((3, 2)), -1), mpctune.MpctuneError, "^seed: must be an integer"),
        ((np.ones((3, 2)), 1.0), TypeError, "^seed: expected an integer, found float"),
        ((np.ones((3, 2), dtype=complex), 0), TypeError, "^noise_std: expected a real"),
    ],
)
def test_measurement_noise_errors(mt, args, cls, match):
    with pytest.raises(cls, match=match):
        mt.measurement_noise(*args)


# ------------------------------------------------------------------ the model seam
class Down(PyModel):
    """``linearize`` raises an exception of the user's own type."""

    def linearize(self, x, ts):
        raise Boom("the model is down")


@BACKENDS
def test_a_model_exception_reaches_step_and_update_unchanged(mt):
    """The core calls the Python model through its Model seam; what ``linearize`` raises comes
    back as it was (type, message, no added note), and the rejected call changes nothing."""
    ctrl = controller(mt, Down())
    before = snapshot(ctrl)
    with pytest.raises(Boom) as info:
        ctrl.step(X0, np.zeros(2))
    assert str(info.value) == "the model is down" and not getattr(info.value, "__notes__", [])
    assert snapshot(ctrl) == before
    kf = mt.KalmanFilter(Down(), TS, 1e-4 * np.eye(3), 1e-2 * np.eye(2))
    kf.update(np.zeros(2), np.zeros(2))  # the first update corrects the prior only
    with pytest.raises(Boom, match=r"^the model is down$"):
        kf.update(np.zeros(2), np.zeros(2))
    assert kf.steps == 1
    # a= and b= still override the model, which is then not called
    u = ctrl.step(X0, np.zeros(2), a=A, b=B)
    same = controller(mt).step(X0, np.zeros(2))
    assert np.allclose(u, same, rtol=1e-12, atol=1e-15)
