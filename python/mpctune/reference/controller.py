"""Receding-horizon controller with optional on-line ``Qy`` tuning (DESIGN §2, §5).

A step runs the core's stages under the core's names (``Controller::step`` in
``rust/mpc/controller.rs``; DESIGN §2.6):

1. :meth:`~Controller._check_step`: shapes; NaN/Inf in a measurement → ``on_invalid``;
2. :meth:`~Controller._stage_model` (the core's ``model``): ``A_k, B_k =
   model.linearize(x_k, ts)`` (or the caller's ``a=``, ``b=``);
3. :meth:`~Controller._prediction_error`: ``e_k = C x_k − C (A_{k-1} x_{k-1} + B_{k-1}
   u_{k-1})`` once a previous step exists (or the given one);
4. :meth:`~Controller._penalise`: if tuned ``C̃_k = λ C̃_{k-1} + (1 − λ) φ e_k e_kᵀ`` and
   ``Qy = penalisation(C̃_k)`` (the first step uses ``C̃_0 = d₀ I``), else ``qy``;
5. :meth:`~Controller._reference`: ``w`` over the horizon;
6. :meth:`~Controller._solve`: the unconstrained minimiser of the criterion of §2.3
   (+ ``x_{k+N}ᵀ Qf x_{k+N}``, + ``Σ Δu_iᵀ Qdu Δu_i``) by QR or Riccati;
7. :meth:`~Controller._constrain`: with ``limits="exact"``, a control horizon ``Nc < N`` or
   output/state bounds, the minimiser under the box and rate limits, the hold rows and the
   bounds over the whole horizon, softened when the bounds cannot be met (:mod:`.qp`,
   DESIGN §2.12);
8. :meth:`~Controller._roll_out`: ``u_k`` = first block clipped into ``u_prev ± du_max``, then
   into ``[u_min, u_max]`` (the box last), the prediction ``ŷ`` and the plan's bound
   :attr:`~Controller.violation`;
9. :meth:`~Controller._commit`: remember ``x_k, u_k, A_k, B_k`` and the results.

With a disturbance model or steady-state targets (DESIGN §2.11, offset-free tracking), step 5
also computes the target ``(x_s, u_s)`` (:func:`steady_state_target`) and steps 6–8 solve the
same problem in deviation variables ``x_k − x_s``, ``u − u_s``, ``w − (C x_s + Cd d)``.

All arguments are validated before anything changes, so a rejected call leaves the
controller exactly as it was.
"""

from __future__ import annotations

import math
import numbers
import operator

import numpy as np
import scipy.linalg

from mpctune import _core

from ._state import corrupt, field, open_payload, payload, restoring
from ._validate import (
    SYM_TOL,
    MpctuneError,
    NumericalError,
    ShapeError,
    as_real_array,
    check_array,
    check_choice,
    check_positive_int,
    check_real,
    check_symmetric,
    model_sizes,
)
from .model import discretize_if_continuous
from .qp import (
    FEAS_TOL,
    LimitRows,
    bound_rows,
    feasible_start,
    hold_matrix,
    limit_rows,
    max_violation,
    solve_bounded,
    stacked_system,
)
from .solve import solve_qr, solve_riccati, sqrt_factor
from .tuning import CovarianceTuning, filter_covariance, penalisation

_FORMAT = "mpctune.reference.Controller"
SOLVERS = ("qr", "riccati")
ON_INVALID = ("raise", "hold")
LIMITS = ("exact", "clip")
STATUSES = ("ok", "held", "max_iter", "relaxed", "soft")
_REQUIRED = object()
#: The constructor's parameters after ``model``, in signature order, with what a pickled
#: configuration lacking one (or holding ``None``) means, as the binding's ``PARAMS``: the
#: keys ``_restore`` passes back to the constructor by name. ``qdu``, ``du_max`` and
#: ``limits`` came with the constraints; older payloads meant no rate terms and clipping.
_PARAMS = (
    *((k, _REQUIRED) for k in ("horizon", "ts", "qy", "qu", "tuning", "solver", "qf")),
    *((k, _REQUIRED) for k in ("u_min", "u_max", "on_invalid")),
    ("qdu", None),
    ("du_max", None),
    ("limits", "clip"),
    ("disturbance", None),
    ("targets", None),
    ("y_min", None),
    ("y_max", None),
    ("x_min", None),
    ("x_max", None),
    ("control_horizon", None),
    ("soft_weight", _core.SOFT_WEIGHT),
)
#: Default weight ``ρ`` of the squared slacks ``Σ_r σ_r²`` (one per bound row) in the softened
#: QP (DESIGN §2.12; the core's constant).
SOFT_WEIGHT = _core.SOFT_WEIGHT
#: The constrained solve's iteration cap is this many iterations per input variable (plus 50),
#: the core's ``MAX_QP_ITER_PER_VARIABLE``.
MAX_QP_ITER_PER_VARIABLE = _core.MAX_QP_ITER_PER_VARIABLE
#: The steady-state target's pseudo-inverses cut singular values ``<= TARGET_RANK_TOL · σ_max``
#: (DESIGN §2.11; the core's constant).
TARGET_RANK_TOL = _core.TARGET_RANK_TOL
#: The disturbance models by name (DESIGN §2.11): ``"input"`` (``Bd = B_k``, ``Cd = 0``) and
#: ``"output"`` (``Bd = 0``, ``Cd = I``).
DISTURBANCES = ("input", "output")
_QU_MESSAGE = (
    "qu: must be positive definite (or positive semi-definite with a positive definite qdu)"
)


def _check_workspace(n, nu, ny):
    """The core's limit on a horizon: ``MpctuneError`` naming ``horizon`` beyond it.

    The core counts every workspace it allocates against ``MAX_WORKSPACE_ELEMENTS``; the twin
    checks the part every configuration has, the vectors over the horizon, ``N (4 ny + 2 nu)``
    elements, so a horizon the twin refuses the core refuses too (the core may refuse one a
    little shorter, counting its solver's workspace as well).
    """
    need = n * (4 * ny + 2 * nu)
    if need > _core.MAX_WORKSPACE_ELEMENTS:
        raise MpctuneError(
            f"horizon: {n} needs more than {_core.MAX_WORKSPACE_ELEMENTS} workspace elements"
        )


def _bound(name, value, nu, default):
    if value is None:
        return np.full(nu, default)
    arr = as_real_array(name, value)
    if arr.ndim == 0:
        arr = np.full(nu, float(arr))
    arr = check_array(name, arr, (nu,), finite=False)
    if np.any(np.isnan(arr)):
        raise MpctuneError(f"{name}: contains NaN")
    if np.any(arr == -default):  # u_max = -inf or u_min = +inf admits no input
        raise MpctuneError(f"{name}: {-default} admits no input")
    return arr


def _order(lo_name, hi_name, lo, hi):
    """``lo <= hi`` entry by entry (the core's ``check_order``): ``MpctuneError`` naming
    ``lo_name``."""
    bad = np.flatnonzero(lo > hi)
    if bad.size:
        i = int(bad[0])
        raise MpctuneError(f"{lo_name}: {lo_name}[{i}] = {lo[i]} exceeds {hi_name}[{i}] = {hi[i]}")


def _control_horizon(value, n):
    """``Nc`` in ``1..=N`` (``None``: ``N``), as the core's ``control_horizon``."""
    if value is None:
        return n
    what = f"control_horizon: expected an integer or None, found {type(value).__name__}"
    if isinstance(value, bool | np.bool_):
        raise TypeError(what)
    try:
        nc = operator.index(value)
    except TypeError:
        raise TypeError(what) from None
    if not 1 <= nc <= n:
        raise MpctuneError(f"control_horizon: must be in 1..={n} (the horizon) but found {nc}")
    return int(nc)


def _soft_weight(value):
    """``ρ``: a finite real number ``> 0`` (``MpctuneError`` naming ``soft_weight``)."""
    rho = check_real("soft_weight", value, allow_inf=True)
    if not (math.isfinite(rho) and rho > 0.0):
        raise MpctuneError(f"soft_weight: must be a finite number > 0 but found {rho}")
    return rho


