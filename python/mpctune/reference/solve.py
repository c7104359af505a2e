"""The two solvers of the finite-horizon criterion (DESIGN §2.3–§2.5).

Both minimise, over ``u = [u_k; ..; u_{k+N-1}]``,

    J = Σ_{i=1..N} (ŷ_{k+i} − w_{k+i})ᵀ Qy (ŷ_{k+i} − w_{k+i})
      + Σ_{i=0..N-1} u_{k+i}ᵀ Qu u_{k+i}
      + x_{k+N}ᵀ Qf x_{k+N}

for the frozen model ``x_{i+1} = A x_i + B u_i``, ``ŷ_i = C x_i`` (``Qf = 0`` by default)
and return the whole optimal sequence, shape ``(N, nu)``; the controller applies only
its first row (receding horizon).

* :func:`solve_qr` — one-shot stacked least squares (paper eq. (4)), Householder QR
  (``numpy.linalg.qr``) and a triangular back-substitution.
* :func:`solve_riccati` — backward Riccati / dynamic-programming recursion with an
  affine tracking term (paper §3.1), then a forward roll-out.
"""

from __future__ import annotations

import numpy as np
import scipy.linalg

from mpctune import _core

from ._validate import NumericalError, check_array, check_symmetric
from .predict import prediction_matrices, terminal_matrices

#: Largest ``(max L_ii / min L_ii)²`` of the Cholesky factor of ``H = Qu + BᵀPB`` accepted per
#: stage (the Rust core's ``MAX_STAGE_CONDITION``): beyond it the gains lose > 4 digits.
MAX_STAGE_CONDITION = _core.MAX_STAGE_CONDITION


def sqrt_factor(q):
    """Square-root factor ``S`` of a symmetric PSD weight, ``Sᵀ S = Q``.

    Computed from the eigen-decomposition ``Q = V Λ Vᵀ`` as ``S = Λ^{1/2} Vᵀ``
    (eigenvalues below zero by round-off are set to zero). Unlike Cholesky this also
    works for a semidefinite ``Q`` (e.g. an output that is not penalised). Any ``S``
    with ``SᵀS = Q`` gives the same least-squares problem, so the choice does not
    change the solution.

    Parameters
    ----------
    q : ndarray, shape (n, n)
        Symmetric positive semidefinite matrix.

    Returns
    -------
    ndarray, shape (n, n)

    Examples
    --------
    >>> import numpy as np
    >>> from mpctune.reference.solve import sqrt_factor
    >>> q = np.array([[4.0, 2.0], [2.0, 3.0]])
    >>> s = sqrt_factor(q)
    >>> bool(np.allclose(s.T @ s, q))
    True
    """
    q = 0.5 * (q + q.T)
    lam, v = np.linalg.eigh(q)
    return np.sqrt(np.clip(lam, 0.0, None))[:, None] * v.T


def _check_problem(a, b, c, x, w, qy, qu, qf):
    a = check_array("a", a, (None, None))
    nx = a.shape[0]
    a = check_array("a", a, (nx, nx))
    b = check_array("b", b, (nx, None))
    c = check_array("c", c, (None, nx))
    nu, ny = b.shape[1], c.shape[0]
    x = check_array("x", x, (nx,))
    w = check_array("w", w, (None, ny))
    if w.shape[0] < 1:
        raise ValueError("w: expected at least one row (horizon >= 1)")
    qy = check_symmetric("qy", qy, ny)
    qu = check_symmetric("qu", qu, nu, definite=True)
    qf = np.zeros((nx, nx)) if qf is None else check_symmetric("qf", qf, nx)
    return a, b, c, x, w, qy, qu, qf


