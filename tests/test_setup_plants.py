"""The recommended set-up on plants it was not fitted to, and the plant suite (issue 23).

The first tests are the failures reported on main: a DC servo and a quadruple tank whose
set-up returned a controller that does nothing, a voltage-limited servo whose limits could not
reach the set-up, and a filter the set-up's sweep did not run. Oracles: hand-written closed
loops in the twin, the do-nothing error ``RMS ‖w‖`` (zero input from rest), SciPy's
zero-order hold.
"""

from __future__ import annotations

import warnings

import mpctune as mt
import numpy as np
import pytest
import scipy.signal
from mpctune import autosetup, plants
from mpctune import reference as ref
from mpctune.autosetup import SetupWarning
from mpctune.sweep import pareto
from mpctune.sweep import plants as study


def square(t, period, amp=1.0):
    return np.where(np.floor(t / (0.5 * period)) % 2 == 0, amp, -amp)


def servo(ts=0.01):
    # A DC-motor position servo of our own (J = 0.01, b = 0.1, R = 1 as the CTMS
    # speed-control motor, K = 0.1, L = 5 mH, a position integrator): states θ, ω, i.
    j, b, k, r, ind = 0.01, 0.1, 0.1, 1.0, 0.005
    a = [[0, 1, 0], [0, -b / j, k / j], [0, -k / ind, -r / ind]]
    return mt.LinearModel.from_continuous(a, [[0], [0], [1 / ind]], [[1, 0, 0]], ts)


def run_fixed(model, n, ts, level, qu, w, std, seeds, **kw):
    """Hand loop, measured state: medians of RMS ‖Cx − w‖ and RMS Δu."""
    a, b, c = np.asarray(model.a), np.asarray(model.b), np.asarray(model.c)
    steps = w.shape[0] - n - 1
    out = []
    for seed in seeds:
        noise = np.asarray(mt.measurement_noise(np.tile(std, (steps, 1)), seed))
        ctrl = mt.Controller(mt.LinearModel(a, b, c), n, ts, level * np.eye(c.shape[0]), qu, **kw)
        x, us, err = np.zeros(a.shape[0]), [], []
        for k in range(steps):
            u = ctrl.step(x + noise[k], w[k + 1 : k + 1 + n])
            err.append(c @ x - w[k])
            us.append(u)
            x = a @ x + b @ u
        err, us = np.array(err), np.array(us)
        out.append(
            (np.sqrt(np.mean(np.sum(err**2, 1))), np.sqrt(np.mean(np.diff(us, axis=0) ** 2)))
        )
    return np.median(np.array(out), axis=0)


def calm_errors(model, n, ts, qu, w, std):
    log = mt.closed_loop(
        model,
        mt.Controller(model, n, ts, np.eye(model.ny), qu),
        w,
        noise_std=np.tile(std, (w.shape[0] - n - 1, 1)),
        seed=5,
        x0=np.zeros(model.nx),
    )
    return log["prediction_error"][20:]


# ----------------------------------------------------------------- the reported failures
def test_a_dc_servo_gets_a_controller_that_controls_and_does_not_chatter():
    # main's slope rule returned 7.5e11 here (a grid end: RMS Δu thousands of times that of the
    # cheapest weight that halves the error), and the cheapest weight on the servo
    model, n, ts = servo(), 20, 0.01
    t = ts * np.arange(1000 + n + 1)
    w = square(t, 4.0)[:, None]
    qu, std = np.eye(1), np.array([1e-3, 1e-2, 1e-3])
    tuning = mt.CovarianceTuning.from_errors(
        calm_errors(model, n, ts, qu, w, std),
        model=model, horizon=n, ts=ts, qu=qu, reference=w, noise_std=std,
    )  # fmt: skip
    e, du = run_fixed(model, n, ts, tuning.level, qu, w, std, seeds=[7, 8])
    e_nothing = np.sqrt(np.mean(w[:1000, 0] ** 2))
    assert e <= 0.5 * e_nothing, (tuning.level, e / e_nothing)
    # the cheapest decade weight that halves the error, measured here: at most 10× its Δu
    for c in 10.0 ** np.arange(-2, 8):
        e_c, du_c = run_fixed(model, n, ts, c, qu, w, std, seeds=[7, 8])
        if e_c <= 0.5 * e_nothing:
            break
    assert du <= 10 * du_c, (tuning.level, du, c, du_c)
    # and the tuned controller itself, on held-out noise, controls too
    ctrl = mt.Controller(model, n, ts, np.eye(1), qu, tuning=tuning)
    log = mt.closed_loop(model, ctrl, w, noise_std=np.tile(std, (1000, 1)), seed=9, x0=np.zeros(3))
    err = log["x"][:1000, 0] - w[:1000, 0]
    assert np.sqrt(np.mean(err**2)) <= 0.5 * e_nothing


