"""Long runs and the controller's life cycle (issue 16), core and twin.

* the covariance filter state stays normal: zero prediction error forever no longer makes
  ``C̃`` subnormal, and the floor changes nothing while it cannot trigger;
* 10⁶ ``step`` calls from Python do not grow the process memory;
* every public class pickles (versioned payload, corrupt payloads rejected), copies, and a
  restored controller continues bit-identically, also in a fresh process;
* checkpoints ``save`` / ``load`` (atomic, checked);
* a controller used from several threads: serialised by the GIL, or a clear RuntimeError.
"""

from __future__ import annotations

import copy
import inspect
import os
import pickle
import subprocess
import sys
import threading

import mpctune as mt
import numpy as np
import pytest
from mpctune import _checkpoint
from mpctune import reference as ref
from mpctune import scenario as sc

BACKENDS = {"core": mt, "twin": ref}

# Issue 25's Controller parameters and state, in the core's binding; the twin gains them in its
# own change. Until it has all of them, the tests that hold the twin's layout to the core's are
# expected to fail (strictly: once the twin has them, the mark lifts itself and they must pass).
ISSUE_25 = ("y_min", "y_max", "x_min", "x_max", "control_horizon", "soft_weight")
twin_lacks_issue_25 = pytest.mark.xfail(
    not set(ISSUE_25) <= set(inspect.signature(ref.Controller).parameters),
    reason="the twin does not have issue 25's parameters yet",
    strict=True,
)
FLOOR = mt._core.DISPERSION_FLOOR


def double_integrator(lib):
    return lib.LinearModel(
        np.array([[1.0, 0.1], [0.0, 1.0]]), np.array([[0.005], [0.1]]), np.array([[1.0, 0.0]])
    )


def two_output_model(lib):
    a = np.array([[0.9, 0.1, 0.0], [0.0, 0.8, 0.2], [0.1, 0.0, 0.7]])
    b = np.array([[1.0, 0.0], [0.5, 1.0], [0.0, 0.3]])
    c = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 1.0]])
    return lib.LinearModel(a, b, c)


def robot_controller(lib, *, solver="qr", **tuning):
    tun = lib.CovarianceTuning(**{"phi": 1e7, **tuning})
    return lib.Controller(
        lib.MovingSlide(), 10, 0.02, np.eye(3), 1e-4 * np.eye(4), tuning=tun, solver=solver
    )


# ------------------------------------------------------------------ no underflow
def test_robot_at_rest_survives_zero_error_forever_core():
    """The issue's reproduction: x = 0, w = 0, phi = 1e7; it failed at step 9845 before."""
    ctrl = robot_controller(mt)
    x, w = np.zeros(6), np.zeros(3)
    for k in range(20000):
        u = ctrl.step(x, w)
        if k == 4999:  # C̃ = 0.93^5000 d₀ I ≈ 1e-156 I: far above the floor
            qy_before_floor = ctrl.qy
            assert np.all(np.diag(ctrl.covariance) > 1e100 * FLOOR)
    assert ctrl.steps == 20000
    assert np.all(u == 0.0)
    np.testing.assert_array_equal(ctrl.covariance, FLOOR * np.eye(3))
    # every eigenvalue is under min_dispersion both before and after the floor took over
    np.testing.assert_array_equal(ctrl.qy, qy_before_floor)
    np.testing.assert_allclose(ctrl.qy, np.eye(3) / 1e-9, rtol=1e-12)


@pytest.mark.parametrize("lib", [mt, ref], ids=["core", "twin"])
def test_linear_model_at_rest_survives_zero_error_forever(lib):
    """Fast forgetting (λ = 0.5) reaches the floor in ~930 steps; run 3000."""
    ctrl = lib.Controller(
        two_output_model(lib), 4, 0.1, np.eye(2), np.eye(2), tuning=lib.CovarianceTuning(0.5)
    )
    for k in range(3000):
        ctrl.step(np.zeros(3), np.zeros(2))
        if k == 499:  # 0.5^500 · 100 ≈ 3e-149
            qy_before_floor = ctrl.qy
    np.testing.assert_array_equal(ctrl.covariance, FLOOR * np.eye(2))
    np.testing.assert_array_equal(ctrl.qy, qy_before_floor)


