"""The twin's QP (DESIGN §2.9, §2.12): input limits, output/state bounds, a control horizon.

The criterion of §2.3, with the optional rate weight ``Δu_iᵀ Qdu Δu_i``
(``Δu_i = u_i − u_{i−1}``, ``u_{−1} = u_prev``), is the least-squares objective
``‖M u − r‖²`` of :func:`stacked_system` over the stacked input sequence
``u = [u_0; ..; u_{N−1}]`` (stage-major). The limits are rows ``lo ≤ a_rᵀ u ≤ hi`` built by
:func:`limit_rows`.

:func:`solve_limited` minimises ``‖M u − r‖²`` under those rows by the textbook *primal*
active-set method (Nocedal & Wright, *Numerical Optimization*, Algorithm 16.3), written
for clarity, not speed, and independent of the core's dual method:

1. start from a feasible input sequence (:func:`feasible_start`) with an empty working set;
2. minimise over the affine set where the working set holds with equality, by a null-space
   basis ``Z`` of the working-set normals (``scipy.linalg.null_space``) and a least-squares
   solve of ``M Z q ≈ r − M u_p`` (``numpy.linalg.lstsq``: the conditioning of ``M``, not of
   ``MᵀM``);
3. step towards that minimiser until the first row outside the working set blocks (it joins
   the set), or take the full step and recover the multipliers ``λ`` from the stationarity
   ``Mᵀ(M u − r) + Σ λ_k s_k a_k = 0``; stop if all ``λ ≥ 0``, else drop the most negative.

Every iterate is feasible, so the iteration cap (``status "max_iter"``) still returns a
feasible sequence.

DESIGN §2.12 adds rows of the output and state bounds over the prediction
(:func:`bound_rows`) and a control horizon ``Nc`` (:func:`hold_matrix`: the hold rows
``u_i − u_{i−1} = 0``, ``i ≥ Nc``, eliminated by ``u = T v``). :func:`solve_bounded` decides by
an LP (``scipy.optimize.linprog``, HiGHS) whether some input sequence meets every row; if so it
solves the hard problem from the LP's point, otherwise the softened one in ``(v, σ)`` with one
slack ``σ_r ≥ 0`` per bound row (both its sides share it), ``‖M T v − r‖² + ρ Σ_r σ_r²`` with
each bound side ``s·aᵀu − σ_r ≤ s·bound`` and the input rows hard, started from a point that
meets them all. The slacks are explicit variables here (the core keeps them implicit in its
dual method's Gram matrix); the optimum is the same. At stage 0 the box wins over the rate limit
(:func:`stage0_interval`), so the input rows alone are always feasible.
"""

from __future__ import annotations

import numpy as np
import scipy.linalg
import scipy.optimize

from .predict import prediction_matrices, terminal_matrices
from .solve import sqrt_factor

__all__ = [
    "BoundedSolution",
    "LimitRows",
    "bound_rows",
    "feasible_start",
    "hold_matrix",
    "limit_rows",
    "max_violation",
    "solve_bounded",
    "solve_limited",
    "stacked_system",
    "stage0_interval",
]

#: Feasibility tolerance of a row, relative to ``1 + |bound|`` (the unconstrained minimiser
#: is kept when it violates no row by more than this).
FEAS_TOL = 1e-11

#: A stage-0 box and rate interval apart by less than ``RELAX_SLACK · (1 + |u_prev| +
#: du_max) · (1 + |end|)`` do not make a step "relaxed" (the gap is rounding).
RELAX_SLACK = 1e-12

#: A step shorter than this, relative to ``1 + ‖u‖∞``, is rounding (no step); a row changed by
#: less than this times the step's size is not crossed by it.
STEP_TOL = 1e-12

#: The margin LP of the bounds (:func:`solve_bounded`) seeks a margin of at most this, relative
#: to ``1 + max|bound|``: enough to start the primal method off the bound rows.
MARGIN_CAP = 1e-3


