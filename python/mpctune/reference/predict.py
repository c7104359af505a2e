"""Prediction matrices of the frozen model over the horizon (DESIGN §2.2).

With ``u = [u_k; ..; u_{k+N-1}]`` (stacked, length ``N·nu``) the output predictions
``ŷ = [ŷ_{k+1}; ..; ŷ_{k+N}]`` are

    ŷ = f + G u,      f = Φ x_k,

    Φ = [C A; C A²; ..; C A^N]                      (N·ny × nx)
    G_{ij} = C A^{i-j} B  for j ≤ i, 0 otherwise    (N·ny × N·nu, blocks i, j = 1..N)

and the terminal state is ``x_{k+N} = A^N x_k + Γ u`` with
``Γ = [A^{N-1} B, .., A B, B]`` (nx × N·nu).
"""

from __future__ import annotations

import numpy as np

from ._validate import check_array, check_positive_int


def _check_abc(a, b, c):
    a = check_array("a", a, (None, None))
    nx = a.shape[0]
    a = check_array("a", a, (nx, nx))
    b = check_array("b", b, (nx, None))
    c = check_array("c", c, (None, nx))
    return a, b, c


def prediction_matrices(a, b, c, horizon):
    """Free-response and forced-response matrices ``Φ`` and ``G``.

    Parameters
    ----------
    a : array_like, shape (nx, nx)
    b : array_like, shape (nx, nu)
    c : array_like, shape (ny, nx)
    horizon : int
        Prediction horizon ``N >= 1``.

    Returns
    -------
    phi : ndarray, shape (N·ny, nx)
        Row block ``i`` (``i = 1..N``) is ``C A^i``.
    g : ndarray, shape (N·ny, N·nu)
        Block ``(i, j)`` is ``C A^{i-j} B`` for ``j <= i`` and zero above the diagonal.

    Notes
    -----
    ``f = Φ x_k`` is the free response and ``ŷ = f + G u`` the prediction.

    Examples
    --------
    >>> import numpy as np
    >>> from mpctune.reference import prediction_matrices
    >>> a, b, c = np.array([[1.0, 0.1], [0.0, 1.0]]), np.array([[0.005], [0.1]]), np.eye(1, 2)
    >>> phi, g = prediction_matrices(a, b, c, 3)
    >>> phi.shape, g.shape, bool(np.allclose(phi[2], c @ a @ a @ a))  # ŷ_{k+3} = C A³ x_k + …
    ((3, 2), (3, 3), True)
    """
    a, b, c = _check_abc(a, b, c)
    n = check_positive_int("horizon", horizon)
    nx, nu, ny = a.shape[0], b.shape[1], c.shape[0]
    # markov[m] = C A^m B, m = 0..N-1 ; powers C A^i, i = 1..N
    phi = np.zeros((n * ny, nx))
    markov = []
    ca = c.copy()  # C A^0
    for i in range(n):
        markov.append(ca @ b)  # C A^i B
        ca = ca @ a  # C A^{i+1}
        phi[i * ny : (i + 1) * ny, :] = ca
    g = np.zeros((n * ny, n * nu))
    for i in range(n):  # block row i ↔ ŷ_{k+i+1}
        for j in range(i + 1):  # block column j ↔ u_{k+j}
            g[i * ny : (i + 1) * ny, j * nu : (j + 1) * nu] = markov[i - j]
    return phi, g


def terminal_matrices(a, b, horizon):
    """Terminal-state map ``x_{k+N} = A^N x_k + Γ u``.

    Parameters
    ----------
    a : array_like, shape (nx, nx)
    b : array_like, shape (nx, nu)
    horizon : int
        Prediction horizon ``N >= 1``.

    Returns
    -------
    a_n : ndarray, shape (nx, nx)
        ``A^N``.
    gamma : ndarray, shape (nx, N·nu)
        ``[A^{N-1} B, A^{N-2} B, .., B]`` (block ``j`` multiplies ``u_{k+j}``).

    Examples
    --------
    >>> import numpy as np
    >>> from mpctune.reference import terminal_matrices
    >>> a, b = np.array([[1.0, 0.1], [0.0, 1.0]]), np.array([[0.005], [0.1]])
    >>> a_n, gamma = terminal_matrices(a, b, 3)
    >>> bool(np.allclose(a_n, a @ a @ a)), gamma.shape
    (True, (2, 3))
    """
    a = check_array("a", a, (None, None))
    nx = a.shape[0]
    a = check_array("a", a, (nx, nx))
    b = check_array("b", b, (nx, None))
    n = check_positive_int("horizon", horizon)
    nu = b.shape[1]
    gamma = np.zeros((nx, n * nu))
    apow_b = b.copy()  # A^0 B, goes into the last block
    for j in range(n - 1, -1, -1):
        gamma[:, j * nu : (j + 1) * nu] = apow_b
        apow_b = a @ apow_b
    a_n = np.linalg.matrix_power(a, n)
    return a_n, gamma