def test_twin_filter_floor_and_nan():
    c = np.array([[1e-279, 5e-281], [5e-281, 1e-300]])
    out = ref.filter_covariance(c, np.zeros(2), 0.5, 1.0)
    np.testing.assert_array_equal(out, [[5e-280, 0.0], [0.0, FLOOR]])
    assert np.isnan(ref.filter_covariance(c, np.array([np.nan, 0.0]), 0.5, 1.0)[0, 0])


def test_floor_never_triggers_in_the_paper_run():
    """The paper's tuned run: every C̃_k equals the plain recurrence of eq. 22, bit for bit.

    Recomputed here from the logged prediction errors with the core's order of operations,
    ``λ C̃ + ((1−λ)φ e_i) e_j``; the digests of this run's ``qy``/``covariance`` logs were also
    compared by hand with those of main before the floor (issue 16 note).
    """
    s = sc.PaperScenario()
    phi = sc.calibrate_phi(s)
    ctrl = sc.make_controller(s.replace(phi=phi), tuned=True)
    (log,) = sc.simulate(s, ctrl, [1])
    cov, e = log["covariance"], log["prediction_error"]
    lam, g = s.forgetting, (1.0 - s.forgetting) * phi
    assert np.min(np.abs(np.diagonal(cov, axis1=1, axis2=2))) > 1e200 * FLOOR
    for k in range(1, len(cov)):
        expected = lam * cov[k - 1] + np.outer(g * e[k], e[k])
        np.testing.assert_array_equal(cov[k], expected)


# ------------------------------------------------------------------ memory
def _rss_kib():
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    pytest.skip("no /proc/self/status")  # pragma: no cover - Linux only measurement


def test_a_million_python_steps_do_not_grow_the_rss():
    ctrl = mt.Controller(
        double_integrator(mt), 5, 0.1, np.eye(1), np.eye(1), tuning=mt.CovarianceTuning()
    )
    xs = np.random.default_rng(3).standard_normal((1000, 2))
    w = np.zeros(1)
    for k in range(10_000):  # warm-up: allocator pools, caches
        ctrl.step(xs[k % 1000], w)
    before = _rss_kib()
    for k in range(1_000_000):
        ctrl.step(xs[k % 1000], w)
    growth = _rss_kib() - before
    print(f"RSS growth over 10^6 Controller.step calls: {growth} KiB")
    assert ctrl.steps == 1_010_000
    assert growth <= 2048, f"RSS grew by {growth} KiB"


# ------------------------------------------------------------------ pickling
def _drive(ctrl, rng, steps, *, nan_every=0):
    """Feed random states; returns the stacked (u, qy, covariance, prediction) per step."""
    out = []
    for k in range(steps):
        x = 1e-3 * rng.standard_normal(ctrl.nx)
        if nan_every and k % nan_every == 0:
            x[0] = np.nan
        u = ctrl.step(x, np.zeros(ctrl.ny))
        cov = ctrl.covariance
        out.append(np.concatenate([u, ctrl.qy.ravel(), cov.ravel(), ctrl.prediction.ravel()]))
    return np.array(out)


def _controllers(lib):
    yield "robot-qr", robot_controller(lib)
    yield (
        "linear-riccati-hold",
        lib.Controller(
            two_output_model(lib),
            6,
            0.1,
            np.eye(2),
            np.eye(2),
            tuning=lib.CovarianceTuning(0.9),
            solver="riccati",
            u_min=-0.5,
            u_max=np.array([0.5, np.inf]),
            on_invalid="hold",
            qf=np.eye(3),
        ),
    )


@pytest.mark.parametrize("lib", [mt, ref], ids=["core", "twin"])
def test_every_public_class_pickles_and_copies(lib):
    objects = [
        lib.CovarianceTuning(half_time=7.0, phi=2.5, law="factor", min_dispersion=1e-6),
        lib.LinearModel(np.eye(2), np.ones((2, 1)), np.array([[1.0, 2.0]])),
        lib.MovingSlide(rail_y=0.44, slider_friction=10.0),
    ]
    for obj in objects:
        for clone in (pickle.loads(pickle.dumps(obj)), copy.copy(obj), copy.deepcopy(obj)):
            assert type(clone) is type(obj)
            assert repr(clone) == repr(obj)
    t = objects[0]
    assert pickle.loads(pickle.dumps(t)) == t
    lm = pickle.loads(pickle.dumps(objects[1]))
    np.testing.assert_array_equal(lm.c, [[1.0, 2.0]])
    robot = pickle.loads(pickle.dumps(objects[2]))
    np.testing.assert_array_equal(robot.joints, objects[2].joints)
    assert robot.slider_friction == 10.0