def stacked_system(a, b, c, x, w, qy, qu, qf=None, qdu=None, u_prev=None):
    """The criterion as a least-squares objective ``J(u) = ‖M u − r‖²``.

    ::

        M = [ (I_N⊗Sy) G  ]     r = [ (I_N⊗Sy)(w − f) ]
            [  I_N⊗Su     ]         [        0        ]
            [ (I_N⊗Sdu) D ]         [  Sdu u_prev; 0  ]
            [   Sf Γ      ]         [   −Sf A^N x     ]

    with ``f = Φ x`` and ``G`` of :func:`~mpctune.reference.prediction_matrices`, ``Γ`` of
    :func:`~mpctune.reference.terminal_matrices` and ``D`` the difference operator
    ``(D u)_i = u_i − u_{i−1}`` (``u_{−1}`` moved to the right-hand side). The ``Sdu`` rows
    are present with ``qdu``, the ``Sf`` rows with ``qf``.

    Parameters
    ----------
    a, b, c : ndarray
        Model of the step, shapes (nx, nx), (nx, nu), (ny, nx).
    x : ndarray, shape (nx,)
        Current state.
    w : ndarray, shape (N, ny)
        Reference over the horizon.
    qy, qu : ndarray
        Output and input weights (symmetric PSD / PD).
    qf : ndarray, shape (nx, nx), optional
        Terminal weight.
    qdu : ndarray, shape (nu, nu), optional
        Rate weight.
    u_prev : ndarray, shape (nu,), optional
        ``u_{−1}`` of the rate weight (required with ``qdu``).

    Returns
    -------
    m : ndarray, shape (rows, N·nu)
    r : ndarray, shape (rows,)
    """
    n, nu = w.shape[0], b.shape[1]
    phi, g = prediction_matrices(a, b, c, n)
    eye_n = np.eye(n)
    sy_bar = np.kron(eye_n, sqrt_factor(qy))
    blocks_m = [sy_bar @ g, np.kron(eye_n, sqrt_factor(qu))]
    blocks_r = [sy_bar @ (w.reshape(-1) - phi @ x), np.zeros(n * nu)]
    if qdu is not None:
        diff = np.eye(n * nu) - np.eye(n * nu, k=-nu)  # (D u)_i = u_i − u_{i−1}
        sdu = sqrt_factor(qdu)
        blocks_m.append(np.kron(eye_n, sdu) @ diff)
        rhs = np.zeros(n * nu)
        rhs[:nu] = sdu @ u_prev
        blocks_r.append(rhs)
    if qf is not None:
        a_n, gamma = terminal_matrices(a, b, n)
        sf = sqrt_factor(qf)
        blocks_m.append(sf @ gamma)
        blocks_r.append(-sf @ (a_n @ x))
    return np.vstack(blocks_m), np.concatenate(blocks_r)


class LimitRows:
    """Rows ``lo ≤ a_rᵀ u ≤ hi`` on the stacked inputs (limits, or output/state bounds).

    Attributes
    ----------
    normals : ndarray, shape (m, N·nu)
        ``a_r`` (for a limit one ``+1``, and ``−1`` for a rate row; for a bound the row of the
        prediction matrix).
    lo, hi : ndarray, shape (m,)
        Bounds; ``±inf`` on a side that does not limit.
    labels : list of tuple
        ``(stage, index, upper_kind, lower_kind)`` per row, the kinds named as in
        ``Controller.active_constraints``.
    relaxed : bool
        Whether the stage-0 box and rate interval did not meet, so that the box's end nearest
        ``u_prev`` was taken (DESIGN §2.12).
    """

    def __init__(self, normals, lo, hi, labels, relaxed=False):
        self.normals, self.lo, self.hi = normals, lo, hi
        self.labels, self.relaxed = labels, relaxed

    @classmethod
    def empty(cls, nvar):
        """No rows, on ``nvar`` variables."""
        return cls(np.zeros((0, nvar)), np.zeros(0), np.zeros(0), [], False)

    def __len__(self):
        return self.lo.size

    def times(self, t):
        """The same rows on ``v`` where ``u = T v`` (normals ``a_rᵀ T``)."""
        return LimitRows(self.normals @ t, self.lo, self.hi, self.labels, self.relaxed)

    def __add__(self, other):
        return LimitRows(
            np.vstack([self.normals, other.normals]),
            np.concatenate([self.lo, other.lo]),
            np.concatenate([self.hi, other.hi]),
            self.labels + other.labels,
            self.relaxed or other.relaxed,
        )