def _rate_limit(du_max, nu):
    if du_max is None:
        return None
    arr = as_real_array("du_max", du_max)
    if arr.ndim == 0:
        arr = np.full(nu, float(arr))
    arr = check_array("du_max", arr, (nu,), finite=False)
    bad = np.isnan(arr) | (arr < 0.0)
    if np.any(bad):
        i = int(np.argmax(bad))
        raise MpctuneError(f"du_max: du_max[{i}] = {arr[i]} must be >= 0 (+inf: no limit)")
    return arr


def _input_weight(qu, qdu, nu):
    """``qu`` checked: symmetric positive definite, or positive semi-definite (zero included)
    when ``qdu`` is given and positive definite (the Δu-only cost, DESIGN §2.11)."""
    try:
        return check_symmetric("qu", qu, nu, definite=True)
    except ShapeError:
        raise
    except MpctuneError as exc:
        if "definite" not in str(exc):  # NaN, not symmetric
            raise
    arr = check_array("qu", qu, (nu, nu))
    m = 0.5 * arr + 0.5 * arr.T
    scale = max(1.0, float(np.max(np.abs(arr))))
    lo = float(np.linalg.eigvalsh(m)[0])
    rate_pd = False
    if qdu is not None:
        qdm = check_symmetric("qdu", qdu, nu)  # its own errors first, naming qdu
        rate_pd = float(np.linalg.eigvalsh(qdm)[0]) > 0.0
    if lo >= -SYM_TOL * scale and rate_pd:
        return m
    raise MpctuneError(f"{_QU_MESSAGE} (min eigenvalue {lo:.3g})")


def _disturbance(disturbance, nx, nu, ny):
    """``(given, bd, cd, nd)`` of a ``disturbance`` argument (DESIGN §2.11).

    ``given`` is what the attribute returns (``None``, the name, or the pair of checked
    arrays); ``bd`` is ``None`` for ``"input"`` (``B_k`` of each step), else ``(nx, nd)``;
    ``cd`` is ``(ny, nd)``. Without a disturbance model ``bd``, ``cd`` are empty (``nd = 0``).
    """
    if disturbance is None:
        return None, np.zeros((nx, 0)), np.zeros((ny, 0)), 0
    if isinstance(disturbance, str):
        name = check_choice("disturbance", disturbance, DISTURBANCES)
        if name == "input":
            return name, None, np.zeros((ny, nu)), nu
        return name, np.zeros((nx, ny)), np.eye(ny), ny
    if not isinstance(disturbance, tuple) or len(disturbance) != 2:
        what = (
            f"a tuple of {len(disturbance)}"
            if isinstance(disturbance, tuple)
            else type(disturbance).__name__
        )
        raise TypeError(
            f'disturbance: expected None, "input", "output" or a pair (bd, cd), found {what}'
        )
    bd = check_array("disturbance: bd", disturbance[0], (nx, None), finite=False)
    nd = bd.shape[1]
    if nd < 1:
        raise MpctuneError("disturbance: bd and cd need at least one column (nd >= 1)")
    cd = check_array("disturbance: cd", disturbance[1], (ny, nd), finite=False)
    for name, m in (("bd", bd), ("cd", cd)):
        if not np.all(np.isfinite(m)):
            raise MpctuneError(f"disturbance: {name} contains NaN or Inf")
    return (bd.copy(), cd.copy()), bd, cd, nd


def _targets_flag(targets, disturbed):
    """``targets`` as a bool: ``None`` means on exactly with a disturbance model."""
    if targets is None:
        return disturbed
    if not isinstance(targets, bool | np.bool_):
        raise TypeError(f"targets: expected a bool or None, found {type(targets).__name__}")
    if disturbed and not targets:
        raise MpctuneError(
            "targets: a disturbance model needs the steady-state targets (targets=True or None)"
        )
    return bool(targets)


def _pinv_solve(m, rhs):
    """``M⁺ rhs`` by the SVD, singular values ``<= TARGET_RANK_TOL · σ_max`` cut, and the
    right singular vectors of the cut ones (an orthonormal basis of the null space of ``M``)."""
    u, s, vt = np.linalg.svd(m, full_matrices=True)
    cut = TARGET_RANK_TOL * (s[0] if s.size else 0.0)
    rank = int(np.count_nonzero(s > cut))
    sol = vt[:rank].T @ ((u[:, :rank].T @ rhs) / s[:rank])
    return sol, vt[rank:].T


def steady_state_target(a, b, c, bd, cd, d, w_bar, sy0):
    """The steady-state target ``(x_s, u_s)`` of DESIGN §2.11 (two stages).

    1. The equilibria ``E z = b``, ``E = [A − I, B]``, ``b = −Bd d``: ``z_p = E⁺ b`` and ``Nz``
       an orthonormal basis of the null space of ``E``;
    2. of those, the output nearest ``w̄`` in the norm of ``Sy₀ᵀ Sy₀``, then the least ``‖z‖``:
       ``F = Sy₀ [C 0] Nz``, ``g = Sy₀ (w̄ − Cd d − [C 0] z_p)``, ``z = z_p + Nz F⁺ g``.

    Both pseudo-inverses by the SVD with the cut ``TARGET_RANK_TOL · σ_max``.

    Parameters
    ----------
    a : ndarray, shape (nx, nx)
        ``A_k``.
    b : ndarray, shape (nx, nu)
        ``B_k``.
    c : ndarray, shape (ny, nx)
        Output matrix.
    bd : ndarray, shape (nx, nd)
        Disturbance input matrix (``nd = 0`` without a disturbance model).
    cd : ndarray, shape (ny, nd)
        Disturbance output matrix.
    d : ndarray, shape (nd,)
        Disturbance estimate.
    w_bar : ndarray, shape (ny,)
        The reference at the horizon's last stage, ``w_{k+N}``.
    sy0 : ndarray, shape (ny, ny)
        A square root of the untuned ``qy`` (``Sy₀ᵀ Sy₀ = qy``).

    Returns
    -------
    x_s : ndarray, shape (nx,)
    u_s : ndarray, shape (nu,)

    Examples
    --------
    >>> import numpy as np
    >>> from mpctune.reference.controller import steady_state_target
    >>> a, b, c = np.array([[0.5]]), np.array([[1.0]]), np.array([[2.0]])
    >>> x_s, u_s = steady_state_target(a, b, c, np.zeros((1, 0)), np.zeros((1, 0)),
    ...                                np.zeros(0), np.array([1.0]), np.eye(1))
    >>> x_s.round(12).tolist(), u_s.round(12).tolist()
    ([0.5], [0.25])
    """
    nx, nu = b.shape
    e_mat = np.hstack([a - np.eye(nx), b])
    z_p, nz = _pinv_solve(e_mat, -(bd @ d))
    cz = np.hstack([c, np.zeros((c.shape[0], nu))])
    f = sy0 @ cz @ nz
    g = sy0 @ (w_bar - cd @ d - cz @ z_p)
    if f.shape[1]:
        z = z_p + nz @ _pinv_solve(f, g)[0]
    else:
        z = z_p
    return z[:nx], z[nx:]


def _as_tuning(tuning):
    if tuning is None or isinstance(tuning, CovarianceTuning):
        return tuning
    try:  # duck-typed (e.g. the compiled mpctune.CovarianceTuning): copy and re-validate
        return CovarianceTuning(
            tuning.forgetting,
            phi=tuning.phi,
            initial_dispersion=tuning.initial_dispersion,
            law=tuning.law,
            min_dispersion=tuning.min_dispersion,
            exponent=getattr(tuning, "exponent", None),
            level=getattr(tuning, "level", 1.0),
            max_dispersion=getattr(tuning, "max_dispersion", math.inf),
            attack=getattr(tuning, "attack", None),
        )
    except AttributeError:
        raise TypeError(
            f"tuning: expected mpctune.CovarianceTuning or None, found {type(tuning).__name__}"
        ) from None