@pytest.mark.parametrize("lib", [mt, ref], ids=["core", "twin"])
def test_restored_controller_continues_bit_identically_in_process(lib):
    steps = 60 if lib is ref else 500
    for name, ctrl in _controllers(lib):
        rng = np.random.default_rng(7)
        _drive(ctrl, rng, steps, nan_every=17 if "hold" in name else 0)
        clones = [pickle.loads(pickle.dumps(ctrl)), copy.copy(ctrl), copy.deepcopy(ctrl)]
        state = rng.bit_generator.state
        original = _drive(ctrl, rng, steps, nan_every=13 if "hold" in name else 0)
        for clone in clones:
            rng.bit_generator.state = state
            again = _drive(clone, rng, steps, nan_every=13 if "hold" in name else 0)
            np.testing.assert_array_equal(again, original, err_msg=name)
            assert clone.status == ctrl.status


_CHILD = """
import pickle, sys
import numpy as np
with open(sys.argv[1], "rb") as f:
    ctrl, state = pickle.load(f)
rng = np.random.default_rng()
rng.bit_generator.state = state
out = []
for k in range(int(sys.argv[3])):
    x = 1e-3 * rng.standard_normal(ctrl.nx)
    u = ctrl.step(x, np.zeros(ctrl.ny))
    out.append(np.concatenate([u, ctrl.qy.ravel(), ctrl.covariance.ravel(),
                               ctrl.prediction.ravel()]))
np.save(sys.argv[2], np.array(out))
"""


@pytest.mark.parametrize("lib", [mt, ref], ids=["core", "twin"])
def test_restored_controller_continues_bit_identically_in_a_fresh_process(lib, tmp_path):
    """500 steps, pickle, restore in a new interpreter, 500 more on both: equal bit for bit."""
    ctrl = robot_controller(mt) if lib is mt else robot_controller(ref)
    steps = 500 if lib is mt else 40  # the twin's robot step takes milliseconds
    rng = np.random.default_rng(11)
    _drive(ctrl, rng, steps)
    blob = tmp_path / "ctrl.pkl"
    with open(blob, "wb") as f:
        pickle.dump((ctrl, rng.bit_generator.state), f)
    out = tmp_path / "child.npy"
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(sys.path))
    subprocess.run(
        [sys.executable, "-c", _CHILD, str(blob), str(out), str(steps)], check=True, env=env
    )
    original = _drive(ctrl, rng, steps)
    np.testing.assert_array_equal(np.load(out), original)


def test_pickled_robot_controller_size():
    ctrl = robot_controller(mt)
    _drive(ctrl, np.random.default_rng(0), 100)
    size = len(pickle.dumps(ctrl))
    print(f"pickled robot controller (core, N=10): {size} bytes")
    assert size < 8192


class ProtocolModel:
    """A model that is neither LinearModel nor MovingSlide (pickled by reference)."""

    nx, nu, ny = 2, 1, 1

    def __init__(self, gain):
        self.gain = gain
        self.calls = 0
        self.c = np.array([[1.0, 0.0]])

    def linearize(self, x, ts):
        self.calls += 1
        return np.array([[1.0, ts], [0.0, 1.0]]), np.array([[0.0], [self.gain * ts]])


@pytest.mark.parametrize("lib", [mt, ref], ids=["core", "twin"])
def test_python_model_object_is_pickled_with_the_controller(lib):
    ctrl = lib.Controller(
        ProtocolModel(2.0), 5, 0.1, np.eye(1), np.eye(1), tuning=lib.CovarianceTuning()
    )
    rng = np.random.default_rng(5)
    _drive(ctrl, rng, 30)
    clone = pickle.loads(pickle.dumps(ctrl))
    deep = copy.deepcopy(ctrl)
    assert clone.model.calls == 30 if lib is mt else clone._model.calls == 30
    assert (deep.model if lib is mt else deep._model) is not ctrl_model(lib, ctrl)
    assert (copy.copy(ctrl).model if lib is mt else copy.copy(ctrl)._model) is ctrl_model(lib, ctrl)
    state = rng.bit_generator.state
    original = _drive(ctrl, rng, 30)
    rng.bit_generator.state = state
    np.testing.assert_array_equal(_drive(clone, rng, 30), original)


