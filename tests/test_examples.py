"""The scripts under ``examples/`` run, print their numbers and, with ``--plot``, save a figure."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
NUMBER = r"[0-9.]+(?:e[+-]?[0-9]+)?"
RMS = re.compile(rf"RMS error ({NUMBER}), RMS du ({NUMBER})")
#: (script, how many "RMS error …, RMS du …" lines it prints)
SCRIPTS = [("double_integrator.py", 1), ("two_mass_spring.py", 2)]


def _run(script, *args):
    env = {**os.environ, "MPLBACKEND": "Agg"}
    return subprocess.run(
        [sys.executable, str(EXAMPLES / script), *args],
        capture_output=True,
        text=True,
        timeout=300,
        env=env,
        check=False,
    )


@pytest.mark.parametrize(("script", "lines"), SCRIPTS)
def test_example_prints_its_numbers(script, lines):
    out = _run(script)
    assert out.returncode == 0, out.stderr
    found = RMS.findall(out.stdout)
    assert len(found) == lines, out.stdout
    for e, du in found:
        assert 0.0 < float(e) < 1.0 and 0.0 < float(du) < 1e3, out.stdout
    if script == "two_mass_spring.py":  # no fixed weight around its level beats the tuning
        (e_fixed, du_fixed), (e_tuned, du_tuned) = (tuple(map(float, p)) for p in found)
        assert e_tuned < e_fixed or du_tuned < du_fixed, out.stdout
        assert "better in both: 0 of 9" in out.stdout, out.stdout


@pytest.mark.parametrize(("script", "lines"), SCRIPTS)
def test_example_saves_a_plot(script, lines, tmp_path):
    fig = tmp_path / "fig.png"
    out = _run(script, "--plot", str(fig))
    assert out.returncode == 0, out.stderr
    assert len(RMS.findall(out.stdout)) == lines
    assert fig.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


SHORT = "two_mass_spring_short.py"


def test_short_two_mass_spring_is_a_new_users_script():
    lines = (EXAMPLES / SHORT).read_text(encoding="utf-8").splitlines()
    assert len(lines) <= 25  # issue 15: "a new user's two-mass-spring script of <= 25 lines"
    text = "\n".join(lines)
    for call in ("LinearModel.from_control(", "CovarianceTuning.from_errors(", "mt.plot_run("):
        assert call in text


def test_short_two_mass_spring_saves_its_figure_where_told(tmp_path):
    out = _run(SHORT, str(tmp_path))
    assert out.returncode == 0, out.stderr
    fig = tmp_path / "two_mass_spring.png"
    m = re.search(rf"RMS error ({NUMBER}), wrote (.+)$", out.stdout.strip())
    assert m is not None, out.stdout
    # it controls: the error is under 1/4 of the do-nothing error RMS ‖w‖ = 1.24 (the set-up's
    # own guard; the level is no longer the chattering 1e4 of the slope rule, RMS Δu 25)
    w = np.tanh(3 * np.sin(np.outer(0.05 * np.arange(200), [0.3, 0.2]) + np.array([0, 1])))
    e_nothing = np.sqrt(np.mean(np.sum(w**2, axis=1)))
    assert 0.0 < float(m.group(1)) * np.sqrt(2) < 0.25 * e_nothing and Path(m.group(2)) == fig
    assert fig.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_short_two_mass_spring_writes_outside_the_repository():
    out = _run(SHORT)
    assert out.returncode == 0, out.stderr
    m = re.search(r"wrote (.+)$", out.stdout.strip())
    assert m is not None, out.stdout
    path = Path(m.group(1)).resolve()
    assert path.is_file() and EXAMPLES.parent not in path.parents
    path.unlink()
    path.parent.rmdir()


ROW = re.compile(
    r"^(full state|encoders)\s+(untuned|tuned)" + rf"\s+({NUMBER})" * 4 + "$",
    re.MULTILINE,
)


def test_robot_encoders_prints_its_table():
    """Full state vs Kalman-filtered encoders, untuned vs tuned: four rows of plausible
    numbers, and in both feedbacks the tuning cuts the peak and RMS drive force (the paper's
    claim) without more than a 1.2× RMS tracking error."""
    out = _run("robot_encoders.py")
    assert out.returncode == 0, out.stderr
    rows = {(f, c): tuple(map(float, v)) for f, c, *v in ROW.findall(out.stdout)}
    assert len(rows) == 4, out.stdout
    for e, peak, rms_u, rms_du in rows.values():
        assert 0.0 < e < 5.0 and 0.0 < rms_u <= peak < 300.0 and 0.0 < rms_du, out.stdout
    for feedback in ("full state", "encoders"):
        untuned, tuned = rows[feedback, "untuned"], rows[feedback, "tuned"]
        assert tuned[0] <= 1.2 * untuned[0], out.stdout
        assert tuned[1] < untuned[1] and tuned[2] < untuned[2], out.stdout


def test_offset_free_plants_removes_the_load_offset():
    """``examples/offset_free_plants.py``: under the load step the plain model keeps an offset on
    every output-feedback plant, the disturbance model (fixed level or tuned) next to none."""
    out = _run("offset_free_plants.py")
    assert out.returncode == 0, out.stderr
    rows = {}
    for line in out.stdout.splitlines()[1:]:
        f = line.split()
        split = 4 if f[2] == "d" else 3
        rows[f[0], f[1], " ".join(f[2:split])] = [float(v) for v in f[split:]]
    plants = {p for p, _, _ in rows}
    assert {"dc-servo", "cart-pole", "quad-tank", "quad-tank-nmp", "motor-speed"} <= plants
    for p in plants:
        plain = rows[p, "load", "plain"][3]
        assert plain > 0.01, (p, plain)  # 0.015 (motor speed) .. 0.11 of the RMS reference
        for setting in ("d fixed", "d tuned"):
            assert rows[p, "load", setting][3] < 1e-3 * plain, (
                p,
                setting,
                rows[p, "load", setting],
            )