def test_a_quadruple_tank_gets_a_controller_that_controls():
    # Johansson's non-minimum-phase tank, state measured, steps on one level and a sine on the
    # other: main returned the cheapest weight of its grid (0.01), a controller that did nothing
    p = plants.get("quad-tank-nmp")
    a, b, c = p.discrete_abc()
    model, n, ts = mt.LinearModel(a, b, c), 20, p.ts
    t = ts * np.arange(300 + n + 1)
    w = np.column_stack([square(t, 600.0), 0.5 * np.sin(2 * np.pi * t / 500.0)])
    qu, std = np.eye(2), np.full(4, 0.02)
    tuning = mt.CovarianceTuning.from_errors(
        calm_errors(model, n, ts, qu, w, std),
        model=model, horizon=n, ts=ts, qu=qu, reference=w, noise_std=std,
    )  # fmt: skip
    e, _ = run_fixed(model, n, ts, tuning.level, qu, w, std, seeds=[7, 8])
    e_nothing = np.sqrt(np.mean(np.sum(w[:300] ** 2, 1)))
    assert e <= 0.5 * e_nothing, (tuning.level, e / e_nothing)


def test_a_voltage_limited_servo_passes_its_limits_and_does_not_chatter():
    # main: from_errors(..., u_min=) was a TypeError; without the limits the set-up chose the
    # grid's top (bang-bang), with them (through choose_level) a weight that did nothing.
    model, n, ts = servo(), 20, 0.01
    t = ts * np.arange(600 + n + 1)
    w = square(t, 3.0)[:, None]
    qu, std = np.eye(1), np.array([1e-3, 1e-2, 1e-3])
    kw = {"u_min": -12.0, "u_max": 12.0}
    tuning = mt.CovarianceTuning.from_errors(
        calm_errors(model, n, ts, qu, w, std),
        model=model, horizon=n, ts=ts, qu=qu, reference=w, noise_std=std, **kw,
    )  # fmt: skip
    e, du = run_fixed(model, n, ts, tuning.level, qu, w, std, seeds=[7, 8], **kw)
    e_top, du_top = run_fixed(model, n, ts, 1e8, qu, w, std, seeds=[7, 8], **kw)
    e_nothing = np.sqrt(np.mean(w[:600, 0] ** 2))
    assert e <= 0.5 * e_nothing
    # at most 10 % more error than the bang-bang weight, at a small fraction of its input motion
    assert e <= 1.1 * e_top and du <= 0.2 * du_top, (tuning.level, e, e_top, du, du_top)