def _rows(normals, lo, hi, labels, nvar, relaxed=False):
    m = len(normals)
    return LimitRows(
        np.array(normals, dtype=float).reshape(m, nvar),
        np.array(lo, dtype=float),
        np.array(hi, dtype=float),
        labels,
        relaxed,
    )


def stage0_interval(u_min, u_max, du_max, u_prev):
    """The interval of ``u_{k}`` at stage 0: the box met with ``u_prev ± du_max`` (§2.12).

    Where the two do not meet, the box wins: the interval is the single point of the box's end
    nearest ``u_prev`` and the stage is *relaxed* (the rate limit gives way), unless the gap is
    rounding (less than ``RELAX_SLACK · (1 + |u_prev| + du_max) · (1 + |end|)``).

    Parameters
    ----------
    u_min, u_max, du_max, u_prev : ndarray, shape (nu,)
        Box, rate limits (``+inf``: none) and the previous input.

    Returns
    -------
    lo, hi : ndarray, shape (nu,)
        The interval, ``lo <= hi``, inside ``[u_min, u_max]``.
    relaxed : bool
        Whether some input's box and rate interval did not meet.
    """
    lo = np.maximum(u_min, u_prev - du_max)
    hi = np.minimum(u_max, u_prev + du_max)
    relaxed = False
    for j in np.flatnonzero(lo > hi):
        end = u_max[j] if u_prev[j] > u_max[j] else u_min[j]  # the box end nearest u_prev
        slack = RELAX_SLACK * (1.0 + abs(u_prev[j]) + du_max[j]) * (1.0 + abs(end))
        relaxed = relaxed or lo[j] - hi[j] > slack
        lo[j] = hi[j] = end
    return lo, hi, relaxed


def limit_rows(u_min, u_max, du_max, u_prev, horizon, control_horizon=None):
    """Rows of the box and rate limits (DESIGN §2.9, §2.12), the box winning at stage 0.

    Stage ``i``, input ``j``: the box ``u_min_j ≤ u_{i,j} ≤ u_max_j``, and the rate limit
    ``|u_{i,j} − u_{i−1,j}| ≤ du_max_j`` with ``u_{−1} = u_prev``. At stage 0 the rate limit
    is an interval for ``u_{0,j}`` and is met with the box into one row (kinds
    ``"upper"``/``"lower"``, :func:`stage0_interval`: where they do not meet, the box's end
    nearest ``u_prev``, ``relaxed``); at stages ``≥ 1`` it is a row of its own
    (``"rate_up"``/``"rate_down"``). Only stages ``i < Nc`` have rows: from ``Nc`` on the
    inputs are held (``u_i = u_{i−1}``, the equality rows of :func:`hold_matrix`), which
    implies their box and rate rows. Rows with both sides infinite are left out.

    Parameters
    ----------
    u_min, u_max, du_max : ndarray, shape (nu,)
        Limits (``±inf``: none; ``du_max`` ≥ 0).
    u_prev : ndarray, shape (nu,)
        The input applied at the previous step.
    horizon : int
        ``N``.
    control_horizon : int, optional
        ``Nc`` (default ``N``).

    Returns
    -------
    LimitRows
        On the ``N·nu`` stacked inputs.
    """
    nu = u_prev.shape[0]
    nc = horizon if control_horizon is None else control_horizon
    nvar = horizon * nu
    normals, lo_l, hi_l, labels = [], [], [], []
    lo0, hi0, relaxed = stage0_interval(
        np.asarray(u_min, float), np.asarray(u_max, float), np.asarray(du_max, float), u_prev
    )

    def add(stage, j, lo, hi, other, kinds):
        if np.isinf(lo) and np.isinf(hi):
            return
        a = np.zeros(nvar)
        a[stage * nu + j] = 1.0
        if other is not None:
            a[other] = -1.0
        normals.append(a)
        lo_l.append(lo)
        hi_l.append(hi)
        labels.append((stage, j, *kinds))

    for i in range(nc):
        for j in range(nu):
            lo, hi = (lo0[j], hi0[j]) if i == 0 else (u_min[j], u_max[j])
            add(i, j, float(lo), float(hi), None, ("upper", "lower"))
        if i > 0:
            for j in range(nu):
                du = float(du_max[j])
                if np.isfinite(du):
                    add(i, j, -du, du, (i - 1) * nu + j, ("rate_up", "rate_down"))
    return _rows(normals, lo_l, hi_l, labels, nvar, relaxed)


