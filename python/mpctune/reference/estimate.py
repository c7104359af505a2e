"""Output feedback: the Kalman filter twin of ``rust/mpc/estimate.rs`` (issue 15).

The model is ``x_{k+1} = A_k x_k + B_k u_k + w_k``, ``y_k = C x_k + v_k`` with
``w ~ N(0, q)``, ``v ~ N(0, r)``, ``(A_k, B_k) = model.linearize(x̂_{k−1}, ts)`` and ``C`` the
model's output matrix. One :meth:`KalmanFilter.update`:

.. math::

    \\hat x^- = A \\hat x_{k-1} + B u_{k-1}, \\quad P^- = A P A^T + Q, \\\\
    e_k = y_k - C \\hat x^-, \\quad K = P^- C^T (C P^- C^T + R)^{-1}, \\\\
    \\hat x_k = \\hat x^- + K e_k, \\quad P = (I - K C) P^- (I - K C)^T + K R K^T

(Joseph form, symmetrised). The first update after construction or ``reset()`` corrects the
prior ``x0``, ``p0`` only. ``steady=True`` uses the gain of
``scipy.linalg.solve_discrete_are`` (a :class:`LinearModel` only).

With a disturbance model (``disturbance=``, DESIGN §2.11) the same filter runs on the augmented
state ``ξ = (x, d)``: ``A_ξ = [A Bd; 0 I]``, ``B_ξ = [B; 0]``, ``C_ξ = [C Cd]``, process
covariance ``diag(q, qd)``.
"""

from __future__ import annotations

import numbers

import numpy as np
import scipy.linalg

from mpctune import _core

from ._state import field, open_payload, payload, restoring
from ._validate import (
    MpctuneError,
    NumericalError,
    check_array,
    check_real,
    model_sizes,
)
from .model import discretize_if_continuous

__all__ = ["DISTURBANCE_RANK_TOL", "SYMMETRY_TOL", "KalmanFilter", "check_covariance"]

#: Relative tolerance of the symmetry / semi-definiteness checks of ``q``, ``r``, ``p0``
#: (scaled by ``max|m_ij|`` alone, as the core's ``estimate::SYMMETRY_TOL``).
SYMMETRY_TOL = _core.SYMMETRY_TOL
#: The observability test of a disturbance model, ``rank [A − I, Bd; C, Cd] = nx + nd``, counts
#: the singular values above this times the largest (DESIGN §2.11).
DISTURBANCE_RANK_TOL = _core.DISTURBANCE_RANK_TOL
_FORMAT = "mpctune.reference.KalmanFilter"
_OVERFLOW = "numerical failure: the filter's estimate or covariance overflowed"


def check_covariance(name, value, n, *, definite=False):
    """Check an ``(n, n)`` covariance is symmetric PSD (``definite``: PD); return ``(M + Mᵀ)/2``.

    Parameters
    ----------
    name : str
        Argument name used in the error message.
    value : array_like, shape (n, n)
        The covariance.
    n : int
        Its size.
    definite : bool, optional
        Require positive definiteness (default: semi-definiteness).

    Returns
    -------
    ndarray, shape (n, n)
        The symmetric part.

    Raises
    ------
    ShapeError
        On a wrong shape.
    MpctuneError
        On NaN/Inf, asymmetry beyond ``SYMMETRY_TOL · max|m_ij|``, or an eigenvalue below
        ``−SYMMETRY_TOL · max|m_ij|`` (``definite``: not positive).

    Examples
    --------
    >>> from mpctune.reference.estimate import check_covariance
    >>> check_covariance("r", [[2.0, 1.0], [1.0, 2.0]], 2, definite=True).tolist()
    [[2.0, 1.0], [1.0, 2.0]]
    >>> check_covariance("r", [[1.0, 0.0], [0.0, 0.0]], 2, definite=True)
    Traceback (most recent call last):
    ...
    mpctune.MpctuneError: r: must be symmetric positive definite but its smallest eigenvalue ...
    """
    m = check_array(name, value, (n, n))
    scale = float(np.max(np.abs(m)))
    asym = np.abs(m - m.T)
    if np.max(asym) > SYMMETRY_TOL * scale:
        j, i = np.unravel_index(np.argmax(np.triu(asym, 1).T), asym.shape)
        raise MpctuneError(
            f"{name}: must be symmetric but entry ({i}, {j}) = {m[i, j]} differs from "
            f"({j}, {i}) = {m[j, i]}"
        )
    m = 0.5 * (m + m.T)
    lo = float(np.linalg.eigvalsh(m)[0])
    ok = lo > 0.0 if definite else lo >= -SYMMETRY_TOL * scale
    if not ok:
        what = "positive definite" if definite else "positive semi-definite"
        raise MpctuneError(
            f"{name}: must be symmetric {what} but its smallest eigenvalue is {lo:.0e}"
        )
    return m


