"""What ``mpctune paper`` leaves in ``--out`` (issue 9, items 2, 4 and 5).

* a run replaces the folder's results as a whole or not at all, wherever it is interrupted,
  and says truly which of the two happened;
* ``--backend reference`` runs the same experiment as the core and prints the same table;
* the results say what they are: version, robot and plant, law, seed(s), φ; a Monte-Carlo
  figure for several seeds; no NaN for a run that ends before the first burst.
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import mpctune as mt
import numpy as np
import pytest
from mpctune import cli, metrics, paper, plots
from PIL import Image

SHORT = ["--duration", "0.3"]


def run_cli(argv, capsys):
    rc = cli.main(argv)
    out = capsys.readouterr()
    return rc, out.out, out.err


def folder_state(path: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(path.iterdir())}


def check_one_complete_run(path: Path, *, law: str, seeds: int, plots_: bool = True) -> str:
    """Every file of ``path`` comes from one complete run: the expected names, one run id in
    metrics.json and in every PNG, the CSV equal to the JSON summary. Returns the run id."""
    expected = {"metrics.csv", "metrics.json"}
    if plots_:
        expected |= set(plots.FIGURES) | ({plots.MONTE_CARLO} if seeds > 1 else set())
    assert set(os.listdir(path)) == expected
    data = json.loads((path / "metrics.json").read_text(encoding="utf-8"))
    run_id = data["run_id"]
    assert data["scenario"]["law"] == law and len(data["seeds"]) == seeds
    for name in expected - {"metrics.csv", "metrics.json"}:
        with Image.open(path / name) as im:
            assert im.text["Source"] == f"mpctune paper run {run_id}", name
            assert f"law={law}" in im.text["Description"], name
    rows = list(csv.DictReader(io.StringIO((path / "metrics.csv").read_text(encoding="utf-8"))))
    for row in rows:
        st = data["summary"][row["scope"]]["tuned"][row["metric"]]
        assert float(row["tuned_mean"]) == pytest.approx(st["mean"], rel=1e-9)
    return run_id


def siblings(path: Path) -> list[str]:
    return sorted(os.listdir(path.parent))


@pytest.fixture(scope="module")
def _previous_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("previous") / "r"
    argv = ["paper", "--out", str(out), "--law", "factor", "--seeds", "2", *SHORT]
    assert cli.main(argv) == 0
    check_one_complete_run(out, law="factor", seeds=2)
    return out


@pytest.fixture
def previous(_previous_run, tmp_path, capsys):
    """A results folder from a complete earlier run (law factor, 2 seeds, with figures)."""
    capsys.readouterr()
    out = tmp_path / "r"
    shutil.copytree(_previous_run, out)
    return out, folder_state(out)


# ------------------------------------------------------------------ item 2: atomic folder
def _raise_on_call(monkeypatch, obj, name, nth):
    orig = getattr(obj, name)
    count = [0]

    def wrapper(*args, **kwargs):
        count[0] += 1
        if count[0] == nth:
            raise KeyboardInterrupt
        return orig(*args, **kwargs)

    monkeypatch.setattr(obj, name, wrapper)


@pytest.mark.parametrize(
    ("target", "name", "nth"),
    [
        (paper, "run_paper", 1),  # during the experiment
        (metrics, "write_csv", 1),  # first result file
        (metrics, "write_json", 1),
        (plots, "save_figure", 1),  # first figure
        (plots, "save_figure", 3),  # some figures written
        (plots, "save_figure", 5),  # the last (Monte-Carlo) figure
    ],
)
def test_interrupted_run_leaves_the_previous_results_intact(
    previous, capsys, monkeypatch, target, name, nth
):
    out, before = previous
    _raise_on_call(monkeypatch, target, name, nth)
    rc, _, err = run_cli(["paper", "--out", str(out), "--seeds", "2", *SHORT], capsys)
    assert rc == 130
    assert folder_state(out) == before  # byte for byte the earlier run's files
    assert "was not changed" in err and "no partial result" not in err
    assert siblings(out) == ["r"], "no staging folder left behind"


def _sigint_on_call(monkeypatch, obj, name, nth):
    """Deliver a real SIGINT to this process just before the ``nth`` call of ``obj.name``."""
    orig = getattr(obj, name)
    count = [0]

    def wrapper(*args, **kwargs):
        count[0] += 1
        if count[0] == nth:
            os.kill(os.getpid(), signal.SIGINT)
        return orig(*args, **kwargs)

    monkeypatch.setattr(obj, name, wrapper)


@pytest.mark.parametrize(
    ("target", "name", "nth"),
    [
        (os, "rename", 1),  # between "rename the old folder away" ...
        (os, "rename", 2),  # ... and "rename the new one in"
        (shutil, "rmtree", 1),  # while the old folder is removed
    ],
)
def test_ctrl_c_during_the_swap_completes_it(previous, capsys, monkeypatch, target, name, nth):
    out, before = previous
    _sigint_on_call(monkeypatch, target, name, nth)
    rc, _, err = run_cli(["paper", "--out", str(out), "--seeds", "2", *SHORT], capsys)
    assert rc == 130
    check_one_complete_run(out, law="precision", seeds=2)
    assert folder_state(out) != before
    assert "new results" in err and "complete" in err
    assert siblings(out) == ["r"], "no old or staging folder left behind"


def test_a_failing_writer_leaves_the_previous_results_intact(previous, capsys, monkeypatch):
    out, before = previous

    def full(*args, **kwargs):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(plots, "save_figure", full)
    rc, _, err = run_cli(["paper", "--out", str(out), *SHORT], capsys)
    assert rc == 1 and f"cannot write the results to {out}: No space left on device" in err
    assert ".new-" not in err  # the hidden staging folder is not what the user named
    assert folder_state(out) == before and siblings(out) == ["r"]


def test_a_complete_run_replaces_every_file(previous, capsys):
    out, _ = previous
    rc, _, _ = run_cli(["paper", "--out", str(out), *SHORT], capsys)  # one seed
    assert rc == 0
    check_one_complete_run(out, law="precision", seeds=1)  # no stale Monte-Carlo figure
    assert siblings(out) == ["r"]


def test_sigint_to_the_process_at_any_moment(previous, tmp_path):
    """The issue's scenario with a real process: Ctrl-C at several moments of a run (start-up,
    experiment, figures, swap). Each time the folder is the previous run or the new one,
    complete; never a mix."""
    out, _ = previous
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(sys.path))
    argv = [sys.executable, "-m", "mpctune", "paper", "--out", str(out), "--seeds", "2"]
    argv += ["--duration", "1.0"]
    t0 = time.perf_counter()
    proc = subprocess.run(argv, capture_output=True, text=True, timeout=300, env=env, check=False)
    full = time.perf_counter() - t0
    assert proc.returncode == 0, proc.stderr
    state = folder_state(out)
    outcomes = []
    for frac in (0.15, 0.35, 0.55, 0.7, 0.8, 0.9, 0.97):
        p = subprocess.Popen(
            argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env
        )
        time.sleep(frac * full)
        p.send_signal(signal.SIGINT)
        _, err = p.communicate(timeout=300)
        if p.returncode == 0:
            outcomes.append("finished")
            check_one_complete_run(out, law="precision", seeds=2)
        elif folder_state(out) == state:
            if p.returncode == -signal.SIGINT:
                # killed by the signal: still importing numpy (Python's own exit, a traceback),
                # or at interpreter exit after the run reported the interrupt (seen once under
                # load); either way the folder is intact and nothing claims otherwise
                assert "KeyboardInterrupt" in err or "was not changed" in err, err
            else:
                assert p.returncode == 130 and "was not changed" in err, err
            outcomes.append("intact")
        else:  # interrupted after the swap (-2: while the interpreter was exiting)
            assert p.returncode in (130, -signal.SIGINT), err
            if p.returncode == 130:
                assert "new results" in err and "complete" in err, err
            check_one_complete_run(out, law="precision", seeds=2)
            outcomes.append("new")
        state = folder_state(out)
        assert [n for n in siblings(out) if n != "r"] == [], siblings(out)
    print("outcomes", outcomes)


# ------------------------------------------------------------------ item 4: same experiment
def _table(stdout: str) -> str:
    return stdout.split("wall time", 1)[0]


def test_reference_backend_prints_the_rust_table(tmp_path, capsys):
    argv = ["paper", "--no-plots", "--duration", "0.6", "--seeds", "2", "--seed0", "4"]
    rc, rust_out, _ = run_cli([*argv, "--out", str(tmp_path / "rust")], capsys)
    assert rc == 0
    rc, ref_out, _ = run_cli(
        [*argv, "--out", str(tmp_path / "ref"), "--backend", "reference"], capsys
    )
    assert rc == 0
    assert _table(ref_out) == _table(rust_out)
    a = json.loads((tmp_path / "rust" / "metrics.json").read_text(encoding="utf-8"))
    b = json.loads((tmp_path / "ref" / "metrics.json").read_text(encoding="utf-8"))
    assert b["phi"] == pytest.approx(a["phi"], rel=1e-9)
    for ra, rb in zip(a["per_seed"], b["per_seed"], strict=True):
        for scope in ra:
            if scope == "seed":
                continue
            for setting in ra[scope]:
                for m, v in ra[scope][setting].items():
                    assert rb[scope][setting][m] == pytest.approx(v, rel=1e-9), (scope, m)


def test_reference_backend_gets_the_cores_noise():
    s = paper.PaperScenario(duration=0.2, phi=1e7)
    (log,) = paper.simulate(
        s,
        paper.make_controller(s, True, backend="reference"),
        [3],
        backend=paper.shared_noise(paper.resolve_backend("reference")),
    )
    expected = mt.measurement_noise(paper.noise_std(s), 3)
    np.testing.assert_array_equal(log["x_meas"], log["x"][:-1] + expected)


# ------------------------------------------------------------------ item 5: self-describing
def test_metrics_json_says_what_was_run(tmp_path, capsys):
    rc, _, _ = run_cli(["paper", "--out", str(tmp_path / "r"), "--no-plots", *SHORT], capsys)
    assert rc == 0
    data = json.loads((tmp_path / "r" / "metrics.json").read_text(encoding="utf-8"))
    assert data["mpctune_version"] == mt.__version__
    robot = mt.MovingSlide()
    for key in ("robot", "plant"):
        params = data["scenario"][key]
        assert params["link_length"] == robot.link_length
        assert params["force_limit"] == robot.force_limit
        assert np.array_equal(params["joints"], robot.joints)
        assert set(params) == set(paper.robot_parameters(robot))
    # the parameters written rebuild the same robot
    again = mt.MovingSlide(**data["scenario"]["robot"])
    assert np.array_equal(again.joints, robot.joints)


def test_figures_name_law_seed_phi_and_version(tmp_path, capsys):
    out = tmp_path / "r"
    rc, _, _ = run_cli(
        ["paper", "--out", str(out), "--law", "factor", "--seeds", "3", "--seed0", "7", *SHORT],
        capsys,
    )
    assert rc == 0
    data = json.loads((out / "metrics.json").read_text(encoding="utf-8"))
    for name in (*plots.FIGURES, plots.MONTE_CARLO):
        with Image.open(out / name) as im:
            text = im.text["Description"]
        assert "law=factor" in text and f"mpctune {mt.__version__}" in text
        assert f"phi={data['phi']:.6g}" in text
        assert "seeds=7..9" in text and "showing seed 7 (the first of 3)" in text


def test_caption_is_drawn_on_the_figure():
    r = paper.run_paper(paper.PaperScenario(duration=0.3), [0])
    fig = plots.errors_figure(r.logs, r.burst, caption=r.figure_caption())
    assert fig._suptitle is not None and fig._suptitle.get_text() == r.figure_caption()
    assert "seed=0" in r.figure_caption() and "showing seed 0" in r.figure_caption()


def test_monte_carlo_figure_shows_every_seeds_ratio(tmp_path):
    r = paper.run_paper(paper.PaperScenario(duration=0.3), [0, 1, 2])
    fig = plots.monte_carlo_figure(r.per_seed, caption="x")
    ax = fig.axes[0]
    dots = [ln for ln in ax.lines if ln.get_linestyle() == "None"]
    assert len(dots) == len(metrics.METRICS)
    for ln, m in zip(dots, metrics.METRICS, strict=True):
        expected = sorted(res["overall"]["ratio"][m] for res in r.per_seed)
        assert sorted(ln.get_ydata()) == pytest.approx(expected)
    with pytest.raises(ValueError, match="per_seed"):
        plots.monte_carlo_figure(r.per_seed[:1])


def test_run_before_the_first_burst_says_so_and_writes_no_nan(tmp_path, capsys):
    out = tmp_path / "r"
    rc, text, _ = run_cli(["paper", "--out", str(out), "--no-plots", "--duration", "0.1"], capsys)
    assert rc == 0
    assert "no burst window within the simulated 0.1 s" in text
    assert "nan" not in text.lower()
    raw = (out / "metrics.json").read_text(encoding="utf-8")
    data = json.loads(raw)
    assert "burst" not in data["summary"] and data["burst_steps"] == 0
    assert all("burst" not in r for r in data["per_seed"])
    assert "NaN" not in raw and "no burst window" in data["notes"][0]

    def no_null(obj, where="summary"):
        if isinstance(obj, dict):
            for k, v in obj.items():
                no_null(v, f"{where}.{k}")
        else:
            assert obj is not None and math.isfinite(obj), where

    no_null(data["summary"])
    csv_text = (out / "metrics.csv").read_text(encoding="utf-8")
    assert "burst" not in csv_text and "nan" not in csv_text.lower()


def test_readme_figure_is_legible():
    """docs/errors_controls.png is rendered at a resolution whose text can be read (the old
    copy was 60 dpi, 720 × 600 px)."""
    png = Path(__file__).parents[1] / "docs" / "errors_controls.png"
    with Image.open(png) as im:
        w, h = im.size
        dpi = im.info.get("dpi", (0, 0))[0]
        desc = im.text.get("Description", "")
    assert w >= 1400 and h >= 1100 and dpi >= 100, (w, h, dpi)
    assert "law=precision" in desc and "seed=0" in desc


def test_a_ctrl_c_inside_a_compiled_module_import_is_an_interrupt(previous, capsys, monkeypatch):
    # Seen in CI: SIGINT during matplotlib's pybind11 module initialisation surfaces as
    # ImportError("initialization failed"). With a Ctrl-C recorded it is an interrupt (exit 130,
    # the true message, folder unchanged); without one it stays an error (exit 1).
    out, before = previous

    def interrupted_import(*args, **kwargs):
        cli._INTERRUPTS.append(signal.SIGINT)
        raise ImportError("initialization failed")

    monkeypatch.setattr(plots, "plot_all", interrupted_import)
    rc, _, err = run_cli(["paper", "--out", str(out), *SHORT], capsys)
    assert rc == 130 and "was not changed" in err, err
    assert folder_state(out) == before and siblings(out) == ["r"]

    def broken_import(*args, **kwargs):
        raise ImportError("initialization failed")

    monkeypatch.setattr(plots, "plot_all", broken_import)
    rc, _, err = run_cli(["paper", "--out", str(out), *SHORT], capsys)
    assert rc == 1 and "error: initialization failed" in err, err
    assert folder_state(out) == before
