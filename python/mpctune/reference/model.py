"""Fixed linear model ``x_{k+1} = A x_k + B u_k``, ``y_k = C x_k`` (DESIGN §2.1)."""

from __future__ import annotations

import numpy as np
import scipy.linalg

from ._state import field, open_payload, payload, restoring
from ._validate import MpctuneError, check_array, check_real

_FORMAT = "mpctune.reference.LinearModel"


class LinearModel:
    """Time-invariant discrete linear model.

    ``x_{k+1} = A x_k + B u_k``, ``y_k = C x_k``.  It satisfies the model protocol
    used by :class:`~mpctune.reference.Controller`: properties ``nx``, ``nu``,
    ``ny``, ``c`` and the method ``linearize(x, ts) -> (A, B)``.

    Parameters
    ----------
    a : array_like, shape (nx, nx)
        State matrix ``A``.
    b : array_like, shape (nx, nu)
        Input matrix ``B``.
    c : array_like, shape (ny, nx)
        Output matrix ``C``.

    Raises
    ------
    ValueError
        Naming the argument on a wrong shape or non-finite entries.

    Examples
    --------
    >>> from mpctune.reference import LinearModel
    >>> m = LinearModel([[1, 0.1], [0, 1]], [[0.005], [0.1]], [[1, 0]])
    >>> m.nx, m.nu, m.ny
    (2, 1, 1)
    """

    def __init__(self, a, b, c):
        # The core's order: the three conversions, then sizes and shapes, then finiteness.
        a, b, c = (
            check_array(n, v, (None, None), finite=False)
            for n, v in zip("abc", (a, b, c), strict=True)
        )
        nx = a.shape[0]
        if nx == 0:
            raise MpctuneError("a: must have at least one state")
        check_array("a", a, (nx, nx), finite=False)
        if b.shape[1] == 0:
            raise MpctuneError("b: must have at least one input column")
        check_array("b", b, (nx, None), finite=False)
        if c.shape[0] == 0:
            raise MpctuneError("c: must have at least one output row")
        check_array("c", c, (None, nx), finite=False)
        self._a, self._b, self._c = (
            check_array(n, v, v.shape) for n, v in zip("abc", (a, b, c), strict=True)
        )

    @staticmethod
    def from_continuous(a, b, c, ts):
        """Discretise ``ẋ = A_c x + B_c u``, ``y = C x`` exactly (zero-order hold) at ``ts``.

        ``[[A, B], [0, I]] = expm([[A_c, B_c], [0, 0]] ts)`` with :func:`scipy.linalg.expm`.

        Parameters
        ----------
        a : array_like, shape (nx, nx)
            Continuous state matrix ``A_c``.
        b : array_like, shape (nx, nu)
            Continuous input matrix ``B_c``.
        c : array_like, shape (ny, nx)
            Output matrix ``C``.
        ts : float
            Sample time, positive and finite.

        Returns
        -------
        LinearModel
            The discrete model ``(A, B, C)``.

        Raises
        ------
        ValueError
            Naming ``a``, ``b`` or ``c`` on a wrong shape or non-finite entries, ``ts`` if it
            is not positive and finite or the discrete matrices overflow.
        TypeError
            If ``ts`` is not a real number.

        Examples
        --------
        A double integrator at ``ts = 0.1``:

        >>> from mpctune.reference import LinearModel
        >>> m = LinearModel.from_continuous([[0, 1], [0, 0]], [[0], [1]], [[1, 0]], 0.1)
        >>> m.a.tolist(), m.b.round(6).tolist()
        ([[1.0, 0.1], [0.0, 1.0]], [[0.005], [0.1]])

        Examples
        --------
        >>> from mpctune.reference import LinearModel
        >>> m = LinearModel.from_continuous([[0, 1], [0, 0]], [[0], [1]], [[1, 0]], 0.1)
        >>> m.a.round(12).tolist(), m.b.round(12).tolist()
        ([[1.0, 0.1], [0.0, 1.0]], [[0.005], [0.1]])
        """
        cont = LinearModel(a, b, c)
        ts = check_real("ts", ts)
        if ts <= 0.0:
            raise MpctuneError(f"ts: must be positive and finite but found {ts}")
        a_d, b_d = _zoh(cont._a, cont._b, ts)
        if not (np.all(np.isfinite(a_d)) and np.all(np.isfinite(b_d))):
            raise MpctuneError(
                f"ts: the discretised model exp([[A, B], [0, 0]] ts) is not finite at ts = {ts} "
                "(overflow: too fast an unstable mode for this sample time)"
            )
        return LinearModel(a_d, b_d, cont._c)

    @staticmethod
    def from_control(sys, ts=None):
        """The model of a python-control ``StateSpace`` (twin of the core's).

        A continuous system (``sys.dt == 0``) is discretised at ``ts`` with
        :meth:`from_continuous`; a discrete one (``sys.dt > 0``) is taken as it is, and
        ``dt=True`` (sample time unspecified) needs ``ts``.

        Parameters
        ----------
        sys : control.StateSpace
            The system; ``D`` must be zero (the MPC model is ``y = C x``).
        ts : float, optional
            Sample time: required for a continuous system or ``dt=True``; for a discrete
            system it must agree with ``sys.dt``.

        Returns
        -------
        LinearModel
            The discrete model.

        Raises
        ------
        TypeError
            ``sys`` is not a ``StateSpace`` (a ``TransferFunction``: convert it with
            ``control.ss(...)``), or ``ts`` is not a real number.
        ValueError
            ``D != 0``; ``ts`` missing, not positive and finite, or disagreeing with ``sys.dt``.

        Examples
        --------
        >>> import control
        >>> from mpctune.reference import LinearModel
        >>> sys = control.ss([[0, 1], [0, 0]], [[0], [1]], [[1, 0]], 0)
        >>> LinearModel.from_control(sys, ts=0.1)
        LinearModel(nx=2, nu=1, ny=1)

        Examples
        --------
        >>> import control
        >>> from mpctune.reference import LinearModel
        >>> sys = control.ss([[0, 1], [0, 0]], [[0], [1]], [[1, 0]], 0)
        >>> LinearModel.from_control(sys, ts=0.1).nx
        2
        """
        from .._control import from_control

        return from_control(sys, ts, model=LinearModel)

    @property
    def a(self):
        """ndarray (nx, nx): state matrix ``A`` (a copy)."""
        return self._a.copy()

    @property
    def b(self):
        """ndarray (nx, nu): input matrix ``B`` (a copy)."""
        return self._b.copy()

    @property
    def c(self):
        """ndarray (ny, nx): output matrix ``C`` (a copy)."""
        return self._c.copy()

    @property
    def nx(self):
        """int: number of states."""
        return self._a.shape[0]

    @property
    def nu(self):
        """int: number of inputs."""
        return self._b.shape[1]

    @property
    def ny(self):
        """int: number of outputs."""
        return self._c.shape[0]

    def linearize(self, x, ts):
        """Return the discrete model at ``x``; for a fixed model ``x`` and ``ts`` are ignored.

        Parameters
        ----------
        x : array_like, shape (nx,)
            State (unused).
        ts : float
            Sampling period (unused; the matrices are already discrete).

        Returns
        -------
        (A, B) : tuple of ndarray
            Copies of ``a`` and ``b``.

        Examples
        --------
        >>> from mpctune.reference import LinearModel
        >>> a, b = LinearModel([[0.9]], [[1.0]], [[1.0]]).linearize(None, 0.1)
        >>> a.tolist(), b.tolist()
        ([[0.9]], [[1.0]])
        """
        return self._a.copy(), self._b.copy()

    def __reduce__(self):
        return (type(self)._from_state, (payload(_FORMAT, a=self._a, b=self._b, c=self._c),))

    @classmethod
    def _from_state(cls, state):
        """A model from a ``__reduce__`` payload (``ValueError`` if foreign or corrupt)."""
        d = open_payload(state, _FORMAT)
        return restoring(_FORMAT, lambda: cls(*(field(d, _FORMAT, k) for k in "abc")))

    def __repr__(self):
        return f"LinearModel(nx={self.nx}, nu={self.nu}, ny={self.ny})"


