"""The paper's experiment end to end: run_paper, the CLI, the figures and the claim's direction."""

import importlib
import json
import os
import subprocess
import sys

import numpy as np
import pytest
from mpctune import cli, metrics, paper, plots
from mpctune import paper as sc


def _rust():
    try:
        mod = importlib.import_module("mpctune")
    except ImportError:  # pragma: no cover - extension not built
        return None
    return mod if hasattr(mod, "closed_loop_many") else None


RUST = _rust()
BACKEND = "rust" if RUST is not None else "reference"
PNG = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def short_result():
    """4.6 s covering the first burst (t = 4..4.4 s), two seeds."""
    s = sc.PaperScenario(duration=4.6)
    return paper.run_paper(s, seeds=[0, 1], backend=BACKEND)


def test_run_paper_structure(short_result):
    r = short_result
    assert r.seeds == [0, 1] and r.phi > 0 and r.scenario.phi == r.phi
    assert len(r.per_seed) == 2 and set(r.logs) == {"untuned", "tuned"}
    assert r.burst.sum() == 20
    for scope in metrics.SCOPES:
        for setting in ("untuned", "tuned", "ratio"):
            for m in metrics.METRICS:
                st = r.summary[scope][setting][m]
                assert np.isfinite(st["mean"]) and st["sd"] >= 0
    # the same noise per seed for both settings
    lu, lt = r.logs["untuned"], r.logs["tuned"]
    np.testing.assert_allclose(lu["x_meas"] - lu["x"][:-1], lt["x_meas"] - lt["x"][:-1], atol=1e-15)
    # tuned Qy drops in the burst, untuned stays at I
    np.testing.assert_array_equal(lu["qy"][-1], np.eye(3))
    tr = np.trace(lt["qy"], axis1=1, axis2=2)
    assert tr[219] < 0.2 * tr[195]
    data = r.to_dict()
    json.dumps(metrics._clean(data))
    assert data["per_seed"][1]["seed"] == 1
    assert "rms_du" in r.table()


def test_run_paper_given_phi_and_law():
    s = sc.PaperScenario(duration=0.3)
    r = paper.run_paper(s.replace(law="factor", phi=2.5e7), seeds=[5], backend=BACKEND)
    assert r.phi == 2.5e7 and r.scenario.law == "factor"
    assert r.timing["calibration"] < 0.5
    calls = []
    r2 = paper.run_paper(s.replace(phi=2.5e7), [5, 6, 7], progress=calls.append, backend=BACKEND)
    assert sum(calls) == 6 and len(r2.per_seed) == 3
    with pytest.raises(ValueError, match=r"seeds"):
        paper.run_paper(s, seeds=[], backend=BACKEND)


def test_plots_smoke(short_result, tmp_path):
    paths = plots.plot_all(short_result.logs, short_result.burst, tmp_path / "figs")
    assert [p.name for p in paths] == list(plots.FIGURES)
    for p in paths:
        head = p.read_bytes()[:8]
        assert head == PNG and p.stat().st_size > 10_000
    assert sorted(os.listdir(tmp_path / "figs")) == sorted(plots.FIGURES)


def test_plot_write_is_atomic(short_result, tmp_path, monkeypatch):
    import matplotlib.pyplot as plt

    target = tmp_path / "f.png"
    target.write_bytes(b"OLD")

    def boom(src, dst):
        raise OSError("no space")

    monkeypatch.setattr(os, "replace", boom)
    fig = plt.figure()
    with pytest.raises(OSError, match=r"no space"):
        plots.save_figure(fig, target)
    assert target.read_bytes() == b"OLD" and os.listdir(tmp_path) == ["f.png"]