def test_the_setup_sweep_runs_the_users_kalman_filter():
    # position measured, velocity from the filter: the sweep's front is that of this hand
    # loop (twin controller and twin filter), not of a measured-state loop
    model, n, ts = servo(), 10, 0.01
    a, b, c = np.asarray(model.a), np.asarray(model.b), np.asarray(model.c)
    t = ts * np.arange(150 + n + 1)
    w = np.minimum(t, 0.5)[:, None]  # a ramp to 0.5 rad, then held
    q, r = 1e-2 * (b @ b.T) + 1e-12 * np.eye(3), np.array([[1e-6]])
    proto = mt.Controller(model, n, ts, np.eye(1), np.eye(1), u_min=-12.0, u_max=12.0)
    kf = mt.KalmanFilter(model, ts, q, r, steady=True)
    levels = [0.1, 10.0, 1000.0]
    ch = autosetup.sweep_levels(
        controller=proto, estimator=kf, reference=w, noise_std=[1e-3], levels=levels, seeds=[0, 1]
    )
    for i, lv in enumerate(levels):
        m = []
        for seed in (0, 1):
            noise = np.asarray(mt.measurement_noise(np.full((150, 1), 1e-3), seed))
            rm = ref.LinearModel(a, b, c)
            ctrl = ref.Controller(rm, n, ts, lv * np.eye(1), np.eye(1), u_min=-12.0, u_max=12.0)
            f = ref.KalmanFilter(rm, ts, q, r, steady=True)
            x, u_prev, us, err = np.zeros(3), np.zeros(1), [], []
            for k in range(150):
                x_hat = f.update(c @ x + noise[k], u_prev)
                u = ctrl.step(x_hat, w[k + 1 : k + 1 + n])
                err.append(c @ x - w[k])
                us.append(u)
                x, u_prev = a @ x + b @ u, u
            m.append((np.sqrt(np.mean(np.square(err))), np.sqrt(np.mean(np.diff(us, axis=0) ** 2))))
        np.testing.assert_allclose([ch.e[i], ch.du[i]], np.median(m, axis=0), rtol=1e-8)
    assert kf.steps == 0  # the user's filter is left as it was
    with pytest.raises(
        ValueError, match="noise_std: expected one standard deviation per measured output"
    ):
        autosetup.sweep_levels(controller=proto, estimator=kf, reference=w, noise_std=[1e-3] * 3)


# ----------------------------------------------------------------- the set-up's forms
@pytest.mark.parametrize("lib", [mt, ref], ids=["core", "reference"])
@pytest.mark.filterwarnings("ignore::mpctune.autosetup.SetupWarning")
def test_the_controller_form_equals_the_keyword_form(lib):
    # (the ±3 V limits keep this short task from being halved: the set-up warns, as it should)
    model = lib.LinearModel(*(np.asarray(m) for m in (servo().a, servo().b, servo().c)))
    n, ts = 10, 0.01
    w = square(ts * np.arange(100 + n + 1), 2.0)[:, None]
    std = np.array([1e-3, 1e-2, 1e-3])
    kw = {"u_min": -3.0, "u_max": 3.0, "qdu": 1e-3 * np.eye(1)}
    proto = lib.Controller(model, n, ts, np.eye(1), np.eye(1), **kw)
    levels = [1.0, 100.0, 10000.0]
    by_proto = autosetup.sweep_levels(controller=proto, reference=w, noise_std=std, levels=levels)
    by_kw = autosetup.sweep_levels(
        model, n, ts, np.eye(1), w, std, levels=levels, backend=lib, **kw
    )
    np.testing.assert_array_equal(by_proto.e, by_kw.e)
    assert by_proto.level == by_kw.level
    # the limits are the loop's: without them the front differs
    free = autosetup.sweep_levels(model, n, ts, np.eye(1), w, std, levels=levels, backend=lib)
    assert not np.allclose(free.e, by_kw.e)


def test_bad_set_up_calls_name_the_argument():
    model, w = servo(), np.ones((40, 1))
    proto = mt.Controller(model, 5, 0.01, np.eye(1), np.eye(1))
    with pytest.raises(ValueError, match=r"^controller: give controller= or the keyword form"):
        autosetup.sweep_levels(model, controller=proto, reference=w, noise_std=np.ones(3))
    with pytest.raises(TypeError, match=r"^controller: expected a Controller"):
        autosetup.sweep_levels(controller=object(), reference=w, noise_std=np.ones(3))
    with pytest.raises(
        ValueError, match=r"^noise_std: expected one standard deviation per measured state"
    ):
        autosetup.sweep_levels(controller=proto, reference=w, noise_std=np.ones(2))
    with pytest.raises(TypeError, match="unexpected keyword"):
        autosetup.sweep_levels(model, 5, 0.01, np.eye(1), w, np.ones(3), u_minimum=1.0)


