"""Models from python-control systems: ``LinearModel.from_control`` (core and twin).

Imported lazily by ``mpctune.LinearModel.from_control`` so that ``import mpctune`` does not
import python-control.
"""

from __future__ import annotations

import math
import numbers

import numpy as np

#: Relative tolerance for ``ts=`` agreeing with a discrete system's ``dt``.
DT_RTOL = 1e-12


def _check_ts(ts):
    """``ts`` as a positive finite ``float`` (``TypeError``/``ValueError`` naming it)."""
    if isinstance(ts, bool) or not isinstance(ts, numbers.Real):
        raise TypeError(f"ts: expected a real number but found {type(ts).__name__}")
    ts = float(ts)
    if not (math.isfinite(ts) and ts > 0.0):
        raise ValueError(f"ts: must be positive and finite but found {ts}")
    return ts


def state_space(sys, ts=None):
    """Check a python-control ``StateSpace`` and read its model.

    Parameters
    ----------
    sys : control.StateSpace
        Continuous (``dt=0``) or discrete (``dt > 0``, or ``dt=True`` with ``ts=``) system
        with ``D = 0``.
    ts : float, optional
        Sample time: required for a continuous system and for ``dt=True``; for a discrete
        system with a numeric ``dt`` it must agree with it.

    Returns
    -------
    a, b, c : ndarray
        The system's matrices (copies).
    ts : float
        The sample time.
    continuous : bool
        Whether ``a, b`` are continuous (to be discretised) or already discrete.

    Raises
    ------
    TypeError
        ``sys`` is not a ``StateSpace`` (a ``TransferFunction`` is told to convert with
        ``control.ss(...)``), or ``ts`` is not a real number.
    ValueError
        ``D != 0``, ``dt`` unspecified (``None``), ``ts`` missing, not positive and finite, or
        disagreeing with ``sys.dt``.
    """
    try:
        import control
    except ImportError:  # pragma: no cover - python-control is a test dependency
        raise TypeError(
            f"sys: expected a python-control StateSpace but found {type(sys).__name__} "
            "(python-control is not installed)"
        ) from None
    if isinstance(sys, control.TransferFunction):
        raise TypeError(
            "sys: a TransferFunction has no state-space realisation here; "
            "convert with control.ss(...) first"
        )
    if not isinstance(sys, control.StateSpace):
        raise TypeError(f"sys: expected a python-control StateSpace but found {type(sys).__name__}")
    a, b, c, d = (np.array(m, dtype=float) for m in (sys.A, sys.B, sys.C, sys.D))
    if d.size and np.any(d != 0.0):
        raise ValueError(
            "sys: D must be zero: the MPC model has no feedthrough: y = C x "
            f"(found max |D| = {np.max(np.abs(d)):.3g})"
        )
    dt = sys.dt
    if dt is None:
        raise ValueError(
            "sys: its timebase is unspecified (dt=None): build it with dt=0 (continuous) "
            "or dt=<sample time> (discrete)"
        )
    if dt is True:
        if ts is None:
            raise ValueError(
                "ts: required: sys is discrete with an unspecified sample time (dt=True)"
            )
        return a, b, c, _check_ts(ts), False
    dt = float(dt)
    if dt == 0.0:
        if ts is None:
            raise ValueError("ts: required to discretise a continuous system (sys.dt = 0)")
        return a, b, c, _check_ts(ts), True
    if ts is not None:
        ts = _check_ts(ts)
        if abs(ts - dt) > DT_RTOL * dt:
            raise ValueError(f"ts: {ts} disagrees with the discrete system's sample time dt = {dt}")
    return a, b, c, dt, False


def from_control(sys, ts=None, model=None):
    """The :class:`mpctune.LinearModel` of a python-control ``StateSpace``.

    A continuous system (``dt=0``) is discretised exactly (zero-order hold) at ``ts`` with
    ``model.from_continuous``; a discrete one is taken as it is.

    Parameters
    ----------
    sys : control.StateSpace
        The system, with ``D = 0`` (the MPC model is ``y = C x``).
    ts : float, optional
        Sample time; see :func:`state_space`.
    model : type, optional
        The model class, ``mpctune.LinearModel`` (default) or ``mpctune.reference.LinearModel``.

    Returns
    -------
    LinearModel
        The discrete model.

    Raises
    ------
    TypeError, ValueError
        As :func:`state_space`, and as the model's constructor.
    """
    if model is None:
        from . import _core

        model = _core.LinearModel
    a, b, c, ts, continuous = state_space(sys, ts)
    if continuous:
        return model.from_continuous(a, b, c, ts)
    return model(a, b, c)
