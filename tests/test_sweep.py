"""The sweep engine: rows equal the direct closed loops, determinism, resume, grid files."""

from __future__ import annotations

import math
from pathlib import Path

import mpctune
import numpy as np
import pytest
from mpctune import scenarios
from mpctune.metrics import run_metrics
from mpctune.scenario import burst_mask, calibrate_phi, make_controller, reference_path
from mpctune.sweep import engine, grid, pareto, report, results
from mpctune.sweep.grid import Grid, Setting

DUR = 1.0


def tiny_grid(seeds=(0, 1)) -> Grid:
    """2 scenarios × 3 settings × 2 seeds of 1 s."""
    return Grid(
        scenarios.suite(["paper", "noise-drift"], duration=DUR),
        [
            Setting.fixed(0.03),
            Setting.fixed(1.0),
            Setting("precision", tuning={"law": "precision"}),
        ],
        seeds,
    )


def csv_bytes(out: Path) -> bytes:
    return (out / "rows.csv").read_bytes()


# --------------------------------------------------------------------------- rows
def test_rows_equal_the_direct_closed_loops(tmp_path):
    g = tiny_grid()
    res = engine.run_sweep(g, tmp_path, workers=0)
    assert len(res.rows) == g.n_cells == 12 and res.ran_cells == 12
    rows = {(r["scenario"], r["setting"], r["seed"]): r for r in res.rows}
    for sc in g.scenarios:
        s = sc.params
        phi = calibrate_phi(s)
        controllers = {
            "fixed-0.03": make_controller(s.replace(qy=0.03), tuned=False),
            "fixed-1": make_controller(s, tuned=False),
            "precision": make_controller(s.replace(phi=phi), tuned=True),
        }
        mask = burst_mask(s)
        for name, ctrl in controllers.items():
            for seed in g.seeds:
                log = mpctune.closed_loop(
                    mpctune.MovingSlide(**s.plant),
                    ctrl,
                    reference_path(s),
                    noise_std=sc.noise_std(),
                    seed=seed,
                    substeps=s.substeps,
                )
                ctrl.reset()
                r = rows[(sc.name, name, seed)]
                assert r["status"] == "ok"
                for k, v in run_metrics(log).items():
                    assert r[k] == v, (sc.name, name, seed, k)
                if mask.any():
                    assert r["burst_rms_du"] == run_metrics(log, mask)["rms_du"]
                else:
                    assert math.isnan(r["burst_rms_du"])
                assert r["calm_rms_pos_mm"] == run_metrics(log, ~mask)["rms_pos_mm"]
                assert r["qy_median_x"] == float(np.median(log["qy"][:, 0, 0]))
                if name == "precision":
                    assert r["phi"] == phi and r["kind"] == "tuned"
                else:
                    assert math.isnan(r["phi"]) and r["kind"] == "fixed"


def test_auto_setup_rows_use_the_set_up_level_and_phi(tmp_path):
    # setup="auto": the row's level and φ are those of auto_setup on the scenario, and the
    # closed loop is the controller built from them (checked against a direct run).
    sc = scenarios.suite(["paper"], duration=DUR)[0]
    st = Setting("rec", tuning={"law": "power", "exponent": 0.25, "half_time": 1.5}, setup="auto")
    res = engine.run_sweep(Grid([sc], [st], (0,)), tmp_path, workers=0)
    (row,) = res.rows
    phi, level = engine.auto_setup(sc.params)
    assert (row["phi"], row["level"]) == (phi, level) and row["status"] == "ok"
    s = sc.params
    t = mpctune.CovarianceTuning(
        half_time=1.5,
        phi=phi,
        initial_dispersion=s.initial_dispersion,
        law="power",
        exponent=0.25,
        level=level,
        min_dispersion=s.min_dispersion,
    )
    robot = mpctune.MovingSlide()
    ctrl = mpctune.Controller(robot, s.horizon, s.ts, np.eye(3), s.qu * np.eye(4), tuning=t)
    log = mpctune.closed_loop(
        mpctune.MovingSlide(**s.plant), ctrl, reference_path(s), noise_std=sc.noise_std(), seed=0
    )
    assert row["rms_du"] == run_metrics(log)["rms_du"]


