"""The tuning laws of DESIGN §2.8 (power law, level, clamp, attack) and the automatic set-up.

Closed forms and hand loops are the oracles; the twin (``mpctune.reference``) is held against
the core in tests/test_twin_controller.py (the ``power`` entry of its tuning table).
"""

from __future__ import annotations

import math
from types import SimpleNamespace

import mpctune as mt
import numpy as np
import pytest
from mpctune import autosetup
from mpctune import reference as ref

BACKENDS = pytest.mark.parametrize("lib", [mt, ref], ids=["core", "reference"])


def double_integrator(lib, ts=0.1):
    a = np.array([[1.0, ts], [0.0, 1.0]])
    b = np.array([[0.5 * ts * ts], [ts]])
    c = np.array([[1.0, 0.0]])
    return lib.LinearModel(a, b, c), a, b, c


def controller(lib, tuning, horizon=5):
    model, *_ = double_integrator(lib)
    return lib.Controller(model, horizon, 0.1, np.eye(1), 1e-2 * np.eye(1), tuning=tuning)


# ----------------------------------------------------------------- closed forms
@BACKENDS
@pytest.mark.parametrize("p", [0.25, 0.5, 1.7])
def test_first_step_weight_is_level_times_d0_to_minus_p(lib, p):
    # The first step uses C̃_0 = d₀ I, so Qy = q₀ d₀^{-p} exactly (to rounding).
    t = lib.CovarianceTuning(law="power", exponent=p, level=0.03, initial_dispersion=40.0)
    ctrl = controller(lib, t)
    ctrl.step(np.zeros(2), np.ones(1))
    np.testing.assert_allclose(ctrl.qy, [[0.03 * 40.0**-p]], rtol=1e-14)


@BACKENDS
def test_power_law_on_a_known_covariance(lib):
    # After one step with prediction error e, C̃ = λ d₀ I + (1−λ) φ e eᵀ; its eigenvalues are
    # λ d₀ (twice) and λ d₀ + (1−λ) φ |e|² along e: Qy = q₀ V diag(d^-p) Vᵀ by hand.
    lam, phi, d0, q0, p = 0.8, 3.0, 2.0, 0.7, 0.4
    a, b = np.eye(3), np.eye(3)
    model = lib.LinearModel(a, b, np.eye(3))
    t = lib.CovarianceTuning(lam, phi=phi, initial_dispersion=d0, law="power", exponent=p, level=q0)
    ctrl = lib.Controller(model, 3, 0.1, np.eye(3), np.eye(3), tuning=t)
    u0 = ctrl.step(np.zeros(3), np.zeros(3))
    e = np.array([0.3, -0.4, 1.2])
    ctrl.step(u0 + e, np.zeros(3))  # x₁ = A x₀ + B u₀ + e, so the prediction error is e
    np.testing.assert_allclose(ctrl.prediction_error, e, rtol=1e-12, atol=1e-15)
    n = e / np.linalg.norm(e)
    big = lam * d0 + (1 - lam) * phi * (e @ e)
    expected = q0 * (lam * d0) ** -p * (np.eye(3) - np.outer(n, n)) + q0 * big**-p * np.outer(n, n)
    np.testing.assert_allclose(ctrl.qy, expected, rtol=1e-12)


@BACKENDS
@pytest.mark.parametrize(("p", "law"), [(1.0, "precision"), (2.0, "factor")])
def test_power_law_with_p_1_and_2_is_the_papers_laws(lib, p, law):
    rng = np.random.default_rng(5)
    ctrls = [
        controller(lib, lib.CovarianceTuning(0.9, phi=4.0, law="power", exponent=p)),
        controller(lib, lib.CovarianceTuning(0.9, phi=4.0, law=law)),
    ]
    for _ in range(30):
        x, w = rng.standard_normal(2), rng.standard_normal((5, 1))
        u = [c.step(x, w) for c in ctrls]
        np.testing.assert_allclose(u[0], u[1], rtol=1e-12)
        np.testing.assert_allclose(ctrls[0].qy, ctrls[1].qy, rtol=1e-12)


