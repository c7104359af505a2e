"""Controller, validation and closed-loop behaviour of the NumPy reference."""

import copy

import numpy as np
import pytest

try:
    from mpctune import reference as ref
except ImportError:  # extension not built yet
    import pathlib
    import sys

    sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1] / "python" / "mpctune"))
    import reference as ref

NX, NU, NY, N = 4, 3, 2, 6


def make_model(seed=0, radius=0.95):
    rng = np.random.default_rng(seed)
    a = rng.standard_normal((NX, NX))
    a *= radius / max(abs(np.linalg.eigvals(a)))
    return ref.LinearModel(a, rng.standard_normal((NX, NU)), rng.standard_normal((NY, NX)))


def make_ctrl(**kw):
    kw.setdefault("tuning", ref.CovarianceTuning(0.9, phi=2.0))
    return ref.Controller(make_model(), N, 0.05, np.eye(NY), 0.1 * np.eye(NU), **kw)


def state_of(ctrl):
    return {
        name: getattr(ctrl, name)
        for name in (
            "qy",
            "covariance",
            "prediction",
            "prediction_error",
            "status",
            "horizon",
            "ts",
        )
    }


def assert_same(c1, c2):
    s1, s2 = state_of(c1), state_of(c2)
    for key in s1:
        if isinstance(s1[key], np.ndarray):
            assert np.array_equal(s1[key], s2[key]), key
        else:
            assert s1[key] == s2[key], key
    d1, d2 = vars(c1), vars(c2)
    assert d1.keys() == d2.keys()
    for key in d1:
        v1, v2 = d1[key], d2[key]
        if key == "_prev" and v1 is not None:
            assert all(np.array_equal(p, q) for p, q in zip(v1, v2, strict=True))
        elif isinstance(v1, np.ndarray):
            assert np.array_equal(v1, v2), key
        elif key not in ("_model", "_tuning"):
            assert v1 == v2, key


def run(ctrl, steps=5, seed=1):
    rng = np.random.default_rng(seed)
    xs = [rng.standard_normal(NX) for _ in range(steps)]
    return np.array([ctrl.step(x, np.ones(NY)) for x in xs])


# ---------------------------------------------------------------- model
def test_linear_model_properties_and_copies():
    m = make_model()
    assert (m.nx, m.nu, m.ny) == (NX, NU, NY)
    a, _b = m.linearize(np.zeros(NX), 0.1)
    a[:] = 0
    assert m.a.any() and np.array_equal(m.linearize(None, None)[1], m.b)


@pytest.mark.parametrize(
    "args, name",
    [
        ((np.eye(3)[:, :2], np.ones((3, 1)), np.ones((1, 3))), "a"),
        ((np.eye(3), np.ones((2, 1)), np.ones((1, 3))), "b"),
        ((np.eye(3), np.ones((3, 1)), np.ones((1, 4))), "c"),
        ((np.eye(3) * np.nan, np.ones((3, 1)), np.ones((1, 3))), "a"),
        ((np.eye(3), np.ones((3, 1)) * np.inf, np.ones((1, 3))), "b"),
    ],
)
def test_linear_model_validation(args, name):
    with pytest.raises(ValueError, match=rf"^{name}:"):
        ref.LinearModel(*args)


def test_shape_message_style():
    with pytest.raises(ValueError, match=r"^a: expected \(3, 3\) but found \(3, 4\)$"):
        ref.prediction_matrices(np.ones((3, 4)), np.ones((3, 1)), np.ones((1, 3)), 2)


# ---------------------------------------------------------------- validation
@pytest.mark.parametrize(
    "kwargs, name",
    [
        ({"forgetting": 1.0}, "forgetting"),
        ({"forgetting": 0.0}, "forgetting"),
        ({"forgetting": 0.9, "half_time": 3.0}, "forgetting"),
        ({"half_time": 0.0}, "half_time"),
        ({"half_time": -1.0}, "half_time"),
        ({"phi": 0.0}, "phi"),
        ({"phi": np.nan}, "phi"),
        ({"initial_dispersion": 0.0}, "initial_dispersion"),
        ({"min_dispersion": -1e-9}, "min_dispersion"),
        ({"law": "inverse"}, "law"),
    ],
)
def test_tuning_validation_names_argument(kwargs, name):
    with pytest.raises(ValueError, match=rf"^{name}:"):
        ref.CovarianceTuning(**kwargs)


