"""The scenario suite: each scenario does what its description says."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from mpctune import scenarios
from mpctune.scenario import (
    PaperScenario,
    burst_mask,
    make_controller,
    make_plant,
    make_robot,
    noise_std,
    reference_path,
    reference_velocity,
    simulate,
    steps,
)
from mpctune.scenarios import Scenario

NOMINAL = np.array(PaperScenario().noise_sigma)
MASSES = ("platform_mass", "platform_inertia", "slider_mass")
OTHER_ROBOT = ("rail_y", "link_length", "slider_friction", "force_limit")


def test_suite_has_the_issue_scenarios_in_order():
    assert scenarios.names() == [
        "paper",
        "noise-low",
        "noise-high",
        "noise-drift",
        "mass-heavy",
        "mass-light",
        "fast",
        "model-error",
    ]


@pytest.mark.parametrize("name", scenarios.names())
def test_every_scenario_has_a_one_line_description(name):
    s = scenarios.get(name)
    assert s.name == name
    assert s.description and "\n" not in s.description and len(s.description) < 100


def test_paper_is_the_paper_scenario():
    s = scenarios.get("paper")
    assert s.params == PaperScenario()
    std = s.noise_std()
    mask = burst_mask(PaperScenario())
    assert mask.sum() == 4 * 20  # four bursts of 0.4 s at 0.02 s
    np.testing.assert_array_equal(std[~mask], np.tile(NOMINAL, ((~mask).sum(), 1)))
    np.testing.assert_array_equal(std[mask], np.tile(10 * NOMINAL, (mask.sum(), 1)))


@pytest.mark.parametrize(("name", "k"), [("noise-low", 0.3), ("noise-high", 3.0)])
def test_constant_noise_scaled_without_bursts(name, k):
    s = scenarios.get(name)
    std = s.noise_std()
    assert std.shape == (1000, 6)
    np.testing.assert_allclose(std, np.tile(k * NOMINAL, (1000, 1)), rtol=1e-15)
    assert not burst_mask(s.params).any()


def test_noise_drift_is_geometric_from_03_to_3():
    s = scenarios.get("noise-drift")
    std = s.noise_std()
    t_len = steps(s.params)
    factor = std / NOMINAL
    # the same factor on all six channels
    np.testing.assert_allclose(factor, factor[:, :1] * np.ones((1, 6)), rtol=1e-13)
    f = factor[:, 0]
    assert f[0] == pytest.approx(0.3, rel=1e-13)
    assert f[-1] == pytest.approx(3.0, rel=1e-13)
    # geometric: constant ratio between consecutive steps, 10^(1/(T-1))
    np.testing.assert_allclose(f[1:] / f[:-1], 10.0 ** (1.0 / (t_len - 1)), rtol=1e-12)
    # at mid-run the geometric mean sqrt(0.3 * 3)
    k = (t_len - 1) / 2
    assert 0.3 * 10.0 ** (k / (t_len - 1)) == pytest.approx(np.sqrt(0.9))
    assert not burst_mask(s.params).any()


@pytest.mark.parametrize(("name", "k"), [("mass-heavy", 1.5), ("mass-light", 0.5)])
def test_plant_masses_scaled_against_the_model(name, k):
    s = scenarios.get(name)
    model, plant = make_robot(s.params), make_plant(s.params)
    for f in MASSES:
        assert getattr(plant, f) == pytest.approx(k * getattr(model, f), rel=1e-15), f
    for f in OTHER_ROBOT:
        assert getattr(plant, f) == getattr(model, f), f
    np.testing.assert_array_equal(plant.joints, model.joints)
    # the model is the paper's robot; noise and bursts as in the paper
    assert model.platform_mass == make_robot(PaperScenario()).platform_mass
    np.testing.assert_array_equal(s.noise_std(), noise_std(PaperScenario()))


def test_fast_is_the_same_path_three_times_faster():
    paper, fast = scenarios.get("paper").params, scenarios.get("fast").params
    assert steps(fast) == steps(paper) and fast.duration == paper.duration
    rp, rf = reference_path(paper), reference_path(fast)
    # same amplitude: the same extent of the path
    np.testing.assert_allclose(np.ptp(rf[:, :2], axis=0), np.ptp(rp[:, :2], axis=0), rtol=1e-9)
    # the same path, three times faster: fast(t) = paper(3 t) while the paper drives
    # (its 2 passes take 20 s, the fast scenario's first 2 passes 6.67 s)
    k = np.arange(0, steps(paper) // 3 + 1)
    np.testing.assert_allclose(rf[k], rp[3 * k], atol=1e-12)
    vp, _ = reference_velocity(paper)
    vf, _ = reference_velocity(fast)
    peak_p = np.linalg.norm(vp, axis=1).max()
    peak_f = np.linalg.norm(vf, axis=1).max()
    assert peak_f == pytest.approx(3 * peak_p, rel=1e-4)
    assert peak_f == pytest.approx(0.18, rel=1e-4)


def _mean_sq_prediction_error(params: PaperScenario, std: np.ndarray) -> float:
    ctrl = make_controller(params, tuned=False)
    (log,) = simulate(params, ctrl, [7], std=std)
    e = np.asarray(log["prediction_error"])[25:]
    return float(np.mean(np.sum(e**2, axis=1)))


def test_model_error_prediction_errors_come_from_the_model():
    s = scenarios.get("model-error")
    model, plant = make_robot(s.params), make_plant(s.params)
    assert plant.slider_friction == 2 * model.slider_friction
    assert not burst_mask(s.params).any()
    std = s.noise_std()
    with_noise = _mean_sq_prediction_error(s.params, std)
    model_only = _mean_sq_prediction_error(s.params, np.zeros_like(std))
    noise_only = _mean_sq_prediction_error(s.params.replace(plant={}), std)
    # most of the prediction error remains without any noise ...
    assert model_only > 0.8 * with_noise
    # ... and the noise alone, on a matched plant, gives a small fraction of it
    assert noise_only < 0.1 * model_only
    # whereas in the paper's scenario the noise dominates the prediction errors
    p = PaperScenario(burst_starts=())
    assert _mean_sq_prediction_error(p, np.zeros_like(std)) < 0.01 * _mean_sq_prediction_error(
        p, noise_std(p)
    )


def test_replace_forwards_unknown_fields_to_params():
    s = scenarios.get("noise-drift").replace(duration=2.0, name="short")
    assert s.name == "short" and s.params.duration == 2.0 and s.drift == (0.3, 3.0)
    assert s.noise_std().shape == (100, 6)
    assert s.noise_std()[-1, 0] == pytest.approx(3 * NOMINAL[0])


def test_suite_selection_and_overrides():
    got = scenarios.suite("fast, paper", duration=1.0)
    assert [s.name for s in got] == ["fast", "paper"]
    assert all(s.params.duration == 1.0 for s in got)
    with pytest.raises(ValueError, match="scenario: unknown name 'nope'"):
        scenarios.suite(["paper", "nope"])
    with pytest.raises(ValueError, match="scenarios: names repeated"):
        scenarios.suite(["paper", "paper"])


def test_round_trip_to_dict():
    for s in scenarios.SUITE.values():
        assert Scenario.from_dict(s.to_dict()) == s


@pytest.mark.parametrize(
    ("kw", "exc", "msg"),
    [
        ({"drift": (0.3, 0.0)}, ValueError, "drift"),
        ({"drift": (1.0,)}, ValueError, "drift"),
        ({"name": ""}, ValueError, "name"),
        ({"params": {"duration": 1.0}}, TypeError, "params"),
    ],
)
def test_bad_scenario_fields(kw, exc, msg):
    base = {"name": "x", "description": "d"}
    with pytest.raises(exc, match=msg):
        Scenario(**{**base, **kw})


def test_scenario_is_frozen():
    s = scenarios.get("paper")
    with pytest.raises(dataclasses.FrozenInstanceError):
        s.name = "other"  # type: ignore[misc]
