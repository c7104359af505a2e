"""``python -m mpctune.sweep``: arguments, outputs, resume, exit codes."""

from __future__ import annotations

import argparse
import subprocess
import sys

import pytest
from mpctune.sweep import cli
from mpctune.sweep.results import read_rows_csv

SMALL = [
    "--scenarios",
    "paper,model-error",
    "--settings",
    "fixed-0.01,fixed-1,precision",
    "--seeds",
    "2",
    "--duration",
    "1",
    "--workers",
    "0",
    "--progress",
    "never",
]


def test_cli_runs_writes_and_resumes(tmp_path, capsys):
    out = tmp_path / "s"
    assert cli.main(["--out", str(out), *SMALL]) == 0
    text = capsys.readouterr().out
    assert "12 run(s), 0 already done" in text
    for f in ("rows.csv", "regret.csv", "summary.csv", "report.md", "fronts.png"):
        assert (out / f).stat().st_size > 0, f
    assert (out / "front_paper.png").exists() and (out / "front_model-error.png").exists()
    rows = read_rows_csv(out / "rows.csv")
    assert len(rows) == 12 and {r["seed"] for r in rows} == {0, 1}
    assert "## Regret of the tuned settings" in (out / "report.md").read_text()
    assert cli.main(["--out", str(out), *SMALL, "--no-plots"]) == 0
    assert "0 run(s), 12 already done" in capsys.readouterr().out


def test_cli_seed0_and_list(tmp_path, capsys):
    assert cli.main(["--out", str(tmp_path), "--list"]) == 0
    text = capsys.readouterr().out
    assert "scenario  noise-drift" in text and "setting   precision-phi/0.03" in text
    out = tmp_path / "s"
    args = [*SMALL, "--seed0", "5", "--seeds", "1", "--no-plots"]
    assert cli.main(["--out", str(out), *args]) == 0
    assert {r["seed"] for r in read_rows_csv(out / "rows.csv")} == {5}


def test_cli_grid_file(tmp_path, capsys):
    p = tmp_path / "g.toml"
    p.write_text(
        'seeds = 1\nscenarios = ["fast"]\n[overrides]\nduration = 0.5\n[fixed]\nqy = [0.1, 1.0]\n'
    )
    out = tmp_path / "s"
    code = cli.main(["--out", str(out), "--grid", str(p), "--workers", "0", "--no-plots"])
    assert code == 0
    rows = read_rows_csv(out / "rows.csv")
    assert [r["setting"] for r in rows] == ["fixed-0.1", "fixed-1"]
    assert "2 run(s)" in capsys.readouterr().out


@pytest.mark.parametrize(
    ("argv", "msg"),
    [
        (["--scenarios", "paper,nope"], "scenarios: unknown ['nope']"),
        (["--settings", "nope"], "settings: unknown"),
        (["--grid", "/nonexistent/g.toml"], "No such file"),
    ],
)
def test_cli_bad_names_exit_2(tmp_path, capsys, argv, msg):
    assert cli.main(["--out", str(tmp_path), *argv]) == 2
    assert msg in capsys.readouterr().err


@pytest.mark.parametrize(
    "argv",
    [
        [],
        ["--out", "x", "--seeds", "0"],
        ["--out", "x", "--seed0", "-1"],
        ["--out", "x", "--duration", "-1"],
        ["--out", "x", "-z"],
    ],
)
def test_cli_bad_arguments_exit_2(argv, capsys):
    with pytest.raises(SystemExit) as e:
        cli.main(argv)
    assert e.value.code == 2


def test_add_arguments_and_run_for_a_subcommand(tmp_path, capsys):
    parser = argparse.ArgumentParser(prog="mpctune")
    sub = parser.add_subparsers(dest="command")
    cli.add_arguments(sub.add_parser("sweep"))
    args = parser.parse_args(["sweep", "--out", str(tmp_path), *SMALL, "--no-plots"])
    assert cli.run(args) == 0
    assert (tmp_path / "rows.csv").exists()


def test_module_help():
    cmd = [sys.executable, "-m", "mpctune.sweep", "--help"]
    r = subprocess.run(cmd, capture_output=True, text=True, check=False)
    assert r.returncode == 0
    assert "--scheduler" in r.stdout and "--grid" in r.stdout and "best fixed weight" in r.stdout


def test_require_front_fails_for_a_dominated_setting(tmp_path, capsys):
    # In 1 s of the paper scenario Qy = I is dominated by Qy = 0.01 I (more error and more
    # Δu); a fixed weight on its own front always passes.
    out = str(tmp_path / "f")
    small = [*SMALL, "--no-plots", "--scenarios", "paper", "--settings", "fixed-0.01,fixed-1"]
    assert cli.main(["--out", out, *small, "--require-front", "fixed-0.01"]) == 0
    assert "on or beyond the fixed-weight front everywhere: fixed-0.01" in capsys.readouterr().out
    assert cli.main(["--out", out, *small, "--require-front", "fixed-1,nope"]) == 3
    err = capsys.readouterr().err
    assert "dominated: fixed-1 in paper:" in err and "fixed weight(s) dominate it" in err
    assert "dominated: nope: not in the sweep" in err