def _bad_psd():
    return np.diag([1.0, -1.0])


@pytest.mark.parametrize(
    "override, name",
    [
        ({"horizon": 0}, "horizon"),
        ({"ts": 0.0}, "ts"),
        ({"ts": np.inf}, "ts"),
        ({"qy": _bad_psd()}, "qy"),
        ({"qy": np.array([[1.0, 0.5], [0.0, 1.0]])}, "qy"),
        ({"qy": np.eye(3)}, "qy"),
        ({"qu": np.zeros((NU, NU))}, "qu"),
        ({"qf": -np.eye(NX)}, "qf"),
        ({"solver": "lu"}, "solver"),
        ({"u_min": 1.0, "u_max": -1.0}, "u_min"),
        ({"u_max": np.ones(NU + 1)}, "u_max"),
        ({"on_invalid": "ignore"}, "on_invalid"),
    ],
)
def test_controller_validation_names_argument(override, name):
    # Wrong types (TypeError, as in the core) are rows of tests/test_parity.py.
    kw = {"model": make_model(), "horizon": N, "ts": 0.05, "qy": np.eye(NY), "qu": 0.1 * np.eye(NU)}
    kw.update(override)
    with pytest.raises(ValueError, match=rf"^{name}:"):
        ref.Controller(
            kw.pop("model"), kw.pop("horizon"), kw.pop("ts"), kw.pop("qy"), kw.pop("qu"), **kw
        )


BAD_STEPS = [
    ({"x": np.zeros(NX + 1)}, "x"),
    ({"x": np.full(NX, np.nan)}, "x"),
    ({"w": np.zeros((N + 1, NY))}, "w"),
    ({"w": np.zeros(NY + 1)}, "w"),
    ({"w": np.full((N, NY), np.inf)}, "w"),
    ({"a": np.eye(NX)}, "b"),
    ({"b": np.ones((NX, NU))}, "a"),
    ({"a": np.eye(NX + 1), "b": np.ones((NX, NU))}, "a"),
    ({"a": np.eye(NX), "b": np.ones((NX, NU + 1))}, "b"),
    ({"u_prev": np.zeros(NU + 1)}, "u_prev"),
    ({"u_prev": np.full(NU, np.nan)}, "u_prev"),
]


@pytest.mark.parametrize("bad, name", BAD_STEPS)
def test_rejected_step_leaves_controller_bit_identical(bad, name):
    ctrl, twin = make_ctrl(), make_ctrl()
    run(ctrl), run(twin)
    kw = {"x": np.ones(NX), "w": np.ones((N, NY))}
    kw.update(bad)
    with pytest.raises(ValueError, match=rf"^{name}:"):
        ctrl.step(kw.pop("x"), kw.pop("w"), **kw)
    assert_same(ctrl, twin)
    x = np.linspace(-1, 1, NX)
    assert np.array_equal(ctrl.step(x, np.ones(NY)), twin.step(x, np.ones(NY)))
    assert_same(ctrl, twin)


def test_rejected_step_when_model_raises():
    class Failing(ref.LinearModel):
        def linearize(self, x, ts):
            if x[0] > 10:
                raise ValueError("x: unreachable")
            return super().linearize(x, ts)

    m = make_model()
    kw = {"tuning": ref.CovarianceTuning()}
    c1 = ref.Controller(Failing(m.a, m.b, m.c), N, 0.05, np.eye(NY), np.eye(NU), **kw)
    c2 = ref.Controller(Failing(m.a, m.b, m.c), N, 0.05, np.eye(NY), np.eye(NU), **kw)
    run(c1), run(c2)
    with pytest.raises(ValueError):
        c1.step(np.full(NX, 11.0), np.ones(NY))
    assert_same(c1, c2)


