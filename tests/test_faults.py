"""Fault scenarios on the robot (issue 6): short runs of the paper's experiment (DESIGN §4).

Each scenario drives the tuned controller (with both solvers) on the nonlinear plant with the
drive forces limited to ±300 N (``u_min``/``u_max``, DESIGN §3) and must stay stable: the state
finite, the tracking error bounded and back to its nominal size once the fault is over, and the
forces within the limits. The peak force and the largest position error of each scenario are
printed in a table at the end of the module.

* noise bursts ×10 and ×100 (0.4 s windows);
* a 0.2 s sensor dropout (NaN measurements; ``on_invalid="hold"``), driven step by step;
* plant masses ±50 % against the nominal model;
* zero measurement noise: the covariance collapses onto the floor, ``Qy`` stays finite.
"""

from __future__ import annotations

import mpctune as mt
import numpy as np
import pytest
from mpctune import scenario as sc

FORCE_LIMIT = 300.0
#: 7 s of the paper's experiment with bursts at 2 s and 4 s; forces clipped at ±300 N.
BASE = sc.PaperScenario(duration=7.0, burst_starts=(2.0, 4.0), saturate=True)
#: Every fault is over by 4.4 s; from 6 s on the error must be back to its nominal size.
SETTLE_FROM = 6.0
SOLVERS = ["qr", "riccati"]
#: Nominal tracking error of the tuned controller is ~0.4 mm; "back to normal" allows 2 mm.
SETTLED = 2e-3

#: scenario -> (peak |u| [N], max position error [m], max |ψ| error [rad])
RESULTS: dict[str, tuple[float, float, float]] = {}


@pytest.fixture(scope="module", autouse=True)
def _print_results(request):
    """Prints the table of :data:`RESULTS` once the module's tests have run."""
    yield
    plugins = request.config.pluginmanager
    reporter = plugins.get_plugin("terminalreporter")
    capture = plugins.get_plugin("capturemanager")
    if reporter is None or capture is None or not RESULTS:
        return
    with capture.global_and_fixture_disabled():
        reporter.write_line("")
        reporter.write_sep("-", "fault scenarios (tuned controller, u limited to ±300 N)")
        head = f"{'peak |u| [N]':>13s} {'max |e_xy| [m]':>15s} {'max |e_psi| [rad]':>18s}"
        reporter.write_line(f"{'scenario':44s} {head}")
        for name, (u, e, p) in RESULTS.items():
            reporter.write_line(f"{name:44s} {u:13.3f} {e:15.3e} {p:18.3e}")


@pytest.fixture(scope="module")
def phi():
    """φ calibrated on the nominal noise of the untuned loop (the paper's automatic set-up)."""
    return sc.calibrate_phi(BASE)


def _controller(s, phi, solver, **kw):
    tuning = mt.CovarianceTuning(
        s.forgetting,
        phi=phi,
        initial_dispersion=s.initial_dispersion,
        law=s.law,
        min_dispersion=s.min_dispersion,
    )
    return mt.Controller(
        sc.make_robot(s),
        s.horizon,
        s.ts,
        s.qy * np.eye(3),
        s.qu * np.eye(4),
        tuning=tuning,
        solver=solver,
        u_min=-FORCE_LIMIT,
        u_max=FORCE_LIMIT,
        **kw,
    )


def _errors(log):
    e = log["x"][:-1, :3] - log["w"]
    return np.hypot(e[:, 0], e[:, 1]), np.abs(e[:, 2])


def _check_stable(name, s, log, max_error, settle_from=SETTLE_FROM):
    """Finite and bounded; forces within the limit; error back to normal after ``settle_from``."""
    for key in ("x", "u", "qy", "covariance", "prediction_error"):
        assert np.all(np.isfinite(log[key])), f"{name}: {key} not finite"
    peak = float(np.max(np.abs(log["u"])))
    exy, epsi = _errors(log)
    RESULTS[name] = (peak, float(exy.max()), float(epsi.max()))
    # Strictly below: the tuned controller never even asks for the limit (the clip stays idle).
    assert peak < FORCE_LIMIT, f"{name}: peak force {peak} N reaches the limit"
    assert exy.max() < max_error, f"{name}: position error {exy.max():.3e} m"
    assert epsi.max() < 10 * max_error, f"{name}: orientation error {epsi.max():.3e} rad"
    k0 = round(settle_from / s.ts)
    assert exy[k0:].max() < SETTLED, f"{name}: error after the fault {exy[k0:].max():.3e} m"
    assert np.abs(log["x"][:, 3:5]).max() < 1.0, f"{name}: velocity ran away"
    assert np.abs(log["x"][:, 5]).max() < 10.0, f"{name}: angular velocity ran away"
    # Qy is the inverse of the (floored) covariance: finite, symmetric, positive definite.
    qy = log["qy"]
    assert np.allclose(qy, np.swapaxes(qy, 1, 2), rtol=1e-9, atol=0.0)
    assert np.all(np.linalg.eigvalsh(qy) > 0.0)
    return peak, exy


