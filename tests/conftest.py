"""Shared test helpers: hypothesis profiles, and the Rust-vs-reference deviation ledger."""

from __future__ import annotations

import os

# Figures in the tests are drawn off-screen, whatever the machine's display (set before
# anything imports matplotlib).
os.environ.setdefault("MPLBACKEND", "Agg")

import numpy as np
import pytest
from hypothesis import settings

#: Opt-in to exploration: ``MPCTUNE_EXPLORE=1 python -m pytest`` draws new random examples
#: (and keeps hypothesis' example database); anything else, including unset, is deterministic.
EXPLORE = os.environ.get("MPCTUNE_EXPLORE", "") not in ("", "0")

# By default the property tests are derandomised (the examples are a function of the test
# alone) and no example database is read or written, so that `python -m pytest` on a fresh
# clone draws exactly what CI draws. Issue 9: a random draw once failed a fresh clone.
settings.register_profile("deterministic", derandomize=True, database=None)
settings.register_profile("explore", derandomize=False)
settings.load_profile("explore" if EXPLORE else "deterministic")


def _no_local_constants():
    """Hypothesis (6.131 on) draws, about one choice in twenty, a literal harvested from the
    source of every *local* module in ``sys.modules`` at that moment (``mpctune``'s own Python
    package, ``docs/api/griffe_new_signature.py``, the examples; test files excepted). With
    ``derandomize=True`` the draws then depend on which modules earlier tests happened to
    import and on the text of every one of them, not on the test alone: the fuzz test
    ``test_controller_and_steps`` drew different cases alone, after ``test_docs.py`` and in
    the full suite, and different cases again after any edit of ``python/mpctune``, some of
    them minutes-long steps (a robot controller at N = 500 whose constrained QP keeps
    refactoring a 2000-row working set). The deterministic profile therefore draws from
    hypothesis' own (global) constants only: the same examples in any order, subset and tree.
    Hypothesis has no setting for this; ``test_fuzz.py`` checks that it keeps working."""
    try:
        from hypothesis.internal.conjecture import providers
        from hypothesis.internal.constants_ast import Constants
    except ImportError:  # a hypothesis without local constants: nothing to switch off
        return
    if not hasattr(providers, "_get_local_constants"):
        return  # test_draws_do_not_depend_on_the_local_modules_imported says if that matters
    empty = Constants()
    providers._get_local_constants = lambda: empty
    providers.CONSTANTS_CACHE.cache.clear()


if not EXPLORE:
    _no_local_constants()

#: quantity -> largest relative deviation seen (filled by ``Deviation.close``).
TWIN_DEVIATION: dict[str, float] = {}


def relative_error(a, b):
    """``max|a − b| / max|b|`` (absolute when ``b`` is identically zero)."""
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    assert a.shape == b.shape, (a.shape, b.shape)
    if a.size == 0:
        return 0.0
    scale = float(np.max(np.abs(b)))
    err = float(np.max(np.abs(a - b)))
    return err / scale if scale > 0.0 else err


class Deviation:
    """``close(name, a, b, rtol)`` asserts and records the deviation under ``name``."""

    def __init__(self, ledger):
        self.ledger = ledger

    def close(self, name, a, b, rtol=1e-10, record=True):
        err = relative_error(a, b)
        if record:
            self.ledger[name] = max(self.ledger.get(name, 0.0), err)
        assert err <= rtol, f"{name}: relative deviation {err:.3e} > {rtol:.1e}"
        return err


@pytest.fixture(scope="session")
def twin():
    """Rust-vs-reference comparison helper; the ledger is printed at the end of the run."""
    return Deviation(TWIN_DEVIATION)


def pytest_terminal_summary(terminalreporter):
    twins = {k: v for k, v in TWIN_DEVIATION.items() if not k.startswith("oracle:")}
    oracles = {k: v for k, v in TWIN_DEVIATION.items() if k.startswith("oracle:")}
    for title, table in (
        ("largest Rust-vs-reference relative deviation", twins),
        ("largest Rust-vs-oracle relative deviation", oracles),
    ):
        if table:
            terminalreporter.section(title)
            for name in sorted(table):
                terminalreporter.write_line(f"{name:40s} {table[name]:.3e}")