def test_noise_drift_rows_see_the_drift(tmp_path):
    # the drifting noise reaches the closed loop: its last steps are noisier than the first
    g = Grid(scenarios.suite(["noise-drift"], duration=DUR), [Setting.fixed(1.0)], [0])
    log = mpctune.closed_loop(
        mpctune.MovingSlide(),
        make_controller(g.scenarios[0].params, tuned=False),
        reference_path(g.scenarios[0].params),
        noise_std=g.scenarios[0].noise_std(),
        seed=0,
    )
    noise = log["x_meas"] - log["x"][:-1]
    assert np.std(noise[-10:, 0]) > 3 * np.std(noise[:10, 0])


# --------------------------------------------------------------------------- determinism
def test_table_independent_of_executor_and_chunking(tmp_path):
    engine.run_sweep(tiny_grid(), tmp_path / "inline", workers=0)
    engine.run_sweep(tiny_grid(), tmp_path / "chunk1", workers=0, chunk=1)
    engine.run_sweep(tiny_grid(), tmp_path / "pool", workers=2)
    # reversed grid order, then selected back: the same rows for the same cells
    g = tiny_grid()
    rev = Grid(g.scenarios[::-1], g.settings[::-1], g.seeds[::-1])
    engine.run_sweep(rev, tmp_path / "rev", workers=0)
    engine.run_sweep(g, tmp_path / "rev", workers=0)
    ref = csv_bytes(tmp_path / "inline")
    assert csv_bytes(tmp_path / "chunk1") == ref
    assert csv_bytes(tmp_path / "pool") == ref
    assert csv_bytes(tmp_path / "rev") == ref


def test_rows_csv_round_trips_exactly(tmp_path):
    res = engine.run_sweep(tiny_grid(), tmp_path, workers=0)
    back = results.read_rows_csv(tmp_path / "rows.csv")
    for a, b in zip(res.rows, back, strict=True):
        for c in results.COLUMNS:
            va, vb = a[c], b[c]
            if isinstance(va, float) and math.isnan(va):
                assert math.isnan(vb)
            else:
                assert va == vb, c


# --------------------------------------------------------------------------- resume
class Stop(Exception):
    pass


def test_interrupted_sweep_resumes_to_the_same_table(tmp_path):
    full = tmp_path / "full"
    engine.run_sweep(tiny_grid(), full, workers=0)
    part = tmp_path / "part"
    finished = []

    def stop_after_two(res):
        finished.append(res)
        if len(finished) == 2:
            raise Stop

    with pytest.raises(Stop):
        engine.run_sweep(tiny_grid(), part, workers=0, on_task=stop_after_two)
    assert not (part / "rows.csv").exists()
    assert len(list((part / "parts").glob("*.json"))) == 2
    res = engine.run_sweep(tiny_grid(), part, workers=0)
    assert res.ran_cells == 12 - 4 and res.skipped_cells == 4
    assert csv_bytes(part) == csv_bytes(full)
    # and once more: nothing to run
    res = engine.run_sweep(tiny_grid(), part, workers=0)
    assert res.ran_cells == 0 and csv_bytes(part) == csv_bytes(full)


def test_interrupt_through_a_process_pool_keeps_finished_parts(tmp_path):
    def stop(res):
        raise Stop

    with pytest.raises(Stop):
        engine.run_sweep(tiny_grid(), tmp_path, workers=2, on_task=stop)
    n = len(list((tmp_path / "parts").glob("*.json")))
    assert 1 <= n < 6
    res = engine.run_sweep(tiny_grid(), tmp_path, workers=2)
    assert res.ran_cells == 12 - 2 * n
    full = engine.run_sweep(tiny_grid(), tmp_path / "full", workers=0)
    assert csv_bytes(tmp_path) == csv_bytes(full.out)