# Overflow in the products is not warned about: it is detected and raised as NumericalError.
@np.errstate(over="ignore", invalid="ignore")
def solve_qr(a, b, c, x, w, qy, qu, qf=None):
    """Minimise ``J`` by the stacked least squares of DESIGN §2.4.

    With square-root factors ``Sy``, ``Su``, ``Sf`` (``SyᵀSy = Qy`` etc., see
    :func:`sqrt_factor`), prediction matrices ``f = Φ x``, ``G``
    (:func:`~mpctune.reference.prediction_matrices`) and terminal map
    ``x_{k+N} = A^N x + Γ u`` (:func:`~mpctune.reference.predict.terminal_matrices`)::

        minimise ‖ M u − r ‖²,   M = [ (I_N⊗Sy) G ]     r = [ (I_N⊗Sy)(w − f) ]
                                     [  I_N⊗Su    ]         [        0        ]
                                     [   Sf Γ     ]         [   −Sf A^N x     ]

    solved as ``M = Q R`` (reduced Householder QR), ``R u = Qᵀ r``. The ``Sf`` rows
    are present only when ``qf`` is given.

    Parameters
    ----------
    a : array_like, shape (nx, nx)
    b : array_like, shape (nx, nu)
    c : array_like, shape (ny, nx)
    x : array_like, shape (nx,)
        Current state ``x_k``.
    w : array_like, shape (N, ny)
        Reference ``w_{k+1}..w_{k+N}``; its length is the horizon ``N``.
    qy : array_like, shape (ny, ny)
        Quadratic output weight, symmetric PSD.
    qu : array_like, shape (nu, nu)
        Quadratic input weight, symmetric PD.
    qf : array_like, shape (nx, nx), optional
        Quadratic terminal-state weight, symmetric PSD (default: none, i.e. 0).

    Returns
    -------
    u : ndarray, shape (N, nu)
        The optimal sequence ``u_k..u_{k+N-1}``.

    Raises
    ------
    NumericalError
        The stacked problem overflows (a model, state or weight out of range).

    Examples
    --------
    >>> import numpy as np
    >>> from mpctune.reference import solve_qr
    >>> a, b, c = np.array([[1.0, 0.1], [0.0, 1.0]]), np.array([[0.005], [0.1]]), np.eye(1, 2)
    >>> u = solve_qr(a, b, c, np.zeros(2), np.ones((10, 1)), np.eye(1), 1e-2 * np.eye(1))
    >>> u.shape, bool(u[0, 0] > 0)  # push towards y = 1
    ((10, 1), True)
    """
    a, b, c, x, w, qy, qu, qf_ = _check_problem(a, b, c, x, w, qy, qu, qf)
    n, nu = w.shape[0], b.shape[1]
    phi, g = prediction_matrices(a, b, c, n)
    f = phi @ x
    eye_n = np.eye(n)
    sy_bar = np.kron(eye_n, sqrt_factor(qy))  # I_N ⊗ Sy
    su_bar = np.kron(eye_n, sqrt_factor(qu))  # I_N ⊗ Su
    blocks_m = [sy_bar @ g, su_bar]
    blocks_r = [sy_bar @ (w.reshape(-1) - f), np.zeros(n * nu)]
    if qf is not None:
        a_n, gamma = terminal_matrices(a, b, n)
        sf = sqrt_factor(qf_)
        blocks_m.append(sf @ gamma)
        blocks_r.append(-sf @ (a_n @ x))
    m = np.vstack(blocks_m)
    r = np.concatenate(blocks_r)
    if not (np.all(np.isfinite(m)) and np.all(np.isfinite(r))):
        raise NumericalError(
            "qr solve: the criterion overflows (model, state or weights out of range)"
        )
    q_fac, r_fac = np.linalg.qr(m, mode="reduced")
    u = scipy.linalg.solve_triangular(r_fac, q_fac.T @ r, lower=False)
    return u.reshape(n, nu)


