"""Issue 25's Controller parameters pass through the binding (DESIGN §2.12): ``y_min``,
``y_max``, ``x_min``, ``x_max``, ``control_horizon``, ``soft_weight`` and the state's
``violation``. Only the pass-through is tested here (attributes, pickling, old payloads, errors
naming the argument); what the bounds do to a step is the core's (rust/mpc) and the twin's."""

from __future__ import annotations

import copy
import pickle

import mpctune as mt
import numpy as np
import pytest

NEW = ("y_min", "y_max", "x_min", "x_max", "control_horizon", "soft_weight")


def model():
    # nx = 2, nu = 1, ny = 1
    return mt.LinearModel([[1.0, 0.1], [0.0, 1.0]], [[0.005], [0.1]], [[1.0, 0.0]])


def controller(**kw):
    return mt.Controller(model(), 5, 0.1, np.eye(1), np.eye(1), **kw)


def test_defaults():
    ctrl = controller()
    assert (ctrl.y_min, ctrl.y_max, ctrl.x_min, ctrl.x_max) == (None, None, None, None)
    assert ctrl.control_horizon == 5  # N when not given
    assert ctrl.soft_weight == mt._core.SOFT_WEIGHT == 1e6
    assert isinstance(ctrl.violation, float) and ctrl.violation == 0.0


def test_signature_defaults_are_the_core_s():
    import inspect

    params = inspect.signature(mt.Controller).parameters
    assert list(params)[-6:] == list(NEW)
    assert [params[n].default for n in NEW[:5]] == [None] * 5
    assert params["soft_weight"].default == mt._core.SOFT_WEIGHT


def test_attributes_round_trip():
    ctrl = controller(
        y_min=-1.5, y_max=[2.0], x_min=[-np.inf, -3.0], x_max=4, control_horizon=2, soft_weight=7.5
    )
    np.testing.assert_array_equal(ctrl.y_min, [-1.5])  # a scalar broadcasts
    np.testing.assert_array_equal(ctrl.y_max, [2.0])
    np.testing.assert_array_equal(ctrl.x_min, [-np.inf, -3.0])
    np.testing.assert_array_equal(ctrl.x_max, [4.0, 4.0])
    assert (ctrl.control_horizon, ctrl.soft_weight) == (2, 7.5)
    assert ctrl.x_max.dtype == np.float64
    ctrl.x_max[0] = 99.0  # a fresh array: the controller's bound is untouched
    assert ctrl.x_max[0] == 4.0


def _same(a, b):
    for name in NEW:
        x, y = getattr(a, name), getattr(b, name)
        if x is None or y is None:
            assert x is y, name
        else:
            np.testing.assert_array_equal(x, y, err_msg=name)


@pytest.mark.parametrize(
    "kw",
    [
        {},
        {"y_min": -1.0, "x_max": [1.0, 2.0], "control_horizon": 3, "soft_weight": 10.0},
        {"y_max": 0.5, "x_min": -np.inf, "control_horizon": 5},
    ],
)
def test_pickle_and_copy_round_trip(kw):
    ctrl = controller(**kw)
    ctrl.step(np.zeros(2), np.ones(1))
    for back in (pickle.loads(pickle.dumps(ctrl)), copy.deepcopy(ctrl)):
        _same(back, ctrl)
        assert back.violation == ctrl.violation


def test_payload_layout():
    ctrl = controller(y_min=-1.0, control_horizon=2)
    _, (payload,) = ctrl.__reduce__()
    cfg, st = payload["config"], payload["state"]
    np.testing.assert_array_equal(cfg["y_min"], [-1.0])
    assert (cfg["y_max"], cfg["x_min"], cfg["x_max"]) == (None, None, None)
    assert cfg["control_horizon"] == 2 and cfg["soft_weight"] == 1e6
    assert controller()._PARAMS[-1][0] == "soft_weight"
    _, (payload,) = controller().__reduce__()
    assert payload["config"]["control_horizon"] is None  # not given: written as not given
    assert st["violation"] == 0.0


