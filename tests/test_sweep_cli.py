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


# ------------------------------------------------------------ issue 27: parity with `paper`
ONE = [
    "--scenarios",
    "paper",
    "--settings",
    "fixed-1",
    "--seeds",
    "1",
    "--duration",
    "0.2",
    "--workers",
    "0",
    "--progress",
    "never",
    "--no-plots",
]


@pytest.fixture
def no_sweep(monkeypatch):
    """Fail the test if a refused --out still starts the sweep."""
    from mpctune.sweep import engine

    def refuse(*args, **kwargs):
        raise AssertionError("run_sweep was called although --out is unusable")

    monkeypatch.setattr(engine, "run_sweep", refuse)


def test_out_naming_a_file_is_refused_in_words(tmp_path, capsys, no_sweep):
    f = tmp_path / "afile"
    f.write_text("mine", encoding="utf-8")
    assert cli.main(["--out", str(f), *ONE]) == 1
    err = capsys.readouterr().err
    assert f"--out {f}: is a file, not a folder" in err and "Errno" not in err
    assert f.read_text(encoding="utf-8") == "mine"


def test_out_below_a_file_is_refused_in_words(tmp_path, capsys, no_sweep):
    f = tmp_path / "afile"
    f.write_text("mine", encoding="utf-8")
    assert cli.main(["--out", str(f / "s"), *ONE]) == 1
    err = capsys.readouterr().err
    assert f"{f} is a file, not a folder" in err and "Errno" not in err


@pytest.mark.parametrize("extra", ["notes.txt", "metrics.json", "parts/notes.txt"])
def test_folder_with_unrelated_files_is_refused(tmp_path, capsys, no_sweep, extra):
    out = tmp_path / "s"
    (out / "parts").mkdir(parents=True)
    (out / extra).write_text("mine", encoding="utf-8")
    before = sorted(p.relative_to(out).as_posix() for p in out.rglob("*"))
    assert cli.main(["--out", str(out), *ONE]) == 1
    err = capsys.readouterr().err
    assert f"not a sweep's ({extra})" in err and "choose a new or empty folder" in err
    assert sorted(p.relative_to(out).as_posix() for p in out.rglob("*")) == before


def test_read_only_folder_is_refused(tmp_path, capsys, no_sweep):
    out = tmp_path / "s"
    out.mkdir()
    out.chmod(0o555)
    try:
        assert cli.main(["--out", str(out), *ONE]) == 1
    finally:
        out.chmod(0o755)
    assert f"--out {out}: the folder is read-only" in capsys.readouterr().err


def test_a_paper_folder_and_a_sweep_folder_refuse_each_other(tmp_path, capsys):
    from mpctune import cli as main_cli

    paper = tmp_path / "p"
    assert main_cli.main(["paper", "--out", str(paper), "--no-plots", "--duration", "0.2"]) == 0
    assert cli.main(["--out", str(paper), *ONE]) == 1
    assert "not a sweep's (metrics.csv, metrics.json)" in capsys.readouterr().err
    sweep = tmp_path / "s"
    assert cli.main(["--out", str(sweep), *ONE]) == 0
    assert main_cli.main(["paper", "--out", str(sweep), "--no-plots"]) == 1
    assert "not mpctune results" in capsys.readouterr().err


def test_own_folder_with_leftover_temporary_files_resumes(tmp_path, capsys):
    out = tmp_path / "s"
    assert cli.main(["--out", str(out), *ONE]) == 0
    # what a killed process can leave: atomic_write's temporaries (.NAME.XXXXXXXX.tmp)
    (out / ".rows.csv.ab12cd34.tmp").write_text("half", encoding="utf-8")
    (out / "parts" / ".0123456789abcdef0123.json.zz99yy88.tmp").write_text("{", encoding="utf-8")
    capsys.readouterr()
    assert cli.main(["--out", str(out), *ONE]) == 0
    assert "0 run(s), 1 already done" in capsys.readouterr().out