def ctrl_model(lib, ctrl):
    return ctrl.model if lib is mt else ctrl._model


def _payload(ctrl):
    fn, (payload,) = ctrl.__reduce__()
    return fn, payload


@pytest.mark.parametrize("lib", [mt, ref], ids=["core", "twin"])
def test_payload_carries_format_and_version(lib):
    _, payload = _payload(robot_controller(lib))
    assert payload["version"] == mt._core.FORMAT_VERSION == 1
    assert payload["format"] == f"{lib.__name__}.Controller"
    for obj in (lib.CovarianceTuning(), lib.MovingSlide(), double_integrator(lib)):
        assert obj.__reduce__()[1][0]["version"] == 1


@pytest.mark.parametrize("lib", [mt, ref], ids=["core", "twin"])
def test_payload_from_before_the_constraints_restores_alike(lib):
    """A payload without ``qdu``, ``du_max`` and ``limits`` (written before the constraints)
    meant clipping: both backends restore it with ``limits="clip"`` and no rate terms."""
    ctrl = lib.Controller(double_integrator(lib), 5, 0.1, np.eye(1), np.eye(1), u_max=0.5)
    ctor, payload = _payload(ctrl)
    for key in ("qdu", "du_max", "limits"):
        del payload["config"][key]
    old = ctor(payload)
    assert (old.limits, old.qdu, old.du_max) == ("clip", None, None)
    payload["config"]["limits"] = None  # None reads as absent
    assert ctor(payload).limits == "clip"


def test_pickled_config_holds_the_constructor_arguments():
    """The keys of the core's pickled configuration are the constructor's parameters after
    ``model``, in signature order: the binding's table (``Controller._PARAMS``)."""
    params = list(inspect.signature(mt.Controller).parameters)
    assert [row[0] for row in mt.Controller._PARAMS] == params[1:]
    _, payload = _payload(mt.Controller(double_integrator(mt), 5, 0.1, np.eye(1), np.eye(1)))
    assert list(payload["config"]) == params[1:]


@twin_lacks_issue_25
def test_pickled_config_holds_the_constructor_arguments_on_both_backends():
    """One payload layout of the configuration: the keys are the constructor's parameters after
    ``model`` (the binding's table ``PARAMS``), on the core and the twin alike."""
    params = list(inspect.signature(mt.Controller).parameters)
    assert params == list(inspect.signature(ref.Controller).parameters)
    from mpctune.reference import controller as twin

    assert [k for k, _ in twin._PARAMS] == params[1:]
    for lib in (mt, ref):
        _, payload = _payload(lib.Controller(double_integrator(lib), 5, 0.1, np.eye(1), np.eye(1)))
        assert sorted(payload["config"]) == sorted(params[1:]), lib.__name__


@twin_lacks_issue_25
def test_pickled_state_has_one_layout_on_both_backends():
    """The twin writes the core's state layout (``ControllerState``): the same keys, shapes
    and values (up to rounding), the working set as the same row codes."""
    states = {}
    for name, lib in BACKENDS.items():
        ctrl = lib.Controller(
            double_integrator(lib), 20, 0.1, np.eye(1), 1e-4 * np.eye(1), u_min=-0.5, u_max=0.5
        )
        ctrl.step(np.zeros(2), np.ones(1))
        _, payload = _payload(ctrl)
        states[name] = payload["state"]
        restored = type(ctrl)._from_state(copy.deepcopy(payload))
        assert restored.active_constraints == ctrl.active_constraints, name
    core, twin = states["core"], states["twin"]
    assert list(core) == list(twin)
    assert sorted(core["active"]) == sorted(twin["active"]) and len(core["active"]) == 19
    for key, value in core.items():
        if key == "qp_iterations":  # the two QP methods count differently (test_parity)
            assert isinstance(twin[key], int) and twin[key] > 0
        elif key in ("status", "steps", "has_prev", "active"):
            assert twin[key] == value, key
        else:
            np.testing.assert_allclose(twin[key], value, rtol=1e-9, atol=1e-12, err_msg=key)


