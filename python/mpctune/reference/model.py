"""Fixed linear model ``x_{k+1} = A x_k + B u_k``, ``y_k = C x_k`` (DESIGN §2.1)."""

from __future__ import annotations

from ._state import field, open_payload, payload, restoring
from ._validate import check_array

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
    """

    def __init__(self, a, b, c):
        a = check_array("a", a, (None, None))
        nx = a.shape[0]
        self._a = check_array("a", a, (nx, nx))
        self._b = check_array("b", b, (nx, None))
        self._c = check_array("c", c, (None, nx))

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
