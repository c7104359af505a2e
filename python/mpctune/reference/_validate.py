"""Argument validation shared by the reference modules.

Every check raises a :class:`ValueError` whose message starts with the name of the
offending argument, e.g. ``"a: expected (3, 3) but found (3, 4)"``: of the core's classes
(read from ``mpctune._core``, so the twin raises the same ones) :class:`ShapeError` for a
wrong shape and :class:`MpctuneError` for a wrong value; :class:`NumericalError` is what the
solvers raise for a numerical failure.
"""

from __future__ import annotations

import numbers

import numpy as np

from mpctune._core import MpctuneError, NumericalError, ShapeError

__all__ = [
    "ArgumentTypeError",
    "MpctuneError",
    "NumericalError",
    "ShapeError",
    "check_array",
    "check_positive_int",
    "check_real",
    "check_symmetric",
]


class ArgumentTypeError(ValueError, TypeError):
    """An argument of the wrong type; both a ``ValueError`` and a ``TypeError``."""


#: Relative tolerance used for the symmetry and semi-definiteness checks.
SYM_TOL = 1e-9


def _fmt_shape(shape):
    return (
        "("
        + ", ".join("*" if s is None else str(s) for s in shape)
        + (",)" if len(shape) == 1 else ")")
    )


def check_array(name, value, shape, *, finite=True):
    """Convert ``value`` to a float ndarray and check its shape (and finiteness).

    Parameters
    ----------
    name : str
        Argument name used in the error message.
    value : array_like
        The value to check.
    shape : tuple of (int or None)
        Expected shape; ``None`` matches any length in that dimension.
    finite : bool, optional
        Also require all entries to be finite (default ``True``).

    Returns
    -------
    numpy.ndarray
        A fresh float64 copy of ``value``.

    Raises
    ------
    ShapeError
        ``"name: expected (3, 3) but found (3, 4)"`` on a shape mismatch.
    MpctuneError
        ``"name: contains NaN or Inf"`` on non-finite entries.
    ValueError
        If ``value`` cannot be converted to a float array.
    """
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name}: cannot convert to a float array ({exc})") from None
    ok = arr.ndim == len(shape) and all(
        s is None or s == n for s, n in zip(shape, arr.shape, strict=True)
    )
    if not ok:
        raise ShapeError(f"{name}: expected {_fmt_shape(shape)} but found {_fmt_shape(arr.shape)}")
    if finite and not np.all(np.isfinite(arr)):
        raise MpctuneError(f"{name}: contains NaN or Inf")
    return arr


def check_symmetric(name, value, n, *, definite=False):
    """Check an ``(n, n)`` weight is symmetric positive (semi-)definite.

    Symmetry and the eigenvalue sign are tested to the relative tolerance
    ``SYM_TOL * max(1, ||M||)``; the returned matrix is the exact symmetric part
    ``(M + Mᵀ)/2``.

    Raises
    ------
    ValueError
        Naming ``name`` if the matrix has the wrong shape, is not finite, not
        symmetric, or not positive semidefinite (``definite=False``) / positive
        definite (``definite=True``).
    """
    m = check_array(name, value, (n, n))
    scale = max(1.0, float(np.max(np.abs(m))) if m.size else 1.0)
    if np.max(np.abs(m - m.T), initial=0.0) > SYM_TOL * scale:
        raise MpctuneError(f"{name}: must be symmetric")
    m = 0.5 * m + 0.5 * m.T  # halves first: no overflow near the largest float
    eig = np.linalg.eigvalsh(m) if n else np.zeros(0)
    if definite:
        if n and eig[0] <= 0.0:
            raise MpctuneError(f"{name}: must be positive definite (min eigenvalue {eig[0]:.3g})")
    elif n and eig[0] < -SYM_TOL * scale:
        raise MpctuneError(f"{name}: must be positive semidefinite (min eigenvalue {eig[0]:.3g})")
    return m


def check_positive_int(name, value, minimum=1):
    """Check ``value`` is an integer (not bool) ``>= minimum``; return it as ``int``."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise ArgumentTypeError(f"{name}: expected an integer but found {type(value).__name__}")
    if value < minimum:
        raise MpctuneError(f"{name}: must be >= {minimum} but found {value}")
    return int(value)


def check_real(name, value, *, allow_inf=False):
    """Check ``value`` is a finite real scalar (not bool); return it as ``float``.

    With ``allow_inf`` an infinite value is accepted too (NaN never is).
    """
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise ArgumentTypeError(f"{name}: expected a real number but found {type(value).__name__}")
    value = float(value)
    if np.isnan(value) or (not allow_inf and not np.isfinite(value)):
        raise MpctuneError(f"{name}: must be finite but found {value}")
    return value