def test_an_unreachable_task_warns_and_says_why():
    # ±0.01 V cannot move this servo by a radian in time: no weight halves the error
    model, n, ts = servo(), 10, 0.01
    w = square(ts * np.arange(100 + n + 1), 1.0)[:, None]
    with pytest.warns(SetupWarning, match="no fixed weight cuts the do-nothing error by 50 %"):
        ch = autosetup.sweep_levels(
            model, n, ts, np.eye(1), w, np.full(3, 1e-3), u_min=-0.01, u_max=0.01,
            levels=[0.1, 10.0, 1000.0],
        )  # fmt: skip
    assert ch.reason == "most accurate" and ch.level == ch.levels[np.nanargmin(ch.e)]


def test_a_reference_that_never_moves_warns():
    model, n, ts = servo(), 10, 0.01
    with pytest.warns(SetupWarning, match="never moves the output"):
        ch = autosetup.sweep_levels(
            model, n, ts, np.eye(1), np.zeros((60, 1)), np.full(3, 1e-3), levels=[0.1, 10.0]
        )
    assert ch.reason == "static"


# ----------------------------------------------------------------- the plant suite
def test_the_suite_is_cited_varied_and_discretised_exactly():
    assert len(plants.PLANTS) >= 9
    kinds = set()
    for p in plants.PLANTS.values():
        assert len(p.source) > 20, p.name
        kinds |= set(p.kind)
        a, b, c = p.discrete_abc()
        if not p.discrete:
            ad, bd, *_ = scipy.signal.cont2discrete(
                (np.asarray(p.a, float), np.asarray(p.b, float), np.asarray(p.c, float), 0), p.ts
            )
            np.testing.assert_allclose(a, ad, rtol=1e-9, atol=1e-12)
            np.testing.assert_allclose(b, bd, rtol=1e-9, atol=1e-14)
        assert p.reference().shape == (p.steps + p.horizon + 1, c.shape[0])
        n_meas = c.shape[0] if p.feedback == "output" else a.shape[0]
        assert len(p.noise) == n_meas
        for kind in plants.KINDS:
            s = plants.scenario_inputs(p, kind)
            assert s.noise_std.shape == (p.steps, n_meas)
    assert {"unstable", "stable", "integrator", "MIMO", "SISO", "non-minimum-phase"} <= kinds
    assert {"lightly damped", "limits", "slow", "fast"} <= kinds
    eig = [np.max(np.abs(np.linalg.eigvals(p.discrete_abc()[0]))) for p in plants.PLANTS.values()]
    assert max(eig) > 1.01 and min(eig) < 0.999  # unstable and stable ones
    with pytest.raises(ValueError, match="plant: unknown 'nope'"):
        plants.get("nope")
    with pytest.raises(ValueError, match="kind: expected one of"):
        plants.scenario_inputs(plants.get("double-int"), "windy")


def test_a_setting_below_the_cheapest_end_or_that_does_not_control_fails_the_front():
    base = {"n_failed": 0, "e_regret": -0.2, "du_regret": -0.4, "n_dominating": 0}
    table = [
        {**base, "setting": "r", "scenario": "a", "e_clamped": True},
        {**base, "setting": "r", "scenario": "b", "controls": False, "e_ratio": 0.97},
        {**base, "setting": "r", "scenario": "c", "controls": True, "e_ratio": 0.2},
    ]
    why = pareto.judge(table, ["r"], 0.03)
    assert len(why) == 2
    assert "r in a: below the front's cheapest end" in why[0]
    assert "r in b: does not control (error 0.97" in why[1]


def test_a_small_study_runs_and_judges():
    rows, setups = study.run_study(["double-int"], ["calm", "bursts"], [100, 101], workers=0)
    table = study.analyse(rows)
    rec = [t for t in table if t["setting"] == "recommended"]
    assert [t["scenario"] for t in rec] == ["double-int:calm", "double-int:bursts"]
    assert setups["double-int"]["reason"] in ("knee", "guard")
    # recomputed here from the rows: median error of the recommended runs over RMS ‖w‖
    w = plants.get("double-int").reference()[: plants.get("double-int").steps]
    e_nothing = np.sqrt(np.mean(np.sum(w * w, axis=1)))
    for t in rec:
        errs = [
            r["e"] for r in rows if r["scenario"] == t["scenario"] and r["setting"] == "recommended"
        ]
        assert np.median(errs) / e_nothing == pytest.approx(t["e_ratio"], rel=1e-12)
        assert t["controls"] and np.median(errs) <= 0.5 * e_nothing
    report = study.format_report(table, setups, [100, 101])
    assert "| double-int |" in report and "Controls and not dominated" in report