#: The kinds of an active row by its place in its stage's block (DESIGN §2.12): box, rate (or
#: hold from ``Nc`` on), output bound, state bound; upper side first.
_UPPER = {"upper": 0, "rate_up": 1, "hold": 1, "y_max": 2, "x_max": 3}
_LOWER = {"lower": 0, "rate_down": 1, "y_min": 2, "x_min": 3}


def _layout(nu, ny_b, nx_b):
    """Offsets of the four row groups within a stage and the stage's row count."""
    offsets = (0, nu, 2 * nu, 2 * nu + ny_b)
    return offsets, 2 * nu + ny_b + nx_b


def _active_code(entry, nu, ny_b=0, nx_b=0):
    """An active row ``(stage, index, kind)`` as the core's code ``±(row + 1)`` of its QP row.

    The row layout is stage-major (DESIGN §2.12): stage ``i`` owns ``2·nu + ny_b + nx_b``
    rows, ``row = i·(2·nu + ny_b + nx_b) + offset + index`` with offset ``0`` (box), ``nu``
    (rate, or hold from ``Nc`` on), ``2·nu`` (output bounds), ``2·nu + ny_b`` (state bounds);
    ``+`` for an upper side and for a hold row, ``−`` for a lower side.
    """
    stage, i, kind = entry
    offsets, per_stage = _layout(nu, ny_b, nx_b)
    group = _UPPER[kind] if kind in _UPPER else _LOWER[kind]
    row = stage * per_stage + offsets[group] + i
    return int(row + 1 if kind in _UPPER else -(row + 1))


def _active_of(code, nu, ny_b=0, nx_b=0, control_horizon=None):
    """:func:`_active_code` inverted (``Controller::active_constraints`` of the core); a rate
    row of a stage ``>= control_horizon`` is a hold row (either sign)."""
    offsets, per_stage = _layout(nu, ny_b, nx_b)
    r = abs(code) - 1
    stage, off = divmod(r, per_stage)
    group = max(g for g in range(4) if offsets[g] <= off)  # empty groups share an offset
    index = off - offsets[group]
    if group == 1 and control_horizon is not None and stage >= control_horizon:
        return (stage, index, "hold")
    kinds = (("upper", "lower"), ("rate_up", "rate_down"), ("y_max", "y_min"), ("x_max", "x_min"))
    return (stage, index, kinds[group][code < 0])


class _Invalid(Exception):
    """An unusable measurement stops a step before its commit (the core's ``Stop::Invalid``)."""


