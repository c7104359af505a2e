"""The closed loop a user runs on a linear plant, measured state or output feedback.

:func:`mpctune.closed_loop` measures the whole state and has no disturbance input; the set-up
(:mod:`mpctune.autosetup`), the plant study (:mod:`mpctune.plants`) and a user's own study need
the loop actually run: outputs measured with noise through a :class:`~mpctune.KalmanFilter`
(whose innovation then feeds the tuning), an input load, a plant that differs from the model.
:func:`feedback_loop` is that loop, in Python around the compiled (or twin) controller and
filter: one ``step`` and at most one ``update`` per sample (a few tens of µs). For
``k = 0..T−1``::

    measured[k] = x[k] + noise[k]                        (state feedback), or
    y[k] = C_p x[k] + noise[k];  x̂[k] = kf.update(y[k], u[k−1])   (output feedback)
    u[k]   = ctrl.step(x̂[k], reference[k+1 : k+1+N], prediction_error=kf.innovation,
                       d=kf.d)
    x[k+1] = A_p x[k] + B_p (u[k] + load[k])

The innovation is passed only to a tuned controller (an untuned one ignores it anyway), the
filter's disturbance estimate ``kf.d`` only to a controller with a disturbance model (DESIGN
§2.11; the two models must then have the same ``nd``).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

__all__ = ["feedback_loop", "loop_metrics"]


def feedback_loop(
    plant: Any,
    controller: Any,
    reference: np.ndarray,
    noise: np.ndarray,
    *,
    estimator: Any = None,
    load: np.ndarray | None = None,
    x0: np.ndarray | None = None,
) -> dict[str, np.ndarray]:
    """One closed-loop run of ``controller`` (reset first, driven in place) on a linear plant.

    Parameters
    ----------
    plant : LinearModel or tuple (A_p, B_p, C_p)
        The simulated plant ``x⁺ = A_p x + B_p u``, ``y = C_p x`` (may differ from the model).
    controller : Controller
        Core or twin; reset, then stepped ``T`` times.
    reference : ndarray, shape (>= T + N + 1, ny)
        ``reference[k]`` is the output reference at step ``k``.
    noise : ndarray, shape (T, nx) or (T, ny)
        Measurement noise samples: of the state (no estimator) or of the outputs (with one).
    estimator : KalmanFilter, optional
        Output feedback: reset, then updated once per step with the noisy outputs; with a
        disturbance model its ``d`` is passed to a controller that has one.
    load : ndarray, shape (T, nu), optional
        Input disturbance added to ``u`` at the plant.
    x0 : ndarray, shape (nx,), optional
        Initial plant state (default zeros).

    Returns
    -------
    dict of ndarray
        As :func:`mpctune.closed_loop`'s log (so :func:`mpctune.plot_run` draws it): ``"t"``
        (T,), ``"x"`` (T+1, nx) plant states, ``"y"`` (T, ny) true outputs ``C_p x``, ``"w"``
        (T, ny) ``= reference[:T]``, ``"u"`` (T, nu), ``"qy"`` and ``"covariance"``
        (T, ny, ny), ``"prediction_error"`` (T, ny) (the controller's, or the filter's
        innovation), ``"x_hat"`` (T, nx) what was fed back (measured or estimated state), and
        ``"d_hat"`` (T, nd) the disturbance the controller was given (nd = 0 without a
        disturbance model).

    Raises
    ------
    ValueError
        From the controller or the filter (shapes, a failed solve), or ``"plant: the state
        diverged at step k"`` when the state is no longer finite.
    """
    if hasattr(plant, "a") and hasattr(plant, "b") and hasattr(plant, "c"):
        plant = (plant.a, plant.b, plant.c)
    a, b, c = (np.asarray(m, dtype=float) for m in plant)
    noise = np.asarray(noise, dtype=float)
    reference = np.asarray(reference, dtype=float)
    nx, nu, ny = a.shape[0], b.shape[1], c.shape[0]
    if a.shape != (nx, nx) or b.shape[0] != nx or c.shape[1] != nx:
        raise ValueError(f"plant: A {a.shape}, B {b.shape}, C {c.shape} do not fit together")
    if (int(controller.nx), int(controller.nu), int(controller.ny)) != (nx, nu, ny):
        raise ValueError(
            f"plant: has nx, nu, ny = {nx}, {nu}, {ny}, the controller "
            f"{controller.nx}, {controller.nu}, {controller.ny}"
        )
    n_meas, what = (ny, "outputs") if estimator is not None else (nx, "states")
    if noise.ndim != 2 or noise.shape[1] != n_meas:
        raise ValueError(f"noise: expected (T, {n_meas}) (measured {what}) but found {noise.shape}")
    n = int(controller.horizon)
    t_len = int(noise.shape[0])
    if load is not None:
        load = np.asarray(load, dtype=float)
        if load.shape != (t_len, nu):
            raise ValueError(f"load: expected ({t_len}, {nu}) but found {load.shape}")
    if x0 is not None and np.shape(x0) != (nx,):
        raise ValueError(f"x0: expected ({nx},) but found {np.shape(x0)}")
    if reference.shape[0] < t_len + n + 1:
        raise ValueError(
            f"reference: needs T + N + 1 = {t_len + n + 1} rows but found {reference.shape[0]}"
        )
    tuned = controller.tuning is not None
    nd = int(getattr(controller, "nd", 0))
    if nd and estimator is not None and int(getattr(estimator, "nd", 0)) != nd:
        raise ValueError(
            f"estimator: the controller has a disturbance model with nd = {nd}, the filter "
            f"nd = {int(getattr(estimator, 'nd', 0))} (give both the same disturbance=)"
        )
    controller.reset()
    if estimator is not None:
        estimator.reset()
    x = np.zeros(nx) if x0 is None else np.asarray(x0, dtype=float).copy()
    xs = np.empty((t_len + 1, nx))
    us = np.empty((t_len, nu))
    qy = np.empty((t_len, ny, ny))
    cov = np.zeros((t_len, ny, ny))
    pe = np.empty((t_len, ny))
    fed = np.empty((t_len, nx))
    d_hat = np.zeros((t_len, nd))
    xs[0] = x
    u_prev = np.zeros(nu)
    for k in range(t_len):
        w = reference[k + 1 : k + 1 + n]
        try:
            if estimator is None:
                fed[k] = x + noise[k]
                u = controller.step(fed[k], w)
                pe[k] = controller.prediction_error
            else:
                x_hat = estimator.update(c @ x + noise[k], u_prev)
                fed[k] = x_hat
                innov = estimator.innovation
                kw = {"prediction_error": innov} if tuned else {}
                if nd:
                    d_hat[k] = estimator.d
                    kw["d"] = d_hat[k]
                u = controller.step(x_hat, w, **kw)
                pe[k] = innov
        except ValueError as exc:
            raise type(exc)(f"controller: step {k} failed: {exc}") from exc
        u = np.asarray(u, dtype=float)
        us[k] = u
        qy[k] = controller.qy
        if tuned:
            cov[k] = controller.covariance
        applied = u if load is None else u + load[k]
        with np.errstate(over="ignore", invalid="ignore"):
            x = a @ x + b @ applied
        if not np.all(np.isfinite(x)) or np.max(np.abs(x)) > 1e150:
            raise ValueError(f"plant: the state diverged at step {k}")
        xs[k + 1] = x
        u_prev = u
    return {
        "t": float(controller.ts) * np.arange(t_len, dtype=float),
        "x": xs,
        "y": xs[:t_len] @ c.T,
        "w": np.array(reference[:t_len], dtype=float),
        "u": us,
        "qy": qy,
        "covariance": cov,
        "prediction_error": pe,
        "x_hat": fed,
        "d_hat": d_hat,
    }


def loop_metrics(log: dict[str, np.ndarray], c: np.ndarray | None = None) -> tuple[float, float]:
    """``(RMS ‖y − w‖, RMS Δu)`` of a run: the tracking error and the input motion.

    Parameters
    ----------
    log : dict
        A closed-loop log with ``"w"``, ``"u"`` and ``"y"`` (or ``"x"`` with ``c``).
    c : array_like (ny, nx), optional
        Output matrix: ``y = x @ cᵀ`` (logs of :func:`mpctune.closed_loop`, which have no
        ``"y"``).

    Returns
    -------
    (float, float)
        RMS over the steps of the output-error norm, RMS of ``Δu`` over every input and step.

    Examples
    --------
    >>> import numpy as np
    >>> from mpctune.loop import loop_metrics
    >>> log = {"y": np.ones((4, 1)), "w": np.zeros((4, 1)), "u": np.array([[0.], [1.], [1.], [0.]])}
    >>> tuple(round(v, 6) for v in loop_metrics(log))
    (1.0, 0.816497)
    """
    w = np.asarray(log["w"], dtype=float)
    t = w.shape[0]
    if c is None:
        y = np.asarray(log["y"], dtype=float)[:t]
    else:
        y = np.asarray(log["x"], dtype=float)[:t] @ np.asarray(c, dtype=float).T
    err = y - w
    e = float(np.sqrt(np.mean(np.sum(err * err, axis=1))))
    u = np.asarray(log["u"], dtype=float)
    du = float(np.sqrt(np.mean(np.square(np.diff(u, axis=0))))) if t > 1 else math.nan
    return e, du
