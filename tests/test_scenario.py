"""The paper's scenario (DESIGN §4): reference path, noise windows, controllers, φ set-up."""

import dataclasses
import importlib
import warnings

import numpy as np
import pytest
from mpctune import paper as sc


def fast_backend():
    """The compiled core when it is built, else the NumPy twin."""
    try:
        mod = importlib.import_module("mpctune")
        if hasattr(mod, "closed_loop_many"):
            return mod
    except ImportError:  # pragma: no cover - extension not built
        pass
    return importlib.import_module("mpctune.reference")


S = sc.PaperScenario()


# ------------------------------------------------------------------ parameters
def test_defaults_match_design():
    assert (S.duration, S.ts, S.horizon, S.cycle, S.cycles) == (20.0, 0.02, 10, 10.0, 2)
    assert S.peak_speed == 0.06
    assert S.noise_sigma == (2e-4, 2e-4, 2e-4, 1e-3, 1e-3, 1e-3)
    assert S.burst_gain == 10.0 and S.burst_starts == (4.0, 6.0, 14.0, 16.0)
    assert S.burst_length == 0.4
    assert (S.qy, S.qu, S.forgetting, S.initial_dispersion) == (1.0, 1e-8, 0.93, 100.0)
    assert S.law == "precision" and sc.steps(S) == 1000


def test_every_field_overridable_and_frozen():
    s = sc.PaperScenario(duration=2.0, law="factor", robot={"platform_mass": 7.0})
    assert s.duration == 2.0 and s.law == "factor" and s.robot["platform_mass"] == 7.0
    assert s.replace(ts=0.01).ts == 0.01
    for f in dataclasses.fields(sc.PaperScenario):
        assert f.name in s.to_dict()
    with pytest.raises(dataclasses.FrozenInstanceError):
        s.duration = 3.0  # type: ignore[misc]


@pytest.mark.parametrize(
    "kw, name",
    [
        ({"ts": 0.0}, "ts"),
        ({"law": "nope"}, "law"),
        ({"noise_sigma": (1.0,)}, "noise_sigma"),
        ({"horizon": 0}, "horizon"),
        ({"phi": -1.0}, "phi"),
        ({"peak_speed": 0.0}, "peak_speed"),
    ],
)
def test_bad_parameters_name_the_field(kw, name):
    with pytest.raises(ValueError, match=name):
        sc.PaperScenario(**kw)


# ------------------------------------------------------------------ reference path
def test_path_shape_closed_and_held_at_centre():
    r = sc.reference_path(S)
    t_len, n = sc.steps(S), S.horizon
    assert r.shape == (t_len + n + 1, 3)
    centre = np.array([0.0, 0.0, 0.0])
    for k in (0, 500, 1000):  # start, end of the first cycle, end
        np.testing.assert_allclose(r[k], centre, atol=1e-15)
    np.testing.assert_allclose(r[t_len:], np.tile(centre, (n + 1, 1)), atol=1e-15)
    np.testing.assert_array_equal(r[:, 2], 0.0)  # ψ_ref = 0
    np.testing.assert_allclose(r[:500], r[500:1000], atol=1e-12)  # driven twice


def test_path_inside_workspace_and_reachable():
    r = sc.reference_path(S)
    assert np.all(np.abs(r[:, 0]) <= 0.20) and np.all(np.abs(r[:, 1]) <= 0.15)
    assert np.ptp(r[:, 0]) > 0.03 and np.ptp(r[:, 1]) > 0.015  # a real S-shaped excursion
    robot = sc.make_robot(S, "reference")
    s_i = robot.inverse_kinematics(r)
    assert np.all(np.isfinite(s_i))


def test_path_peak_speed_exact():
    fine = S.replace(ts=1e-4)
    r = sc.reference_path(fine)
    v_fd = np.linalg.norm(np.diff(r[:, :2], axis=0), axis=1) / fine.ts
    assert v_fd.max() == pytest.approx(0.06, rel=1e-5)
    vel, _ = sc.reference_velocity(S)
    assert np.linalg.norm(vel, axis=1).max() == pytest.approx(0.06, rel=1e-9)