def _corruptions(lib):
    """(label, mutate(payload)) pairs that a restore must reject."""
    cov_key = "covariance"
    prev_a = ("a_prev",)  # one state layout on both backends

    def setter(path, value):
        def mutate(p):
            d = p
            for k in path[:-1]:
                d = d[k]
            d[path[-1]] = value

        return mutate

    def deleter(path):
        def mutate(p):
            d = p
            for k in path[:-1]:
                d = d[k]
            del d[path[-1]]

        return mutate

    yield "format", setter(("format",), "something.else")
    yield "version", setter(("version",), 99)
    yield "version type", setter(("version",), "1")
    yield "no state", deleter(("state",))
    yield "no model", deleter(("model",))
    yield "config type", setter(("config",), [1, 2])
    yield "horizon", setter(("config", "horizon"), 0)
    yield "solver", setter(("config", "solver"), "simplex")
    yield "cov shape", setter(("state", cov_key), np.eye(2))
    yield "cov nan", setter(("state", cov_key), np.diag([1.0, np.nan, 1.0]))
    yield "cov asym", setter(("state", cov_key), np.array([[1, 2, 0], [0, 1, 0], [0, 0, 1.0]]))
    yield "cov indefinite", setter(("state", cov_key), np.diag([1.0, -1.0, 1.0]))
    yield "cov zero diag", setter(("state", cov_key), np.diag([1.0, 0.0, 1.0]))
    yield "qy indefinite", setter(("state", "qy"), np.diag([1.0, -1.0, 1.0]))
    yield "u_last shape", setter(("state", "u_last"), np.zeros(3))
    yield "u_last string", setter(("state", "u_last"), "abc")
    yield "prev a inf", setter(("state", *prev_a), np.full((6, 6), np.inf))
    yield "prediction", setter(("state", "prediction"), np.zeros(7))
    yield "status", setter(("state", "status"), "broken")
    yield "steps", setter(("state", "steps"), -1)
    yield "has_prev", setter(("state", "has_prev"), 1)
    yield "active", setter(("state", "active"), [0])


@pytest.mark.parametrize("lib", [mt, ref], ids=["core", "twin"])
def test_corrupt_or_foreign_payload_is_a_clear_value_error(lib):
    ctrl = robot_controller(lib)
    _drive(ctrl, np.random.default_rng(2), 3)
    cls = type(ctrl)
    with pytest.raises(ValueError, match=r"cannot restore .*Controller: the pickled state is not"):
        cls._from_state([1, 2, 3])
    for label, mutate in _corruptions(lib):
        _, payload = _payload(ctrl)
        payload = copy.deepcopy(payload)
        mutate(payload)
        with pytest.raises(ValueError, match="cannot restore") as info:
            cls._from_state(payload)
        assert "Controller" in str(info.value), label
    # a payload of another class
    _, tuning_payload = _payload(lib.CovarianceTuning())
    with pytest.raises(ValueError, match="holds a"):
        cls._from_state(tuning_payload)
    with pytest.raises(ValueError, match="cannot restore"):
        lib.CovarianceTuning._from_state({**tuning_payload, "params": {"phi": -1.0}})
    with pytest.raises(ValueError, match="cannot restore"):
        lib.MovingSlide._from_state({"format": f"{lib.__name__}.MovingSlide", "version": 1})
    with pytest.raises(ValueError, match="cannot restore"):
        lib.LinearModel._from_state(
            {"format": f"{lib.__name__}.LinearModel", "version": 1, "a": 1, "b": 2, "c": "x"}
        )