def test_changed_grid_runs_only_new_cells(tmp_path):
    engine.run_sweep(tiny_grid(), tmp_path, workers=0)
    g = tiny_grid(seeds=(0, 1, 2))
    g = Grid(g.scenarios, [*g.settings, Setting.fixed(0.1)], g.seeds)
    res = engine.run_sweep(g, tmp_path, workers=0)
    # one new seed for the 3 old settings, all 3 seeds of the new one, on 2 scenarios
    assert res.ran_cells == 2 * (3 + 3) and len(res.rows) == 24
    # a changed scenario field is a new cell too
    g2 = Grid(scenarios.suite(["paper"], duration=DUR, burst_gain=5.0), [Setting.fixed(1.0)], [0])
    assert engine.run_sweep(g2, tmp_path, workers=0).ran_cells == 1


def test_damaged_part_is_ignored_and_rerun(tmp_path):
    engine.run_sweep(tiny_grid(), tmp_path, workers=0)
    ref = csv_bytes(tmp_path)
    parts = sorted((tmp_path / "parts").glob("*.json"))
    parts[0].write_text('{"rows": [{"key": "trunc')
    res = engine.run_sweep(tiny_grid(), tmp_path, workers=0)
    assert res.ran_cells == 2 and csv_bytes(tmp_path) == ref


# --------------------------------------------------------------------------- keys
def test_cell_key_depends_on_every_field():
    sc = scenarios.get("paper")
    st = Setting("t", tuning={"law": "precision"})
    k = grid.cell_key(sc, st, 0, "1")
    same = Setting("t", tuning={"law": "precision"})
    assert grid.cell_key(scenarios.get("paper"), same, 0, "1") == k
    others = [
        grid.cell_key(sc, st, 1, "1"),
        grid.cell_key(sc, st, 0, "2"),
        grid.cell_key(sc.replace(burst_gain=9.0), st, 0, "1"),
        grid.cell_key(sc.replace(drift=(0.5, 2.0)), st, 0, "1"),
        grid.cell_key(sc.replace(plant={"slider_mass": 2.5}), st, 0, "1"),
        grid.cell_key(sc, Setting("t", tuning={"law": "precision", "forgetting": 0.9}), 0, "1"),
        grid.cell_key(sc, Setting("t", tuning={"law": "precision"}, phi_factor=2.0), 0, "1"),
        grid.cell_key(sc, Setting("t", tuning={"law": "precision"}, qu=1e-6), 0, "1"),
        grid.cell_key(sc, Setting("u", tuning={"law": "precision"}), 0, "1"),
    ]
    assert len({k, *others}) == len(others) + 1
    # the description is prose, not a parameter
    assert grid.cell_key(sc.replace(description="other words"), st, 0, "1") == k


# --------------------------------------------------------------------------- settings
def test_tuning_is_a_free_mapping_of_covariance_tuning_keywords():
    sc = scenarios.get("paper")
    st = Setting("h", tuning={"law": "factor", "half_time": 5.0, "initial_dispersion": 10.0})
    ctrl = engine.build_controller(sc, st, phi=3.0)
    t = ctrl.tuning
    assert t.law == "factor" and t.half_time == pytest.approx(5.0)
    assert t.initial_dispersion == 10.0 and t.phi == 3.0
    assert t.min_dispersion == sc.params.min_dispersion
    fixed = engine.build_controller(sc, Setting.fixed(0.03, qu=1e-6, solver="riccati"), None)
    assert fixed.tuning is None and fixed.solver == "riccati"
    np.testing.assert_array_equal(fixed.qy, 0.03 * np.eye(3))