def bound_rows(a, b, c, x, horizon, y_min=None, y_max=None, x_min=None, x_max=None):
    """Rows of the output and state bounds over stages ``1..N`` (DESIGN §2.12).

    ``y_min ≤ ŷ_{k+i+1} ≤ y_max`` and ``x_min ≤ x_{k+i+1} ≤ x_max`` for ``i = 0..N−1`` with
    ``ŷ = Φ x + G u`` of :func:`~mpctune.reference.prediction_matrices` (and the states' own,
    ``C = I``): the row is ``lo − f ≤ aᵀ u ≤ hi − f`` with ``a`` the row of ``G`` and ``f``
    the free response. Labels ``(i, j, "y_max", "y_min")`` and ``(i, j, "x_max", "x_min")``,
    ``i`` the row block (stage) of ``ŷ_{k+i+1}``. Rows with both sides infinite are left out.

    Parameters
    ----------
    a, b, c : ndarray
        Model of the step, shapes (nx, nx), (nx, nu), (ny, nx).
    x : ndarray, shape (nx,)
        State ``x_k`` (the deviation ``x_k − x_s`` with targets).
    horizon : int
        ``N``.
    y_min, y_max : ndarray, shape (ny,), optional
        Output bounds (in the frame of ``x``: ``y_min − y_s`` with targets).
    x_min, x_max : ndarray, shape (nx,), optional
        State bounds (``x_min − x_s`` with targets).

    Returns
    -------
    LimitRows
        On the ``N·nu`` stacked inputs.
    """
    nx, nu = b.shape
    nvar = horizon * nu
    normals, lo_l, hi_l, labels = [], [], [], []
    groups = []
    if y_min is not None or y_max is not None:
        groups.append((c, y_min, y_max, ("y_max", "y_min")))
    if x_min is not None or x_max is not None:
        groups.append((np.eye(nx), x_min, x_max, ("x_max", "x_min")))
    for out, lo_b, hi_b, kinds in groups:
        n_out = out.shape[0]
        lo_b = np.full(n_out, -np.inf) if lo_b is None else lo_b
        hi_b = np.full(n_out, np.inf) if hi_b is None else hi_b
        phi, g = prediction_matrices(a, b, out, horizon)
        f = phi @ x
        for i in range(horizon):
            for j in range(n_out):
                if np.isinf(lo_b[j]) and np.isinf(hi_b[j]):
                    continue
                r = i * n_out + j
                normals.append(g[r])
                lo_l.append(lo_b[j] - f[r])
                hi_l.append(hi_b[j] - f[r])
                labels.append((i, j, *kinds))
    rows = _rows(normals, lo_l, hi_l, labels, nvar)
    # stage-major, as the core's layout: outputs before states within a stage
    order = sorted(range(len(labels)), key=lambda k: (labels[k][0], labels[k][2][0] == "x"))
    return LimitRows(
        rows.normals[order], rows.lo[order], rows.hi[order], [labels[k] for k in order]
    )