# ------------------------------------------------------------------ CLI
def test_cli_no_plots_writes_csv_json_and_prints_table(tmp_path, capsys):
    out = tmp_path / "res"
    rc = cli.main(
        [
            "paper",
            "--out",
            str(out),
            "--no-plots",
            "--duration",
            "0.5",
            "--seeds",
            "2",
            "--seed0",
            "3",
            "--backend",
            BACKEND,
        ]
    )
    assert rc == 0
    text = capsys.readouterr().out
    assert "tuned/untuned" in text and "max_abs_u" in text and "seeds=3..4" in text
    assert sorted(os.listdir(out)) == ["metrics.csv", "metrics.json"]
    data = json.loads((out / "metrics.json").read_text(encoding="utf-8"))
    assert data["seeds"] == [3, 4] and data["scenario"]["duration"] == 0.5
    assert data["scenario"]["law"] == "precision"
    assert (out / "metrics.csv").read_text(encoding="utf-8").startswith("scope,metric,unit")


def test_cli_with_plots(tmp_path, capsys):
    rc = cli.main(
        [
            "paper",
            "--out",
            str(tmp_path),
            "--duration",
            "0.3",
            "--law",
            "factor",
            "--backend",
            BACKEND,
        ]
    )
    assert rc == 0
    assert "law=factor" in capsys.readouterr().out
    for name in plots.FIGURES:
        assert (tmp_path / name).read_bytes()[:8] == PNG


@pytest.mark.parametrize(
    "argv",
    [
        ["paper"],
        ["paper", "--out", "x", "--seeds", "0"],
        ["paper", "--out", "x", "--law", "lq"],
        ["paper", "--out", "x", "--duration", "-1"],
        ["frobnicate"],
        [],
    ],
)
def test_cli_bad_args_exit_2(argv, capsys):
    with pytest.raises(SystemExit) as exc:
        cli.main(argv)
    assert exc.value.code == 2
    assert "usage" in capsys.readouterr().err


def test_cli_help_mentions_options(capsys):
    with pytest.raises(SystemExit) as exc:
        cli.main(["paper", "--help"])
    assert exc.value.code == 0
    text = capsys.readouterr().out
    for opt in ("--out", "--seeds", "--law", "--no-plots", "--seed0", "--duration"):
        assert opt in text


@pytest.mark.skipif(RUST is None, reason="needs the installed package (compiled core)")
def test_python_dash_m(tmp_path):
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "mpctune",
            "paper",
            "--out",
            str(tmp_path),
            "--no-plots",
            "--duration",
            "0.5",
        ],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr
    assert "rms_pos_mm" in proc.stdout and (tmp_path / "metrics.json").exists()


# ------------------------------------------------------------------ the claim's direction
def test_claim_direction_tuned_smaller_and_smoother_at_comparable_error():
    """Real closed-loop runs of DESIGN §4, loose bounds (the README reports the numbers)."""
    if RUST is not None:
        s, seeds = sc.PaperScenario(), [0, 1, 2, 3]
    else:  # NumPy twin only: shorter run covering the bursts at 4 and 6 s
        s, seeds = sc.PaperScenario(duration=6.6), [0]
    r = paper.run_paper(s, seeds=seeds, backend=BACKEND)
    for res in r.per_seed:
        ov = res["overall"]
        assert ov["tuned"]["max_abs_u"] < ov["untuned"]["max_abs_u"]
        assert ov["tuned"]["rms_du"] < ov["untuned"]["rms_du"]
        assert ov["ratio"]["rms_pos_mm"] < 2.0
        assert res["burst"]["ratio"]["rms_du"] < 1.0
    med = r.summary["overall"]["ratio"]
    assert med["max_abs_u"]["median"] < 0.9 and med["rms_du"]["median"] < 0.9
    assert med["rms_pos_mm"]["median"] < 2.0


def test_deprecated_law_and_phi_keywords_of_run_paper_forward_to_the_scenario_fields():
    s = sc.PaperScenario(duration=0.3)
    by_fields = paper.run_paper(s.replace(law="factor", phi=2.5e7), [5], backend=BACKEND)
    with pytest.warns(DeprecationWarning, match=r"run_paper\(s\.replace\(law=\.\.\., phi=\.\.\.\)"):
        by_keywords = paper.run_paper(s, [5], law="factor", phi=2.5e7, backend=BACKEND)
    assert by_keywords.scenario == by_fields.scenario
    assert (by_keywords.phi, by_keywords.scenario.law) == (2.5e7, "factor")
    assert by_keywords.summary == by_fields.summary
    with pytest.raises(ValueError, match=r"^law: "), pytest.warns(DeprecationWarning):
        paper.run_paper(s, [5], law="lq", backend=BACKEND)


