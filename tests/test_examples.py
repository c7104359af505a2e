"""The scripts under ``examples/`` run, print their numbers and, with ``--plot``, save a figure."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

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
    if script == "two_mass_spring.py":  # the on-line tuning beats its own level held fixed
        (e_fixed, du_fixed), (e_tuned, du_tuned) = (tuple(map(float, p)) for p in found)
        assert e_tuned < e_fixed and du_tuned < du_fixed, out.stdout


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
    assert 0.0 < float(m.group(1)) < 0.1 and Path(m.group(2)) == fig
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