def hold_matrix(nu, horizon, control_horizon):
    """``T`` of the control horizon: ``u = T v``, ``v = [u_0; ..; u_{Nc−1}]``.

    The inputs from stage ``Nc`` on repeat ``u_{Nc−1}`` (the equality rows
    ``u_i − u_{i−1} = 0``, ``i = Nc..N−1``, of DESIGN §2.12, eliminated).

    Parameters
    ----------
    nu, horizon, control_horizon : int
        ``nu``, ``N`` and ``Nc``.

    Returns
    -------
    ndarray, shape (N·nu, Nc·nu)
    """
    blocks = np.zeros((horizon, control_horizon))
    for i in range(horizon):
        blocks[i, min(i, control_horizon - 1)] = 1.0
    return np.kron(blocks, np.eye(nu))


def max_violation(rows, u):
    """Largest violation of the rows at ``u``, relative to ``1 + |bound|``.

    Parameters
    ----------
    rows : LimitRows
    u : ndarray, shape (N·nu,)

    Returns
    -------
    float
        ``max_r (a_rᵀu − hi_r) / (1 + |hi_r|)`` and ``(lo_r − a_rᵀu) / (1 + |lo_r|)``
        (negative inside), ``0`` without rows.
    """
    if rows.lo.size == 0:
        return 0.0
    v = rows.normals @ u
    with np.errstate(invalid="ignore"):
        up = np.where(np.isfinite(rows.hi), (v - rows.hi) / (1 + np.abs(rows.hi)), -np.inf)
        down = np.where(np.isfinite(rows.lo), (rows.lo - v) / (1 + np.abs(rows.lo)), -np.inf)
    return float(max(up.max(), down.max()))


def feasible_start(u_min, u_max, du_max, u_prev, horizon):
    """A feasible input sequence for :func:`limit_rows` of the same arguments.

    The constant sequence ``u_i = u_0``, ``u_0`` the point of the stage-0 interval
    (:func:`stage0_interval`) nearest ``u_prev``, or zero clipped into the box for an input
    without a rate limit: it lies in the box, and ``Δu = 0`` meets every rate and hold row.

    Parameters
    ----------
    u_min, u_max, du_max : ndarray, shape (nu,)
        Limits, as for :func:`limit_rows`.
    u_prev : ndarray, shape (nu,)
        The input applied at the previous step.
    horizon : int
        ``N``.

    Returns
    -------
    ndarray, shape (N·nu,)
    """
    lo, hi, _ = stage0_interval(
        np.asarray(u_min, float), np.asarray(u_max, float), np.asarray(du_max, float), u_prev
    )
    u0 = np.clip(np.where(np.isfinite(du_max), u_prev, 0.0), lo, hi)
    return np.tile(u0, horizon)


def _equality_minimiser(m, r, rows, work):
    """Minimiser of ``‖M u − r‖²`` on ``{u : a_kᵀ u = bound_k, k in work}``."""
    nvar = m.shape[1]
    if not work:
        return np.linalg.lstsq(m, r, rcond=None)[0]
    a_w = rows.normals[[k for k, _ in work]]
    b_w = np.array([rows.hi[k] if s > 0 else rows.lo[k] for k, s in work])
    u_p = np.linalg.lstsq(a_w, b_w, rcond=None)[0]
    z = scipy.linalg.null_space(a_w)
    if z.shape[1] == 0:
        return u_p
    q = np.linalg.lstsq(m @ z, r - m @ u_p, rcond=None)[0]
    u = u_p + z @ q
    assert u.shape == (nvar,)
    return u


def _multipliers(m, r, rows, work, u):
    """``λ`` of the working set at ``u``: ``Mᵀ(M u − r) + Σ_k λ_k s_k a_k = 0`` (least squares)."""
    grad = m.T @ (m @ u - r)
    n_w = np.array([s * rows.normals[k] for k, s in work])
    return np.linalg.lstsq(n_w.T, -grad, rcond=None)[0]