def test_the_study_folder_is_refused_when_foreign(tmp_path):
    (tmp_path / "notes.txt").write_text("mine")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        rc = study.main(
            [
                "--out",
                str(tmp_path),
                "--plants",
                "double-int",
                "--kinds",
                "calm",
                "--seeds",
                "1",
                "--workers",
                "0",
            ]
        )
    assert rc == 2 and (tmp_path / "notes.txt").read_text() == "mine"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["notes.txt"]


# ----------------------------------------------------------------- the rule's edges (review)
@pytest.mark.parametrize("scale", [1e-5, 1e-7])
def test_a_badly_scaled_plant_extends_the_grid_until_it_controls(scale):
    # B ×1e-5 / ×1e-7 (other units): the default grid q̄·1e-2…1e12 is far too small; the
    # sweep looks beyond its top (twice at most) and finds weights that control
    m = mt.LinearModel.from_continuous([[0, 1], [0, 0]], [[0], [scale]], [[1, 0]], 0.1)
    w = np.sign(np.sin(2 * np.pi * 0.1 * np.arange(1, 222) / 20))[:, None]
    ch = autosetup.sweep_levels(m, 20, 0.1, np.eye(1), w, np.full(2, 0.01))
    assert ch.levels.max() > 1e12  # the grid was extended
    assert ch.reason in ("knee", "guard") and ch.e_ratio <= 0.25
    assert ch.level * scale**2 > 1e-4  # the weight that acts scales with 1/B²


def test_weights_past_a_loop_that_breaks_do_not_compete():
    # c, e (e_nothing = 1): works from c = 2 on, breaks at c = 4 (worse than nothing); the
    # huge-c points beyond it track well again but are not in the healthy range
    c = np.array([1.0, 2.0, 3.0, 4.0, 5.0, 6.0])
    e = np.array([0.95, 0.4, 0.2, 3.0, 0.01, 0.01])
    du = np.array([0.1, 0.2, 0.3, 1e3, 1e4, 1e5])
    np.testing.assert_array_equal(autosetup._healthy(c, e, 1.0), [1, 1, 1, 0, 0, 0])
    assert autosetup._guarded(c, e, du, 1.0) == (3.0, "guard")
    # nothing within 1/4: the knee among those within sqrt(best * 1/2) = sqrt(0.3 * 0.5) ≈ 0.387
    e2 = np.array([0.95, 0.45, 0.38, 0.3, 0.01, 0.01])
    du2 = np.array([0.1, 0.2, 0.3, 0.5, 1e4, 1e5])
    ok = autosetup._healthy(c, e2, 1.0)
    assert ok.tolist() == [1, 1, 1, 1, 1, 1]  # never worse than nothing: all healthy
    assert autosetup._guarded(c[:4], e2[:4], du2[:4], 1.0) == (3.0, "halves")  # 0.38·0.3 < 0.3·0.5


def test_the_do_nothing_error_is_the_output_left_where_it_starts():
    model, n, ts = servo(), 10, 0.01
    w = np.ones((60 + n + 1, 1))
    x0 = np.array([0.25, 0.0, 0.0])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", SetupWarning)
        ch = autosetup.sweep_levels(
            model, n, ts, np.eye(1), w, np.full(3, 1e-3), x0=x0, levels=[1.0, 100.0]
        )
    assert ch.e_nothing == pytest.approx(0.75, rel=1e-12)


