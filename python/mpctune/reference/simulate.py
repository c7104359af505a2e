"""Closed-loop simulation of a plant under a controller (DESIGN §4)."""

from __future__ import annotations

import numpy as np

from ._validate import MpctuneError, ShapeError, check_array, check_positive_int


def closed_loop(plant, controller, reference, noise, *, x0=None, substeps=10):
    """Simulate ``T`` steps of the closed loop with noisy full-state measurement.

    The controller is used as given after calling its ``reset()`` (its model, weights,
    tuning and solver are not changed). For ``k = 0..T−1``::

        x_meas[k] = x[k] + noise[k]
        u[k]      = controller.step(x_meas[k], reference[k+1 : k+1+N])
        x[k+1]    = plant.simulate_step(x[k], u[k], ts, substeps)

    with ``ts = controller.ts`` and ``N = controller.horizon``.

    Parameters
    ----------
    plant : object
        Anything with ``simulate_step(x, u, ts, substeps) -> x_next``.
    controller : Controller
        Reference (or compiled) controller; ``nx``, ``ny``, ``ts``, ``horizon``, ``qy``,
        ``covariance``, ``prediction_error``, ``reset()`` and ``step()`` are used.
    reference : array_like, shape (T+N+1, ny)
        ``reference[k]`` is the output reference at ``t_k = k·ts``. At least ``T+N``
        rows are needed (the last step previews ``reference[T : T+N]``).
    noise : array_like, shape (T, nx)
        Additive measurement noise; its length sets ``T``.
    x0 : array_like, shape (nx,), optional
        Initial true state; default ``[reference[0], 0, .., 0]`` (outputs are assumed to
        be the first ``ny`` states, as for ``C = [I 0]``).
    substeps : int, optional
        Integrator sub-steps per sampling period passed to the plant (default 10).

    Returns
    -------
    dict of ndarray
        ``"t"`` (T,) ``k·ts``; ``"x"`` (T+1, nx) true states; ``"x_meas"`` (T, nx);
        ``"w"`` (T, ny) ``= reference[:T]``; ``"u"`` (T, nu); ``"qy"`` (T, ny, ny) the
        ``Qy`` used at step ``k``; ``"covariance"`` (T, ny, ny) ``C̃`` after step ``k``'s
        update (zeros for an untuned controller, as ``mpctune.closed_loop``);
        ``"prediction_error"`` (T, ny), row 0 zeros.

    Examples
    --------
    >>> import numpy as np
    >>> from types import SimpleNamespace
    >>> from mpctune.reference import Controller, LinearModel, closed_loop
    >>> model = LinearModel([[1, 0.1], [0, 1]], [[0.005], [0.1]], [[1, 0]])
    >>> plant = SimpleNamespace(simulate_step=lambda x, u, *_: model.a @ x + model.b @ u)
    >>> ctrl = Controller(model, 10, 0.1, np.eye(1), 1e-2 * np.eye(1))
    >>> log = closed_loop(plant, ctrl, np.ones((60, 1)), np.zeros((50, 2)), x0=np.zeros(2))
    >>> log["x"].shape, log["u"].shape, round(float(log["x"][-1, 0]), 3)
    ((51, 2), (50, 1), 1.0)
    """
    nx, ny, nu = controller.nx, controller.ny, controller.nu
    n, ts = controller.horizon, controller.ts
    noise = check_array("noise", noise, (None, nx))
    t_len = noise.shape[0]
    reference = check_array("reference", reference, (None, ny))
    if reference.shape[0] < t_len + n:
        raise ShapeError(
            f"reference: expected at least T+N = {t_len + n} rows but found {reference.shape[0]}"
        )
    substeps = check_positive_int("substeps", substeps)
    if x0 is None:
        if nx < ny:
            raise ValueError("x0: required when nx < ny")
        x0 = np.concatenate([reference[0], np.zeros(nx - ny)])
    x0 = check_array("x0", x0, (nx,))

    controller.reset()
    out = {
        "t": ts * np.arange(t_len, dtype=float),
        "x": np.zeros((t_len + 1, nx)),
        "x_meas": np.zeros((t_len, nx)),
        "w": reference[:t_len].copy(),
        "u": np.zeros((t_len, nu)),
        "qy": np.zeros((t_len, ny, ny)),
        "covariance": np.zeros((t_len, ny, ny)),
        "prediction_error": np.zeros((t_len, ny)),
    }
    out["x"][0] = x0
    for k in range(t_len):
        with np.errstate(over="ignore", invalid="ignore"):
            x_meas = out["x"][k] + noise[k]
        if not np.all(np.isfinite(x_meas)):  # as the core: a bad noise argument, not a reading
            raise MpctuneError(
                f"noise: too large: the measured state x + noise overflows at step {k}"
            )
        u = np.asarray(controller.step(x_meas, reference[k + 1 : k + 1 + n]), dtype=float)
        out["x_meas"][k] = x_meas
        out["u"][k] = u
        out["qy"][k] = controller.qy
        cov = controller.covariance
        if cov is not None:
            out["covariance"][k] = cov
        out["prediction_error"][k] = controller.prediction_error
        out["x"][k + 1] = plant.simulate_step(out["x"][k].copy(), u, ts, substeps)
    return out