def solve_limited(m, r, rows, u_start, max_iter):
    """Minimise ``‖M u − r‖²`` under ``rows`` by the primal active-set method.

    Parameters
    ----------
    m : ndarray, shape (rows, n)
        Least-squares matrix of full column rank.
    r : ndarray
        Right-hand side.
    rows : LimitRows
        The limits.
    u_start : ndarray, shape (n,)
        A feasible starting point (:func:`feasible_start`).
    max_iter : int
        Iteration cap (an iteration adds or drops one row of the working set).

    Returns
    -------
    u : ndarray, shape (n,)
        The minimiser (the last, feasible iterate when the cap was reached).
    work : list of (int, float)
        The final working set: row index and side (+1 upper, −1 lower).
    iterations : int
    optimal : bool
        ``False`` if the cap was reached.
    """
    u = np.array(u_start, dtype=float)
    work = []
    scale = np.linalg.norm(m, 2) ** 2 * (1.0 + np.linalg.norm(u)) + np.linalg.norm(m.T @ r)
    for it in range(1, max_iter + 1):
        target = _equality_minimiser(m, r, rows, work)
        p = target - u
        # Step length: the first row outside the working set that the step would cross.
        # A step of the size of rounding is no step (it would add rows that depend on the
        # working set); neither is a row whose value the step changes by rounding only.
        alpha, blocking = 1.0, None
        in_work = {k for k, _ in work}
        if np.linalg.norm(p, np.inf) > STEP_TOL * (1.0 + np.linalg.norm(u, np.inf)):
            ap = rows.normals @ p
            au = rows.normals @ u
            tiny = STEP_TOL * np.linalg.norm(p, np.inf)
            for k in range(rows.lo.size):
                if k in in_work:
                    continue
                for side, bound in ((1.0, rows.hi[k]), (-1.0, rows.lo[k])):
                    rate = side * ap[k]
                    if np.isfinite(bound) and rate > tiny:
                        step = max(side * (bound - au[k]), 0.0) / rate
                        if step < alpha:
                            alpha, blocking = step, (k, side)
        if blocking is not None:
            u = u + alpha * p
            work.append(blocking)
            continue
        u = target
        if not work:
            return u, work, it, True
        lam = _multipliers(m, r, rows, work, u)
        k = int(np.argmin(lam))
        if lam[k] >= -1e-12 * scale:
            return u, work, it, True
        del work[k]
    return u, work, max_iter, False


def _margin_lp(rows, bounds, nvar):
    """The input sequence of largest common margin ``δ`` inside the bound rows (an LP).

    ``max δ`` subject to the input ``rows`` and ``aᵀv + δ ≤ hi``, ``aᵀv − δ ≥ lo`` for every
    bound row, ``δ ≤`` :data:`MARGIN_CAP` ``· (1 + max|bound|)`` (``scipy.optimize.linprog``,
    HiGHS, tight tolerances). The hard problem is feasible when ``δ* ≥ 0``; ``−δ*`` is then
    the least largest violation otherwise. A positive margin keeps the start of the primal
    method off the bound rows.

    Returns
    -------
    v : ndarray, shape (nvar,) or None
        The LP's point (``None`` if HiGHS failed).
    delta : float
        ``δ*`` (``-inf`` if HiGHS failed).
    """
    a_ub, b_ub = [], []
    for r, side in ((rows, 0.0), (bounds, 1.0)):
        for k in range(len(r)):
            if np.isfinite(r.hi[k]):
                a_ub.append(np.r_[r.normals[k], side])
                b_ub.append(r.hi[k])
            if np.isfinite(r.lo[k]):
                a_ub.append(np.r_[-r.normals[k], side])
                b_ub.append(-r.lo[k])
    finite = np.concatenate([bounds.lo[np.isfinite(bounds.lo)], bounds.hi[np.isfinite(bounds.hi)]])
    cap = MARGIN_CAP * (1.0 + float(np.max(np.abs(finite), initial=0.0)))
    cost = np.zeros(nvar + 1)
    cost[-1] = -1.0
    res = scipy.optimize.linprog(
        cost,
        A_ub=np.array(a_ub),
        b_ub=np.array(b_ub),
        bounds=[(None, None)] * nvar + [(None, cap)],
        method="highs",
        options={"primal_feasibility_tolerance": 1e-10, "dual_feasibility_tolerance": 1e-10},
    )
    if res.x is None:
        return None, -np.inf
    return res.x[:nvar], float(res.x[-1])