# ------------------------------------------------------------------ checkpoints
@pytest.mark.parametrize("lib", [mt, ref], ids=["core", "twin"])
def test_checkpoint_round_trip(lib, tmp_path):
    ctrl = lib.Controller(
        two_output_model(lib), 5, 0.1, np.eye(2), np.eye(2), tuning=lib.CovarianceTuning(0.8)
    )
    rng = np.random.default_rng(4)
    _drive(ctrl, rng, 50)
    path = tmp_path / "ctrl.ckpt"
    path.write_bytes(b"old content")
    ctrl.save(path)
    assert os.listdir(tmp_path) == ["ctrl.ckpt"]  # no temporary file left behind
    restored = lib.Controller.load(str(path))
    assert type(restored) is type(ctrl)
    state = rng.bit_generator.state
    original = _drive(ctrl, rng, 50)
    rng.bit_generator.state = state
    np.testing.assert_array_equal(_drive(restored, rng, 50), original)


@pytest.mark.parametrize("lib", [mt, ref], ids=["core", "twin"])
def test_checkpoint_write_is_atomic(lib, tmp_path, monkeypatch):
    ctrl = robot_controller(lib)
    path = tmp_path / "ctrl.ckpt"
    ctrl.save(path)
    good = path.read_bytes()

    def crash(src, dst):
        raise OSError("disk full")

    monkeypatch.setattr(_checkpoint.os, "replace", crash)
    ctrl.step(np.zeros(6), np.zeros(3))
    with pytest.raises(OSError, match="disk full"):
        ctrl.save(path)
    assert path.read_bytes() == good
    assert os.listdir(tmp_path) == ["ctrl.ckpt"]


@pytest.mark.parametrize("lib", [mt, ref], ids=["core", "twin"])
def test_bad_checkpoint_files_are_value_errors(lib, tmp_path):
    other = ref if lib is mt else mt
    path = tmp_path / "x.ckpt"
    path.write_bytes(b"PK\x03\x04 not a checkpoint")
    with pytest.raises(ValueError, match="not an mpctune checkpoint"):
        lib.Controller.load(path)
    path.write_bytes(b"mpctune-checkpoint 7\n...")
    with pytest.raises(ValueError, match="another layout"):
        lib.Controller.load(path)
    robot_controller(lib).save(path)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(ValueError, match="corrupt checkpoint"):
        lib.Controller.load(path)
    robot_controller(other).save(path)
    with pytest.raises(ValueError, match="not a"):
        lib.Controller.load(path)
    path.write_bytes(_checkpoint.MAGIC + pickle.dumps({"format": f"{lib.__name__}.Controller"}))
    with pytest.raises(ValueError, match="not a"):
        lib.Controller.load(path)


# ------------------------------------------------------------------ threads
def test_threads_with_a_native_model_are_serialised():
    """A step on a native model never releases the GIL: concurrent calls queue up."""
    ctrl = robot_controller(mt)
    errors = []

    def run():
        try:
            for _ in range(200):
                ctrl.step(np.zeros(6), np.zeros(3))
                ctrl.qy  # noqa: B018 - a getter between steps
        except Exception as exc:  # pragma: no cover - the failure being tested for
            errors.append(exc)

    threads = [threading.Thread(target=run) for _ in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert errors == []
    assert ctrl.steps == 800


class BlockingModel(ProtocolModel):
    """linearize() waits on the second thread, which meanwhile calls the controller."""

    def __init__(self):
        super().__init__(1.0)
        self.inside = threading.Event()
        self.release = threading.Event()

    def linearize(self, x, ts):
        self.inside.set()
        assert self.release.wait(10.0)
        return super().linearize(x, ts)


@pytest.mark.parametrize("lib", [mt, ref], ids=["core", "twin"])
def test_concurrent_call_while_a_step_runs_python_code_raises(lib):
    model = BlockingModel()
    ctrl = lib.Controller(model, 5, 0.1, np.eye(1), np.eye(1), tuning=lib.CovarianceTuning())
    first = threading.Thread(target=ctrl.step, args=(np.zeros(2), np.zeros(1)))
    first.start()
    assert model.inside.wait(10.0)
    try:
        with pytest.raises(RuntimeError, match="in use by another thread"):
            ctrl.step(np.zeros(2), np.zeros(1))
        if lib is mt:
            with pytest.raises(RuntimeError, match="in use by another thread"):
                ctrl.reset()
    finally:
        model.release.set()
        first.join()
    assert model.calls == 1
    if lib is mt:
        assert ctrl.steps == 1
    ctrl.step(np.zeros(2), np.zeros(1))  # usable again afterwards
    assert model.calls == 2
