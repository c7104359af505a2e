"""Shared test helpers: the Rust-vs-reference deviation ledger of the twin tests."""

from __future__ import annotations

import os

import numpy as np
import pytest
from hypothesis import settings

# `HYPOTHESIS_PROFILE=ci` (set by .ci/run) derandomises the property tests so that CI is
# reproducible; without it every run explores new examples.
settings.register_profile("ci", derandomize=True, database=None)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "default"))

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
