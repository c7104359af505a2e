"""The README's commands are the ones CI runs (issue 9, item 1).

CI must run the README's test command itself, not a variant with extra flags or seeds: a fresh
clone then runs what CI runs, and determinism has to come from the repository's own config.
"""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).parents[1]


def readme_section(title: str) -> str:
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    m = re.search(rf"^## {re.escape(title)}\n(.*?)(?=^## |\Z)", text, re.M | re.S)
    assert m, f"README has no section {title!r}"
    return m.group(1)


def first_command(section: str) -> str:
    m = re.search(r"```sh\n(.*?)\n```", section, re.S)
    assert m, "no ```sh block"
    return m.group(1).strip()


def ci_lines() -> list[str]:
    lines = (ROOT / ".ci" / "run").read_text(encoding="utf-8").splitlines()
    return [ln.split("#", 1)[0].strip() for ln in lines if ln.split("#", 1)[0].strip()]


def test_ci_runs_the_readmes_test_command():
    cmd = first_command(readme_section("Test"))
    assert cmd == "pip install -e '.[test]' && python -m pytest"
    install, test = (part.strip() for part in cmd.split("&&"))
    lines = ci_lines()
    assert install in lines, f".ci/run does not run {install!r}"
    assert test in lines, f".ci/run does not run {test!r}"
    assert lines.index(install) < lines.index(test)
    pytest_lines = [ln for ln in lines if "pytest" in ln and not ln.startswith("step ")]
    # Besides the test command itself, only the docstring examples of the package (issue 15:
    # `--doctest-modules python/mpctune`, a separate collection, not a variant of the suite).
    doctests = "python -m pytest --doctest-modules python/mpctune"
    others = [ln for ln in pytest_lines if ln != doctests]
    assert others == [test], f"pytest variants in .ci/run: {pytest_lines}"


def test_ci_sets_no_seed_or_profile_variables():
    text = "\n".join(ci_lines())
    for var in ("HYPOTHESIS_PROFILE", "PROPTEST_RNG_SEED", "MPCTUNE_EXPLORE", "PYTHONHASHSEED"):
        assert var not in text, f".ci/run sets {var}: determinism must come from the repo"


def test_readme_names_the_exploration_opt_in():
    section = readme_section("Test")
    assert "MPCTUNE_EXPLORE=1" in section