@BACKENDS
def test_clamp_bounds_the_weight(lib):
    # Eigenvalues clamped to [1, 50]: q₀ 50^{-p} ≤ eig(Qy) ≤ q₀ whatever the errors do.
    q0, p = 0.02, 0.25
    t = lib.CovarianceTuning(
        0.7, phi=1.0, law="power", exponent=p, level=q0, min_dispersion=1.0, max_dispersion=50.0
    )
    model = lib.LinearModel(np.eye(2), np.eye(2), np.eye(2))
    ctrl = lib.Controller(model, 4, 0.1, np.eye(2), 1e-3 * np.eye(2), tuning=t)
    rng = np.random.default_rng(1)
    x = np.zeros(2)
    seen = []
    for k in range(200):
        scale = 1e-4 if (k // 40) % 2 == 0 else 1e3  # calm, then huge errors
        u = ctrl.step(x, np.zeros((4, 2)))
        x = x + u + scale * rng.standard_normal(2)
        seen.append(np.linalg.eigvalsh(ctrl.qy))
    seen = np.array(seen)
    assert seen.max() <= q0 * (1 + 1e-12)
    assert seen.min() >= q0 * 50.0**-p * (1 - 1e-12)
    # both bounds are reached: the clamp is what holds the weight
    assert seen.max() >= q0 * (1 - 1e-9) and seen.min() <= q0 * 50.0**-p * (1 + 1e-9)


def test_attack_filter_hand_loop():
    # λ_a when φ|e|² > tr C̃, λ otherwise: against a hand-written loop.
    lam, lam_a, phi = 0.93, 0.5, 2.0
    rng = np.random.default_rng(3)
    cov = 0.3 * np.eye(2)
    hand = cov.copy()
    for k in range(50):
        e = rng.standard_normal(2) * (10.0 if k % 7 == 0 else 0.1)
        use = lam_a if phi * (e @ e) > np.trace(hand) else lam
        hand = use * hand + (1 - use) * phi * np.outer(e, e)
        cov = ref.filter_covariance(cov, e, lam, phi, lam_a)
        np.testing.assert_allclose(cov, hand, rtol=1e-15)


@BACKENDS
def test_attack_reacts_faster_and_recovers_at_the_half_time(lib):
    # A jump of the error: with a 1-step attack the covariance reaches ~the new level within
    # a few steps; after the jump it decays with λ as without attack.
    model = lib.LinearModel(np.eye(1), np.eye(1), np.eye(1))
    covs = {}
    for name, kw in {"sym": {}, "attack": {"attack_half_time": 1.0}}.items():
        t = lib.CovarianceTuning(0.93, phi=1.0, initial_dispersion=1.0, min_dispersion=0.0, **kw)
        ctrl = lib.Controller(model, 2, 0.1, np.eye(1), np.eye(1), tuning=t)
        x, trace = np.zeros(1), []
        for k in range(60):
            u = ctrl.step(x, np.zeros((2, 1)))
            x = x + u + (10.0 if 10 <= k < 20 else 0.0)  # constant error 10 for 10 steps
            trace.append(float(ctrl.covariance[0, 0]))
        covs[name] = np.array(trace)
    # the error of step k enters C̃ at step k+1
    assert covs["attack"][13] > 0.8 * 100.0 > covs["sym"][13]
    tail = covs["attack"][25:40]
    np.testing.assert_allclose(tail[1:] / tail[:-1], 0.93, rtol=1e-9)


# ----------------------------------------------------------------- validation
BAD = [
    ({"law": "precision", "exponent": 0.5}, "exponent"),
    ({"law": "power", "exponent": 0.0}, "exponent"),
    ({"law": "power", "exponent": math.nan}, "exponent"),
    ({"level": 0.0}, "level"),
    ({"level": -1.0}, "level"),
    ({"level": math.inf}, "level"),
    ({"min_dispersion": 1.0, "max_dispersion": 1.0}, "max_dispersion"),
    ({"max_dispersion": math.nan}, "max_dispersion"),
    ({"attack": 1.0}, "attack"),
    ({"attack": 0.0}, "attack"),
    ({"attack": 0.5, "attack_half_time": 2.0}, "attack"),
    ({"attack_half_time": -1.0}, "attack_half_time"),
    ({"law": "cubic"}, "law"),
]


@BACKENDS
@pytest.mark.parametrize(("kwargs", "name"), BAD, ids=[f"{n}-{i}" for i, (_, n) in enumerate(BAD)])
def test_bad_parameters_name_the_argument(lib, kwargs, name):
    with pytest.raises(ValueError, match=f"^{name}:"):
        lib.CovarianceTuning(**kwargs)


@BACKENDS
def test_defaults_and_replace(lib):
    t = lib.CovarianceTuning(law="power")
    assert (t.exponent, t.level, t.max_dispersion, t.attack) == (0.5, 1.0, math.inf, t.forgetting)
    assert lib.CovarianceTuning().exponent == 1.0
    assert lib.CovarianceTuning(law="factor").exponent == 2.0
    r = t.replace(forgetting=0.8)
    assert r.attack == 0.8  # an attack equal to λ follows λ
    s = lib.CovarianceTuning(law="power", exponent=0.3, attack=0.4).replace(forgetting=0.8)
    assert (s.attack, s.exponent) == (0.4, 0.3)
    assert s.replace(law="precision").exponent == 1.0
    assert t == lib.CovarianceTuning(law="power", exponent=0.5)
    assert t != lib.CovarianceTuning(law="power", exponent=0.5, level=2.0)


# ----------------------------------------------------------------- automatic set-up
def test_knee_on_hand_made_fronts():
    # An S-shaped front: flat (saturated error), steep, flat (noise); c = 6 is dominated.
    c = [1, 2, 3, 4, 5, 6]
    du = [1.0, 1.1, 1.3, 1.6, 2.0, 2.5]
    e = [10.0, 9.9, 4.0, 3.0, 2.9, 3.5]
    # e·Δu along the front: 10, 10.89, 5.2, 4.8, 5.8 (c = 6 is dominated): the knee is c = 4,
    # where the log-log slope passes -1 (3→4: -1.39, 4→5: -0.15)
    assert autosetup.knee(c, e, du) == 4
    assert autosetup.knee(c[::-1], e[::-1], du[::-1]) == 4  # order does not matter
    # flat everywhere: the cheapest point; steep everywhere: the most accurate one
    assert autosetup.knee([1, 2, 3], [1.0, 0.99, 0.98], [1.0, 2.0, 4.0]) == 1
    assert autosetup.knee([1, 2, 3], [1.0, 0.1, 0.01], [1.0, 1.1, 1.2]) == 3
    with pytest.raises(ValueError, match="same non-zero length"):
        autosetup.knee([1, 2], [1.0], [1.0, 2.0])
    with pytest.raises(ValueError, match="no finite"):
        autosetup.knee([1], [math.nan], [1.0])


def test_knee_only_counts_weights_that_control():
    # A front flatter than -1 everywhere (slope ~ -0.58): alone, e·Δu falls to the cheap end,
    # where the controller does nothing (the failure on the DC servo and the tanks). With the
    # do-nothing error 1, only points with e <= controls compete: the cheapest of them wins.
    c = [1, 2, 3, 4, 5]
    e = [0.99, 0.6, 0.4, 0.2, 0.1]
    du = [1.0, 2.0, 4.0, 13.0, 40.0]
    assert autosetup.knee(c, e, du) == 1
    assert autosetup.knee(c, e, du, e_nothing=1.0, controls=0.5) == 3
    assert autosetup.knee(c, e, du, e_nothing=1.0, controls=0.25) == 4
    # none controls: the most accurate
    assert autosetup.knee(c, e, du, e_nothing=0.1, controls=0.5) == 5


@BACKENDS
def test_from_errors_phi_and_given_level(lib):
    e = np.random.default_rng(0).normal(0.0, 1e-3, (400, 3))
    t = lib.CovarianceTuning.from_errors(e, level=0.05)
    assert t.phi == pytest.approx(3 / np.mean(np.sum(e * e, axis=1)), rel=1e-12)
    assert (t.law, t.level, t.exponent, t.min_dispersion) == ("power", 0.05, 0.125, 1.0)
    assert t.half_time == pytest.approx(1.0, rel=1e-12) and t.attack == t.forgetting
    assert lib.CovarianceTuning.from_errors(e, level=0.05, exponent=0.5).exponent == 0.5


def test_from_errors_names_what_the_sweep_misses():
    e = np.ones((10, 1))
    with pytest.raises(ValueError, match="missing: model, horizon, ts, qu, reference, noise_std"):
        mt.CovarianceTuning.from_errors(e)
    with pytest.raises(ValueError, match="missing: reference, noise_std"):
        mt.CovarianceTuning.from_errors(
            e, model=double_integrator(mt)[0], horizon=5, ts=0.1, qu=np.eye(1)
        )


def test_from_errors_sweep_picks_the_knee_of_its_own_front():
    # Double integrator tracking a smooth reference with noisy measurement: the level the
    # set-up returns is, of the weights measured here independently (in the twin) that cut the
    # do-nothing error by 3/4, the one of least e·Δu. The output mixes position and velocity,
    # so the score must be C x − w, not x[:ny] − w.
    _, a, b, _ = double_integrator(mt)
    c = np.array([[1.0, 0.5]])
    model = mt.LinearModel(a, b, c)
    n, steps = 5, 120
    t = 0.1 * np.arange(steps + n + 1)
    reference = np.sin(0.5 * t)[:, None]
    std = np.array([0.01, 0.05])
    levels = [0.001, 0.01, 0.1, 1.0, 10.0, 100.0, 1000.0]
    e = np.random.default_rng(1).normal(0, 0.01, (200, 1))
    tuning = mt.CovarianceTuning.from_errors(
        e,
        model=model,
        horizon=n,
        ts=0.1,
        qu=1e-2 * np.eye(1),
        reference=reference,
        noise_std=std,
        levels=levels,
        seeds=(0, 1),
    )
    pts = []
    plant = SimpleNamespace(simulate_step=lambda x, u, *_: a @ x + b @ u)
    for lv in levels:
        ctrl = ref.Controller(ref.LinearModel(a, b, c), n, 0.1, lv * np.eye(1), 1e-2 * np.eye(1))
        m = []
        for seed in (0, 1):
            noise = np.asarray(mt.measurement_noise(np.tile(std, (steps, 1)), seed))
            log = ref.closed_loop(plant, ctrl, reference, noise, x0=np.zeros(2))
            err = log["x"][:steps] @ c[0] - log["w"][:, 0]
            m.append((np.sqrt(np.mean(err**2)), np.sqrt(np.mean(np.diff(log["u"], axis=0) ** 2))))
        pts.append(np.median(np.array(m), axis=0))
    pts = np.array(pts)
    e_nothing = np.sqrt(np.mean(reference[:steps, 0] ** 2))  # zero input from rest
    good = np.flatnonzero(pts[:, 0] <= 0.25 * e_nothing)
    assert good.size > 0
    expected = levels[good[np.argmin(pts[good, 0] * pts[good, 1])]]
    assert tuning.level == expected
    assert tuning.level in levels[1:-1]  # an interior knee: the grid brackets it


def test_knee_is_not_fooled_by_two_nearly_equal_points():
    # The top two points differ by 0.1 % in Δu: their slope (−50) is noise, not a knee.
    c = [1, 2, 3, 4]
    du = [1.0, 2.0, 4.0, 4.004]
    e = [8.0, 2.0, 1.9, 1.7]
    # e·Δu: 8, 4, 7.6, 6.807: the knee is c = 2
    assert autosetup.knee(c, e, du) == 2


def test_choose_level_skips_a_diverging_weight_and_names_them_when_all_fail():
    # An unstable scalar plant: a weight of 1e-30 does not stabilise it and the loop blows up.
    model = mt.LinearModel([[3.0]], [[1.0]], [[1.0]])
    ref_path = np.ones((706, 1))
    kw = {"seeds": (0,), "backend": mt}
    args = (model, 5, 0.1, 1e-2 * np.eye(1), ref_path, np.array([0.01]))
    assert autosetup.choose_level(*args, levels=[1e-30, 1.0, 10.0], **kw) in (1.0, 10.0)
    with pytest.raises(
        ValueError,
        match=r"levels: every closed loop .* failed \(c = 1e-30; the first: controller: step",
    ):
        autosetup.choose_level(*args, levels=[1e-30], **kw)
    with pytest.raises(ValueError, match="seeds"):
        autosetup.choose_level(*args, levels=[1.0], seeds=(), backend=mt)
    with pytest.raises(ValueError, match="horizon"):
        autosetup.choose_level(model, 5.5, 0.1, np.eye(1), ref_path, np.array([0.01]))


@BACKENDS
def test_from_errors_overrides(lib):
    e = np.random.default_rng(0).normal(0.0, 1e-3, (100, 1))
    t = lib.CovarianceTuning.from_errors(e, level=0.5, law="precision")
    assert (t.law, t.exponent, t.level) == ("precision", 1.0, 0.5)
    t = lib.CovarianceTuning.from_errors(e, level=0.5, forgetting=0.9)
    assert t.forgetting == 0.9
    with pytest.raises(ValueError, match="forgetting"):  # both given: the constructor refuses
        lib.CovarianceTuning.from_errors(e, level=0.5, forgetting=0.9, half_time=2.0)
    with pytest.raises(ValueError, match=r"^phi: chosen by the set-up"):
        lib.CovarianceTuning.from_errors(e, level=0.5, phi=3.0)
    with pytest.raises(ValueError, match="levels"):
        lib.CovarianceTuning.from_errors(e, level=0.5, levels=[1.0])


def test_from_errors_checks_overrides_before_the_sweep(monkeypatch):
    def no_sweep(*a, **k):
        raise AssertionError("the sweep ran")

    monkeypatch.setattr(autosetup, "choose_level", no_sweep)
    model, *_ = double_integrator(mt)
    e = np.ones((10, 1))
    with pytest.raises(ValueError, match=r"^exponent"):
        mt.CovarianceTuning.from_errors(
            e,
            model=model,
            horizon=5,
            ts=0.1,
            qu=np.eye(1),
            reference=np.zeros((20, 1)),
            noise_std=np.ones(2),
            exponent=-1.0,
        )


UNREPRESENTABLE = [
    ({"law": "factor", "min_dispersion": 0.0, "max_dispersion": 1e-200}, "max_dispersion"),
    ({"law": "power", "exponent": 1e300, "min_dispersion": 1.0}, "exponent"),
    ({"law": "power", "exponent": 8.0, "initial_dispersion": 1e300}, "initial_dispersion"),
    ({"law": "power", "exponent": 2.0, "initial_dispersion": 1e300}, "initial_dispersion"),
    ({"level": 1e-320}, "level"),
    ({"law": "factor", "min_dispersion": 1e-200}, "min_dispersion"),
]


@BACKENDS
@pytest.mark.parametrize(("kwargs", "name"), UNREPRESENTABLE)
def test_weights_that_overflow_or_underflow_are_refused(lib, kwargs, name):
    # accepted before, they made every step fail (overflow) or Qy = 0 (the controller idles)
    with pytest.raises(ValueError, match=f"^{name}:"):
        lib.CovarianceTuning(**kwargs)