def test_path_c2_smooth_and_at_rest_at_ends():
    fine = S.replace(ts=1e-3, duration=20.0)
    r = sc.reference_path(fine)[:, :2]
    h = fine.ts
    vel = np.gradient(r, h, axis=0)
    acc = np.gradient(vel, h, axis=0)
    # continuity: no jumps in velocity or acceleration from one sample to the next
    assert np.max(np.abs(np.diff(vel, axis=0))) < 1e-3 * 0.06 * 10
    assert np.max(np.abs(np.diff(acc, axis=0))) < 5e-4
    # zero velocity and acceleration at the cycle ends (start, cycle change, end)
    for t in (0.0, 10.0, 20.0):
        k = round(t / h)
        lo, hi = max(k - 1, 1), min(k + 2, len(r) - 2)
        assert np.max(np.abs(vel[lo:hi])) < 1e-8
        assert np.max(np.abs(acc[lo:hi])) < 1e-5
    # analytic derivatives agree with the finite differences
    va, aa = sc.reference_velocity(fine)
    np.testing.assert_allclose(vel[2:-12], va[2:-12], atol=1e-7)
    np.testing.assert_allclose(acc[3:-13], aa[3:-13], atol=1e-6)


def test_time_law_derivatives():
    tau = np.linspace(0, 1, 10001)
    s, d1, d2 = sc.time_law(tau)
    assert s[0] == 0 and s[-1] == 1 and np.all(np.diff(s) >= 0)
    np.testing.assert_allclose(np.gradient(s, tau), d1, atol=1e-6)
    np.testing.assert_allclose(np.gradient(d1, tau), d2, atol=1e-4)
    assert d1[0] == d1[-1] == d2[0] == d2[-1] == 0


def test_peak_speed_override_scales_path():
    half = sc.reference_path(S.replace(peak_speed=0.03))
    np.testing.assert_allclose(half, 0.5 * sc.reference_path(S), atol=1e-15)


# ------------------------------------------------------------------ noise
def test_burst_windows_exact():
    mask = sc.burst_mask(S)
    assert mask.shape == (1000,) and mask.sum() == 80
    expected = np.zeros(1000, bool)
    for k0 in (200, 300, 700, 800):
        expected[k0 : k0 + 20] = True
    np.testing.assert_array_equal(mask, expected)
    std = sc.noise_std(S)
    nominal = np.array(S.noise_sigma)
    np.testing.assert_array_equal(std[~mask], np.tile(nominal, (920, 1)))
    np.testing.assert_allclose(std[mask], np.tile(10 * nominal, (80, 1)), rtol=1e-15)
    np.testing.assert_array_equal(sc.noise_std(S, bursts=False), np.tile(nominal, (1000, 1)))


def test_burst_windows_clip_to_short_runs():
    s = S.replace(duration=4.1)
    assert sc.burst_mask(s).sum() == 5  # steps 200..204 of 205


# ------------------------------------------------------------------ controllers
@pytest.mark.parametrize("backend", ["reference", None])
def test_make_controller(backend):
    be = fast_backend() if backend is None else sc.resolve_backend(backend)
    untuned = sc.make_controller(S, tuned=False, backend=be)
    tuned = sc.make_controller(S.replace(phi=123.0, law="factor"), tuned=True, backend=be)
    assert untuned.tuning is None
    assert tuned.tuning.phi == 123.0 and tuned.tuning.law == "factor"
    assert tuned.tuning.forgetting == pytest.approx(0.93)
    assert tuned.tuning.initial_dispersion == 100.0
    np.testing.assert_array_equal(untuned.qy, np.eye(3))
    assert (untuned.horizon, untuned.ts, untuned.solver) == (10, 0.02, "qr")


def test_calibrate_phi_is_ny_over_mean_squared_nominal_error():
    be = fast_backend()
    s = S.replace(duration=3.0, calibration_skip=25)
    phi = sc.calibrate_phi(s, backend=be)
    # same record by hand: untuned, nominal noise only, skip row 0 and the start-up
    ctrl = sc.make_controller(s, tuned=False, backend=be)
    (log,) = sc.simulate(
        s, ctrl, [s.calibration_seed], std=sc.noise_std(s, bursts=False), backend=be
    )
    e = log["prediction_error"][25:]
    assert phi == pytest.approx(3.0 / np.mean(np.sum(e * e, axis=1)), rel=1e-12)
    # order of magnitude: e ≈ noise of y_k minus the model-propagated noise of x_{k-1}
    sig = 2e-4
    assert 0.2 < phi * 3 * 2 * sig**2 / 3 < 5


def test_calibrated_tuned_qy_sits_near_identity_on_nominal_noise():
    be = fast_backend()
    s = S.replace(duration=20.0 if hasattr(be, "closed_loop_many") else 4.0)
    phi = sc.calibrate_phi(s, backend=be)
    ctrl = sc.make_controller(s.replace(phi=phi), tuned=True, backend=be)
    (log,) = sc.simulate(s, ctrl, [7], std=sc.noise_std(s, bursts=False), backend=be)
    qy = log["qy"][100:]  # after C̃ has forgotten d0 (0.93^100 ≈ 7e-4)
    level = np.mean(np.trace(qy, axis1=1, axis2=2)) / 3
    assert 0.5 < level < 2.0