@pytest.mark.parametrize("how", ["absent", "none"])
def test_old_payloads_mean_no_bounds(how):
    """A payload written before issue 25 (no keys) or holding None restores without bounds,
    with ``control_horizon = N`` and ``soft_weight = SOFT_WEIGHT``, violation 0."""
    ctrl = controller(u_max=0.5)
    ctrl.step(np.zeros(2), np.ones(1))
    fn, (payload,) = ctrl.__reduce__()
    for key in NEW:
        if how == "absent":
            del payload["config"][key]
        else:
            payload["config"][key] = None
    del payload["state"]["violation"]
    old = fn(payload)
    assert (old.y_min, old.y_max, old.x_min, old.x_max) == (None, None, None, None)
    assert (old.control_horizon, old.soft_weight, old.violation) == (5, 1e6, 0.0)
    np.testing.assert_array_equal(old.last_input, ctrl.last_input)
    np.testing.assert_array_equal(old.u_max, [0.5])


def test_a_corrupt_violation_is_a_value_error():
    fn, (payload,) = controller().__reduce__()
    payload["state"]["violation"] = "much"
    with pytest.raises(ValueError, match=r"cannot restore mpctune\.Controller"):
        fn(payload)


@pytest.mark.parametrize(
    ("kw", "name"),
    [
        ({"y_min": np.nan}, "y_min"),
        ({"y_max": [np.nan]}, "y_max"),
        ({"y_min": np.inf}, "y_min"),
        ({"y_max": -np.inf}, "y_max"),
        ({"y_min": 1.0, "y_max": 0.0}, "y_min"),
        ({"x_min": [0.0, np.nan]}, "x_min"),
        ({"x_min": np.inf}, "x_min"),
        ({"x_max": [0.0, -np.inf]}, "x_max"),
        ({"x_min": [0.0, 2.0], "x_max": 1.0}, "x_min"),
        ({"control_horizon": 0}, "control_horizon"),
        ({"control_horizon": 6}, "control_horizon"),
        ({"control_horizon": -1}, "control_horizon"),
        ({"soft_weight": 0.0}, "soft_weight"),
        ({"soft_weight": -1.0}, "soft_weight"),
        ({"soft_weight": np.nan}, "soft_weight"),
        ({"soft_weight": np.inf}, "soft_weight"),
    ],
)
def test_bad_values_are_value_errors_naming_the_argument(kw, name):
    with pytest.raises(mt.MpctuneError, match=name) as info:
        controller(**kw)
    assert not isinstance(info.value, mt.ShapeError)


@pytest.mark.parametrize(
    ("kw", "name"),
    [
        ({"y_min": [0.0, 1.0]}, "y_min"),  # ny = 1
        ({"y_max": [[1.0]]}, "y_max"),
        ({"x_min": [0.0]}, "x_min"),  # nx = 2
        ({"x_max": [1.0, 2.0, 3.0]}, "x_max"),
    ],
)
def test_wrong_lengths_are_shape_errors_naming_the_argument(kw, name):
    with pytest.raises(mt.ShapeError, match=name):
        controller(**kw)


@pytest.mark.parametrize(
    ("kw", "name"),
    [
        ({"control_horizon": 1.5}, "control_horizon"),
        ({"control_horizon": "2"}, "control_horizon"),
        ({"control_horizon": True}, "control_horizon"),
        ({"soft_weight": "big"}, "soft_weight"),
        ({"soft_weight": True}, "soft_weight"),
        ({"soft_weight": None}, "soft_weight"),
        ({"y_min": "low"}, "y_min"),
    ],
)
def test_wrong_types_are_type_errors_naming_the_argument(kw, name):
    with pytest.raises(TypeError, match=name):
        controller(**kw)


def test_attributes_are_read_only():
    ctrl = controller()
    for name in (*NEW, "violation"):
        with pytest.raises(AttributeError):
            setattr(ctrl, name, 1.0)
