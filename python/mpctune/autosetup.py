"""Automatic set-up of the on-line tuning (DESIGN §2.8): :func:`from_errors`.

The paper's idea — read ``Qy`` as the inverse output covariance — fixes how the weight should
*move*, not where it should *sit*. This module chooses both from what a user has before the
first run:

1. ``φ = ny / mean(eᵀe)`` from nominal prediction errors, so that the filtered, normalised
   covariance ``C̃ₙ = φ C̃`` is ≈ I in calm operation;
2. the nominal level ``q₀``: a short internal sweep of **fixed** weights ``Qy = c I`` in closed
   loop on the controller's own model (used as the plant), on the user's reference, with the
   nominal measurement noise; ``q₀`` is the knee of that front (:func:`knee`: the upper end of
   the last front segment whose log–log slope is ≤ −1 — beyond it one per cent less error costs
   more than one per cent more input motion). The reference must make the loop work: with a
   constant reference and no disturbance, doing nothing is optimal and the knee is the grid's
   cheapest end;
3. the law that adapts around it (the study of DESIGN §2.8): ``Qy = q₀ C̃ₙ^{-1/4}`` with the
   eigenvalues of ``C̃ₙ`` floored at 1 (the weight only ever falls below ``q₀``, when the
   prediction errors grow) and a filter half-time of one step (λ = 1/2: the weight follows
   the errors within a few samples, in both directions).

The cost is ``len(levels)`` × ``len(seeds)`` closed loops of ``len(reference) − N − 1`` steps
(default 24 × 3).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from types import ModuleType
from typing import Any

import numpy as np

__all__ = [
    "RECOMMENDED",
    "choose_level",
    "from_errors",
    "knee",
]

#: Shortest front segment, in ``ln Δu``, whose slope :func:`knee` trusts (5 % in ``Δu``).
MIN_SEGMENT = 0.05

#: The recommended law around the level ``q₀`` (DESIGN §2.8); ``level`` and ``phi`` are set
#: by :func:`from_errors`.
RECOMMENDED: dict[str, Any] = {
    "law": "power",
    "exponent": 0.25,
    "half_time": 1.0,
    "initial_dispersion": 100.0,
    "min_dispersion": 1.0,
}


def knee(c: Sequence[float], e: Sequence[float], du: Sequence[float]) -> float:
    """The knee of a fixed-weight front, where its log–log slope steepens past −1.

    The non-dominated points are sorted by ``Δu``; along them the slope
    ``s = Δ ln e / Δ ln Δu`` is flat at the cheap end (the controller barely acts, ``e``
    saturates at the reference's size), steep in the middle (a little more input motion buys
    much better tracking) and flat again near the smallest error (noise amplification). The
    knee is the upper end of the last segment with ``s ≤ −1``: beyond it one per cent less
    error costs more than one per cent more ``Δu``. Without such a segment the cheapest point is
    returned; a front that is steep everywhere gives its most accurate point. Segments shorter
    than :data:`MIN_SEGMENT` in ``ln Δu`` are merged with the next point down (the slope of two
    nearly equal points is noise).

    Parameters
    ----------
    c, e, du : sequences of float, same length
        Weight scales and the RMS error and RMS ``Δu`` they give.

    Returns
    -------
    float
        The chosen ``c``.

    Raises
    ------
    ValueError
        If the lengths differ, are empty, or no value is finite and positive.

    Examples
    --------
    Tracking error falls fast with ``Δu`` up to ``c = 10`` (slope −2), slowly after it:

    >>> from mpctune.autosetup import knee
    >>> knee([0.1, 1.0, 10.0, 100.0], e=[1.0, 0.25, 0.0625, 0.05], du=[1.0, 2.0, 4.0, 8.0])
    10.0
    """
    c, e, du = (np.asarray(v, dtype=float) for v in (c, e, du))
    if not (c.shape == e.shape == du.shape) or c.ndim != 1 or c.size == 0:
        raise ValueError("c, e, du: expected three 1-D sequences of the same non-zero length")
    ok = np.isfinite(c) & np.isfinite(e) & np.isfinite(du) & (e > 0) & (du > 0)
    if not ok.any():
        raise ValueError("e, du: no finite, positive point to choose from")
    idx = np.flatnonzero(ok)
    front = sorted(
        (
            i
            for i in idx
            if not np.any(
                (e[idx] <= e[i]) & (du[idx] <= du[i]) & ((e[idx] < e[i]) | (du[idx] < du[i]))
            )
        ),
        key=lambda i: (du[i], e[i]),
    )
    # Segments shorter than MIN_SEGMENT in ln Δu are merged with their neighbour below: two
    # nearly equal points give an arbitrary slope (a difference of two noisy medians).
    k = len(front) - 1
    while k > 0:
        hi, j = front[k], k - 1
        while j > 0 and math.log(du[hi]) - math.log(du[front[j]]) < MIN_SEGMENT:
            j -= 1
        lo = front[j]
        d_ln_du = math.log(du[hi]) - math.log(du[lo])
        if d_ln_du > 0:
            slope = (math.log(e[hi]) - math.log(e[lo])) / d_ln_du
            if slope <= -1.0:
                return float(c[hi])
        k = j
    return float(c[front[0]])


class _LinearPlant:
    """``x⁺ = A x + B u`` with the ``simulate_step`` signature of the robot."""

    def __init__(self, a: np.ndarray, b: np.ndarray) -> None:
        self.a, self.b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)

    def simulate_step(self, x, u, ts, substeps):
        return self.a @ np.asarray(x, dtype=float) + self.b @ np.asarray(u, dtype=float)


def from_errors(
    errors,
    *,
    model=None,
    horizon: int | None = None,
    ts: float | None = None,
    qu=None,
    reference=None,
    noise_std=None,
    level: float | None = None,
    levels: Sequence[float] | None = None,
    seeds: Sequence[int] = (0, 1, 2),
    substeps: int = 10,
    backend: ModuleType | str | None = None,
    **overrides: Any,
):
    """The recommended :class:`CovarianceTuning` from nominal prediction errors.

    Parameters
    ----------
    errors : array_like, shape (M, ny)
        One-step prediction errors ``e_k`` recorded in nominal operation (for instance the
        ``"prediction_error"`` of a closed-loop log, start-up dropped). They set ``φ``.
    model : LinearModel, MovingSlide or model object, optional
        The controller's model; with ``horizon``, ``ts``, ``qu``, ``reference`` and
        ``noise_std`` it lets the set-up choose the level ``q₀`` by the internal sweep.
    horizon : int, optional
        ``N``.
    ts : float, optional
        Sampling period [s].
    qu : array_like (nu, nu), optional
        Input weight of the controller that will use the tuning.
    reference : array_like, shape (T + N + 1, ny), optional
        The output reference of a typical run (the task the trade-off is judged on).
    noise_std : array_like, shape (nx,) or (T, nx), optional
        Nominal measurement-noise standard deviation of the measured state.
    level : float, optional
        Give ``q₀`` directly and skip the sweep.
    levels : sequence of float, optional
        The fixed weights ``c`` of the sweep. Default: ``q̄ · 10^{-2 … 12}`` in 15 decade
        steps, ``q̄`` the mean diagonal of ``qu``, then 9 points over ±½ decade around the
        best of them (24 weights).
    seeds : sequence of int, optional
        Noise seeds of the sweep (default 0, 1, 2); the medians over them are compared.
    substeps : int, optional
        Plant sub-steps of the robot in the sweep (default 10).
    backend : module or {"rust", "reference"}, optional
        Which ``CovarianceTuning`` / ``Controller`` to use (default the compiled core).
    **overrides
        Any :class:`CovarianceTuning` keyword replacing the recommendation
        (:data:`RECOMMENDED`), e.g. ``exponent=0.5`` or ``law="precision"`` (then with that
        law's exponent), except ``phi`` and ``level``. Checked before the sweep runs.

    Returns
    -------
    CovarianceTuning
        ``law="power"``, ``exponent=0.25``, ``half_time=1``, ``min_dispersion=1``,
        ``phi`` from ``errors`` and ``level`` from the sweep (or as given).

    Raises
    ------
    ValueError
        If ``errors`` are unusable, or neither ``level`` nor everything the sweep needs
        (``model``, ``horizon``, ``ts``, ``qu``, ``reference``, ``noise_std``) is given.

    Examples
    --------
    >>> import numpy as np, mpctune as mt
    >>> e = np.random.default_rng(0).normal(0, 1e-3, (500, 2))
    >>> t = mt.CovarianceTuning.from_errors(e, level=0.05)
    >>> t.law, t.level, round(float(t.phi * np.mean(np.sum(e * e, 1)) / 2), 12)  # φ = ny / mean eᵀe
    ('power', 0.05, 1.0)
    """
    from mpctune.paper import resolve_backend

    be = resolve_backend(backend)
    for name in ("phi", "level"):
        if name in overrides:
            raise ValueError(f"{name}: chosen by the set-up; give level= (not phi) to fix it")
    params = {**RECOMMENDED, **overrides}
    if ("forgetting" in overrides) and ("half_time" not in overrides):
        params.pop("half_time")  # λ given instead of the recommended half-time
    if "law" in overrides and "exponent" not in overrides:
        params.pop("exponent")  # the law's own exponent (precision 1, factor 2, power 0.5)
    phi = float(be.calibrate_phi(errors))
    be.CovarianceTuning(phi=phi, **params)  # bad overrides fail here, before the sweep
    if level is None:
        missing = [
            name
            for name, v in (
                ("model", model),
                ("horizon", horizon),
                ("ts", ts),
                ("qu", qu),
                ("reference", reference),
                ("noise_std", noise_std),
            )
            if v is None
        ]
        if missing:
            raise ValueError(
                "level: give level=, or everything the set-up sweep needs; missing: "
                + ", ".join(missing)
            )
        level = choose_level(
            model,
            horizon,
            ts,
            qu,
            reference,
            noise_std,
            levels=levels,
            seeds=seeds,
            substeps=substeps,
            backend=be,
        )
    elif levels is not None:
        raise ValueError("levels: give level= or levels=, not both")
    return be.CovarianceTuning(phi=phi, level=float(level), **params)


def choose_level(
    model,
    horizon: int,
    ts: float,
    qu,
    reference,
    noise_std,
    *,
    levels: Sequence[float] | None = None,
    seeds: Sequence[int] = (0, 1, 2),
    substeps: int = 10,
    backend: ModuleType | str | None = None,
    **controller_kw: Any,
) -> float:
    """The nominal level ``q₀``: the :func:`knee` of a fixed-weight sweep on ``model``.

    Closed loops of ``Controller(model, horizon, ts, c I, qu, **controller_kw)`` on ``model``
    itself as the plant (the robot's nonlinear dynamics for a ``MovingSlide``,
    ``x⁺ = A x + B u`` for a linear model), following ``reference`` with measurement noise
    ``noise_std`` (the core's ``measurement_noise`` for each seed). Per weight, the medians over
    seeds of ``RMS ‖C x − w‖`` and ``RMS Δu`` make the front. A weight whose closed loop fails
    (diverges) is left out. Parameters as in :func:`from_errors`; ``controller_kw`` (e.g.
    ``solver``, ``u_min``, ``u_max``) go to the controller.

    Returns
    -------
    float

    Raises
    ------
    ValueError
        Naming the argument with the wrong shape or value, or if every weight fails.

    Examples
    --------
    >>> import numpy as np
    >>> import mpctune as mt
    >>> from mpctune.autosetup import choose_level
    >>> model = mt.LinearModel.from_continuous([[0, 1], [0, 0]], [[0], [1]], [[1, 0]], 0.1)
    >>> w = np.tanh(3 * np.sin(0.03 * np.arange(111)))[:, None]
    >>> q0 = choose_level(model, 10, 0.1, 1e-2 * np.eye(1), w, np.full(2, 0.01),
    ...                   levels=[1e-3, 1e-2, 1e-1, 1.0, 10.0], seeds=[0])
    >>> q0 in (1e-3, 1e-2, 1e-1, 1.0, 10.0)
    True
    """
    from mpctune.paper import resolve_backend

    be = resolve_backend(backend)
    if isinstance(horizon, bool) or int(horizon) != horizon or horizon < 1:
        raise ValueError(f"horizon: expected an integer >= 1 but found {horizon!r}")
    horizon = int(horizon)
    seeds = [int(k) for k in seeds]
    if not seeds:
        raise ValueError("seeds: expected at least one seed")
    reference = np.asarray(reference, dtype=float)
    if reference.ndim != 2:
        raise ValueError(f"reference: expected (T + N + 1, ny) but found {reference.shape}")
    steps = reference.shape[0] - horizon - 1
    if steps < 2:
        raise ValueError(
            f"reference: needs at least N + 3 = {horizon + 3} rows but found {reference.shape[0]}"
        )
    nx, ny = int(model.nx), int(model.ny)
    c_out = np.asarray(model.c, dtype=float)
    std = np.asarray(noise_std, dtype=float)
    if std.ndim == 1:
        std = np.tile(std, (steps, 1))
    if std.shape != (steps, nx):
        raise ValueError(f"noise_std: expected ({nx},) or ({steps}, {nx}) but found {std.shape}")
    qu = np.asarray(qu, dtype=float)
    is_robot = hasattr(model, "simulate_step") and hasattr(be, "closed_loop_many")
    core = __import__("mpctune")
    noises = [np.asarray(core.measurement_noise(std, k)) for k in seeds]

    def metrics(log) -> tuple[float, float]:
        x, w, u = (np.asarray(log[k], dtype=float) for k in ("x", "w", "u"))
        t = w.shape[0]
        err = x[:t] @ c_out.T - w
        e = float(np.sqrt(np.mean(np.sum(err * err, axis=1))))
        du = float(np.sqrt(np.mean(np.square(np.diff(u, axis=0))))) if t > 1 else math.nan
        return e, du

    failed: list[float] = []

    def point(c: float) -> tuple[float, float]:
        try:
            ctrl = be.Controller(model, horizon, float(ts), c * np.eye(ny), qu, **controller_kw)
            if is_robot:
                logs = be.closed_loop_many(model, ctrl, reference, std, seeds, substeps=substeps)
            else:
                plant = model if hasattr(model, "simulate_step") else _LinearPlant(model.a, model.b)
                ref = __import__("mpctune.reference", fromlist=["closed_loop"])
                logs = [
                    ref.closed_loop(plant, ctrl, reference, n, substeps=substeps) for n in noises
                ]
        except (ValueError, ArithmeticError):  # e.g. the loop diverges at this weight
            failed.append(c)
            return math.nan, math.nan
        m = np.array([metrics(dict(log)) for log in logs])
        return float(np.median(m[:, 0])), float(np.median(m[:, 1]))

    def best(grid: np.ndarray, pts: list[tuple[float, float]]) -> float:
        if all(not math.isfinite(p[0]) for p in pts):
            raise ValueError(
                "levels: every closed loop of the set-up sweep failed (c = "
                + ", ".join(f"{c:.3g}" for c in failed)
                + ")"
            )
        return knee(grid, [p[0] for p in pts], [p[1] for p in pts])

    if levels is not None:
        grid = np.asarray(levels, dtype=float)
        if grid.ndim != 1 or grid.size == 0 or np.any(~(grid > 0)) or np.any(~np.isfinite(grid)):
            raise ValueError("levels: expected a non-empty sequence of finite numbers > 0")
        return best(grid, [point(c) for c in grid])
    diag = np.diag(qu) if qu.ndim == 2 else np.ones(1)
    scale = float(np.mean(diag)) if np.mean(diag) > 0 else 1.0
    coarse = scale * np.logspace(-2, 12, 15)
    pts = [point(c) for c in coarse]
    c0 = best(coarse, pts)
    fine = c0 * 10.0 ** np.array([-0.5, -0.375, -0.25, -0.125, 0.125, 0.25, 0.375, 0.5])
    fine = fine[(fine >= coarse[0]) & (fine <= coarse[-1])]  # within the coarse range
    grid = np.concatenate([coarse, fine])
    pts += [point(c) for c in fine]
    return best(grid, pts)