def test_hold_mode():
    ctrl, twin = make_ctrl(on_invalid="hold"), make_ctrl(on_invalid="hold")
    held = ctrl.step(np.full(NX, np.nan), np.ones(NY))
    assert np.array_equal(held, np.zeros(NU)) and ctrl.status == "held"
    twin.step(np.ones(NX), np.ones(NY))
    u = ctrl.step(np.ones(NX), np.ones(NY))
    assert ctrl.status == "ok"
    before = copy.deepcopy(vars(ctrl))
    held = ctrl.step(np.ones(NX), np.full((N, NY), np.inf))
    assert np.array_equal(held, u) and ctrl.status == "held"
    for key, value in before.items():  # everything but status untouched
        if key != "_status" and isinstance(value, np.ndarray):
            assert np.array_equal(value, vars(ctrl)[key])
    # The held step broke the chain x_{k-1}, u_{k-1} -> x_k: the next step forms no
    # prediction error, so it equals a twin whose previous step is forgotten.
    twin._prev = None
    assert np.array_equal(
        ctrl.step(np.zeros(NX), np.ones(NY)), twin.step(np.zeros(NX), np.ones(NY))
    )
    assert np.array_equal(ctrl.covariance, before["_cov"])
    with pytest.raises(ValueError, match=r"^x:"):  # shape errors still raise
        ctrl.step(np.ones(NX + 1), np.ones(NY))


# ---------------------------------------------------------------- behaviour
def test_reset_restores_construction_state():
    ctrl, twin = make_ctrl(), make_ctrl()
    run(ctrl)
    ctrl.reset()
    assert_same(ctrl, twin)
    assert np.array_equal(run(ctrl), run(twin))


def test_initial_properties():
    ctrl = make_ctrl()
    assert np.array_equal(ctrl.qy, np.eye(NY))
    assert np.array_equal(ctrl.covariance, 100.0 * np.eye(NY))
    assert ctrl.prediction.shape == (N, NY) and ctrl.prediction_error.shape == (NY,)
    assert (ctrl.nx, ctrl.nu, ctrl.ny, ctrl.horizon, ctrl.solver) == (NX, NU, NY, N, "qr")
    assert make_ctrl(tuning=None).covariance is None
    ctrl.step(np.ones(NX), np.zeros(NY))  # first tuned step uses C̃_0 = d0 I
    np.testing.assert_allclose(ctrl.qy, np.eye(NY) / 100.0, rtol=1e-14)


def test_step_equals_solver_first_block_and_prediction():
    model = make_model()
    ctrl = make_ctrl(tuning=None)
    x = np.arange(NX, dtype=float)
    w = np.random.default_rng(3).standard_normal((N, NY))
    u = ctrl.step(x, w)
    seq = ref.solve_qr(model.a, model.b, model.c, x, w, np.eye(NY), 0.1 * np.eye(NU))
    np.testing.assert_allclose(u, seq[0], rtol=1e-12)
    phi, g = ref.prediction_matrices(model.a, model.b, model.c, N)
    np.testing.assert_allclose(
        ctrl.prediction.ravel(), phi @ x + g @ seq.ravel(), rtol=1e-10, atol=1e-12
    )


def test_w_single_row_is_held_over_horizon():
    c1, c2 = make_ctrl(), make_ctrl()
    w = np.array([0.3, -0.2])
    for x in np.random.default_rng(4).standard_normal((4, NX)):
        assert np.array_equal(c1.step(x, w), c2.step(x, np.tile(w, (N, 1))))


@pytest.mark.parametrize("tuned", [False, True])
def test_qr_and_riccati_controllers_agree(tuned):
    tuning = ref.CovarianceTuning(0.93, phi=5.0) if tuned else None
    c1 = make_ctrl(tuning=tuning, solver="qr", qf=np.eye(NX))
    c2 = make_ctrl(tuning=tuning, solver="riccati", qf=np.eye(NX))
    for x in np.random.default_rng(5).standard_normal((20, NX)):
        u1, u2 = c1.step(x, np.ones(NY)), c2.step(x, np.ones(NY))
        assert np.linalg.norm(u1 - u2) <= 1e-9 * np.linalg.norm(u1)
        np.testing.assert_allclose(c1.qy, c2.qy, rtol=1e-9)


def test_u_prev_and_clipping_enter_prediction_error():
    model = make_model()
    ctrl = make_ctrl(u_min=-0.01, u_max=0.01)
    x0, x1 = np.ones(NX), np.full(NX, 0.5)
    u0 = ctrl.step(x0, np.full(NY, 5.0))
    assert np.all(np.abs(u0) <= 0.01)
    ctrl.step(x1, np.zeros(NY))
    np.testing.assert_allclose(
        ctrl.prediction_error, model.c @ x1 - model.c @ (model.a @ x0 + model.b @ u0)
    )
    applied = np.array([1.0, -2.0, 0.5])
    ctrl2 = make_ctrl(u_min=-0.01, u_max=0.01)
    ctrl2.step(x0, np.full(NY, 5.0))
    ctrl2.step(x1, np.zeros(NY), u_prev=applied)
    np.testing.assert_allclose(
        ctrl2.prediction_error, model.c @ x1 - model.c @ (model.a @ x0 + model.b @ applied)
    )


