"""Argument validation shared by the reference modules: the core's rules and classes.

Every check raises an error whose message starts with the name of the offending argument,
e.g. ``"a: expected (3, 3) but found (3, 4)"``, of the class the core raises for the same
argument (read from ``mpctune._core``): :class:`TypeError` for a value of the wrong type (not
a real number or array, a ``bool`` where a number is due), :class:`ShapeError` for a wrong
shape and :class:`MpctuneError` for a wrong value; :class:`NumericalError` is what the solvers
raise for a numerical failure. The tolerances are the core's constants, read from
``mpctune._core`` too, so that each is written once.
"""

from __future__ import annotations

import numbers
import operator

import numpy as np

from mpctune import _core
from mpctune._core import MpctuneError, NumericalError, ShapeError

__all__ = [
    "SYM_TOL",
    "ArgumentTypeError",
    "MpctuneError",
    "NumericalError",
    "ShapeError",
    "as_real_array",
    "check_array",
    "check_choice",
    "check_positive_int",
    "check_real",
    "check_symmetric",
]

#: Kept as a name for older imports: the core raises a plain ``TypeError`` for a wrong type,
#: and so does the twin now.
ArgumentTypeError = TypeError

#: Relative tolerance of the symmetry and semi-definiteness checks of the weights, scaled by
#: ``max(1, max|Q|)`` (the core's ``SYM_TOL``).
SYM_TOL = _core.SYM_TOL


def _fmt_shape(shape):
    return (
        "("
        + ", ".join("*" if s is None else str(s) for s in shape)
        + (",)" if len(shape) == 1 else ")")
    )


def as_real_array(name, value):
    """``value`` as a fresh float64 ndarray, as the core reads an array argument.

    Raises
    ------
    TypeError
        Naming ``name``, if ``value`` is not array-like or its dtype is not real (bool, integer
        or floating point): complex, strings and objects are refused, as by the core.
    """
    try:
        arr = np.asarray(value)
    except Exception:
        raise TypeError(f"{name}: expected a real array, found {type(value).__name__}") from None
    if arr.dtype.kind not in "biuf":
        raise TypeError(f"{name}: expected a real (float64) array, found dtype {arr.dtype}")
    return arr.astype(float)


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
    TypeError
        If ``value`` is not a real array (:func:`as_real_array`).
    ShapeError
        ``"name: expected (3, 3) but found (3, 4)"`` on a shape mismatch.
    MpctuneError
        ``"name: contains NaN or Inf"`` on non-finite entries.
    """
    arr = as_real_array(name, value)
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


def check_positive_int(name, value, minimum=1, maximum=2**64 - 1):
    """``value`` as ``int`` if it is an integer (anything with ``__index__``, not ``bool``)
    in ``[minimum, maximum]``, as the core's integer arguments.

    Raises
    ------
    TypeError
        Not an integer (a ``float`` or ``bool`` included).
    MpctuneError
        Out of range, naming ``name``.
    """
    if isinstance(value, (bool, np.bool_)):
        raise TypeError(f"{name}: expected an integer, found {type(value).__name__}")
    try:
        v = operator.index(value)
    except TypeError:
        raise TypeError(f"{name}: expected an integer, found {type(value).__name__}") from None
    if not minimum <= v <= maximum:
        raise MpctuneError(f"{name}: must be an integer in [{minimum}, {maximum}] but found {v}")
    return int(v)


def check_real(name, value, *, allow_inf=False):
    """Check ``value`` is a finite real scalar (not bool); return it as ``float``.

    With ``allow_inf`` an infinite value is accepted too (NaN never is).

    Raises
    ------
    TypeError
        Not a real number (``bool`` and complex included).
    MpctuneError
        NaN, or infinite without ``allow_inf``.
    """
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Real):
        raise TypeError(f"{name}: expected a real number but found {type(value).__name__}")
    value = float(value)
    if np.isnan(value) or (not allow_inf and not np.isfinite(value)):
        raise MpctuneError(f"{name}: must be finite but found {value}")
    return value


def check_choice(name, value, choices):
    """``value`` if it is one of the strings ``choices``.

    Raises
    ------
    TypeError
        Not a ``str``.
    MpctuneError
        A string not among ``choices``.
    """
    if not isinstance(value, str):
        raise TypeError(f"{name}: expected a str, found {type(value).__name__}")
    if value not in choices:
        raise MpctuneError(f"{name}: must be one of {choices} but found {value!r}")
    return value


def model_sizes(model):
    """``(nx, nu, ny, c)`` of a model argument, by the core's rules for ``model=``.

    A model has ``nx``, ``nu`` (integers in ``[1, MAX_MODEL_DIM]``), ``c`` (``(ny, nx)``, finite)
    and ``linearize``; ``ny`` is the number of rows of ``c``.

    Raises
    ------
    TypeError
        A missing attribute or a size that is not an integer, naming ``model``.
    MpctuneError, ShapeError
        A size out of range, or a ``c`` of the wrong shape or not finite.
    """

    def attr(n):
        try:
            return getattr(model, n)
        except AttributeError:
            raise TypeError(
                "model: expected mpctune.LinearModel, mpctune.MovingSlide or an object with nx, "
                f"nu, ny, c and linearize(x, ts); {type(model).__name__} has no {n!r}"
            ) from None

    nx = check_positive_int("model.nx", attr("nx"), 1, _core.MAX_MODEL_DIM)
    nu = check_positive_int("model.nu", attr("nu"), 1, _core.MAX_MODEL_DIM)
    c = as_real_array("model.c", attr("c"))
    if c.ndim != 2 or c.shape[1] != nx or c.shape[0] < 1:
        raise ShapeError(f"model.c: expected (ny, {nx}) but found {_fmt_shape(c.shape)}")
    if not np.all(np.isfinite(c)):
        raise MpctuneError("model.c: contains NaN or Inf")
    attr("linearize")  # present (called at the first step, as by the core)
    return nx, nu, c.shape[0], c