class Controller:
    """MPC controller of DESIGN §5 (NumPy reference twin).

    Parameters
    ----------
    model : object
        Any model with properties ``nx``, ``nu``, ``ny``, ``c`` (ny, nx) and a method
        ``linearize(x, ts) -> (A, B)`` returning the discrete ``A_k``, ``B_k``.
    horizon : int
        Prediction horizon ``N >= 1``.
    ts : float
        Sampling period ``> 0`` (passed to ``model.linearize``).
    qy : array_like, shape (ny, ny)
        Quadratic output weight, symmetric PSD (the untuned value).
    qu : array_like, shape (nu, nu)
        Quadratic input weight, symmetric PD; positive semi-definite (zero included) when
        ``qdu`` is given and positive definite (the Δu-only cost of industrial MPC).
    tuning : CovarianceTuning, optional
        Enables on-line tuning of ``Qy`` (DESIGN §2.6). A duck-typed object with the
        same attributes is copied into a reference :class:`CovarianceTuning`.
    solver : {"qr", "riccati"}
        Stacked least squares (§2.4) or Riccati recursion (§2.5).
    qf : array_like, shape (nx, nx), optional
        Quadratic terminal-state weight, symmetric PSD (default none).
    u_min, u_max : float or array_like (nu,), optional
        Input box on every stage ``u_{k+i}``, ``i = 0..N−1`` (±inf: no limit; a scalar is
        broadcast); ``u_min <= u_max``.
    on_invalid : {"raise", "hold"}
        What :meth:`step` does with a non-finite ``x`` or ``w``: raise ``ValueError``,
        or return the last input (zeros before any step) unchanged, with
        ``status == "held"``, ``C̃`` and ``Qy`` untouched; the next valid step takes no
        prediction error (the previous sample is stale).
    qdu : array_like, shape (nu, nu), optional
        Rate weight: adds ``Σ_{i=0}^{N−1} Δu_iᵀ Qdu Δu_i``, ``Δu_i = u_{k+i} − u_{k+i−1}``,
        ``u_{k−1}`` the step's ``u_prev`` (symmetric PSD; ``solver="qr"`` only).
    du_max : float or array_like (nu,), optional
        Rate limits ``|u_{k+i} − u_{k+i−1}| <= du_max`` (>= 0; +inf: no limit).
    limits : {"exact", "clip"}
        With limits given: minimise the criterion under them exactly over the whole horizon
        (a QP, :mod:`mpctune.reference.qp`), or solve without them and clip the first input
        into ``u_prev ± du_max``, then into the box (the box last). Where the box and the
        rate interval do not meet at stage 0 the box wins: the box's end nearest ``u_prev``,
        status ``"relaxed"`` (DESIGN §2.12).
    disturbance : {None, "input", "output"} or tuple (bd, cd), optional
        Integrating disturbance model ``d⁺ = d``, ``x⁺ = A_k x + B_k u + Bd d``,
        ``y = C x + Cd d`` (DESIGN §2.11): ``"input"`` ``Bd = B_k`` (re-read every step),
        ``Cd = 0``, ``nd = nu``; ``"output"`` ``Bd = 0``, ``Cd = I``, ``nd = ny``; a pair of
        constant matrices ``bd`` (nx, nd), ``cd`` (ny, nd), ``nd >= 1``. :meth:`step` takes
        the estimate ``d=`` (default zeros). Default none.
    targets : bool, optional
        Steady-state targets ``(x_s, u_s)`` recomputed every step (:func:`steady_state_target`)
        and the criterion taken in deviation from them. Default (``None``): on exactly when a
        disturbance model is given; ``False`` with a disturbance model is refused.
    y_min, y_max : float or array_like (ny,), optional
        Bounds on the predicted outputs ``ŷ_{k+1}..ŷ_{k+N}`` (DESIGN §2.12; ``±inf``: none,
        a scalar is broadcast; ``y_min <= y_max``), rows of the QP. With targets they hold on
        the deviations (``y_min − y_s``, ``y_s = C x_s + Cd d``).
    x_min, x_max : float or array_like (nx,), optional
        Bounds on the predicted states ``x_{k+1}..x_{k+N}`` (with targets ``x_min − x_s``).
    control_horizon : int, optional
        ``Nc`` in ``1..N`` (default ``N``): the inputs are held from stage ``Nc`` on,
        ``u_{k+i} = u_{k+Nc−1}`` (equality rows of the QP, both solvers).
    soft_weight : float, optional
        ``ρ > 0`` (default :data:`SOFT_WEIGHT`): when no input sequence meets the output and
        state bounds, the step minimises ``J(u) + ρ Σ_r σ_r²`` with one slack ``σ_r ≥ 0`` per
        bound row (per stage and output or state, both sides sharing it) and the input limits
        kept hard (status ``"soft"``, :attr:`violation`).
        A feasible problem is solved exactly whatever ``ρ``.

    Raises
    ------
    ValueError
        Naming the offending argument.

    Notes
    -----
    The QP runs with exact input limits, with ``Nc < N`` or with any bound given (also
    without input limits, and with ``limits="clip"``, which then clips only the input box and
    rate).

    Picklable and copyable (versioned payload; a restored controller continues
    bit-identically); :meth:`save` / :meth:`load` write and read checkpoints. Not
    thread-safe: a call while another thread is inside :meth:`step` raises ``RuntimeError``.
    """

    def __init__(
        self,
        model,
        horizon,
        ts,
        qy,
        qu,
        *,
        tuning=None,
        solver="qr",
        qf=None,
        u_min=None,
        u_max=None,
        on_invalid="raise",
        qdu=None,
        du_max=None,
        limits="exact",
        disturbance=None,
        targets=None,
        y_min=None,
        y_max=None,
        x_min=None,
        x_max=None,
        control_horizon=None,
        soft_weight=SOFT_WEIGHT,
    ):
        nx, nu, ny, self._c = model_sizes(model)
        self._model = model
        self._nx, self._nu, self._ny = nx, nu, ny
        self._n = check_positive_int("horizon", horizon)
        _check_workspace(self._n, nu, ny)
        self._ts = check_real("ts", ts)
        if self._ts <= 0.0:
            raise MpctuneError(f"ts: must be > 0 but found {self._ts}")
        self._qy0 = check_symmetric("qy", qy, ny)
        self._qu = _input_weight(qu, qdu, nu)
        self._qf = None if qf is None else check_symmetric("qf", qf, nx)
        self._qdu = None if qdu is None else check_symmetric("qdu", qdu, nu)
        self._tuning = _as_tuning(tuning)
        self._solver = check_choice("solver", solver, SOLVERS)
        self._u_min = _bound("u_min", u_min, nu, -np.inf)
        self._u_max = _bound("u_max", u_max, nu, np.inf)
        self._du_max = _rate_limit(du_max, nu)
        if np.any(self._u_min > self._u_max):
            raise MpctuneError("u_min: must be <= u_max element-wise")
        # Output and state bounds, control horizon, soft weight (DESIGN §2.12), in the core's
        # order of checks. ``_bounds`` holds the given ones (None: not given).
        self._bounds = {}
        for lo_name, hi_name, size in (("y_min", "y_max", ny), ("x_min", "x_max", nx)):
            given = {"y_min": y_min, "y_max": y_max, "x_min": x_min, "x_max": x_max}
            lo = None if given[lo_name] is None else _bound(lo_name, given[lo_name], size, -np.inf)
            hi = None if given[hi_name] is None else _bound(hi_name, given[hi_name], size, np.inf)
            if lo is not None and hi is not None:
                _order(lo_name, hi_name, lo, hi)
            self._bounds[lo_name], self._bounds[hi_name] = lo, hi
        self._nc = _control_horizon(control_horizon, self._n)
        self._soft_weight = _soft_weight(soft_weight)
        self._control_horizon_given = control_horizon is not None
        # Rows per stage of the QP (DESIGN §2.12): box, rate or hold, outputs, states.
        self._ny_b = ny if y_min is not None or y_max is not None else 0
        self._nx_b = nx if x_min is not None or x_max is not None else 0
        self._limits = check_choice("limits", limits, LIMITS)
        self._given = {"u_min": u_min is not None, "u_max": u_max is not None}
        limited = u_min is not None or u_max is not None or du_max is not None
        self._exact = limited and limits == "exact"
        # The QP runs with exact input limits, a control horizon below N or any bound (§2.12).
        self._qp = self._exact or self._nc < self._n or bool(self._ny_b or self._nx_b)
        self._max_iter = MAX_QP_ITER_PER_VARIABLE * self._n * nu + 50
        self._soft_max_iter = None  # the soft phase's cap (None: solve_bounded's default)
        self._on_invalid = check_choice("on_invalid", on_invalid, ON_INVALID)
        self._disturbance, self._bd, self._cd, self._nd = _disturbance(disturbance, nx, nu, ny)
        self._targets = _targets_flag(targets, self._disturbance is not None)
        self._targets_given = targets if targets is None else bool(targets)
        self._sy0 = sqrt_factor(self._qy0)  # the targets' norm: the untuned qy
        # One token, taken by a running step (list.pop is atomic under the GIL): a call from a
        # second thread meanwhile raises, as in the core. A list, so vars() stays comparable
        # and deep-copyable.
        self._free = [True]
        self.reset()

    # ------------------------------------------------------------------ state
    def reset(self):
        """Return to the state right after construction (no previous step, ``C̃ = d₀ I``)."""
        self._prev = None  # (x_{k-1}, u_{k-1}, A_{k-1}, B_{k-1})
        self._u_last = np.clip(np.zeros(self._nu), self._u_min, self._u_max)  # held before step 1
        self._qy = self._qy0.copy()
        self._cov = (
            None if self._tuning is None else self._tuning.initial_dispersion * np.eye(self._ny)
        )
        self._prediction = np.zeros((self._n, self._ny))
        self._pred_err = np.zeros(self._ny)
        self._status = "ok"
        self._u_seq = np.zeros((self._n, self._nu))
        self._active = []  # (stage, input, kind) of the last exactly constrained solve
        self._qp_iterations = 0
        self._steps = 0
        self._d_prev = np.zeros(self._nd)  # d_{k−1} of the prediction error
        self._x_target = np.zeros(self._nx)
        self._u_target = np.zeros(self._nu)
        self._violation = 0.0

    # ------------------------------------------------------------------- step
    def _invalid(self, message):
        """``on_invalid`` for an unusable measurement: hold the last input, or raise."""
        if self._on_invalid == "hold":
            # The stored previous sample is stale now: the next valid step restarts the
            # prediction error rather than comparing across the gap. C̃ and Qy stay as they are.
            self._status = "held"
            self._prev = None
            self._steps += 1
            return self._u_last.copy()
        raise MpctuneError(message)

    def step(self, x, w, *, a=None, b=None, u_prev=None, prediction_error=None, d=None):
        """Compute the input ``u_k`` for the measured state ``x_k``.

        A controller is not thread-safe: a call while another thread is inside ``step``
        raises ``RuntimeError`` (give each thread its own copy, or use a lock).

        Parameters
        ----------
        x : array_like, shape (nx,)
            Measured state ``x_k``.
        w : array_like, shape (N, ny) or (ny,)
            Reference ``w_{k+1}..w_{k+N}``; a single row is held over the horizon.
        a, b : array_like, shapes (nx, nx), (nx, nu), optional
            Model for this step (both or neither); default ``model.linearize(x, ts)``.
        u_prev : array_like, shape (nu,), optional
            Input actually applied at step ``k−1``, used in ``e_k``, as ``u_{k−1}`` of the
            rate weight and of the rate limits; default the last ``u`` this controller
            returned (after clipping).
        prediction_error : array_like, shape (ny,), optional
            The prediction error ``e_k`` to tune with instead of the one formed from ``x``
            (e.g. the innovation of a Kalman filter, ``kf.innovation``); a given error enters
            the covariance filter at every step, the first included. NaN/Inf counts as an
            invalid measurement (``on_invalid``).
        d : array_like, shape (nd,), optional
            The disturbance estimate ``d_k`` (e.g. ``kf.d`` of a filter with the same
            disturbance model), held over the horizon; default zeros. Only with a
            disturbance model (else ``ValueError`` naming ``d``). NaN/Inf counts as an invalid
            measurement (``on_invalid``).

        Returns
        -------
        ndarray, shape (nu,)
            ``u_k``, the first block of the optimal sequence, clipped into ``u_prev ± du_max``
            and then into the box (which leaves an exactly constrained input unchanged; the
            box last, so ``u_k`` always lies in ``[u_min, u_max]``).
        """
        try:
            self._free.pop()
        except IndexError:
            raise RuntimeError(
                "Controller.step: the controller is in use by another thread; a Controller is "
                "not thread-safe: give each thread its own (copy.deepcopy) or guard it with a lock"
            ) from None
        try:
            return self._step(x, w, a, b, u_prev, prediction_error, d)
        finally:
            self._free.append(True)

    def _step(self, x, w, a, b, u_prev, prediction_error=None, d=None):
        """One step by the core's stages (``Controller::step``, ``rust/mpc/controller.rs``),
        under their names: only the last, :meth:`_commit`, writes the state, so a step that
        stops anywhere before it changes nothing; an unusable measurement stops it with
        :class:`_Invalid`, handled by ``on_invalid``."""
        try:
            d = self._check_d(d)
            x, w, a, b, u_prev, e_given = self._check_step(x, w, a, b, u_prev, prediction_error)
            if not np.all(np.isfinite(d)):  # an estimate, checked as the measurements are
                raise _Invalid("d: contains NaN or Inf")
            a, b = self._stage_model(x, a, b)
            e = self._prediction_error(x, u_prev, e_given, d)
            cov, qy = self._penalise(e)
        except _Invalid as stop:
            return self._invalid(str(stop))
        w = self._reference(w)
        u_last = self._u_last if u_prev is None else u_prev
        if not self._targets:
            u_seq = self._solve(a, b, x, w, qy, u_last)
            u_seq, status, active, iterations = self._constrain(a, b, x, w, qy, u_last, u_seq)
            u_k, prediction = self._roll_out(a, b, x, u_seq, u_last)
            x_s, u_s = self._x_target, self._u_target  # zeros
            violation = self._plan_violation(a, b, x, u_seq)
        else:
            x_s, u_s, u_seq, status, active, iterations, u_k, prediction, violation = (
                self._offset_free(a, b, x, w, qy, u_last, d)
            )
        e = np.zeros(self._ny) if e is None else e
        self._commit(x, a, b, u_k, u_seq, e, cov, qy, prediction, status, active, iterations)
        self._d_prev, self._x_target, self._u_target = d.copy(), x_s.copy(), u_s.copy()
        self._violation = violation
        return u_k

    def _check_d(self, d):
        """1a. The disturbance estimate ``d_k`` (nd,): zeros when not given; ``ValueError``
        naming ``d`` when given without a disturbance model or of a wrong shape. NaN/Inf in it
        is an invalid measurement (``on_invalid``), judged after ``x``, ``w`` and the given
        prediction error."""
        if d is None:
            return np.zeros(self._nd)
        if self._disturbance is None:
            raise MpctuneError("d: the controller has no disturbance model (disturbance=None)")
        return check_array("d", d, (self._nd,), finite=False)

    def _bd_of(self, b):
        """``Bd`` of the step: ``B_k`` for ``"input"``, else the constant one."""
        return b if self._bd is None else self._bd

    def _offset_free(self, a, b, x, w, qy, u_last, d):
        """5b–8 with targets (DESIGN §2.11): the target ``(x_s, u_s)`` from ``A_k, B_k``, ``d``
        and ``w_{k+N}``, then the solve, the limits and the roll-out in deviation variables
        (``x − x_s``, ``u_{k−1} − u_s``, ``w − (C x_s + Cd d)``, the box shifted by ``−u_s``,
        the rate limits unchanged); ``u = ũ + u_s`` clipped as without targets and the
        prediction ``ŷ`` in absolute terms. The output and state bounds are rows on the
        deviations (``y_min − y_s``, ``x_min − x_s``, ``y_s = C x_s + Cd d``, DESIGN §2.12)."""
        c, cd = self._c, self._cd
        x_s, u_s = steady_state_target(a, b, c, self._bd_of(b), cd, d, w[-1], self._sy0)
        offset = c @ x_s + cd @ d
        xt, wt, ut_last = x - x_s, w - offset, u_last - u_s
        lo, hi = self._u_min - u_s, self._u_max - u_s
        ut_seq = self._solve(a, b, xt, wt, qy, ut_last)
        ut_seq, status, active, iterations = self._constrain(
            a, b, xt, wt, qy, ut_last, ut_seq, box=(lo, hi), shift=(offset, x_s)
        )
        violation = self._plan_violation(a, b, xt, ut_seq, shift=(offset, x_s))
        u_seq = ut_seq + u_s
        u_k, _ = self._roll_out(a, b, xt, u_seq, u_last, predict=False)
        prediction = np.zeros((self._n, self._ny))  # ŷ = C (x̃ + x_s) + Cd d over the horizon
        xi = xt.copy()
        for i in range(self._n):
            xi = a @ xi + b @ ut_seq[i]
            prediction[i] = c @ xi + offset
        return x_s, u_s, u_seq, status, active, iterations, u_k, prediction, violation

    def _check_step(self, x, w, a, b, u_prev, prediction_error):
        """1. Shapes of ``x``, ``w``, ``a``, ``b``, ``u_prev``, ``prediction_error``; NaN/Inf
        in a measurement is :class:`_Invalid`. Returns them checked, the error or ``None``."""
        nx, nu, ny, n = self._nx, self._nu, self._ny, self._n
        x = check_array("x", x, (nx,), finite=False)
        w = as_real_array("w", w)
        if w.ndim == 1:
            w = check_array("w", w, (ny,), finite=False)
        else:
            w = check_array("w", w, (n, ny), finite=False)
        if (a is None) != (b is None):
            raise MpctuneError(f"{'b' if b is None else 'a'}: a and b must be given together")
        if a is not None:
            a = check_array("a", a, (nx, nx))
            b = check_array("b", b, (nx, nu))
        if u_prev is not None:
            u_prev = check_array("u_prev", u_prev, (nu,))
        given = prediction_error is not None
        if given:
            prediction_error = check_array(
                "prediction_error", prediction_error, (ny,), finite=False
            )
        checked = [("x", x), ("w", w)] + ([("prediction_error", prediction_error)] if given else [])
        bad = [name for name, v in checked if not np.all(np.isfinite(v))]
        if bad:
            raise _Invalid(f"{bad[0]}: contains NaN or Inf")
        return x, w, a, b, u_prev, prediction_error

    def _stage_model(self, x, a, b):
        """2. ``A_k``, ``B_k``: the caller's, or the model's at ``x_k`` (discretised if
        continuous)."""
        if a is None:
            nx, nu = self._nx, self._nu
            a, b = self._model.linearize(x.copy(), self._ts)
            a = check_array("model.linearize", a, (nx, nx))
            b = check_array("model.linearize", b, (nx, nu))
            a, b = discretize_if_continuous(self._model, a, b, self._ts)
        return a, b

    def _prediction_error(self, x, u_prev, given, d):
        """3. ``e_k = C (x_k − A_{k−1} x_{k−1} − B_{k−1} u_{k−1})``, or the given one; ``None``
        at the first step without a given error (nothing to filter). With a disturbance
        model, the augmented model's: ``e_k = C (x_k − A_{k−1} x_{k−1} − B_{k−1} u_{k−1} −
        Bd_{k−1} d_{k−1}) + Cd (d_k − d_{k−1})``."""
        if given is not None:
            return given.copy()
        if self._prev is None:
            return None
        x_p, u_p, a_p, b_p = self._prev
        u_used = u_p if u_prev is None else u_prev
        with np.errstate(over="ignore", invalid="ignore"):
            if self._disturbance is None:
                return self._c @ (x - (a_p @ x_p + b_p @ u_used))
            d_p = self._d_prev
            x_pred = a_p @ x_p + b_p @ u_used + self._bd_of(b_p) @ d_p
            return self._c @ (x - x_pred) + self._cd @ (d - d_p)

    def _penalise(self, e):
        """4. ``C̃`` filtered with ``e_k`` (when tuned and an error was formed), then ``Qy``
        from it (``qy`` when untuned). A non-finite ``e_k`` or ``C̃`` is :class:`_Invalid`."""
        cov = None if self._cov is None else self._cov.copy()
        if e is not None:
            with np.errstate(over="ignore", invalid="ignore"):
                if self._tuning is not None and np.all(np.isfinite(e)):
                    t = self._tuning
                    cov = filter_covariance(cov, e, t.forgetting, t.phi, t.attack)
            if not (np.all(np.isfinite(e)) and (cov is None or np.all(np.isfinite(cov)))):
                # a finite but absurd measurement (this or the previous one)
                raise _Invalid("x: the prediction error overflows (measurement out of range)")
        if self._tuning is None:
            return cov, self._qy0.copy()
        t = self._tuning
        qy = penalisation(
            cov,
            t.law,
            t.min_dispersion,
            exponent=t.exponent,
            level=t.level,
            max_dispersion=t.max_dispersion,
        )
        if not np.all(np.isfinite(qy)):
            raise NumericalError("tuning: Qy is not finite (min_dispersion = 0 and C̃ singular)")
        return cov, qy

    def _reference(self, w):
        """5. ``w`` over the horizon, (N, ny): a single row held over it."""
        return np.tile(w, (self._n, 1)) if w.ndim == 1 else w

    def _solve(self, a, b, x, w, qy, u_last):
        """6. The unconstrained minimiser (N, nu): QR or Riccati, or the stacked system with
        the rate rows by QR."""
        if self._qdu is None:
            solve = solve_qr if self._solver == "qr" else solve_riccati
            return solve(a, b, self._c, x, w, qy, self._qu, self._qf)
        m, r = stacked_system(a, b, self._c, x, w, qy, self._qu, self._qf, self._qdu, u_last)
        q_fac, r_fac = np.linalg.qr(m, mode="reduced")
        return scipy.linalg.solve_triangular(r_fac, q_fac.T @ r, lower=False).reshape(
            self._n, self._nu
        )

    def _constrain(self, a, b, x, w, qy, u_last, u_seq, box=None, shift=None):
        """7. The QP (exact input limits, a control horizon below ``N``, or output/state
        bounds: DESIGN §2.9, §2.12), from the unconstrained ``u_seq``; returns
        ``(u_seq, status, active, iterations)``. ``box``: ``(lo, hi)`` instead of
        ``(u_min, u_max)`` and ``shift``: ``(y_s, x_s)`` subtracted from the output and state
        bounds (the deviation variables of targets)."""
        if self._qp:
            return self._limited(a, b, x, w, qy, u_last, u_seq, box, shift)
        return u_seq, "ok", [], 0

    def _shifted_bounds(self, shift):
        """``(y_min, y_max, x_min, x_max)`` less ``(y_s, y_s, x_s, x_s)`` (``None``: not
        given)."""
        y_s, x_s = (np.zeros(self._ny), np.zeros(self._nx)) if shift is None else shift
        return tuple(
            None if self._bounds[k] is None else self._bounds[k] - s
            for k, s in (("y_min", y_s), ("y_max", y_s), ("x_min", x_s), ("x_max", x_s))
        )

    def _plan_violation(self, a, b, x, u_seq, shift=None):
        """``max(0, ŷ − y_max, y_min − ŷ, x − x_max, x_min − x)`` over stages ``1..N`` of the
        plan ``u_seq`` rolled out from ``x`` (in the frame of ``shift``, as
        :meth:`_shifted_bounds`); 0 without bounds."""
        if not (self._ny_b or self._nx_b):
            return 0.0
        y_lo, y_hi, x_lo, x_hi = self._shifted_bounds(shift)
        worst = 0.0
        xi = x.copy()
        for i in range(self._n):
            xi = a @ xi + b @ u_seq[i]
            yi = self._c @ xi
            for v, lo, hi in ((yi, y_lo, y_hi), (xi, x_lo, x_hi)):
                if lo is not None:
                    worst = max(worst, float(np.max(lo - v)))
                if hi is not None:
                    worst = max(worst, float(np.max(v - hi)))
        return worst

    def _roll_out(self, a, b, x, u_seq, u_last, predict=True):
        """8. ``u_k = u_0`` clipped into ``u_last ± du_max``, then into the box (the box last:
        it always holds, DESIGN §2.12), and ``ŷ`` (N, ny) of the frozen model under ``u_seq``
        (``None`` when not ``predict``)."""
        u_k = u_seq[0]
        if self._du_max is not None:
            finite = np.isfinite(self._du_max)
            rate = np.clip(u_k, u_last - self._du_max, u_last + self._du_max)
            u_k = np.where(finite, rate, u_k)
        u_k = np.clip(u_k, self._u_min, self._u_max)
        if not predict:
            return u_k, None
        prediction = np.zeros((self._n, self._ny))  # ŷ = f + G u, by rolling the model forward
        xi = x.copy()
        for i in range(self._n):
            xi = a @ xi + b @ u_seq[i]
            prediction[i] = self._c @ xi
        return u_k, prediction

    def _commit(self, x, a, b, u_k, u_seq, e, cov, qy, prediction, status, active, iterations):
        """9. The results into the state."""
        self._prev = (x.copy(), u_k.copy(), a.copy(), b.copy())
        self._u_last = u_k.copy()
        self._cov = cov
        self._qy = qy
        self._prediction = prediction
        self._u_seq = u_seq  # the whole input sequence of the last solve (tests read it)
        self._pred_err = e
        self._status = status
        self._active = active
        self._qp_iterations = iterations
        self._steps += 1

    def _limited(self, a, b, x, w, qy, u_prev, u_unc, box=None, shift=None):
        """The minimiser under the QP's rows, from the unconstrained ``u_unc`` (N, nu).

        The rows (DESIGN §2.12): with ``limits="exact"`` the box and rate limits of the stages
        below ``Nc`` (:func:`~mpctune.reference.qp.limit_rows`, the box winning at stage 0), the
        output and state bounds (:func:`~mpctune.reference.qp.bound_rows`), and the hold rows
        of the stages from ``Nc`` on (eliminated, :func:`~mpctune.reference.qp.hold_matrix`).
        Returns ``(u_seq, status, active, iterations)``; the unconstrained minimiser (of the
        held inputs when ``Nc < N``) with 0 iterations when it violates no row by more than
        ``FEAS_TOL``. ``box``: ``(lo, hi)`` instead of ``(u_min, u_max)``; ``shift`` as in
        :meth:`_shifted_bounds`.
        """
        n, nu, nc = self._n, self._nu, self._nc
        du = np.full(nu, np.inf) if self._du_max is None else self._du_max
        lo, hi = (self._u_min, self._u_max) if box is None else box
        if self._exact:
            inputs = limit_rows(lo, hi, du, u_prev, n, nc)
            start = feasible_start(lo, hi, du, u_prev, n)
        else:  # limits="clip": the input limits are clipped afterwards, not rows
            inputs, start = LimitRows.empty(n * nu), np.zeros(n * nu)
        bounds = bound_rows(a, b, self._c, x, n, *self._shifted_bounds(shift))
        status = "relaxed" if inputs.relaxed else "ok"
        holds = [(i, j, "hold") for i in range(nc, n) for j in range(nu)]
        m, r = stacked_system(a, b, self._c, x, w, qy, self._qu, self._qf, self._qdu, u_prev)
        t = hold_matrix(nu, n, nc)
        if nc == n:
            candidate = u_unc.reshape(-1)
        else:
            candidate = t @ np.linalg.lstsq(m @ t, r, rcond=None)[0]
        if max_violation(inputs + bounds, candidate) <= FEAS_TOL:
            return candidate.reshape(n, nu), status, holds, 0
        sol = solve_bounded(
            m, r, inputs, bounds, t, start, self._soft_weight, self._max_iter, self._soft_max_iter
        )
        if not sol.optimal:
            status = "max_iter"
        elif sol.phase == "soft":
            status = "soft"
        return sol.u.reshape(n, nu), status, sorted(sol.active + holds), sol.iterations

    # ------------------------------------------------------------- properties
    @property
    def qy(self):
        """ndarray (ny, ny): quadratic ``Qy`` of the last solve (``qy`` before the first)."""
        return self._qy.copy()

    @property
    def covariance(self):
        """ndarray (ny, ny) or None: filtered ``C̃`` (``d₀ I`` before any error).

        ``None`` for an untuned controller.
        """
        return None if self._cov is None else self._cov.copy()

    @property
    def prediction(self):
        """ndarray (N, ny): last predicted outputs ``ŷ = f + G u`` (zeros before any step).

        With a disturbance model ``ŷ = C x + Cd d`` of the model driven by ``Bd d`` too, in
        absolute terms (not in deviation from the targets).
        """
        return self._prediction.copy()

    @property
    def disturbance(self):
        """None, str or tuple of ndarray: the disturbance model as given.

        ``None`` without one, ``"input"`` or ``"output"``, or the checked pair ``(bd, cd)``
        (copies), shapes (nx, nd) and (ny, nd).
        """
        if isinstance(self._disturbance, tuple):
            return tuple(m.copy() for m in self._disturbance)
        return self._disturbance

    @property
    def nd(self):
        """int: number of disturbance states ``nd`` (``nu`` for ``"input"``, ``ny`` for
        ``"output"``, the columns of ``bd`` for a pair; 0 without a disturbance model)."""
        return self._nd

    @property
    def targets(self):
        """bool: whether each step computes the steady-state targets ``(x_s, u_s)`` (given, or
        on exactly with a disturbance model)."""
        return self._targets

    @property
    def x_target(self):
        """ndarray (nx,): the state target ``x_s`` of the last step (DESIGN §2.11).

        Zeros before the first step and without targets (the implied ``x_s = 0``).
        """
        return self._x_target.copy()

    @property
    def u_target(self):
        """ndarray (nu,): the input target ``u_s`` of the last step (DESIGN §2.11).

        Zeros before the first step and without targets (the implied ``u_s = 0``).
        """
        return self._u_target.copy()

    @property
    def prediction_error(self):
        """ndarray (ny,): last prediction error ``e_k`` (zeros before the second step)."""
        return self._pred_err.copy()

    @property
    def model(self):
        """The model object given to the constructor."""
        return self._model

    @property
    def steps(self):
        """int: steps since construction or ``reset()`` (held steps included)."""
        return self._steps

    @property
    def horizon(self):
        """int: prediction horizon ``N``."""
        return self._n

    @property
    def ts(self):
        """float: sampling period."""
        return self._ts

    @property
    def nx(self):
        """int: number of states."""
        return self._nx

    @property
    def nu(self):
        """int: number of inputs."""
        return self._nu

    @property
    def ny(self):
        """int: number of outputs."""
        return self._ny

    @property
    def solver(self):
        """str: ``"qr"`` or ``"riccati"``."""
        return self._solver

    @property
    def tuning(self):
        """CovarianceTuning or None: the tuning parameters."""
        return self._tuning

    @property
    def status(self):
        """str: outcome of the last step.

        ``"ok"`` solved (with its limits and bounds, exactly); ``"held"`` met NaN/Inf and held
        the previous input; ``"max_iter"`` the constrained solve reached its iteration cap (the
        twin's own count, see :attr:`qp_iterations`) and the first input of its last iterate
        was clipped (rate interval, then box); ``"relaxed"`` the box and the rate interval
        ``u_prev ± du_max`` do not meet at stage 0, so the first input is the box's end nearest
        ``u_prev`` (the rate limit gives way, not the box, DESIGN §2.12) and that problem was
        solved exactly; ``"soft"`` no input sequence meets the output and state bounds, so the
        softened problem was solved (least ``J + ρ Σ_r σ_r²``, :attr:`violation` says by how much).
        ``"max_iter"`` takes precedence over ``"soft"``, and ``"soft"`` over ``"relaxed"``.
        """
        return self._status

    @property
    def last_input(self):
        """ndarray (nu,): the input returned by the last step (zeros in the box before)."""
        return self._u_last.copy()

    @property
    def on_invalid(self):
        """str: ``"raise"`` or ``"hold"``."""
        return self._on_invalid

    @property
    def limits(self):
        """str: ``"exact"`` or ``"clip"``, how ``u_min``, ``u_max`` and ``du_max`` enter a step."""
        return self._limits

    @property
    def qdu(self):
        """ndarray (nu, nu) or None: the rate weight ``Qdu``."""
        return None if self._qdu is None else self._qdu.copy()

    @property
    def du_max(self):
        """ndarray (nu,) or None: the rate limits."""
        return None if self._du_max is None else self._du_max.copy()

    @property
    def u_min(self):
        """ndarray (nu,) or None: the lower input limits."""
        return self._u_min.copy() if self._given["u_min"] else None

    @property
    def u_max(self):
        """ndarray (nu,) or None: the upper input limits."""
        return self._u_max.copy() if self._given["u_max"] else None

    @property
    def y_min(self):
        """ndarray (ny,) or None: the lower output bounds (DESIGN §2.12), broadcast."""
        return None if self._bounds["y_min"] is None else self._bounds["y_min"].copy()

    @property
    def y_max(self):
        """ndarray (ny,) or None: the upper output bounds, broadcast."""
        return None if self._bounds["y_max"] is None else self._bounds["y_max"].copy()

    @property
    def x_min(self):
        """ndarray (nx,) or None: the lower state bounds, broadcast."""
        return None if self._bounds["x_min"] is None else self._bounds["x_min"].copy()

    @property
    def x_max(self):
        """ndarray (nx,) or None: the upper state bounds, broadcast."""
        return None if self._bounds["x_max"] is None else self._bounds["x_max"].copy()

    @property
    def control_horizon(self):
        """int: ``Nc``, the inputs held from stage ``Nc`` on (``N`` when not given)."""
        return self._nc

    @property
    def soft_weight(self):
        """float: ``ρ``, the weight of the squared slacks ``Σ_r σ_r²`` in the soft phase."""
        return self._soft_weight

    @property
    def violation(self):
        """float: largest violation of an output or state bound by the last plan's prediction.

        ``max(0, ŷ − y_max, y_min − ŷ, x − x_max, x_min − x)`` over stages ``1..N`` of the
        returned input sequence (in the targets' deviation frame with targets); 0 without
        bounds and before the first step; a held step leaves it as it was. Positive with
        status ``"soft"``; rounding-small on ``"ok"``.
        """
        return self._violation

    @property
    def qp_iterations(self):
        """int: iterations of the last exactly constrained solve (0 if no limit was active).

        The twin's primal active-set iterations (:func:`~mpctune.reference.qp.solve_limited`),
        not comparable with the core's dual iterations.
        """
        return self._qp_iterations

    @property
    def active_constraints(self):
        """list of (int, int, str): rows active at the last QP solve (DESIGN §2.9, §2.12).

        ``(stage, index, kind)``, sorted (the core lists the same set in its working-set
        order), the final working set of the primal active-set method:

        * ``"upper"``/``"lower"``: the box of input ``index`` at stage ``stage`` (at stage 0
          the box met with the rate interval ``u_prev ± du_max``);
        * ``"rate_up"``/``"rate_down"``: the rate limit ``u_stage − u_{stage−1}`` of input
          ``index`` (stages ``1..Nc−1``);
        * ``"y_max"``/``"y_min"``: the bound of output ``index`` on ``ŷ_{k+stage+1}`` (the row
          block of stage ``stage``, ``stage = 0..N−1``); ``"x_max"``/``"x_min"``: the bound of
          state ``index`` on ``x_{k+stage+1}``; in the soft phase the softened row
          (``s·aᵀu − σ_r ≤ s·bound``) at equality;
        * ``"hold"``: the control-horizon equality ``u_stage − u_{stage−1} = 0`` of input
          ``index``, ``stage = Nc..N−1``. Equalities are always active: every hold row is
          listed whenever the QP runs (also when the unconstrained minimiser of the held
          inputs meets every other row, with 0 iterations).

        Empty when no QP ran or its unconstrained minimiser met every row (``Nc = N``).
        In a pickled state each is the core's code ``±(row + 1)`` of its QP row in the
        stage-major layout of DESIGN §2.12 (``2·nu + ny_b + nx_b`` rows per stage: box, rate or
        hold, output bounds, state bounds; ``ny_b = ny`` when ``y_min`` or ``y_max`` is given,
        else 0, ``nx_b`` alike), ``+`` for an upper side and for ``"hold"``.
        """
        return list(self._active)

    # ------------------------------------------------ pickling and checkpoints
    def __reduce__(self):
        config = {
            "horizon": self._n,
            "ts": self._ts,
            "qy": self._qy0,
            "qu": self._qu,
            "qf": self._qf,
            "tuning": self._tuning,
            "solver": self._solver,
            "u_min": self._u_min if self._given["u_min"] else None,
            "u_max": self._u_max if self._given["u_max"] else None,
            "on_invalid": self._on_invalid,
            "qdu": self._qdu,
            "du_max": self._du_max,
            "limits": self._limits,
            "disturbance": self._disturbance,
            "targets": self._targets_given,
            **self._bounds,
            "control_horizon": self._nc if self._control_horizon_given else None,
            "soft_weight": self._soft_weight,
        }
        # The core's state layout (``ControllerState``): the previous sample as flags and
        # zeros, C̃ as zeros when untuned, ŷ step-major and flat, the working set as codes.
        nx, nu, ny = self._nx, self._nu, self._ny
        x_p, _, a_p, b_p = self._prev or (
            np.zeros(nx),
            None,
            np.zeros((nx, nx)),
            np.zeros((nx, nu)),
        )
        state = {
            "has_prev": self._prev is not None,
            "x_prev": x_p,
            "u_last": self._u_last,
            "a_prev": a_p,
            "b_prev": b_p,
            "covariance": np.zeros((ny, ny)) if self._cov is None else self._cov,
            "qy": self._qy,
            "prediction": self._prediction.ravel(),
            "prediction_error": self._pred_err,
            "status": self._status,
            "steps": self._steps,
            "active": [_active_code(e, nu, self._ny_b, self._nx_b) for e in self._active],
            "qp_iterations": self._qp_iterations,
            "d_prev": self._d_prev,
            "x_target": self._x_target,
            "u_target": self._u_target,
            "violation": self._violation,
        }
        return (
            type(self)._from_state,
            (payload(_FORMAT, model=self._model, config=config, state=state),),
        )

    @classmethod
    def _from_state(cls, state):
        """A controller from a ``__reduce__`` payload (``ValueError`` if foreign or corrupt).

        The configuration goes through the constructor's checks; the state is checked for
        shapes, finite entries, ``u_last`` within the bounds and a symmetric PSD ``Qy`` and
        ``C̃`` (``C̃`` with a positive diagonal).
        """
        d = open_payload(state, _FORMAT)
        return restoring(_FORMAT, lambda: cls._restore(d))

    @classmethod
    def _restore(cls, d):
        cfg = field(d, _FORMAT, "config")
        st = field(d, _FORMAT, "state")
        kwargs = {
            k: field(cfg, _FORMAT, k)
            if absent is _REQUIRED
            else (absent if cfg.get(k) is None else cfg[k])
            for k, absent in _PARAMS
        }
        ctrl = cls(field(d, _FORMAT, "model"), **kwargs)
        nx, nu, ny, n = ctrl._nx, ctrl._nu, ctrl._ny, ctrl._n
        has_prev = field(st, _FORMAT, "has_prev")
        if not isinstance(has_prev, bool):
            raise corrupt(_FORMAT, "has_prev is not a bool")
        shapes = {"x_prev": (nx,), "a_prev": (nx, nx), "b_prev": (nx, nu)}
        x_p, a_p, b_p = (check_array(k, field(st, _FORMAT, k), s) for k, s in shapes.items())
        u_last = check_array("u_last", field(st, _FORMAT, "u_last"), (nu,))
        prev = (x_p, u_last.copy(), a_p, b_p) if has_prev else None
        # u_last lies in the box, except where a rate limit held it outside ("relaxed").
        inside = np.clip(u_last, ctrl._u_min, ctrl._u_max) == u_last
        if ctrl._du_max is not None:
            inside |= np.isfinite(ctrl._du_max)
        if not np.all(inside):
            raise corrupt(_FORMAT, "u_last lies outside the input bounds")
        check_symmetric("qy", field(st, _FORMAT, "qy"), ny)
        qy = np.array(field(st, _FORMAT, "qy"), dtype=float)  # as saved, not symmetrised
        cov = field(st, _FORMAT, "covariance")
        if ctrl._tuning is None:
            check_array("covariance", cov, (ny, ny))  # zeros, as the core writes it
            cov = None
        else:
            check_symmetric("covariance", cov, ny)
            cov = np.array(cov, dtype=float)  # as saved: the filter's output is not symmetrised
            if np.any(np.diag(cov) <= 0.0):
                raise corrupt(_FORMAT, "covariance: the diagonal must be > 0")
        status = field(st, _FORMAT, "status")
        if status not in STATUSES:
            raise corrupt(_FORMAT, f"status {status!r} is not one of {STATUSES}")
        active = st.get("active", [])
        if not isinstance(active, list) or any(
            isinstance(c, bool)
            or not isinstance(c, int)
            or not 0 < abs(c) <= n * (2 * nu + ctrl._ny_b + ctrl._nx_b)
            for c in active
        ):
            raise corrupt(_FORMAT, "active: expected a list of row codes ±(row + 1)")
        active = [_active_of(c, nu, ctrl._ny_b, ctrl._nx_b, ctrl._nc) for c in active]
        iterations = st.get("qp_iterations", 0)
        if isinstance(iterations, bool) or not isinstance(iterations, int) or iterations < 0:
            raise corrupt(_FORMAT, "qp_iterations: expected an integer >= 0")
        steps = st.get("steps", 0)
        if isinstance(steps, bool) or not isinstance(steps, int) or steps < 0:
            raise corrupt(_FORMAT, "steps: expected an integer >= 0")
        ctrl._prev = prev
        ctrl._u_last = u_last.copy()
        ctrl._qy = qy.copy()
        ctrl._cov = cov
        ctrl._prediction = check_array(
            "prediction", field(st, _FORMAT, "prediction"), (n * ny,)
        ).reshape(n, ny)
        ctrl._pred_err = check_array(
            "prediction_error", field(st, _FORMAT, "prediction_error"), (ny,)
        )
        ctrl._status = status
        ctrl._active = list(active)
        ctrl._qp_iterations = iterations
        ctrl._steps = steps
        # Offset-free tracking (DESIGN §2.11); payloads from before it hold none: zeros.
        for key, size in (("d_prev", ctrl._nd), ("x_target", nx), ("u_target", nu)):
            value = st.get(key)
            value = np.zeros(size) if value is None else check_array(key, value, (size,))
            setattr(ctrl, f"_{key}", value)
        # Bounds (DESIGN §2.12); payloads from before them hold no violation: 0.
        violation = st.get("violation", 0.0)
        if isinstance(violation, bool) or not isinstance(violation, numbers.Real):
            raise corrupt(_FORMAT, "violation: expected a real number")
        violation = float(violation)
        if not (math.isfinite(violation) and violation >= 0.0):
            raise corrupt(_FORMAT, f"violation: must be a finite number >= 0, found {violation}")
        ctrl._violation = violation
        return ctrl

    def save(self, path):
        """Write a checkpoint of this controller to ``path``, atomically.

        The file is a header line and the pickle of the controller (configuration, model
        and tuning state); it is written to a temporary file in the same directory and
        renamed over ``path``, so a crash never leaves a partial checkpoint.

        Parameters
        ----------
        path : str or os.PathLike
        """
        from mpctune._checkpoint import save

        save(self, path)

    @classmethod
    def load(cls, path):
        """Read a checkpoint written by :meth:`save`; it continues bit-identically.

        A checkpoint is a pickle: load only files you trust.

        Parameters
        ----------
        path : str or os.PathLike

        Returns
        -------
        Controller

        Raises
        ------
        ValueError
            If the file is not a checkpoint of this class, or is corrupt.
        """
        from mpctune._checkpoint import load

        return load(cls, path)

    def __repr__(self):
        dist = "" if self._disturbance is None else f", nd={self._nd}"
        return (
            f"Controller(nx={self._nx}, nu={self._nu}, ny={self._ny}, horizon={self._n}, "
            f"solver={self._solver!r}, tuned={self._tuning is not None}{dist})"
        )