def discretize_if_continuous(model, a, b, ts):
    """``(A, B)`` of ``model.linearize`` as discrete matrices.

    A model whose ``continuous`` attribute is ``True`` (the bool) returns the continuous-time
    ``(A_c, B_c)`` from ``linearize``; they are discretised by the exact zero-order hold at
    ``ts``, as :meth:`LinearModel.from_continuous` does. Any other model's ``(A, B)`` are
    returned as they are.

    Parameters
    ----------
    model : object
        The model (its ``continuous`` attribute, if any, is read).
    a, b : ndarray
        What ``model.linearize(x, ts)`` returned.
    ts : float
        Sample time [s].

    Returns
    -------
    tuple of ndarray
        The discrete ``(A_k, B_k)``.

    Raises
    ------
    NumericalError
        If the discretised matrices overflow.

    Examples
    --------
    >>> import numpy as np
    >>> class Cont:
    ...     continuous = True
    >>> a, b = discretize_if_continuous(Cont(), np.zeros((1, 1)), np.ones((1, 1)), 0.5)
    >>> float(a[0, 0]), float(b[0, 0])
    (1.0, 0.5)
    """
    # The bool True only: the robot classes have a method of that name.
    if getattr(model, "continuous", False) is not True:
        return a, b
    a_d, b_d = _zoh(a, b, ts)
    if not (np.all(np.isfinite(a_d)) and np.all(np.isfinite(b_d))):
        from ._validate import NumericalError

        raise NumericalError(
            "model.linearize: the zero-order hold of the continuous (A_c, B_c) overflows at ts"
        )
    return a_d, b_d


def _zoh(a, b, ts):
    """Zero-order hold ``[[A, B], [0, I]] = expm([[A_c, B_c], [0, 0]] ts)`` (may overflow)."""
    nx, nu = a.shape[0], b.shape[1]
    aug = np.zeros((nx + nu, nx + nu))
    aug[:nx, :nx] = a * ts
    aug[:nx, nx:] = b * ts
    with np.errstate(over="ignore", invalid="ignore"):
        e = scipy.linalg.expm(aug)
    return e[:nx, :nx], e[:nx, nx:]
