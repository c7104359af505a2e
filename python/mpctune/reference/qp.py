"""Exact input limits of the twin (DESIGN §2.9): the condensed QP and a primal active set.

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
"""

from __future__ import annotations

import numpy as np
import scipy.linalg

from .predict import prediction_matrices, terminal_matrices
from .solve import sqrt_factor

__all__ = [
    "LimitRows",
    "feasible_start",
    "limit_rows",
    "max_violation",
    "solve_limited",
    "stacked_system",
]

#: Feasibility tolerance of a row, relative to ``1 + |bound|`` (the unconstrained minimiser
#: is kept when it violates no row by more than this).
FEAS_TOL = 1e-11

#: A box out of the rate limit's reach by less than ``RELAX_SLACK · (1 + |u_prev| + reach) ·
#: (1 + |bound|)`` is not relaxed (the gap is rounding).
RELAX_SLACK = 1e-12

#: A step shorter than this, relative to ``1 + ‖u‖∞``, is rounding (no step); a row changed by
#: less than this times the step's size is not crossed by it.
STEP_TOL = 1e-12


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
    """The limits over the horizon as rows ``lo ≤ a_rᵀ u ≤ hi`` on the stacked inputs.

    Attributes
    ----------
    normals : ndarray, shape (m, N·nu)
        ``a_r`` (one ``+1``, and ``−1`` for a rate row).
    lo, hi : ndarray, shape (m,)
        Bounds; ``±inf`` on a side that does not limit.
    labels : list of tuple
        ``(stage, input, upper_kind, lower_kind)`` per row, the kinds named as in
        ``Controller.active_constraints``.
    relaxed : bool
        Whether a box was widened because the rate limit cannot reach it from ``u_prev``.
    """

    def __init__(self, normals, lo, hi, labels, relaxed):
        self.normals, self.lo, self.hi = normals, lo, hi
        self.labels, self.relaxed = labels, relaxed


def limit_rows(u_min, u_max, du_max, u_prev, horizon):
    """Rows of the box and rate limits (DESIGN §2.9), with the relaxation rule.

    Stage ``i``, input ``j``: the box ``u_min_j ≤ u_{i,j} ≤ u_max_j``, and the rate limit
    ``|u_{i,j} − u_{i−1,j}| ≤ du_max_j`` with ``u_{−1} = u_prev``. At stage 0 the rate limit
    is an interval for ``u_{0,j}`` and is met with the box into one row (kinds
    ``"upper"``/``"lower"``); at stages ``≥ 1`` it is a row of its own (``"rate_up"``/
    ``"rate_down"``). Where ``u_prev`` lies so far outside the box that the rate limit cannot
    reach it by stage ``i`` (``u_prev_j − (i+1)·du_max_j > u_max_j``, or the mirror image,
    beyond a rounding-size slack :data:`RELAX_SLACK`), that stage's box is widened to the
    nearest reachable value,
    ``max(u_max_j, u_prev_j − (i+1)·du_max_j)`` (``min(u_min_j, u_prev_j + (i+1)·du_max_j)``
    below). Rows with both sides infinite are left out.

    Parameters
    ----------
    u_min, u_max, du_max : ndarray, shape (nu,)
        Limits (``±inf``: none; ``du_max`` ≥ 0).
    u_prev : ndarray, shape (nu,)
        The input applied at the previous step.
    horizon : int
        ``N``.

    Returns
    -------
    LimitRows
    """
    nu = u_prev.shape[0]
    normals, lo_l, hi_l, labels = [], [], [], []
    relaxed = False

    def add(stage, j, lo, hi, other, kinds):
        if np.isinf(lo) and np.isinf(hi):
            return
        a = np.zeros(horizon * nu)
        a[stage * nu + j] = 1.0
        if other is not None:
            a[other] = -1.0
        normals.append(a)
        lo_l.append(lo)
        hi_l.append(hi)
        labels.append((stage, j, *kinds))

    for i in range(horizon):
        for j in range(nu):
            lo, hi, du = float(u_min[j]), float(u_max[j]), float(du_max[j])
            if np.isfinite(du):
                reach = (i + 1) * du
                # out of reach by more than rounding (RELAX_SLACK): a smaller gap is left to the
                # feasibility tolerance, not reported as a relaxation
                slack = RELAX_SLACK * (1.0 + abs(u_prev[j]) + reach)
                if u_prev[j] + reach < lo - slack * (1.0 + abs(lo)):
                    lo, relaxed = u_prev[j] + reach, True
                if u_prev[j] - reach > hi + slack * (1.0 + abs(hi)):
                    hi, relaxed = u_prev[j] - reach, True
                if i == 0:
                    lo, hi = max(lo, u_prev[j] - du), min(hi, u_prev[j] + du)
            add(i, j, lo, hi, None, ("upper", "lower"))
        if i > 0:
            for j in range(nu):
                du = float(du_max[j])
                if np.isfinite(du):
                    add(i, j, -du, du, (i - 1) * nu + j, ("rate_up", "rate_down"))
    m = len(normals)
    return LimitRows(
        np.array(normals).reshape(m, horizon * nu),
        np.array(lo_l, dtype=float),
        np.array(hi_l, dtype=float),
        labels,
        relaxed,
    )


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

    Input by input, from ``u_{−1} = u_prev``: ``u_i`` is ``u_{i−1}`` moved into stage ``i``'s
    (relaxed) box by at most ``du_max`` — the relaxation rule makes that interval non-empty.
    Without a rate limit, ``u_i`` is zero clipped into the box.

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
    nu = u_prev.shape[0]
    u = np.zeros((horizon, nu))
    for j in range(nu):
        prev, du = float(u_prev[j]), float(du_max[j])
        for i in range(horizon):
            lo, hi = float(u_min[j]), float(u_max[j])
            if np.isfinite(du):
                lo = min(lo, u_prev[j] + (i + 1) * du)  # relaxed box of stage i
                hi = max(hi, u_prev[j] - (i + 1) * du)
                lo, hi = max(lo, prev - du), min(hi, prev + du)
            start = prev if np.isfinite(du) else 0.0
            prev = min(max(start, lo), hi)
            u[i, j] = prev
    return u.reshape(-1)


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
