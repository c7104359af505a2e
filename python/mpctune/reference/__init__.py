"""Plain NumPy/SciPy reference twin of the ``mpctune`` Rust core.

Written for clarity, to be checked line by line against DESIGN §2, and independent of
the compiled extension's code (only NumPy and SciPy compute; what it shares is read from
``mpctune._core`` so that it is written once: the core's constants — tolerances and limits
such as ``DISPERSION_FLOOR``, ``SYM_TOL``, ``MAX_STAGE_CONDITION``, the robot's ``WORKSPACE``,
``REACH_MARGIN`` and ``MAX_LENGTH``, ``MovingSlide.DEFAULTS`` — and the error classes
``MpctuneError``, ``ShapeError``, ``NumericalError``, which the twin raises, like ``TypeError``,
for the same failures as the core; ``tests/test_parity.py`` holds the two to one table). The
names, signatures and attributes mirror the public ``mpctune`` API, so the tests can hold the
Rust core against it.

Modules, in data-flow order:

* :mod:`.model` — :class:`LinearModel` (``x⁺ = A x + B u``, ``y = C x``);
* :mod:`.robot` — :class:`MovingSlide`, the state-dependent robot model (DESIGN §3);
* :mod:`.predict` — :func:`prediction_matrices` ``Φ, G`` (and ``terminal_matrices``);
* :mod:`.solve` — :func:`solve_qr` (stacked least squares, §2.4) and
  :func:`solve_riccati` (dynamic programming, §2.5);
* :mod:`.tuning` — :class:`CovarianceTuning`, :func:`calibrate_phi`, covariance
  filter and ``Qy`` laws (§2.6);
* :mod:`.qp` — exact input limits, output/state bounds and a control horizon: the condensed QP
  and a primal active-set method, softened when the bounds are infeasible (§2.9, §2.12);
* :mod:`.controller` — :class:`Controller`, the receding-horizon loop (with the steady-state
  targets of offset-free tracking, :func:`steady_state_target`, DESIGN §2.11);
* :mod:`.estimate` — :class:`KalmanFilter`, output feedback (``x̂`` from ``y = C x + v``);
* :mod:`.simulate` — :func:`closed_loop`, :func:`closed_loop_many`, plant + controller +
  noise (:func:`measurement_noise`, the core's ChaCha8 draws).
"""

from mpctune._core import (
    BRANCH,
    DEFAULT_POWER_EXPONENT,
    DEFAULT_SUBSTEPS,
    DISPERSION_FLOOR,
    FORMAT_VERSION,
    MAX_EXPONENT,
    MAX_LENGTH,
    MAX_MODEL_DIM,
    MAX_QP_ITER_PER_VARIABLE,
    MAX_STAGE_CONDITION,
    MAX_SUBSTEPS,
    MAX_THREADS,
    MAX_WORKSPACE_ELEMENTS,
    REACH_MARGIN,
    SOFT_WEIGHT,
    SYM_TOL,
    SYMMETRY_TOL,
    WORKSPACE,
)

from ._validate import MpctuneError, NumericalError, ShapeError
from .controller import TARGET_RANK_TOL, Controller, steady_state_target
from .estimate import DISTURBANCE_RANK_TOL, KalmanFilter
from .model import LinearModel
from .predict import prediction_matrices, terminal_matrices
from .robot import MovingSlide
from .simulate import closed_loop, closed_loop_many, measurement_noise
from .solve import solve_qr, solve_riccati
from .tuning import CovarianceTuning, calibrate_phi, filter_covariance, penalisation

__all__ = [
    "BRANCH",
    "DEFAULT_POWER_EXPONENT",
    "DEFAULT_SUBSTEPS",
    "DISPERSION_FLOOR",
    "DISTURBANCE_RANK_TOL",
    "FORMAT_VERSION",
    "MAX_EXPONENT",
    "MAX_LENGTH",
    "MAX_MODEL_DIM",
    "MAX_QP_ITER_PER_VARIABLE",
    "MAX_STAGE_CONDITION",
    "MAX_SUBSTEPS",
    "MAX_THREADS",
    "MAX_WORKSPACE_ELEMENTS",
    "REACH_MARGIN",
    "SOFT_WEIGHT",
    "SYMMETRY_TOL",
    "SYM_TOL",
    "TARGET_RANK_TOL",
    "WORKSPACE",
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
    "steady_state_target",
    "terminal_matrices",
]
