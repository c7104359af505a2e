"""mpctune: Model Predictive Control whose output penalisation tunes itself on line.

After K. Belda, "On-line Parameter Tuning of Model Predictive Control": the output weight
``Qy`` is read as the inverse of the output covariance, which is estimated every step from the
model's one-step prediction error and filtered with exponential forgetting.

The compiled core (Rust, faer, nalgebra) is re-exported here; :mod:`mpctune.reference` is its
plain NumPy/SciPy twin with the same names and signatures.
"""

from mpctune import reference
from mpctune._core import (
    DISPERSION_FLOOR,
    FORMAT_VERSION,
    Controller,
    CovarianceTuning,
    LinearModel,
    MovingSlide,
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
    "__version__",
    "calibrate_phi",
    "closed_loop",
    "closed_loop_many",
    "measurement_noise",
    "reference",
]