def _filter_disturbance(disturbance, nx, nu, ny):
    """``(given, bd, cd, nd)`` of a filter's ``disturbance`` argument, by the controller's
    rules (``bd`` is ``None`` for ``"input"``: ``B_k`` of each step)."""
    from .controller import _disturbance

    return _disturbance(disturbance, nx, nu, ny)


def _is_linear(model):
    from mpctune._core import LinearModel as CoreLinear

    from .model import LinearModel

    return isinstance(model, LinearModel | CoreLinear)


class KalmanFilter:
    """Kalman filter on the controller's model: the estimate ``x̂_k`` from ``y = C x + v``.

    The NumPy twin of :class:`mpctune.KalmanFilter` (same names and semantics): predict
    ``x̂⁻ = A x̂_{k−1} + B u_prev``, ``P⁻ = A P Aᵀ + q`` with ``(A, B) =
    model.linearize(x̂_{k−1}, ts)``, then correct with the innovation ``e_k = y − C x̂⁻`` (the
    paper's prediction error) in Joseph form. The first update after construction or
    ``reset()`` corrects the prior only.

    Parameters
    ----------
    model : object
        ``nx``, ``nu``, ``ny``, ``c`` (ny, nx) and ``linearize(x, ts) -> (A, B)``.
    ts : float
        Sample time [s], positive and finite.
    q : array_like, shape (nx, nx)
        Process covariance, symmetric PSD.
    r : array_like, shape (ny, ny)
        Measurement covariance, symmetric PD.
    x0 : array_like, shape (nx,), optional
        Prior mean (default zeros).
    p0 : array_like, shape (nx + nd, nx + nd), optional
        Prior covariance of ``(x, d)``, symmetric PSD (default the identity); not with
        ``steady=True``. ``(nx, nx)`` without a disturbance model (``nd = 0``).
    steady : bool, optional
        Fixed gain ``K∞ = X Cᵀ (C X Cᵀ + r)⁻¹``, ``X`` from
        ``scipy.linalg.solve_discrete_are(Aᵀ, Cᵀ, q, r)``; ``p`` is then the constant
        a-posteriori covariance. A ``LinearModel`` only. With a disturbance model the DARE of
        the augmented pair ``(A_ξ, C_ξ)``.
    disturbance : {None, "input", "output"} or tuple (bd, cd), optional
        Integrating disturbance model, as :class:`~mpctune.reference.Controller`'s
        (DESIGN §2.11): the filter then estimates ``ξ = (x, d)`` with ``d⁺ = d``,
        ``x⁺ = A x + B u + Bd d``, ``y = C x + Cd d``. Refused (``ValueError`` naming
        ``disturbance``) when the outputs cannot see it: ``rank [A − I, Bd; C, Cd] < nx + nd``
        at ``x0`` (singular values above ``DISTURBANCE_RANK_TOL · σ_max``).
    qd : array_like, shape (nd, nd), optional
        Process covariance of ``d``, symmetric PSD; required with a disturbance model.
    d0 : array_like, shape (nd,), optional
        Prior mean of ``d`` (default zeros); with a disturbance model only. ``p0`` is then
        ``(nx + nd, nx + nd)``.

    Attributes
    ----------
    x : ndarray, shape (nx,)
        Estimate ``x̂_k``.
    d : ndarray, shape (nd,)
        Estimate ``d̂_k`` of the disturbance (empty without a disturbance model).
    p : ndarray, shape (nx + nd, nx + nd)
        The covariance of ``(x̂, d̂)``.
    innovation : ndarray, shape (ny,)
        ``e_k`` of the last update (zeros before the first).
    gain : ndarray, shape (nx + nd, ny)
        ``K_k`` of the last update (zeros before the first; ``K∞`` when steady).
    nd : int
        Number of disturbance states (0 without a disturbance model).
    steps : int
        Updates since construction or ``reset()``.

    Raises
    ------
    ValueError
        Naming the argument (shape, NaN/Inf, symmetry, definiteness, ``ts``); ``steady``
        with a state-dependent model or without stabilising DARE solution.
    TypeError
        ``steady`` not a bool, ``ts`` not a real number, or a model without the protocol.

    Examples
    --------
    >>> import numpy as np
    >>> from mpctune import reference as ref
    >>> m = ref.LinearModel([[1, 0.1], [0, 1]], [[0.005], [0.1]], [[1, 0]])
    >>> kf = ref.KalmanFilter(m, 0.1, 1e-4 * np.eye(2), [[1e-2]])
    >>> kf.update([0.5], [0.0]).round(4).tolist()
    [0.495, 0.0]
    >>> ref.KalmanFilter(m, 0.1, 1e-4 * np.eye(2), [[1e-2]], steady=True).gain.round(4).tolist()
    [[0.159], [0.0917]]
    """

    def __init__(
        self,
        model,
        ts,
        q,
        r,
        *,
        x0=None,
        p0=None,
        steady=False,
        disturbance=None,
        qd=None,
        d0=None,
    ):
        nx, nu, ny, self._c = model_sizes(model)
        self._ts = check_real("ts", ts)
        if not self._ts > 0:
            raise MpctuneError(f"ts: must be positive and finite but found {self._ts}")
        if not isinstance(steady, bool | np.bool_):
            raise TypeError(f"steady: expected a bool but found {type(steady).__name__}")
        self._q = check_covariance("q", q, nx)
        self._r = check_covariance("r", r, ny, definite=True)
        given, bd, cd, nd = _filter_disturbance(disturbance, nx, nu, ny)
        self._disturbance, self._bd, self._cd, self._nd = given, bd, cd, nd
        if given is None:
            for name, value in (("qd", qd), ("d0", d0)):
                if value is not None:
                    raise MpctuneError(f"{name}: given, but the filter has no disturbance model")
            self._qd = np.zeros((0, 0))
        else:
            if qd is None:
                raise MpctuneError("qd: required with a disturbance model (nd × nd, PSD)")
            self._qd = check_covariance("qd", qd, nd)
        nxi = nx + nd
        x0 = None if x0 is None else check_array("x0", x0, (nx,))
        d0 = None if d0 is None else check_array("d0", d0, (nd,))
        p0 = None if p0 is None else check_array("p0", p0, (nxi, nxi))
        self._given = {"x0": x0, "p0": p0, "d0": d0}
        x0 = np.zeros(nx) if x0 is None else x0.copy()
        if given is not None:
            self._check_observable(model, x0)
        self._q_aug = scipy.linalg.block_diag(self._q, self._qd) if nd else self._q
        self._c_aug = np.hstack([self._c, cd]) if nd else self._c
        x0 = np.concatenate([x0, np.zeros(nd) if d0 is None else d0]) if nd else x0
        if steady:
            if not _is_linear(model):
                raise MpctuneError(
                    "steady: steady=True needs a time-invariant LinearModel; this model is "
                    "re-linearised every step (use the time-varying filter, steady=False)"
                )
            if p0 is not None:
                raise MpctuneError("p0: not used with steady=True")
            a_lin = np.asarray(model.a, dtype=float)
            b_lin = np.asarray(model.b, dtype=float)
            p, k = self._steady(self._augment(a_lin, b_lin)[0] if nd else a_lin)
        else:
            p = np.eye(nxi) if p0 is None else check_covariance("p0", p0, nxi)
            k = np.zeros((nxi, ny))
        self._model, self._steady_flag, self._dims = model, bool(steady), (nx, nu, ny)
        self._initial = (x0.copy(), p.copy(), np.zeros(ny), k.copy())
        self.reset()

    def _augment(self, a, b):
        """``A_ξ = [A Bd; 0 I]``, ``B_ξ = [B; 0]`` (``Bd = B`` for ``"input"``)."""
        (nx, nu), nd = b.shape, self._nd
        bd = b if self._bd is None else self._bd
        a_xi = np.block([[a, bd], [np.zeros((nd, nx)), np.eye(nd)]])
        b_xi = np.vstack([b, np.zeros((nd, nu))])
        return a_xi, b_xi

    def _check_observable(self, model, x0):
        """``ValueError`` naming ``disturbance`` unless ``rank [A − I, Bd; C, Cd] = nx + nd``
        for the model at ``x0`` (Pannocchia–Rawlings: the outputs see the disturbance)."""
        nx, nu, ny = model_sizes(model)[:3]
        a, b = model.linearize(x0.copy(), self._ts)
        a = check_array("model.linearize()[0]", a, (nx, nx))
        b = check_array("model.linearize()[1]", b, (nx, nu))
        a, b = discretize_if_continuous(model, a, b, self._ts)
        bd = b if self._bd is None else self._bd
        m = np.block([[a - np.eye(nx), bd], [self._c, self._cd]])
        s = np.linalg.svd(m, compute_uv=False)
        rank = int(np.count_nonzero(s > DISTURBANCE_RANK_TOL * (s[0] if s.size else 0.0)))
        if rank < nx + self._nd:
            raise MpctuneError(
                f"disturbance: the outputs cannot see this disturbance model: rank "
                f"[A − I, Bd; C, Cd] = {rank} < nx + nd = {nx + self._nd}"
                + (f" (nd = {self._nd} > ny = {ny})" if self._nd > ny else "")
            )

    def _steady(self, a):
        c, q, r = self._c_aug, self._q_aug, self._r

        def fail(why):
            return MpctuneError(
                f"steady: the filter DARE has no stabilising solution for this (A, C, q, r) "
                f"({why}); is (A, C) detectable?"
            )

        try:
            with np.errstate(all="ignore"):  # extreme scales: judged by the result below
                x = scipy.linalg.solve_discrete_are(a.T, c.T, q, r)
                s = c @ x @ c.T + r
                k = np.linalg.solve(s, c @ x).T
                ikc = np.eye(a.shape[0]) - k @ c
                p = ikc @ x @ ikc.T + k @ r @ k.T
        except (ValueError, np.linalg.LinAlgError) as exc:
            raise fail(exc) from None
        if not (np.all(np.isfinite(k)) and np.all(np.isfinite(p))):
            raise fail("non-finite solution")
        return 0.5 * (p + p.T), k

    def update(self, y, u_prev, *, a=None, b=None):
        """One update: measurement ``y`` (ny,), input ``u_prev`` (nu,) applied since the last.

        Parameters
        ----------
        y : array_like, shape (ny,)
            Measured outputs.
        u_prev : array_like, shape (nu,)
            ``u_{k−1}``; checked but not used by the first update.
        a : array_like, shape (nx, nx), optional
            ``A`` for the prediction instead of ``model.linearize(x̂_{k−1}, ts)[0]`` (with
            ``b``, or neither; checked, but not used by the first update).
        b : array_like, shape (nx, nu), optional
            ``B`` for the prediction, with ``a``.

        Returns
        -------
        ndarray, shape (nx,)
            The estimate ``x̂_k``.

        Raises
        ------
        ValueError
            Naming the argument; the filter is left unchanged.

        Examples
        --------
        >>> from mpctune import reference as ref
        >>> kf = ref.KalmanFilter(ref.LinearModel([[1.0]], [[1.0]], [[1.0]]), 1.0, [[1.0]], [[1.0]])
        >>> kf.update([2.0], [0.0]).round(12).tolist()
        [1.0]
        """
        nx, nu, ny = self._dims
        nxi = nx + self._nd
        y = check_array("y", y, (ny,))
        u_prev = check_array("u_prev", u_prev, (nu,))
        if (a is None) != (b is None):
            raise MpctuneError("a: give both a= and b=, or neither")
        if a is not None:
            a, b = check_array("a", a, (nx, nx)), check_array("b", b, (nx, nu))
        if self._steps > 0:
            if a is None:
                a, b = self._model.linearize(self._x[:nx].copy(), self._ts)
                a = check_array("model.linearize()[0]", a, (nx, nx))
                b = check_array("model.linearize()[1]", b, (nx, nu))
                a, b = discretize_if_continuous(self._model, a, b, self._ts)
            if self._nd:
                a, b = self._augment(a, b)
            with np.errstate(over="ignore", invalid="ignore"):
                xp = a @ self._x + b @ u_prev
                pp = a @ self._p @ a.T + self._q_aug
                pp = 0.5 * (pp + pp.T)
            if not (np.all(np.isfinite(xp)) and np.all(np.isfinite(pp))):
                raise NumericalError(_OVERFLOW)
        else:
            xp, pp = self._x.copy(), self._p.copy()
        c, r = self._c_aug, self._r
        with np.errstate(over="ignore", invalid="ignore"):  # overflow: judged below
            e = y - c @ xp
            if self._steady_flag:
                k, p = self._initial[3].copy(), self._initial[1].copy()
            else:
                s = c @ pp @ c.T + r
                s = 0.5 * (s + s.T)
                try:
                    k = scipy.linalg.cho_solve(scipy.linalg.cho_factor(s, lower=True), c @ pp).T
                except (ValueError, np.linalg.LinAlgError):  # not PD, or not finite
                    raise NumericalError(
                        "numerical failure: the innovation covariance C P Cᵀ + R is not "
                        "positive definite"
                    ) from None
                ikc = np.eye(nxi) - k @ c
                p = ikc @ pp @ ikc.T + k @ r @ k.T
                p = 0.5 * (p + p.T)
            x = xp + k @ e
        if not (np.all(np.isfinite(x)) and np.all(np.isfinite(p))):
            raise NumericalError(_OVERFLOW)
        self._x, self._p, self._innovation, self._gain = x, p, e, k
        self._steps += 1
        return x[:nx].copy()

    def reset(self):
        """Back to the state right after construction."""
        x0, p0, e0, k0 = self._initial
        self._x, self._p, self._innovation, self._gain = x0.copy(), p0.copy(), e0.copy(), k0.copy()
        self._steps = 0

    @property
    def x(self):
        """ndarray (nx,): the estimate ``x̂_k``; ``x0`` before the first update."""
        return self._x[: self._dims[0]].copy()

    @property
    def d(self):
        """ndarray (nd,): the disturbance estimate ``d̂_k``; ``d0`` before the first update
        (empty without a disturbance model)."""
        return self._x[self._dims[0] :].copy()

    @property
    def nd(self):
        """int: number of disturbance states (0 without a disturbance model)."""
        return self._nd

    @property
    def disturbance(self):
        """None, str or tuple of ndarray: the disturbance model as given (``None``, ``"input"``,
        ``"output"`` or the checked pair ``(bd, cd)``)."""
        if isinstance(self._disturbance, tuple):
            return tuple(m.copy() for m in self._disturbance)
        return self._disturbance

    @property
    def p(self):
        """ndarray (nx + nd, nx + nd): the covariance ``P_k`` of the estimate ``(x̂, d̂)``."""
        return self._p.copy()

    @property
    def innovation(self):
        """ndarray (ny,): innovation ``e_k = y_k − C x̂⁻_k`` of the last update; zeros before."""
        return self._innovation.copy()

    @property
    def gain(self):
        """ndarray (nx + nd, ny): gain ``K_k`` of the last update; zeros before (``K∞`` if
        steady)."""
        return self._gain.copy()

    @property
    def steps(self):
        """int: updates since construction or ``reset()``."""
        return self._steps

    @property
    def model(self):
        """The model object."""
        return self._model

    @property
    def ts(self):
        """Sample time ``Ts`` [s]."""
        return self._ts

    @property
    def q(self):
        """Process covariance (nx, nx)."""
        return self._q.copy()

    @property
    def r(self):
        """Measurement covariance (ny, ny)."""
        return self._r.copy()

    @property
    def steady(self):
        """Whether the gain is the fixed DARE gain."""
        return self._steady_flag

    @property
    def nx(self):
        """Number of states."""
        return self._dims[0]

    @property
    def nu(self):
        """Number of inputs."""
        return self._dims[1]

    @property
    def ny(self):
        """Number of outputs."""
        return self._dims[2]

    def __reduce__(self):
        """Pickle support: ``(cls._from_state, (payload,))``, a versioned dict."""
        nx = self._dims[0]
        state = {
            "x": self._x[:nx].copy(),
            "d": self._x[nx:].copy(),
            "p": self._p.copy(),
            "innovation": self._innovation.copy(),
            "gain": self._gain.copy(),
            "steps": self._steps,
        }
        return (
            type(self)._from_state,
            (
                payload(
                    _FORMAT,
                    model=self._model,
                    ts=self._ts,
                    q=self._q.copy(),
                    r=self._r.copy(),
                    x0=self._given["x0"],
                    p0=self._given["p0"],
                    steady=self._steady_flag,
                    disturbance=self._disturbance,
                    qd=None if self._disturbance is None else self._qd.copy(),
                    d0=self._given["d0"],
                    state=state,
                ),
            ),
        )

    @classmethod
    def _from_state(cls, state):
        """Rebuild from a ``__reduce__`` payload; ``ValueError`` if foreign or corrupt."""
        d = open_payload(state, _FORMAT)

        def build():
            kf = cls(
                field(d, _FORMAT, "model"),
                field(d, _FORMAT, "ts"),
                field(d, _FORMAT, "q"),
                field(d, _FORMAT, "r"),
                x0=field(d, _FORMAT, "x0"),
                p0=field(d, _FORMAT, "p0"),
                steady=field(d, _FORMAT, "steady"),
                disturbance=d.get("disturbance"),  # payloads from before it: none
                qd=d.get("qd"),
                d0=d.get("d0"),
            )
            s = field(d, _FORMAT, "state")
            nx, _, ny = kf._dims
            nxi = nx + kf._nd
            x = check_array("x", field(s, _FORMAT, "x"), (nx,))
            d_hat = s.get("d")  # payloads from before the disturbance model: none
            d_hat = np.zeros(0) if d_hat is None else d_hat
            kf._x = np.concatenate([x, check_array("d", d_hat, (kf._nd,))])
            kf._p = check_array("p", field(s, _FORMAT, "p"), (nxi, nxi))
            kf._innovation = check_array("innovation", field(s, _FORMAT, "innovation"), (ny,))
            kf._gain = check_array("gain", field(s, _FORMAT, "gain"), (nxi, ny))
            steps = field(s, _FORMAT, "steps")
            if isinstance(steps, bool) or not isinstance(steps, numbers.Integral) or steps < 0:
                raise MpctuneError(f"steps: must be an integer >= 0 but found {steps!r}")
            kf._steps = int(steps)
            return kf

        return restoring(_FORMAT, build)

    def __repr__(self):
        nx, nu, ny = self._dims
        return (
            f"KalmanFilter(nx={nx}, nu={nu}, ny={ny}, ts={self._ts}, "
            f"steady={self._steady_flag}, steps={self._steps}"
            + ("" if self._disturbance is None else f", nd={self._nd}")
            + ")"
        )