def test_phi_is_calibrated_once_per_calibration_key(tmp_path, monkeypatch):
    calls = []
    real = engine._sc.calibrate_phi

    def counting(s, *a, **kw):
        calls.append(s)
        return real(s, *a, **kw)

    monkeypatch.setattr(engine._sc, "calibrate_phi", counting)
    settings = [
        Setting("p", tuning={"law": "precision"}),
        Setting("f", tuning={"law": "factor"}),
        Setting("p33", tuning={"law": "precision"}, phi_factor=1 / 0.03),
        Setting("fixed", tuning={"law": "precision"}, phi=1e7),
        Setting("qu", tuning={"law": "precision"}, qu=1e-6),
    ]
    g = Grid(scenarios.suite(["paper", "noise-low"], duration=DUR), settings, [0])
    res = engine.run_sweep(g, tmp_path, workers=0)
    assert len(calls) == 2 * 2  # (default Qu, Qu = 1e-6) per scenario
    phis = {(r["scenario"], r["setting"]): r["phi"] for r in res.rows}
    assert phis[("paper", "p33")] == pytest.approx(phis[("paper", "p")] / 0.03, rel=1e-15)
    assert phis[("paper", "f")] == phis[("paper", "p")]
    assert phis[("paper", "fixed")] == 1e7
    assert phis[("paper", "qu")] != phis[("paper", "p")]
    assert phis[("noise-low", "p")] != phis[("paper", "p")]


def test_a_failing_setting_gives_error_rows_not_a_failed_sweep(tmp_path):
    g = Grid(
        scenarios.suite(["paper"], duration=DUR),
        [Setting("bad", tuning={"law": "no-such-law"}), Setting.fixed(1.0)],
        [0, 1],
    )
    res = engine.run_sweep(g, tmp_path, workers=0)
    bad = [r for r in res.rows if r["setting"] == "bad"]
    assert all(r["status"].startswith("error: MpctuneError") and "law" in r["status"] for r in bad)
    assert all(math.isnan(r["rms_pos_mm"]) for r in bad)
    assert all(r["status"] == "ok" for r in res.rows if r["setting"] != "bad")


def test_a_diverging_seed_fails_alone_whatever_the_chunking(tmp_path):
    # mass-light: Qy = I drives the light plant out of its workspace; the set-up run too
    g = Grid(
        scenarios.suite(["mass-light"], duration=2.0),
        [Setting.fixed(1.0), Setting.fixed(0.01), Setting("p", tuning={"law": "precision"})],
        [0, 1],
    )
    res = engine.run_sweep(g, tmp_path / "a", workers=0)
    status = {(r["setting"], r["seed"]): r["status"] for r in res.rows}
    assert status[("fixed-0.01", 0)] == "ok"
    assert "cannot reach its rail" in status[("fixed-1", 0)]
    assert status[("p", 0)].startswith("error: RuntimeError: calibration of phi failed")
    engine.run_sweep(g, tmp_path / "b", workers=0, chunk=1)
    assert csv_bytes(tmp_path / "a") == csv_bytes(tmp_path / "b")
    # the failures reach the tables and figures as failures, not as numbers
    table = pareto.analyse(res.rows)
    by = {t["setting"]: t for t in table}
    assert math.isnan(by["fixed-1"]["e"]) and by["fixed-1"]["n_failed"] == 2
    assert by["fixed-0.01"]["on_front"] and by["fixed-0.01"]["e_regret"] == 0.0
    summ = {x["setting"]: x for x in pareto.suite_summary(table)}
    assert summ["p"]["n_failed"] == 1 and summ["fixed-0.01"]["n_failed"] == 0
    report.write_tables(tmp_path / "a", table)
    report.write_figures(tmp_path / "a", table)
    md = (tmp_path / "a" / "report.md").read_text()
    assert "| p | fail / fail | fail / fail (failed in 1) |" in md
    assert (tmp_path / "a" / "front_mass-light.png").stat().st_size > 0


@pytest.mark.parametrize(
    ("kw", "msg"),
    [
        ({"name": ""}, "name"),
        ({"name": "a,b"}, "name"),
        ({"qy": 0.0}, "qy"),
        ({"qy": math.inf}, "qy"),
        ({"tuning": {"phi": 1.0}}, "tuning"),
        ({"tuning": {"law": "precision"}, "phi": -1.0}, "phi"),
        ({"tuning": {"law": "precision"}, "phi": 1.0, "phi_factor": 2.0}, "phi_factor"),
        ({"phi_factor": 0.0}, "phi_factor"),
        ({"qu": 0.0}, "qu"),
        ({"solver": "lu"}, "solver"),
        ({"setup": "manual", "tuning": {"law": "power"}}, "setup"),
        ({"setup": "auto"}, "setup"),
        ({"setup": "auto", "tuning": {"law": "power", "level": 0.1}}, "setup"),
        ({"setup": "auto", "tuning": {"law": "power"}, "phi": 1.0}, "setup"),
    ],
)
def test_bad_settings(kw, msg):
    with pytest.raises(ValueError, match=msg):
        Setting(**{"name": "x", **kw})