def test_errors_none_takes_phi_from_the_sweeps_own_run_at_its_level():
    model, n, ts = servo(), 10, 0.01
    w = square(ts * np.arange(300 + n + 1), 2.0)[:, None]
    std = np.array([1e-3, 1e-2, 1e-3])
    levels = [10.0, 100.0, 1000.0]
    tuning = mt.CovarianceTuning.from_errors(
        None, model=model, horizon=n, ts=ts, qu=np.eye(1), reference=w, noise_std=std,
        levels=levels, seeds=[4, 5],
    )  # fmt: skip
    ctrl = mt.Controller(model, n, ts, tuning.level * np.eye(1), np.eye(1))
    log = mt.closed_loop(model, ctrl, w, noise_std=np.tile(std, (300, 1)), seed=4, x0=np.zeros(3))
    pe = log["prediction_error"][30:]
    assert tuning.phi == pytest.approx(1.0 / np.mean(np.sum(pe * pe, axis=1)), rel=1e-12)
    with pytest.raises(ValueError, match=r"^errors: give errors= with level="):
        mt.CovarianceTuning.from_errors(None, level=1.0)
    with pytest.raises(ValueError, match=r"^level: given, so the set-up sweep does not run"):
        mt.CovarianceTuning.from_errors(np.ones((5, 1)), level=1.0, reference=w)
    with pytest.raises(ValueError, match=r"^errors: has 3 columns, the model 1 outputs"):
        mt.CovarianceTuning.from_errors(
            np.ones((5, 3)), model=model, horizon=n, ts=ts, qu=np.eye(1), reference=w, noise_std=std
        )


def test_the_twin_backend_takes_a_core_model_and_gives_the_same_front():
    model, n, ts = servo(), 5, 0.01
    w = square(ts * np.arange(60 + n + 1), 0.6)[:, None]
    std = np.array([1e-3, 1e-2, 1e-3])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", SetupWarning)
        core = autosetup.sweep_levels(model, n, ts, np.eye(1), w, std, levels=[1.0, 100.0])
        twin = autosetup.sweep_levels(
            model, n, ts, np.eye(1), w, std, levels=[1.0, 100.0], backend="reference"
        )
    np.testing.assert_allclose(twin.e, core.e, rtol=1e-9)
    with pytest.raises(ValueError, match=r"^reference: has 2 columns, the model 1 outputs"):
        autosetup.sweep_levels(model, n, ts, np.eye(1), np.ones((30, 2)), std)
    with pytest.raises(ValueError, match=r"^qu"):
        autosetup.sweep_levels(model, n, ts, -np.eye(1), w, std)


def test_a_study_folder_is_replaced_whole_and_require_front_fails_with_3(tmp_path, capsys):
    out = tmp_path / "study"
    argv = [
        "--out",
        str(out),
        "--plants",
        "double-int",
        "--kinds",
        "calm",
        "--seeds",
        "1",
        "--workers",
        "0",
    ]
    assert study.main(argv) == 0
    (out / "stale.txt").write_text("from an older study")
    assert study.main(argv) == 0 and not (out / "stale.txt").exists()
    assert sorted(p.name for p in out.iterdir()) == [
        study.MARKER,
        "regret.csv",
        "report.md",
        "rows.csv",
    ]
    # a robot sweep's folder (it has a report.md too) is not a plant study's
    sweep_dir = tmp_path / "sweep"
    sweep_dir.mkdir()
    (sweep_dir / "report.md").write_text("# Sweep")
    assert study.main(["--out", str(sweep_dir), *argv[2:]]) == 2
    assert (sweep_dir / "report.md").read_text() == "# Sweep"
    assert study.main([*argv, "--tuning", "expnent=0.3"]) == 2
    assert "expnent" in capsys.readouterr().err
    # a setting that is not in the study fails --require-front
    assert study.main([*argv, "--require-front", "nope"]) == 3


def test_the_sweep_cli_runs_the_plant_study(tmp_path, capsys):
    from mpctune.sweep.cli import main

    out = tmp_path / "p"
    argv = ["--plants", "double-int", "--scenarios", "calm", "--seeds", "1", "--workers", "0"]
    assert main(["--out", str(out), *argv, "--require-front", "recommended"]) == 0
    assert (out / "report.md").read_text().startswith("# Plant study")
    assert "controlling, everywhere: recommended" in capsys.readouterr().out