@np.errstate(over="ignore", invalid="ignore")
def solve_riccati(a, b, c, x, w, qy, qu, qf=None):
    """Minimise ``J`` by the backward Riccati recursion of DESIGN §2.5.

    The cost-to-go from ``x_i`` is ``V_i(x) = xᵀ S_i x − 2 s_iᵀ x + const``, started
    from ``S_N = Qf`` (default 0), ``s_N = 0``. For ``i = N−1, .., 0``::

        P    = Cᵀ Qy C + S_{i+1}          p    = Cᵀ Qy w_{k+i+1} + s_{i+1}
        H    = Qu + Bᵀ P B
        K_i  = H⁻¹ Bᵀ P A                 k_i  = H⁻¹ Bᵀ p
        S_i  = Aᵀ P A − Aᵀ P B K_i        s_i  = Aᵀ p − Aᵀ P B k_i

    and the optimal law is ``u_{k+i} = −K_i x_{k+i} + k_i``, rolled forward from
    ``x_k`` with ``x_{k+i+1} = A x_{k+i} + B u_{k+i}``. Cost O(N).

    Parameters
    ----------
    a, b, c, x, w, qy, qu, qf
        As :func:`solve_qr`.

    Returns
    -------
    u : ndarray, shape (N, nu)
        The optimal sequence ``u_k..u_{k+N-1}`` (identical to :func:`solve_qr`).

    Raises
    ------
    NumericalError
        ``Qu + BᵀPB`` is not finite (overflow), not positive definite or too ill-conditioned
        at some stage (the QR solver goes further: use it).
    ShapeError
        As :func:`solve_qr`.

    Examples
    --------
    >>> import numpy as np
    >>> from mpctune.reference import solve_qr, solve_riccati
    >>> a, b, c = np.array([[1.0, 0.1], [0.0, 1.0]]), np.array([[0.005], [0.1]]), np.eye(1, 2)
    >>> args = (a, b, c, np.zeros(2), np.ones((5, 1)), np.eye(1), 1e-2 * np.eye(1))
    >>> bool(np.allclose(solve_riccati(*args), solve_qr(*args), rtol=1e-9))
    True
    """
    a, b, c, x, w, qy, qu, qf = _check_problem(a, b, c, x, w, qy, qu, qf)
    n, nu = w.shape[0], b.shape[1]
    cqc = c.T @ qy @ c
    s_mat = qf.copy()  # S_N
    s_vec = np.zeros(a.shape[0])  # s_N
    gains = [None] * n
    for i in range(n - 1, -1, -1):
        p_mat = cqc + s_mat
        p_vec = c.T @ qy @ w[i] + s_vec  # w[i] = w_{k+i+1}
        bp = b.T @ p_mat
        h = qu + bp @ b
        if not np.all(np.isfinite(h)):
            raise NumericalError(
                f"Riccati: the criterion overflows at stage {i} of {n} (Qu + BᵀPB is not finite: "
                "model, state or weights out of range)"
            )
        try:
            h_fac = scipy.linalg.cho_factor(0.5 * (h + h.T))
        except np.linalg.LinAlgError:
            raise NumericalError("Riccati: Qu + BᵀPB is not positive definite") from None
        diag = np.abs(np.diag(h_fac[0]))
        if (diag.max() / diag.min()) ** 2 > MAX_STAGE_CONDITION:
            raise NumericalError("Riccati: Qu + BᵀPB is too ill-conditioned; use the qr solver")
        k_fb = scipy.linalg.cho_solve(h_fac, bp @ a)
        k_ff = scipy.linalg.cho_solve(h_fac, b.T @ p_vec)
        apb = a.T @ bp.T  # Aᵀ P B
        s_mat = a.T @ p_mat @ a - apb @ k_fb
        s_mat = 0.5 * (s_mat + s_mat.T)
        s_vec = a.T @ p_vec - apb @ k_ff
        gains[i] = (k_fb, k_ff)
    u = np.zeros((n, nu))
    xi = x.copy()
    for i, (k_fb, k_ff) in enumerate(gains):
        u[i] = -k_fb @ xi + k_ff
        xi = a @ xi + b @ u[i]
    bad = np.flatnonzero(~np.isfinite(u))
    if bad.size:
        i = int(bad[0])
        raise NumericalError(f"Riccati: the solve produced a non-finite input u[{i}] = {u.flat[i]}")
    return u