def test_bad_grids():
    sc = scenarios.suite(["paper"])
    with pytest.raises(ValueError, match="settings"):
        Grid(sc, [Setting.fixed(1.0), Setting.fixed(1.0)], [0])
    with pytest.raises(ValueError, match="seeds"):
        Grid(sc, [Setting.fixed(1.0)], [0, 0])
    with pytest.raises(ValueError, match="seeds"):
        Grid(sc, [Setting.fixed(1.0)], [])
    with pytest.raises(ValueError, match="scenarios"):
        Grid([], [Setting.fixed(1.0)], [0])
    with pytest.raises(ValueError, match="settings: unknown"):
        grid.default_grid().select(settings=["nope"])


def test_default_grid_answers_the_question():
    g = grid.default_grid()
    fixed = [s for s in g.settings if not s.tuned]
    tuned = [s for s in g.settings if s.tuned]
    assert len(g.scenarios) >= 8 and len(fixed) == 37 and len(tuned) >= 3
    assert 1.0 in [s.qy for s in fixed]  # the paper's baseline
    qs = sorted(s.qy for s in fixed)
    np.testing.assert_allclose(np.diff(np.log10(qs)), 1 / 6, rtol=1e-9)
    assert qs[0] == 1e-3 and qs[-1] == 1e3
    assert g.seeds == tuple(range(20))
    assert {s.name for s in tuned} == {"recommended", "precision", "factor", "precision-phi/0.03"}
    rec = next(s for s in tuned if s.name == "recommended")
    assert rec.setup == "auto" and rec.tuning["law"] == "power"


# --------------------------------------------------------------------------- TOML
GRID_TOML = """
seeds = [3, 4]
scenarios = ["fast", "slow"]

[overrides]
duration = 1.5

[fixed]
geomspace = [0.01, 1.0, 3]
qu = 1e-6

[[settings]]
name = "prec"
tuning = { law = "precision", forgetting = 0.9 }
phi_factor = 2.0

[[scenario]]
name = "slow"
base = "paper"
description = "half speed"
peak_speed = 0.03
"""


def test_load_grid_from_toml(tmp_path):
    p = tmp_path / "g.toml"
    p.write_text(GRID_TOML)
    g = grid.load_grid(p)
    assert [s.name for s in g.scenarios] == ["fast", "slow"]
    assert all(s.params.duration == 1.5 for s in g.scenarios)
    assert g.scenarios[1].params.peak_speed == 0.03 and g.scenarios[1].description == "half speed"
    assert g.seeds == (3, 4)
    names = [s.name for s in g.settings]
    assert names == ["fixed-0.01", "fixed-0.1", "fixed-1", "prec"]
    assert all(s.qu == 1e-6 for s in g.settings[:3])
    assert g.settings[1].qy == pytest.approx(0.1, rel=1e-15)
    assert g.settings[3].tuning == {"law": "precision", "forgetting": 0.9}
    assert g.settings[3].phi_factor == 2.0


@pytest.mark.parametrize(
    ("text", "msg"),
    [
        ("bogus = 1", "grid: unknown top-level"),
        ("[[settings]]\nname = 'a'\nlaw = 'x'", r"settings\[0\]: unknown keys"),
        ("[[settings]]\nqy = 1.0", r"settings\[0\]: needs a 'name'"),
        ("[fixed]\nqy = [1.0]\nfoo = 2", "fixed: unknown keys"),
        ("scenarios = ['nope']", "unknown name 'nope'"),
        ("[[scenario]]\nname = 'x'\nduration = -1.0", r"scenario\[0\]: duration"),
    ],
)
def test_bad_grid_files(tmp_path, text, msg):
    p = tmp_path / "g.toml"
    p.write_text(text)
    with pytest.raises(ValueError, match=msg):
        grid.load_grid(p)
