"""Outside QP oracles shared by the constrained tests (not a test module)."""

from __future__ import annotations

import daqp
import numpy as np


def daqp_solve(h, q, rows, lo, hi):
    """DAQP 0.11 (dual active set) on ``min ½ zᵀ h z + qᵀz`` s.t. ``lo ≤ rows z ≤ hi``.

    Infinite sides are passed as ``±1e30``. With more sides than ``rows`` has rows, the first
    ``len(hi) − len(rows)`` are DAQP's simple bounds on ``z`` itself. Returns ``(z, flag)``,
    ``flag`` DAQP's exit flag (1: solved).
    """
    big = 1e30
    x, _, flag, _ = daqp.solve(
        np.ascontiguousarray(h),
        np.ascontiguousarray(q),
        np.ascontiguousarray(rows),
        np.ascontiguousarray(np.where(np.isfinite(hi), hi, big)),
        np.ascontiguousarray(np.where(np.isfinite(lo), lo, -big)),
        np.zeros(len(hi), dtype=np.intc),
    )
    return x, flag