def test_screen_shows_a_summary_and_names_every_file_written(tmp_path, capsys):
    out = tmp_path / "s"
    assert cli.main(["--out", str(out), *SMALL]) == 0
    text = capsys.readouterr().out
    assert len(text.splitlines()) <= 9  # the report (70 lines) stays in report.md
    assert "## " not in text and "|" not in text
    assert "precision" in text and "robust fixed weight: fixed-" in text
    wrote = next(line for line in text.splitlines() if line.startswith("wrote "))
    written = sorted(p.name for p in out.iterdir() if p.is_file())
    tables = ["rows.csv", "regret.csv", "summary.csv", "report.md"]
    assert written == sorted([*tables, "front_paper.png", "front_model-error.png", "fronts.png"])
    for name in written:
        assert name in wrote, name


def test_list_needs_no_out(capsys):
    assert cli.main(["--list"]) == 0
    assert "scenario  paper" in capsys.readouterr().out
    with pytest.raises(SystemExit) as e:
        cli.main(["--scenarios", "paper"])
    assert e.value.code == 2
    assert "--out (except with --list)" in capsys.readouterr().err


def test_list_needs_no_out_as_a_subcommand(capsys):
    from mpctune import cli as main_cli

    assert main_cli.main(["sweep", "--list"]) == 0
    assert "setting   precision" in capsys.readouterr().out
    with pytest.raises(SystemExit) as e:
        main_cli.main(["sweep"])
    assert e.value.code == 2


def _interrupt_on_task(monkeypatch, nth):
    """The ``nth`` task (0-based) of a sweep raises KeyboardInterrupt instead of running."""
    from mpctune.sweep import engine

    calls = []
    real = engine.run_task

    def task(t):
        calls.append(t)
        if len(calls) > nth:
            raise KeyboardInterrupt
        return real(t)

    monkeypatch.setattr(engine, "run_task", task)


def test_interrupt_before_the_first_cell_writes_nothing_and_says_so(tmp_path, capsys, monkeypatch):
    _interrupt_on_task(monkeypatch, 0)
    out = tmp_path / "new" / "s"
    assert cli.main(["--out", str(out), *SMALL]) == 130
    err = capsys.readouterr().err
    assert "before the first cell finished; nothing was written" in err
    assert "parts" not in err and not out.exists()


def test_interrupt_before_the_first_cell_in_an_empty_folder(tmp_path, capsys, monkeypatch):
    _interrupt_on_task(monkeypatch, 0)
    out = tmp_path / "s"
    out.mkdir()
    assert cli.main(["--out", str(out), *SMALL]) == 130
    err = capsys.readouterr().err
    assert f"before the first cell finished; no cell of this sweep is kept in {out}" in err
    assert list(out.iterdir()) == []  # the parts folder made by the run is gone again


def test_interrupt_after_a_task_keeps_its_cells_and_resumes(tmp_path, capsys, monkeypatch):
    _interrupt_on_task(monkeypatch, 1)  # the first task (one scenario × setting, 2 seeds) ran
    out = tmp_path / "s"
    assert cli.main(["--out", str(out), *SMALL]) == 130
    err = capsys.readouterr().err
    assert f"2 of the 12 cells are finished and kept in {out / 'parts'}" in err
    assert len(list((out / "parts").glob("*.json"))) == 1
    monkeypatch.undo()
    assert cli.main(["--out", str(out), *SMALL, "--no-plots"]) == 0
    assert "10 run(s), 2 already done" in capsys.readouterr().out


def test_interrupt_while_writing_the_tables_says_all_cells_are_kept(tmp_path, capsys, monkeypatch):
    from mpctune.sweep import report

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(report, "write_tables", interrupted)
    out = tmp_path / "s"
    assert cli.main(["--out", str(out), *ONE]) == 130
    assert "after every cell had finished (1 kept in" in capsys.readouterr().err
    monkeypatch.undo()
    assert cli.main(["--out", str(out), *ONE]) == 0
    assert "0 run(s), 1 already done" in capsys.readouterr().out