def _soft_rows(rows, bounds):
    """The rows of the soft problem on ``(v, σ)``, one slack ``σ_r`` per bound row (DESIGN §2.12).

    The input rows hard (zero on the slack columns); for bound row ``r`` each finite side
    ``s·aᵀv − σ_r ≤ s·bound`` (one row per side, both sides on the same ``σ_r``); and
    ``σ_r ≥ 0`` (labelled ``None``: not a constraint of the controller's).

    Parameters
    ----------
    rows : LimitRows
        Input rows on ``v`` (``nv`` variables).
    bounds : LimitRows
        Bound rows on ``v`` (``p`` rows).

    Returns
    -------
    LimitRows
        On the ``nv + p`` variables ``(v, σ)``.
    """
    nvar, p = rows.normals.shape[1], len(bounds)
    normals = [np.c_[rows.normals, np.zeros((len(rows), p))]]
    lo, hi, labels = [rows.lo], [rows.hi], list(rows.labels)
    for k in range(p):
        stage, j, up_kind, down_kind = bounds.labels[k]
        e = np.zeros(p)
        e[k] = 1.0
        if np.isfinite(bounds.hi[k]):  # aᵀv − σ_k ≤ hi
            normals.append(np.r_[bounds.normals[k], -e][None])
            lo.append([-np.inf])
            hi.append([bounds.hi[k]])
            labels.append((stage, j, up_kind, None))
        if np.isfinite(bounds.lo[k]):  # aᵀv + σ_k ≥ lo
            normals.append(np.r_[bounds.normals[k], e][None])
            lo.append([bounds.lo[k]])
            hi.append([np.inf])
            labels.append((stage, j, None, down_kind))
    normals.append(np.c_[np.zeros((p, nvar)), np.eye(p)])  # σ ≥ 0
    lo.append(np.zeros(p))
    hi.append(np.full(p, np.inf))
    labels += [None] * p
    return LimitRows(np.vstack(normals), np.concatenate(lo), np.concatenate(hi), labels)


class BoundedSolution:
    """What :func:`solve_bounded` found.

    Attributes
    ----------
    u : ndarray, shape (N·nu,)
        The input sequence (``T v``).
    active : list of (int, int, str)
        The final working set as ``(stage, index, kind)`` (the hold rows not included).
    iterations : int
        Primal active-set iterations, both phases summed (the LP not counted).
    phase : {"hard", "soft"}
        Which problem the sequence solves.
    optimal : bool
        ``False`` if the phase that returned stopped at its iteration cap.
    slack : ndarray, shape (p,)
        The soft problem's ``σ``, one per bound row in the order of the ``bounds`` given to
        :func:`solve_bounded` (zeros in the hard phase); at the soft optimum ``σ_r`` is the
        violation of row ``r`` by ``u``.
    """

    def __init__(self, u, active, iterations, phase, optimal, slack):
        self.u, self.active, self.iterations = u, active, iterations
        self.phase, self.optimal, self.slack = phase, optimal, slack


def _named(rows, work):
    out = []
    for k, s in work:
        label = rows.labels[k]
        if label is not None:
            out.append((label[0], label[1], label[2] if s > 0 else label[3]))
    return sorted(out)