def _run(s, ctrl, std, seed=0):
    return mt.closed_loop(
        sc.make_plant(s), ctrl, sc.reference_path(s), noise_std=std, seed=seed, substeps=s.substeps
    )


# --------------------------------------------------------------------------- noise bursts
@pytest.mark.parametrize("solver", SOLVERS)
@pytest.mark.parametrize("gain, max_error", [(10.0, 0.01), (100.0, 0.05)])
def test_noise_burst(phi, solver, gain, max_error):
    s = BASE.replace(burst_gain=gain)
    log = _run(s, _controller(s, phi, solver), sc.noise_std(s))
    _check_stable(f"noise burst x{gain:g} ({solver})", s, log, max_error)
    # The tuning reacts: Qy drops inside the bursts and recovers afterwards.
    burst = sc.burst_mask(s)
    trace = np.trace(log["qy"], axis1=1, axis2=2)
    assert trace[burst].min() < 0.1 * np.median(trace[~burst])
    assert trace[-1] > 0.3 * np.median(trace[~burst])


def test_noise_burst_x100_tuned_forces_stay_below_the_untuned(phi):
    """The paper's claim under the harshest burst: the tuned forces are much smaller."""
    s = BASE.replace(burst_gain=100.0)
    tuned = _run(s, _controller(s, phi, "qr"), sc.noise_std(s))
    untuned = _run(s, sc.make_controller(s, tuned=False), sc.noise_std(s))
    assert np.abs(tuned["u"]).max() < 0.5 * np.abs(untuned["u"]).max()


# --------------------------------------------------------------------------- sensor dropout
def _drive(s, ctrl, noise, dropout):
    """The closed loop of ``closed_loop`` driven from Python, with NaN measurements where
    ``dropout`` is True. Returns the log and the controller status per step."""
    plant, ref = sc.make_plant(s), sc.reference_path(s)
    t_len, n = sc.steps(s), s.horizon
    x = np.zeros((t_len + 1, 6))
    x[0, :3] = ref[0]
    u = np.zeros((t_len, 4))
    qy = np.zeros((t_len, 3, 3))
    cov = np.zeros((t_len, 3, 3))
    status = []
    for k in range(t_len):
        xm = np.full(6, np.nan) if dropout[k] else x[k] + noise[k]
        u[k] = ctrl.step(xm, ref[k + 1 : k + 1 + n])
        status.append(ctrl.status)
        qy[k], cov[k] = ctrl.qy, ctrl.covariance
        x[k + 1] = plant.simulate_step(x[k], u[k], s.ts, s.substeps)
    log = dict(x=x, u=u, qy=qy, covariance=cov, w=ref[:t_len])
    log["prediction_error"] = np.zeros((t_len, 3))  # not tracked here
    return log, status


@pytest.mark.parametrize("solver", SOLVERS)
def test_sensor_dropout(phi, solver):
    s = BASE.replace(burst_starts=())  # nominal noise; the fault is the dropout alone
    std = sc.noise_std(s)
    noise = mt.measurement_noise(std, 0)
    t_len = sc.steps(s)
    k0, length = round(3.0 / s.ts), round(0.2 / s.ts)
    dropout = np.zeros(t_len, dtype=bool)
    dropout[k0 : k0 + length] = True
    ctrl = _controller(s, phi, solver, on_invalid="hold")
    log, status = _drive(s, ctrl, noise, dropout)

    # The Python-driven loop is the core's loop: identical up to the dropout.
    ref_log = mt.closed_loop(
        sc.make_plant(s), _controller(s, phi, solver), sc.reference_path(s), noise
    )
    for key in ("x", "u", "qy", "covariance"):
        assert np.array_equal(log[key][:k0], ref_log[key][:k0]), key

    assert status == ["held" if d else "ok" for d in dropout]
    held = log["u"][k0 : k0 + length]
    assert np.array_equal(held, np.tile(log["u"][k0 - 1], (length, 1))), "held input changed"
    # The tuning state is frozen while the sensor is out, and on the first step after it.
    for key in ("qy", "covariance"):
        frozen = log[key][k0 - 1 : k0 + length + 1]
        assert np.array_equal(frozen, np.broadcast_to(frozen[0], frozen.shape)), key
    _check_stable(f"sensor dropout 0.2 s ({solver})", s, log, 0.01)


