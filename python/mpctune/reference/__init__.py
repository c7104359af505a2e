"""Plain NumPy/SciPy reference twin of the ``mpctune`` Rust core.

Written for clarity, to be checked line by line against DESIGN §2, and independent of
the compiled extension's code (only NumPy and SciPy are used; what it shares is read from
``mpctune._core`` so that it is written once: ``DISPERSION_FLOOR`` of the covariance filter
and the error classes ``MpctuneError``, ``ShapeError``, ``NumericalError``, which the twin
raises for the same failures as the core). The names and signatures mirror the public
``mpctune`` API, so the tests can hold the Rust core against it.

Modules, in data-flow order:

* :mod:`.model` — :class:`LinearModel` (``x⁺ = A x + B u``, ``y = C x``);
* :mod:`.robot` — :class:`MovingSlide`, the state-dependent robot model (DESIGN §3);
* :mod:`.predict` — :func:`prediction_matrices` ``Φ, G`` (and ``terminal_matrices``);
* :mod:`.solve` — :func:`solve_qr` (stacked least squares, §2.4) and
  :func:`solve_riccati` (dynamic programming, §2.5);
* :mod:`.tuning` — :class:`CovarianceTuning`, :func:`calibrate_phi`, covariance
  filter and ``Qy`` laws (§2.6);
* :mod:`.qp` — exact input limits: the condensed QP and a primal active-set method (§2.9);
* :mod:`.controller` — :class:`Controller`, the receding-horizon loop;
* :mod:`.estimate` — :class:`KalmanFilter`, output feedback (``x̂`` from ``y = C x + v``);
* :mod:`.simulate` — :func:`closed_loop`, :func:`closed_loop_many`, plant + controller +
  noise (:func:`measurement_noise`, the core's ChaCha8 draws).
"""

from ._validate import MpctuneError, NumericalError, ShapeError
from .controller import Controller
from .estimate import KalmanFilter
from .model import LinearModel
from .predict import prediction_matrices, terminal_matrices
from .robot import MovingSlide
from .simulate import closed_loop, closed_loop_many, measurement_noise
from .solve import solve_qr, solve_riccati
from .tuning import CovarianceTuning, calibrate_phi, filter_covariance, penalisation

__all__ = [
    "Controller",
    "CovarianceTuning",
    "KalmanFilter",
    "LinearModel",
    "MovingSlide",
    "MpctuneError",
    "NumericalError",
    "ShapeError",
    "calibrate_phi",
    "closed_loop",
    "closed_loop_many",
    "filter_covariance",
    "measurement_noise",
    "penalisation",
    "prediction_matrices",
    "solve_qr",
    "solve_riccati",
    "terminal_matrices",
]
