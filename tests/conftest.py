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
