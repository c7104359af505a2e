"""mpctune: Model Predictive Control whose output penalisation tunes itself on line.

After K. Belda, "On-line Parameter Tuning of Model Predictive Control": the output weight
``Qy`` is read as the inverse of the output covariance, which is estimated every step from the
model's one-step prediction error and filtered with exponential forgetting.

The compiled core (Rust, faer, nalgebra) is re-exported here; :mod:`mpctune.reference` is its
plain NumPy/SciPy twin with the same names and signatures, imported on first use (so that
``import mpctune`` does not import SciPy).

A rejected call raises a ``ValueError``; the core's errors are subclasses of their kind, raised
alike by the twin: :class:`ShapeError` (an array of the wrong shape), :class:`NumericalError`
(a singular, ill-conditioned or non-finite intermediate result, e.g. the Riccati conditioning
limit), both :class:`MpctuneError`, the base of every other core error.

:func:`plot_run` (from :mod:`mpctune.plots`, imported on first use with matplotlib) draws the
log of any closed-loop run.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

from mpctune._core import (
    DISPERSION_FLOOR,
    FORMAT_VERSION,
    Controller,
    CovarianceTuning,
    LinearModel,
    MovingSlide,
    MpctuneError,
    NumericalError,
    ShapeError,
    __version__,
    calibrate_phi,
    closed_loop,
    closed_loop_many,
    measurement_noise,
)

__all__ = [
    "DISPERSION_FLOOR",
    "FORMAT_VERSION",
    "Controller",
    "CovarianceTuning",
    "LinearModel",
    "MovingSlide",
    "MpctuneError",
    "NumericalError",
    "ShapeError",
    "__version__",
    "calibrate_phi",
    "closed_loop",
    "closed_loop_many",
    "measurement_noise",
    "plot_run",
    "reference",
]

if TYPE_CHECKING:
    from mpctune import reference
    from mpctune.plots import plot_run


def __getattr__(name: str) -> Any:
    """Import :mod:`mpctune.reference` (NumPy/SciPy) or :func:`mpctune.plots.plot_run`
    (matplotlib) on first access (PEP 562): ``import mpctune`` imports neither."""
    if name == "reference":
        return importlib.import_module("mpctune.reference")
    if name == "plot_run":
        return importlib.import_module("mpctune.plots").plot_run
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