def test_caller_supplied_model_is_used():
    model = make_model()
    seed9 = make_model(seed=9)
    other = ref.LinearModel(seed9.a, seed9.b, model.c)  # same C, different A, B
    c1 = make_ctrl()
    c2 = ref.Controller(
        other, N, 0.05, np.eye(NY), 0.1 * np.eye(NU), tuning=ref.CovarianceTuning(0.9, phi=2.0)
    )
    c3 = ref.Controller(
        other, N, 0.05, np.eye(NY), 0.1 * np.eye(NU), tuning=ref.CovarianceTuning(0.9, phi=2.0)
    )
    for x in np.random.default_rng(6).standard_normal((3, NX)):
        u1 = c1.step(x, np.ones(NY))
        assert np.array_equal(u1, c2.step(x, np.ones(NY), a=model.a, b=model.b))
        assert not np.allclose(u1, c3.step(x, np.ones(NY)))
    np.testing.assert_array_equal(c1.covariance, c2.covariance)


# ---------------------------------------------------------------- closed loop
class LinearPlant:
    def __init__(self, model):
        self.model = model

    def simulate_step(self, x, u, ts, substeps):
        return self.model.a @ x + self.model.b @ u


def test_closed_loop_with_linear_plant():
    model = make_model()
    plant = LinearPlant(model)
    t_len = 25
    rng = np.random.default_rng(12)
    reference = rng.standard_normal((t_len + N + 1, NY))
    noise = 1e-3 * rng.standard_normal((t_len, NX))
    ctrl = make_ctrl()
    ctrl.step(np.ones(NX), np.ones(NY))  # closed_loop resets it first
    out = ref.closed_loop(plant, ctrl, reference, noise, x0=np.ones(NX))
    shapes = {
        "t": (t_len,),
        "x": (t_len + 1, NX),
        "x_meas": (t_len, NX),
        "w": (t_len, NY),
        "u": (t_len, NU),
        "qy": (t_len, NY, NY),
        "covariance": (t_len, NY, NY),
        "prediction_error": (t_len, NY),
        "y": (t_len, NY),
        "x_hat": (t_len, NX),
        "d_hat": (t_len, 0),
    }
    assert {k: v.shape for k, v in out.items()} == shapes
    assert not out["prediction_error"][0].any()
    np.testing.assert_allclose(out["t"], 0.05 * np.arange(t_len))
    # replay by hand with a fresh controller
    twin = make_ctrl()
    x = np.ones(NX)
    for k in range(t_len):
        u = twin.step(x + noise[k], reference[k + 1 : k + 1 + N])
        assert np.array_equal(u, out["u"][k])
        assert np.array_equal(twin.covariance, out["covariance"][k])
        assert np.array_equal(twin.qy, out["qy"][k])
        x = model.a @ x + model.b @ u
        assert np.array_equal(x, out["x"][k + 1])
    # prediction error of a perfect model is the measurement-noise innovation
    k = 5
    e = model.c @ out["x_meas"][k] - model.c @ (
        model.a @ out["x_meas"][k - 1] + model.b @ out["u"][k - 1]
    )
    np.testing.assert_allclose(out["prediction_error"][k], e, rtol=1e-12)


def test_closed_loop_rejects_short_reference():
    with pytest.raises(ValueError, match=r"^reference:"):
        ref.closed_loop(
            LinearPlant(make_model()), make_ctrl(), np.zeros((10, NY)), np.zeros((8, NX))
        )


def test_closed_loop_moving_slide_smoke():
    robot = ref.MovingSlide()
    ctrl = ref.Controller(
        robot, 10, 0.02, np.eye(3), 1e-8 * np.eye(4), tuning=ref.CovarianceTuning(0.93, phi=1e6)
    )
    t_len = 20
    reference = np.zeros((t_len + 11, 3))
    reference[:, 0] = np.linspace(0, 0.01, t_len + 11)
    out = ref.closed_loop(robot, ctrl, reference, 1e-5 * np.ones((t_len, 6)))
    assert np.all(np.isfinite(out["x"])) and np.all(np.isfinite(out["u"]))
    assert np.max(np.abs(out["x"][:, :3] - np.vstack([reference[: t_len + 1]]))) < 0.01