def solve_bounded(m, r, inputs, bounds, t, u_start, soft_weight, max_iter, soft_max_iter=None):
    """Minimise ``‖M u − r‖²`` under input rows, output/state bounds and a control horizon.

    DESIGN §2.12, on the reduced variables ``v`` of ``u = T v`` (:func:`hold_matrix`):

    1. without bound rows, the input rows alone, from the feasible ``u_start``;
    2. with bound rows, the LP of :func:`_margin_lp` decides: if some ``v`` meets every row
       (``δ* ≥ −FEAS_TOL · (1 + max|bound|)``), the hard problem from the LP's point (every
       row hard; the primal method never moves a row further out than it starts);
    3. if it is infeasible, or the hard phase reached its cap: the soft problem in ``(v, σ)``
       with one slack per bound row, ``‖M T v − r‖² + ρ Σ_r σ_r²`` subject to the input rows,
       ``s·aᵀv − σ_r ≤ s·bound`` on each side of bound row ``r`` and ``σ ≥ 0``
       (:func:`_soft_rows`), from ``v`` of ``u_start`` and each ``σ_r`` above the violation of
       its row there (strictly inside every row). Its least-squares matrix
       ``[M T, 0; 0, √ρ I]`` has full column rank with ``M``'s, so the criterion is strictly
       convex and the optimum unique. Its cap is ``soft_max_iter`` (default ``max_iter`` plus
       the number of bound rows: every slack's own row ``σ_r ≥ 0`` may have to join the
       working set; the count is the twin's own).

    Parameters
    ----------
    m : ndarray, shape (rows, N·nu)
        Least-squares matrix of full column rank (:func:`stacked_system`).
    r : ndarray
        Right-hand side.
    inputs : LimitRows
        Input rows (:func:`limit_rows`, stages below ``Nc``; empty with ``limits="clip"``).
    bounds : LimitRows
        Bound rows (:func:`bound_rows`).
    t : ndarray, shape (N·nu, Nc·nu)
        :func:`hold_matrix`.
    u_start : ndarray, shape (N·nu,)
        Meets the input rows and is held from ``Nc`` on (:func:`feasible_start`).
    soft_weight : float
        ``ρ > 0``.
    max_iter : int
        Iteration cap of the hard phase.
    soft_max_iter : int, optional
        Iteration cap of the soft phase (default ``max_iter`` plus the number of bound rows).

    Returns
    -------
    BoundedSolution
    """
    nv = t.shape[1]
    mt, rows, brows = m @ t, inputs.times(t), bounds.times(t)
    v_start = np.linalg.lstsq(t, u_start, rcond=None)[0]
    iterations = 0
    if len(brows) == 0:
        v, work, it, optimal = solve_limited(mt, r, rows, v_start, max_iter)
        return BoundedSolution(t @ v, _named(rows, work), it, "hard", optimal, np.zeros(0))
    p = len(brows)
    v_lp, delta = _margin_lp(rows, brows, nv)
    finite = np.concatenate([brows.lo[np.isfinite(brows.lo)], brows.hi[np.isfinite(brows.hi)]])
    scale = 1.0 + float(np.max(np.abs(finite), initial=0.0))
    if v_lp is not None and delta >= -FEAS_TOL * scale:
        both = rows + brows
        v, work, it, optimal = solve_limited(mt, r, both, v_lp, max_iter)
        iterations += it
        if optimal:
            return BoundedSolution(t @ v, _named(both, work), iterations, "hard", True, np.zeros(p))
    soft = _soft_rows(rows, brows)
    value = brows.normals @ v_start
    with np.errstate(invalid="ignore"):
        viol = np.fmax(value - brows.hi, brows.lo - value)  # per row, either side
    sigma0 = np.maximum(viol, 0.0)
    sigma0 += 1e-6 * (1.0 + sigma0)  # strictly inside the softened rows and σ ≥ 0
    m_soft = np.block(
        [[mt, np.zeros((mt.shape[0], p))], [np.zeros((p, nv)), np.sqrt(soft_weight) * np.eye(p)]]
    )
    r_soft = np.r_[r, np.zeros(p)]
    cap = max_iter + p if soft_max_iter is None else soft_max_iter
    z, work, it, optimal = solve_limited(m_soft, r_soft, soft, np.r_[v_start, sigma0], cap)
    iterations += it
    return BoundedSolution(
        t @ z[:nv], _named(soft, work), iterations, "soft", optimal, np.maximum(z[nv:], 0.0)
    )
