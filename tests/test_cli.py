"""The command line's surface (issue 9, items 3 and 6): program name, --version, help text,
the one-seed table, the optional ``sweep`` sub-command, and ``--out`` checked before any work."""

from __future__ import annotations

import argparse
import os
import stat
import subprocess
import sys
import types

import mpctune as mt
import pytest
from mpctune import cli, paper


def run_cli(argv, capsys):
    """``cli.main(argv)`` -> (exit code, stdout, stderr); argparse exits become codes."""
    try:
        rc = cli.main(argv)
    except SystemExit as exc:
        rc = exc.code
    out = capsys.readouterr()
    return rc, out.out, out.err


@pytest.fixture
def no_experiment(monkeypatch):
    """Fail the test if the experiment is started: a folder error must come before it."""

    def refuse(*args, **kwargs):
        raise AssertionError("run_paper was called although --out is unusable")

    monkeypatch.setattr(paper, "run_paper", refuse)


# ------------------------------------------------------------------ item 6
def test_usage_names_the_program_as_called(capsys):
    rc, out, _ = run_cli(["--help"], capsys)
    assert rc == 0 and out.startswith("usage: mpctune ")
    proc = subprocess.run(
        [sys.executable, "-m", "mpctune", "--help"],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert proc.returncode == 0 and proc.stdout.startswith("usage: python -m mpctune ")


def test_version(capsys):
    rc, out, _ = run_cli(["--version"], capsys)
    assert rc == 0 and out.strip() == f"mpctune {mt.__version__}"


def test_help_shows_no_meaningless_defaults(capsys):
    rc, out, _ = run_cli(["paper", "--help"], capsys)
    assert rc == 0
    assert "(default: None)" not in out and "(default: False)" not in out
    assert "(default: 1)" in out and "(default: precision)" in out  # real defaults stay
    assert "results folder (required;" in out


def test_one_seed_prints_single_values(tmp_path, capsys):
    rc, out, _ = run_cli(
        ["paper", "--out", str(tmp_path / "r"), "--no-plots", "--duration", "0.3"], capsys
    )
    assert rc == 0
    assert "seed=0" in out and "seeds=" not in out
    table = out.split("tuned/untuned", 1)[1].split("wall time", 1)[0]
    assert "±" not in table and "median ratio" not in out
    assert "one seed" in out


def test_several_seeds_print_mean_and_sd(tmp_path, capsys):
    rc, out, _ = run_cli(
        ["paper", "--out", str(tmp_path / "r"), "--no-plots", "--duration", "0.3", "--seeds", "2"],
        capsys,
    )
    assert rc == 0 and "seeds=0..1" in out and " ± " in out and "median ratio" in out


@pytest.mark.parametrize("duration", ["0.02", "0.01"])
def test_duration_shorter_than_two_steps_is_a_bad_argument(duration, capsys):
    rc, _, err = run_cli(["paper", "--out", "x", "--duration", duration], capsys)
    assert rc == 2 and "--duration" in err and "2 steps" in err


# ------------------------------------------------------------------ sweep sub-command
def _fake_sweep(calls):
    mod = types.ModuleType("mpctune.sweep.cli")
    mod.__doc__ = "Sweep a parameter.\n\nLonger text."

    def add_arguments(parser: argparse.ArgumentParser) -> None:
        parser.add_argument("--points", type=int, default=3)

    def run(args: argparse.Namespace) -> int:
        calls.append(args.points)
        return 7

    mod.add_arguments = add_arguments
    mod.run = run
    return mod


def test_sweep_is_registered_from_its_module(monkeypatch, capsys):
    calls = []
    pkg = types.ModuleType("mpctune.sweep")
    pkg.__path__ = []
    monkeypatch.setitem(sys.modules, "mpctune.sweep", pkg)
    monkeypatch.setitem(sys.modules, "mpctune.sweep.cli", _fake_sweep(calls))
    rc, out, _ = run_cli(["--help"], capsys)
    assert rc == 0 and "sweep" in out and "Sweep a parameter." in out
    assert cli.main(["sweep", "--points", "5"]) == 7 and calls == [5]
    assert cli.main(["sweep"]) == 7 and calls == [5, 3]


def test_without_the_sweep_module_there_is_no_sweep_command(monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "mpctune.sweep", None)  # import fails: not installed
    monkeypatch.setitem(sys.modules, "mpctune.sweep.cli", None)  # even if imported before
    rc, out, _ = run_cli(["--help"], capsys)
    assert rc == 0 and "paper" in out and "sweep" not in out
    rc, _, err = run_cli(["sweep"], capsys)
    assert rc == 2 and "invalid choice: 'sweep'" in err


def test_a_broken_sweep_module_is_not_hidden(monkeypatch):
    pkg = types.ModuleType("mpctune.sweep")
    pkg.__path__ = []
    monkeypatch.setitem(sys.modules, "mpctune.sweep", pkg)
    monkeypatch.delitem(sys.modules, "mpctune.sweep.cli", raising=False)

    def broken(name, *args, **kwargs):
        if name == "mpctune.sweep.cli":
            raise ModuleNotFoundError("No module named 'nonexistent_dep'", name="nonexistent_dep")
        return orig(name, *args, **kwargs)

    orig = cli.importlib.import_module
    monkeypatch.setattr(cli.importlib, "import_module", broken)
    with pytest.raises(ModuleNotFoundError, match="nonexistent_dep"):
        cli.build_parser()


# ------------------------------------------------------------------ item 3: --out first
def test_out_naming_a_file_fails_first_in_words(tmp_path, capsys, no_experiment):
    f = tmp_path / "results"
    f.write_text("not a folder", encoding="utf-8")
    rc, _, err = run_cli(["paper", "--out", str(f), "--no-plots"], capsys)
    assert rc == 1
    assert f"--out {f}: is a file, not a folder" in err and "Errno" not in err
    assert f.read_text(encoding="utf-8") == "not a folder"
    assert sorted(os.listdir(tmp_path)) == ["results"]


def test_out_below_a_file_fails_first_in_words(tmp_path, capsys, no_experiment):
    f = tmp_path / "afile"
    f.write_text("x", encoding="utf-8")
    rc, _, err = run_cli(["paper", "--out", str(f / "sub" / "r"), "--no-plots"], capsys)
    assert rc == 1 and f"{f} is a file, not a folder" in err and "Errno" not in err


def _read_only(path):
    path.chmod(stat.S_IRUSR | stat.S_IXUSR | stat.S_IRGRP | stat.S_IXGRP)


def test_read_only_out_fails_first_naming_it(tmp_path, capsys, no_experiment):
    out = tmp_path / "r"
    out.mkdir()
    (out / "metrics.csv").write_text("old", encoding="utf-8")
    _read_only(out)
    try:
        rc, _, err = run_cli(["paper", "--out", str(out), "--no-plots"], capsys)
    finally:
        out.chmod(0o755)
    assert rc == 1 and f"--out {out}: the folder is read-only" in err
    assert ".tmp" not in err and "Errno" not in err
    assert os.listdir(out) == ["metrics.csv"] and sorted(os.listdir(tmp_path)) == ["r"]


def test_read_only_parent_fails_first_naming_it(tmp_path, capsys, no_experiment):
    parent = tmp_path / "locked"
    parent.mkdir()
    _read_only(parent)
    try:
        rc, _, err = run_cli(["paper", "--out", str(parent / "r"), "--no-plots"], capsys)
    finally:
        parent.chmod(0o755)
    assert rc == 1 and f"in {parent}: that folder is read-only" in err
    assert os.listdir(parent) == []


def test_folder_with_other_files_is_not_replaced(tmp_path, capsys, no_experiment):
    out = tmp_path / "r"
    out.mkdir()
    (out / "notes.txt").write_text("mine", encoding="utf-8")
    (out / "metrics.json").write_text("{}", encoding="utf-8")
    rc, _, err = run_cli(["paper", "--out", str(out), "--no-plots"], capsys)
    assert rc == 1 and "not mpctune results (notes.txt)" in err
    assert sorted(os.listdir(out)) == ["metrics.json", "notes.txt"]


def test_check_output_folder_accepts_new_empty_and_result_folders(tmp_path):
    assert cli.check_output_folder(tmp_path / "new" / "deeper") == tmp_path / "new" / "deeper"
    assert not (tmp_path / "new").exists()  # checking creates nothing
    (tmp_path / "old").mkdir()
    (tmp_path / "old" / "metrics.csv").write_text("x", encoding="utf-8")
    assert cli.check_output_folder(tmp_path / "old") == tmp_path / "old"


def test_out_naming_the_current_folder_is_refused(tmp_path, capsys, monkeypatch, no_experiment):
    (tmp_path / "r").mkdir()
    monkeypatch.chdir(tmp_path / "r")
    for out in (".", str(tmp_path)):
        rc, _, err = run_cli(["paper", "--out", out, "--no-plots"], capsys)
        assert rc == 1 and f"--out {out}: is the current folder or contains it" in err
    assert sorted(os.listdir(tmp_path)) == ["r"]
