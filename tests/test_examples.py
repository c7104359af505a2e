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