# --------------------------------------------------------------------------- model mismatch
@pytest.mark.parametrize("solver", SOLVERS)
@pytest.mark.parametrize("factor", [0.5, 1.5])
def test_plant_masses_off_by_half(phi, solver, factor):
    """The plant's platform mass, inertia and slider masses are ×0.5 or ×1.5 of the model's."""
    s = BASE.replace(
        plant=dict(
            platform_mass=6.0 * factor, platform_inertia=0.06 * factor, slider_mass=2.0 * factor
        )
    )
    plant = sc.make_plant(s)
    assert plant.platform_mass == 6.0 * factor and sc.make_robot(s).platform_mass == 6.0
    log = _run(s, _controller(s, phi, solver), sc.noise_std(s, bursts=False))
    _check_stable(f"plant masses x{factor:g} ({solver})", s, log, 0.01, settle_from=1.0)


# --------------------------------------------------------------------------- zero noise
@pytest.mark.parametrize("solver", SOLVERS)
@pytest.mark.parametrize("law", ["precision", "factor"])
def test_zero_noise_on_the_path(phi, solver, law):
    """No noise: e_k is the model error only (ZOH of the frozen model vs. RK4 of the robot);
    C̃ shrinks to that level, Qy grows but stays finite and below its ceiling (1 / floor for
    the precision law, 1 / floor² for the factor law)."""
    s = BASE.replace(law=law)
    if (law, solver) == ("factor", "riccati"):
        # Qy → 1/floor² = 1e18 against Qu = 1e-8: H = Qu + BᵀPB is beyond the Riccati's
        # conditioning limit, which must fail loudly (the QR solver, on square roots, copes).
        with pytest.raises(ValueError, match=r"ill-conditioned.*qr solver"):
            _run(s, _controller(s, phi, solver), np.zeros((sc.steps(s), 6)))
        return
    log = _run(s, _controller(s, phi, solver), np.zeros((sc.steps(s), 6)))
    _check_stable(f"zero noise, path, {law} ({solver})", s, log, 0.01, settle_from=1.0)
    top = 1.0 / s.min_dispersion if law == "precision" else 1.0 / s.min_dispersion**2
    assert np.linalg.eigvalsh(log["qy"]).max() <= top * (1 + 1e-12)
    assert np.trace(log["covariance"][-1]) < 1e-3 * np.trace(log["covariance"][0])


@pytest.mark.parametrize("solver", SOLVERS)
@pytest.mark.parametrize("law", ["precision", "factor"])
def test_zero_noise_at_rest_collapses_onto_the_floor(phi, solver, law):
    """At rest on a constant reference with no noise e_k = 0 exactly: C̃ = λ^k d₀ I decays far
    below the floor (12 s = 600 steps: 0.93^600·100 ≈ 1e-17), Qy sits on 1/floor (precision) or
    1/floor² (factor), finite; no overflow anywhere."""
    s = BASE.replace(duration=12.0, law=law)
    t_len = sc.steps(s)
    reference = np.zeros((t_len + s.horizon + 1, 3))
    ctrl = _controller(s, phi, solver)
    if (law, solver) == ("factor", "riccati"):  # as in test_zero_noise_on_the_path
        with pytest.raises(ValueError, match=r"ill-conditioned.*qr solver"):
            mt.closed_loop(sc.make_plant(s), ctrl, reference, np.zeros((t_len, 6)))
        return
    log = mt.closed_loop(sc.make_plant(s), ctrl, reference, np.zeros((t_len, 6)))
    for key in ("x", "u", "qy", "covariance"):
        assert np.all(np.isfinite(log[key])), key
    cov = log["covariance"][-1]
    assert np.linalg.eigvalsh(cov).max() < 1e-3 * s.min_dispersion, "C̃ did not collapse"
    top = 1.0 / s.min_dispersion if law == "precision" else 1.0 / s.min_dispersion**2
    assert np.allclose(log["qy"][-1], top * np.eye(3), rtol=1e-12, atol=0.0)
    assert np.abs(log["u"]).max() <= FORCE_LIMIT
    exy, _ = _errors(log)
    RESULTS[f"zero noise, at rest, {law} ({solver})"] = (
        float(np.abs(log["u"]).max()),
        float(exy.max()),
        float(np.abs(log["x"][:, 2]).max()),
    )
    assert exy.max() < 1e-9