def test_simulate_same_seed_same_noise_for_both_settings():
    be = fast_backend()
    s = S.replace(duration=0.4)
    logs = [
        sc.simulate(s, sc.make_controller(s1, tuned=t, backend=be), [3], backend=be)[0]
        for s1 in [s.replace(phi=1e7)]
        for t in (False, True)
    ]
    n0 = logs[0]["x_meas"] - logs[0]["x"][:-1]
    n1 = logs[1]["x_meas"] - logs[1]["x"][:-1]
    np.testing.assert_allclose(n0, n1, atol=1e-15)
    assert np.std(n0[:, 0]) > 0


def test_resolve_backend():
    ref = sc.resolve_backend("reference")
    assert ref is sc.resolve_backend(ref) and hasattr(ref, "closed_loop")
    with pytest.raises(ValueError, match=r"backend"):
        sc.resolve_backend("fortran")


def _tuning_fields(ctrl):
    t = ctrl.tuning
    return (t.phi, t.law, t.forgetting, t.initial_dispersion, t.min_dispersion, t.exponent)


@pytest.mark.parametrize("backend", ["reference", None])
def test_deprecated_law_and_phi_keywords_forward_to_the_scenario_fields(backend):
    be = fast_backend() if backend is None else sc.resolve_backend(backend)
    with pytest.warns(
        DeprecationWarning, match=r"make_controller\(s\.replace\(law=\.\.\., phi=\.\.\.\)"
    ):
        by_keywords = sc.make_controller(S, True, phi=123.0, backend=be, law="factor")
    with pytest.warns(
        DeprecationWarning, match=r"make_controller\(s, \.\.\., phi=\.\.\.\) is deprecated"
    ):
        positional = sc.make_controller(S, True, 123.0, be)
    by_fields = sc.make_controller(S.replace(phi=123.0, law="factor"), True, backend=be)
    assert _tuning_fields(by_keywords) == _tuning_fields(by_fields)
    phi_field = sc.make_controller(S.replace(phi=123.0), True, backend=be)
    assert _tuning_fields(positional) == _tuning_fields(phi_field)
    assert _tuning_fields(by_fields)[:2] == (123.0, "factor")
    # a keyword overrides the field; a field left alone stays
    with pytest.warns(DeprecationWarning):
        assert sc.make_controller(S.replace(phi=5.0), True, phi=7.0, backend=be).tuning.phi == 7.0
    with pytest.warns(DeprecationWarning):
        assert (
            sc.make_controller(S.replace(phi=5.0), True, law="factor", backend=be).tuning.phi == 5.0
        )
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no keyword: no warning
        assert sc.make_controller(S, True, backend=be).tuning.phi == 1.0  # phi None: 1
    # checked as the fields are: a ValueError naming the argument
    with pytest.raises(ValueError, match=r"^law: must be 'precision' or 'factor'"):
        with pytest.warns(DeprecationWarning):
            sc.make_controller(S, True, law="nope", backend=be)
    with pytest.raises(ValueError, match=r"^phi: must be > 0"):
        with pytest.warns(DeprecationWarning):
            sc.make_controller(S, True, phi=-1.0, backend=be)


@pytest.mark.parametrize("backend", ["reference", None])
def test_make_robot_and_make_plant(backend):
    be = fast_backend() if backend is None else sc.resolve_backend(backend)
    default = be.MovingSlide()
    s = S.replace(robot={"slider_mass": 3.0}, plant={"slider_friction": 40.0})
    robot, plant = sc.make_robot(s, be), sc.make_plant(s, be)
    assert (robot.slider_mass, robot.slider_friction) == (3.0, default.slider_friction)
    assert (plant.slider_mass, plant.slider_friction) == (3.0, 40.0)
    assert default.slider_friction != 40.0
    assert sc.make_robot(s, be, plant=True).slider_friction == 40.0


@pytest.mark.parametrize("backend", ["reference", None])
def test_simulate_leaves_the_controller_unchanged(backend):
    be = fast_backend() if backend is None else sc.resolve_backend(backend)
    s = S.replace(duration=0.3, phi=1e7)
    ctrl = sc.make_controller(s, tuned=True, backend=be)
    logs = sc.simulate(s, ctrl, [3, 4], backend=be)
    np.testing.assert_array_equal(ctrl.covariance, 100.0 * np.eye(3))  # d₀ I: never stepped
    np.testing.assert_array_equal(ctrl.last_input, np.zeros(4))
    (again,) = sc.simulate(s, ctrl, [4], backend=be)  # a seed's run does not depend on others
    for key in ("x", "u", "qy"):
        np.testing.assert_array_equal(again[key], logs[1][key])
    assert not np.array_equal(logs[0]["u"], logs[1]["u"])