#: The public names of the modules ``mpctune.scenario`` and ``mpctune.paper`` before they
#: became the package ``mpctune.paper`` (and the alias ``mpctune.scenario``).
OLD_SCENARIO_NAMES = (
    "PaperScenario burst_mask calibrate_phi input_limits make_controller make_plant make_robot "
    "noise_std path_amplitude reference_path reference_velocity resolve_backend simulate steps "
    "time_law"
).split()
OLD_PAPER_NAMES = "PaperResult robot_parameters run_paper shared_noise seed_label".split()


def test_the_old_names_stay_importable():
    from mpctune import scenario

    assert set(OLD_SCENARIO_NAMES) <= set(scenario.__all__)
    for name in OLD_SCENARIO_NAMES:
        assert getattr(scenario, name) is getattr(paper, name), name
    for name in OLD_SCENARIO_NAMES + OLD_PAPER_NAMES:
        assert name in paper.__all__ and callable(getattr(paper, name)), name


def test_the_paper_package_imports_neither_scipy_nor_matplotlib():
    code = (
        "import sys\n"
        "import mpctune.paper, mpctune.scenario, mpctune.cli\n"
        "assert 'scipy' not in sys.modules, 'scipy'\n"
        "assert 'matplotlib' not in sys.modules, 'matplotlib'\n"
        "assert 'mpctune.reference' not in sys.modules, 'mpctune.reference'\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=False)
    assert out.returncode == 0, out.stderr


def _figures(result):
    """The paper's figures as plot_all draws them (captioned), unsaved."""
    win = plots._windows(np.asarray(result.logs["untuned"]["t"]), np.asarray(result.burst))
    figs = {
        "xy": plots._fig_xy(result.logs),
        "kinematics": plots._fig_kinematics(result.logs, win),
        "errors": plots._fig_errors(result.logs, win),
        "qy": plots._fig_qy(result.logs, win),
    }
    for fig in figs.values():
        plots._caption(fig, result.figure_caption())
        fig.draw_without_rendering()
    return figs


def test_xy_path_panels_fill_their_boxes():
    # equal aspect: the figure's height is fitted to the whole figure-eight (wider than tall),
    # no empty band above/below the panels
    full = paper.run_paper(sc.PaperScenario(phi=1e7), seeds=[0], backend=BACKEND)
    fig = _figures(full)["xy"]
    h = fig.get_figheight()
    for ax in fig.axes:
        box, drawn = ax.get_position(original=True), ax.get_position(original=False)
        assert ax.get_aspect() == 1.0
        assert (box.height - drawn.height) * h < 0.05  # no band above and below
        assert drawn.width > 0.38  # and not narrowed instead: two panels fill the width
    caption = fig._suptitle.get_window_extent()
    title = fig.axes[0].title.get_window_extent()
    assert 0 < (caption.y0 - title.y1) / fig.dpi < 0.3  # inches between caption and panels


def test_qy_legends_sit_beside_the_curves(short_result):
    fig = _figures(short_result)["qy"]
    right = [ax for ax in fig.axes if ax.get_legend() is not None]
    assert len(right) == 2
    for ax in right:
        legend = ax.get_legend().get_window_extent()
        assert legend.x0 >= ax.get_window_extent().x1  # outside the panel, to its right
        assert legend.x1 <= fig.bbox.x1  # and inside the figure


def test_every_shaded_figure_says_what_the_shading_is(short_result):
    assert short_result.burst.any()
    for name, fig in _figures(short_result).items():
        texts = [t.get_text() for ax in fig.axes if ax.get_legend() for t in ax.get_legend().texts]
        shaded = any(ax.patches for ax in fig.axes)
        assert (plots.BURST_LABEL in texts) == shaded, name
        assert shaded == (name != "xy"), name
