"""Measurement noise of the paper's experiment: nominal, with ×``burst_gain`` windows.

* :func:`burst_mask` — the steps inside a burst window;
* :func:`noise_std` — the standard deviation per step and measured state;
* :func:`shared_noise` — one seed's noise drawn once, by the core, for every backend.
"""

from __future__ import annotations

import copy
from types import ModuleType

import numpy as np

from .scenario import PaperScenario, steps

__all__ = ["burst_mask", "noise_std", "shared_noise"]


def burst_mask(s: PaperScenario) -> np.ndarray:
    """Boolean ``(T,)``: step ``k`` lies in a burst window ``[t0, t0 + burst_length)``.

    Windows are mapped to whole steps, ``k ∈ [round(t0/ts), round(t0/ts) +
    round(burst_length/ts))``, so that ``t_k = k·ts`` rounding never shifts an edge.

    Parameters
    ----------
    s : PaperScenario

    Returns
    -------
    ndarray of bool, shape (T,)

    Examples
    --------
    >>> import numpy as np
    >>> from mpctune.paper import PaperScenario, burst_mask
    >>> m = burst_mask(PaperScenario(duration=5.0))
    >>> np.flatnonzero(m)[[0, -1]].tolist(), int(m.sum())  # [4, 4.4) s
    ([200, 219], 20)
    """
    t_len = steps(s)
    mask = np.zeros(t_len, dtype=bool)
    n_len = round(s.burst_length / s.ts)
    for t0 in s.burst_starts:
        k0 = round(t0 / s.ts)
        mask[max(k0, 0) : max(min(k0 + n_len, t_len), 0)] = True
    return mask


def noise_std(s: PaperScenario, *, bursts: bool = True) -> np.ndarray:
    """Measurement-noise standard deviation per step, ``(T, 6)``.

    ``noise_sigma`` everywhere, times ``burst_gain`` inside :func:`burst_mask` (unless
    ``bursts=False``: the nominal noise used by :func:`calibrate_phi`).

    Parameters
    ----------
    s : PaperScenario
    bursts : bool
        Apply the burst gain (default True).

    Returns
    -------
    ndarray, shape (T, 6)

    Examples
    --------
    >>> from mpctune.paper import PaperScenario, noise_std
    >>> std = noise_std(PaperScenario(duration=5.0))
    >>> calm = noise_std(PaperScenario(duration=5.0), bursts=False)
    >>> float(std[0, 0]), float(std[200, 0]), float(calm[200, 0])  # step 200: t = 4 s, a burst
    (0.0002, 0.002, 0.0002)
    """
    std = np.tile(np.asarray(s.noise_sigma, dtype=float), (steps(s), 1))
    if bursts:
        std[burst_mask(s)] *= s.burst_gain
    return std


def shared_noise(be: ModuleType) -> ModuleType:
    """``be`` itself if it draws its own seeded noise (``closed_loop_many``), else a copy of it
    whose ``closed_loop_many`` feeds ``closed_loop`` the core's noise.

    Issue 9: the NumPy twin used to draw its noise with NumPy's generator, so that
    ``--backend reference`` ran another experiment than the core (different noise, other
    numbers), which looked like a broken core. Now the noise of a seed is drawn once, by
    :func:`mpctune.measurement_noise` (the ChaCha8 stream ``closed_loop_many`` uses), and the
    same samples go to both backends. Each seed runs on a deep copy of the controller, as the
    core's ``closed_loop_many`` runs on a clone and leaves the caller's controller untouched.

    Parameters
    ----------
    be : module
        A backend (see :func:`resolve_backend`).

    Returns
    -------
    module

    Examples
    --------
    >>> import mpctune as mt
    >>> from mpctune.paper import shared_noise
    >>> shared_noise(mt) is mt, hasattr(shared_noise(mt.reference), "closed_loop_many")
    (True, True)
    """
    if hasattr(be, "closed_loop_many"):
        return be
    from .. import _core

    def closed_loop_many(plant, controller, reference, noise_std, seeds, *, x0=None, substeps=10):
        std = np.asarray(noise_std, dtype=float)
        logs = []
        for seed in seeds:
            noise = _core.measurement_noise(std, int(seed))
            ctrl = copy.deepcopy(controller)
            logs.append(be.closed_loop(plant, ctrl, reference, noise, x0=x0, substeps=substeps))
        return logs

    mod = ModuleType(f"{be.__name__}+core_noise", be.__doc__)
    mod.__dict__.update({k: v for k, v in vars(be).items() if not k.startswith("__")})
    mod.closed_loop_many = closed_loop_many  # type: ignore[attr-defined]
    return mod
