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
7. :meth:`~Controller._constrain`: with ``limits="exact"`` the minimiser under the box and rate
   limits over the whole horizon (:mod:`.qp`);
8. :meth:`~Controller._roll_out`: ``u_k`` = first block clipped into ``[u_min, u_max]``, then
   into ``u_prev ± du_max``, and the prediction ``ŷ``;
9. :meth:`~Controller._commit`: remember ``x_k, u_k, A_k, B_k`` and the results.

All arguments are validated before anything changes, so a rejected call leaves the
controller exactly as it was.
"""

from __future__ import annotations

import math

import numpy as np
import scipy.linalg

from mpctune import _core

from ._state import corrupt, field, open_payload, payload, restoring
from ._validate import (
    MpctuneError,
    NumericalError,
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
    feasible_start,
    limit_rows,
    max_violation,
    solve_limited,
    stacked_system,
)
from .solve import solve_qr, solve_riccati
from .tuning import CovarianceTuning, filter_covariance, penalisation

_FORMAT = "mpctune.reference.Controller"
SOLVERS = ("qr", "riccati")
ON_INVALID = ("raise", "hold")
LIMITS = ("exact", "clip")
STATUSES = ("ok", "held", "max_iter", "relaxed")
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
)
#: The constrained solve's iteration cap is this many iterations per input variable (plus 50),
#: the core's ``MAX_QP_ITER_PER_VARIABLE``.
MAX_QP_ITER_PER_VARIABLE = _core.MAX_QP_ITER_PER_VARIABLE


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


def _active_code(entry, nu):
    """An active limit ``(stage, input, kind)`` as the core's code ``±(row + 1)`` of its QP row
    ``row = stage·2nu + (0 box | 1 rate)·nu + input``, ``+`` for an upper bound."""
    stage, i, kind = entry
    row = stage * 2 * nu + (kind.startswith("rate")) * nu + i
    return int(row + 1 if kind in ("upper", "rate_up") else -(row + 1))


def _active_of(code, nu):
    """:func:`_active_code` inverted (``Controller::active_constraints`` of the core)."""
    r = abs(code) - 1
    stage, rate, i = r // (2 * nu), (r // nu) % 2, r % nu
    kind = ("upper", "lower", "rate_up", "rate_down")[2 * rate + (code < 0)]
    return (stage, i, kind)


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
        Quadratic input weight, symmetric PD.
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
        (a QP, :mod:`mpctune.reference.qp`), or solve unconstrained and clip the first input
        into the box, then into ``u_prev ± du_max``.

    Raises
    ------
    ValueError
        Naming the offending argument.

    Notes
    -----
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
        self._qu = check_symmetric("qu", qu, nu, definite=True)
        self._qf = None if qf is None else check_symmetric("qf", qf, nx)
        self._qdu = None if qdu is None else check_symmetric("qdu", qdu, nu)
        self._tuning = _as_tuning(tuning)
        self._solver = check_choice("solver", solver, SOLVERS)
        self._u_min = _bound("u_min", u_min, nu, -np.inf)
        self._u_max = _bound("u_max", u_max, nu, np.inf)
        self._du_max = _rate_limit(du_max, nu)
        if np.any(self._u_min > self._u_max):
            raise MpctuneError("u_min: must be <= u_max element-wise")
        self._limits = check_choice("limits", limits, LIMITS)
        self._given = {"u_min": u_min is not None, "u_max": u_max is not None}
        limited = u_min is not None or u_max is not None or du_max is not None
        self._exact = limited and limits == "exact"
        self._max_iter = MAX_QP_ITER_PER_VARIABLE * self._n * nu + 50
        self._on_invalid = check_choice("on_invalid", on_invalid, ON_INVALID)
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

    def step(self, x, w, *, a=None, b=None, u_prev=None, prediction_error=None):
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

        Returns
        -------
        ndarray, shape (nu,)
            ``u_k``, the first block of the optimal sequence, clipped into the box and then
            into ``u_prev ± du_max`` (which leaves an exactly constrained input unchanged).
        """
        try:
            self._free.pop()
        except IndexError:
            raise RuntimeError(
                "Controller.step: the controller is in use by another thread; a Controller is "
                "not thread-safe: give each thread its own (copy.deepcopy) or guard it with a lock"
            ) from None
        try:
            return self._step(x, w, a, b, u_prev, prediction_error)
        finally:
            self._free.append(True)

    def _step(self, x, w, a, b, u_prev, prediction_error=None):
        """One step by the core's stages (``Controller::step``, ``rust/mpc/controller.rs``),
        under their names: only the last, :meth:`_commit`, writes the state, so a step that
        stops anywhere before it changes nothing; an unusable measurement stops it with
        :class:`_Invalid`, handled by ``on_invalid``."""
        try:
            x, w, a, b, u_prev, e_given = self._check_step(x, w, a, b, u_prev, prediction_error)
            a, b = self._stage_model(x, a, b)
            e = self._prediction_error(x, u_prev, e_given)
            cov, qy = self._penalise(e)
        except _Invalid as stop:
            return self._invalid(str(stop))
        w = self._reference(w)
        u_last = self._u_last if u_prev is None else u_prev
        u_seq = self._solve(a, b, x, w, qy, u_last)
        u_seq, status, active, iterations = self._constrain(a, b, x, w, qy, u_last, u_seq)
        u_k, prediction = self._roll_out(a, b, x, u_seq, u_last)
        e = np.zeros(self._ny) if e is None else e
        self._commit(x, a, b, u_k, u_seq, e, cov, qy, prediction, status, active, iterations)
        return u_k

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

    def _prediction_error(self, x, u_prev, given):
        """3. ``e_k = C (x_k − A_{k−1} x_{k−1} − B_{k−1} u_{k−1})``, or the given one; ``None``
        at the first step without a given error (nothing to filter)."""
        if given is not None:
            return given.copy()
        if self._prev is None:
            return None
        x_p, u_p, a_p, b_p = self._prev
        u_used = u_p if u_prev is None else u_prev
        with np.errstate(over="ignore", invalid="ignore"):
            return self._c @ (x - (a_p @ x_p + b_p @ u_used))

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

    def _constrain(self, a, b, x, w, qy, u_last, u_seq):
        """7. With exact limits, the minimiser under them from ``u_seq``; returns
        ``(u_seq, status, active, iterations)``."""
        if self._exact:
            return self._limited(a, b, x, w, qy, u_last, u_seq)
        return u_seq, "ok", [], 0

    def _roll_out(self, a, b, x, u_seq, u_last):
        """8. ``u_k = u_0`` clipped into the box, then into ``u_last ± du_max``, and ``ŷ``
        (N, ny) of the frozen model under ``u_seq``."""
        u_k = np.clip(u_seq[0], self._u_min, self._u_max)
        if self._du_max is not None:
            finite = np.isfinite(self._du_max)
            rate = np.clip(u_k, u_last - self._du_max, u_last + self._du_max)
            u_k = np.where(finite, rate, u_k)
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

    def _limited(self, a, b, x, w, qy, u_prev, u_unc):
        """The minimiser under the limits, from the unconstrained ``u_unc`` (N, nu).

        Returns ``(u_seq, status, active, iterations)``; ``u_unc`` itself (0 iterations) when
        it violates no limit by more than ``FEAS_TOL``.
        """
        n, nu = self._n, self._nu
        du = np.full(nu, np.inf) if self._du_max is None else self._du_max
        rows = limit_rows(self._u_min, self._u_max, du, u_prev, n)
        status = "relaxed" if rows.relaxed else "ok"
        if max_violation(rows, u_unc.reshape(-1)) <= FEAS_TOL:
            return u_unc, status, [], 0
        m, r = stacked_system(a, b, self._c, x, w, qy, self._qu, self._qf, self._qdu, u_prev)
        start = feasible_start(self._u_min, self._u_max, du, u_prev, n)
        u, work, iterations, optimal = solve_limited(m, r, rows, start, self._max_iter)
        active = sorted(
            (rows.labels[k][0], rows.labels[k][1], rows.labels[k][2 if s > 0 else 3])
            for k, s in work
        )
        return u.reshape(n, nu), status if optimal else "max_iter", active, iterations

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
        """ndarray (N, ny): last predicted outputs ``ŷ = f + G u`` (zeros before any step)."""
        return self._prediction.copy()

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

        ``"ok"`` solved (with its limits, exactly); ``"held"`` met NaN/Inf and held the
        previous input; ``"max_iter"`` the constrained solve reached its iteration cap (the
        twin's own count, see :attr:`qp_iterations`) and the first input of its last, feasible
        iterate was clipped; ``"relaxed"`` the previous input lies beyond ``[u_min, u_max]`` by
        more than the rate limit recovers in one step, so the box was widened stage by stage
        to the nearest reachable input and that problem solved exactly.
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
    def qp_iterations(self):
        """int: iterations of the last exactly constrained solve (0 if no limit was active).

        The twin's primal active-set iterations (:func:`~mpctune.reference.qp.solve_limited`),
        not comparable with the core's dual iterations.
        """
        return self._qp_iterations

    @property
    def active_constraints(self):
        """list of (int, int, str): limits active at the last exactly constrained solve.

        ``(stage, input, kind)``, ``kind`` ``"upper"``/``"lower"`` (the box; at stage 0 the
        box met with the rate interval ``u_prev ± du_max``) or ``"rate_up"``/``"rate_down"``
        (stages >= 1): the final working set of the primal active-set method, sorted (the
        core lists the same set in its working-set order).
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
            "active": [_active_code(e, nu) for e in self._active],
            "qp_iterations": self._qp_iterations,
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
            isinstance(c, bool) or not isinstance(c, int) or not 0 < abs(c) <= 2 * n * nu
            for c in active
        ):
            raise corrupt(_FORMAT, "active: expected a list of row codes ±(row + 1)")
        active = [_active_of(c, nu) for c in active]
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
        return (
            f"Controller(nx={self._nx}, nu={self._nu}, ny={self._ny}, horizon={self._n}, "
            f"solver={self._solver!r}, tuned={self._tuning is not None})"
        )
