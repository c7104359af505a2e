"""Automatic set-up of the on-line tuning (DESIGN §2.8): :func:`from_errors`.

The paper's idea — read ``Qy`` as the inverse output covariance — fixes how the weight should
*move*, not where it should *sit*. This module chooses both from what a user has before the
first run:

1. ``φ = ny / mean(eᵀe)`` from nominal prediction errors, so that the filtered, normalised
   covariance ``C̃ₙ = φ C̃`` is ≈ I in calm operation;
2. the nominal level ``q₀``: a short internal sweep of **fixed** weights ``Qy = c I`` in closed
   loop on the controller's own model (used as the plant), **the loop the user will run**: the
   user's controller (limits, rate weight, solver, horizon; ``controller=``), on the user's
   reference, with the nominal measurement noise, fed back as measured state or through the
   user's Kalman filter (``estimator=``). ``q₀`` is the knee of that front (:func:`knee`): of
   the weights that cut the do-nothing error by 3/4 (:data:`SETUP_CONTROLS`), the one with the
   smallest product ``e·Δu`` (where the front's log–log slope passes −1);
3. the law that adapts around it (the studies of DESIGN §2.8, §2.10): ``Qy = q₀ C̃ₙ^{-1/8}`` with the
   eigenvalues of ``C̃ₙ`` floored at 1 (the weight only ever falls below ``q₀``, when the
   prediction errors grow) and a filter half-time of one step (λ = 1/2).

The cost is about ``len(levels)`` × ``len(seeds)`` closed loops of ``len(reference) − N − 1``
steps (default 23 × 3; 4 more weights per extension of the grid), plus one run at the chosen
level for its errors. :func:`sweep_levels` returns
the whole front and the reason for the choice; :class:`SetupWarning` says when the set-up
cannot give a controller that controls.
"""

from __future__ import annotations

import copy
import math
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field
from types import ModuleType
from typing import Any

import numpy as np

from mpctune._backend import resolve_backend

__all__ = [
    "CONTROLLER_KEYWORDS",
    "CONTROLS",
    "RECOMMENDED",
    "SETUP_CONTROLS",
    "LevelChoice",
    "SetupWarning",
    "choose_level",
    "from_errors",
    "knee",
    "sweep_levels",
]

#: "It controls": a tracking error at most this fraction of the do-nothing error (zero
#: input). The acceptance test of the plant study and of ``--require-front``.
CONTROLS = 0.5

#: The set-up's own guard, twice as strict as :data:`CONTROLS`: the level must cut the
#: do-nothing error by 3/4 on the model, so that the tuned weight, which only ever falls
#: below it, still controls when the noise jumps or the model is off.
SETUP_CONTROLS = 0.25

#: A weight "works" once its error is at most this fraction of the do-nothing error; above
#: the first working weight, a loop that fails or does worse than nothing ends the usable range.
WORKS = 0.9

#: Keywords of :class:`~mpctune.Controller` that ``from_errors``/``choose_level`` pass to the
#: controllers of the set-up sweep (besides model, horizon, ts, Qy and Qu).
CONTROLLER_KEYWORDS = ("solver", "qf", "u_min", "u_max", "du_max", "qdu", "limits", "on_invalid")

#: The recommended law around the level ``q₀`` (DESIGN §2.8); ``level`` and ``phi`` are set
#: by :func:`from_errors`.
RECOMMENDED: dict[str, Any] = {
    "law": "power",
    "exponent": 0.125,
    "half_time": 1.0,
    "initial_dispersion": 100.0,
    "min_dispersion": 1.0,
}


class SetupWarning(UserWarning):
    """The set-up could not give a controller that controls, or chose a grid end; says why."""


def _front(c: np.ndarray, e: np.ndarray, du: np.ndarray) -> list[int]:
    """Indices of the non-dominated finite positive points, ``Δu`` ascending."""
    ok = np.isfinite(c) & np.isfinite(e) & np.isfinite(du) & (e > 0) & (du > 0)
    idx = np.flatnonzero(ok)
    front = [
        i
        for i in idx
        if not np.any((e[idx] <= e[i]) & (du[idx] <= du[i]) & ((e[idx] < e[i]) | (du[idx] < du[i])))
    ]
    # of exact duplicates keep the smallest c
    seen: dict[tuple[float, float], int] = {}
    for i in sorted(front, key=lambda i: c[i]):
        seen.setdefault((float(e[i]), float(du[i])), i)
    return sorted(seen.values(), key=lambda i: (du[i], -e[i]))


def knee(
    c: Sequence[float],
    e: Sequence[float],
    du: Sequence[float],
    *,
    e_nothing: float | None = None,
    controls: float = SETUP_CONTROLS,
) -> float:
    """The knee of a fixed-weight front: the weight that controls at the least ``e·Δu``.

    The non-dominated points are sorted by ``Δu``; in ``(ln Δu, ln e)`` the front falls from
    its cheap end (the controller barely acts, ``e`` near the do-nothing error) to a flat
    bottom (noise or the limits). The knee minimises ``ln e + ln Δu``: where the front is
    steeper than −1 a per cent more input motion buys more than a per cent less error, where
    it is flatter it does not, so the knee is where the slope passes −1 — the tangent of the
    iso-cost lines ``e·Δu = const``. The product is scale-free (units of ``e`` and ``Δu`` do
    not matter) and defined on fronts of any slope. On its own it would fall to the cheap
    end, where the controller does nothing; with ``e_nothing`` only the points that
    **control** compete: an error at most ``controls`` (:data:`SETUP_CONTROLS`) times the
    do-nothing error. A front flatter than −1 everywhere then gives the cheapest weight that
    controls.

    Parameters
    ----------
    c, e, du : sequences of float, same length
        Weight scales and the RMS error and RMS ``Δu`` they give.
    e_nothing : float, optional
        The do-nothing error (zero input). Without it every front point competes.
    controls : float, optional
        The fraction of ``e_nothing`` a point must reach to compete (default 1/4).

    Returns
    -------
    float
        The chosen ``c``; with ``e_nothing`` and no point that controls, the most accurate.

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

    A front flatter than −1 everywhere: the cheapest weight that halves ``e_nothing = 1``:

    >>> knee([1, 2, 3, 4], [0.9, 0.6, 0.45, 0.3], [1.0, 2.0, 4.0, 8.0], e_nothing=1.0, controls=0.5)
    3.0
    """
    c, e, du = (np.asarray(v, dtype=float) for v in (c, e, du))
    if not (c.shape == e.shape == du.shape) or c.ndim != 1 or c.size == 0:
        raise ValueError("c, e, du: expected three 1-D sequences of the same non-zero length")
    front = _front(c, e, du)
    if not front:
        raise ValueError("e, du: no finite, positive point to choose from")
    if e_nothing is not None:
        good = [i for i in front if e[i] <= controls * e_nothing]
        if not good:
            return float(c[front[-1]])
        front = good
    cost = [math.log(e[i]) + math.log(du[i]) for i in front]
    return float(c[front[int(np.argmin(cost))]])


@dataclass
class LevelChoice:
    """What the set-up sweep measured and why it chose its level.

    Attributes
    ----------
    level : float
        The chosen ``q₀``.
    levels, e, du : ndarray
        Every weight tried and the medians over seeds of its RMS error and RMS ``Δu``
        (NaN where the loop failed).
    e_nothing : float
        The do-nothing error: RMS ``‖C x − w‖`` with zero input (noise-free).
    reason : str
        ``"knee"`` (least ``e·Δu`` among the weights that cut the do-nothing error by 3/4),
        ``"guard"`` (the same, and it is the cheapest of them: the 3/4 guard binds),
        ``"halves"`` (none cuts it by 3/4: the knee of those at most the geometric mean of the
        best error and half the do-nothing error), ``"most accurate"`` (none halves it) or
        ``"static"`` (the reference never moves the output: the knee of the whole front, i.e.
        its cheap end).
    warning : str
        Why the set-up warned (empty if it did not).
    failed : list of float
        The weights whose loops failed.
    errors : ndarray (M, ny)
        The prediction errors (innovations, with a filter) of the first seed's run at the
        chosen level, the first tenth dropped: nominal errors for ``φ``.
    """

    level: float
    levels: np.ndarray
    e: np.ndarray
    du: np.ndarray
    e_nothing: float
    reason: str
    warning: str = ""
    failed: list[float] = field(default_factory=list)
    errors: np.ndarray | None = None

    @property
    def e_ratio(self) -> float:
        """The chosen weight's error over the do-nothing error."""
        i = int(np.flatnonzero(self.levels == self.level)[0])
        return float(self.e[i] / self.e_nothing) if self.e_nothing > 0 else math.nan


def _healthy(c: np.ndarray, e: np.ndarray, e_nothing: float) -> np.ndarray:
    """Mask of the weights below the first that breaks a working loop.

    In ascending ``c``: once a weight works (its error at most :data:`WORKS` times the
    do-nothing error), the first larger weight whose loop fails or whose error exceeds the
    do-nothing error (a loop driven unstable, e.g. by inverting a non-minimum-phase zero) ends
    the usable range, whatever larger weights do.
    """
    order = np.argsort(c)
    ok = np.zeros(c.size, dtype=bool)
    working = False
    for i in order:
        finite = math.isfinite(e[i])
        if working and not (finite and e[i] <= e_nothing):
            break
        working = working or (finite and e[i] <= WORKS * e_nothing)
        ok[i] = True
    return ok


def _guarded(c, e, du, e_nothing: float) -> tuple[float, str]:
    """The level and why; only weights of the healthy range (:func:`_healthy`) compete.

    :func:`knee` among the weights that cut the do-nothing error by 3/4
    (:data:`SETUP_CONTROLS`): reason ``"knee"``, or ``"guard"`` when it is the cheapest of them
    (the front is flatter than −1 there, the guard decides). If none does but some halve it
    (:data:`CONTROLS`), the knee among those within the geometric mean of the best error and
    half the do-nothing error (a margin for the tuned weight, which only falls): ``"halves"``.
    Otherwise the most accurate: ``"most accurate"``.
    """
    if not (e_nothing > 0):
        return knee(c, e, du), "static"
    ok = _healthy(c, e, e_nothing)
    cs, es, dus = c[ok], e[ok], du[ok]
    finite = np.isfinite(es)
    e_best = float(np.min(es[finite])) if finite.any() else math.inf
    if e_best <= SETUP_CONTROLS * e_nothing:
        q0 = knee(cs, es, dus, e_nothing=e_nothing, controls=SETUP_CONTROLS)
        good = cs[finite & (es <= SETUP_CONTROLS * e_nothing)]
        cheapest = min(good, key=lambda v: float(dus[cs == v][0]))
        return q0, ("guard" if q0 == cheapest else "knee")
    if e_best <= CONTROLS * e_nothing:
        frac = math.sqrt(e_best / e_nothing * CONTROLS)
        return knee(cs, es, dus, e_nothing=e_nothing, controls=frac), "halves"
    return knee(cs, es, dus, e_nothing=e_nothing, controls=CONTROLS), "most accurate"


def _config(proto: Any) -> dict[str, Any]:
    """The constructor arguments of a controller (core or twin), from its pickle payload."""
    try:
        payload = proto.__reduce__()[1][0]
        cfg = dict(payload["config"])
        model = payload["model"]
    except (AttributeError, TypeError, KeyError, IndexError):
        raise TypeError(
            f"controller: expected a Controller but found {type(proto).__name__}"
        ) from None
    return {"model": model, **cfg}


def _backend_of(*objs: Any, backend: ModuleType | str | None = None) -> ModuleType:
    """``backend``, or that of the first of ``objs`` given (a twin object: the twin)."""
    if backend is None:
        for obj in objs:
            if obj is not None:
                if type(obj).__module__.startswith("mpctune.reference"):
                    return resolve_backend("reference")
                break
    return resolve_backend(backend)


def _as_backend_model(model: Any, be: ModuleType) -> Any:
    """A ``LinearModel`` of the other backend converted to ``be``'s; any other model as is."""
    if type(model).__name__ == "LinearModel" and not isinstance(model, be.LinearModel):
        return be.LinearModel(np.asarray(model.a), np.asarray(model.b), np.asarray(model.c))
    return model


def sweep_levels(
    model=None,
    horizon: int | None = None,
    ts: float | None = None,
    qu=None,
    reference=None,
    noise_std=None,
    *,
    controller=None,
    estimator=None,
    levels: Sequence[float] | None = None,
    seeds: Sequence[int] = (0, 1, 2),
    substeps: int = 10,
    x0=None,
    backend: ModuleType | str | None = None,
    **controller_kw: Any,
) -> LevelChoice:
    """The fixed-weight sweep of the set-up and its choice, with everything it measured.

    Closed loops of the user's controller with ``Qy = c I`` on its own model as the plant
    (the robot's nonlinear dynamics for a ``MovingSlide``, ``x⁺ = A x + B u`` for a linear
    model), following ``reference`` with the nominal noise. Per weight, the medians over seeds
    of ``RMS ‖C x − w‖`` and ``RMS Δu`` make the front; a weight whose loop fails (diverges) is
    left out, and so is every weight above the first that breaks a working loop (fails, or
    tracks worse than doing nothing). The level is the front's :func:`knee` among the weights
    whose error is at most :data:`SETUP_CONTROLS` times the do-nothing error; if there are
    none, among those at most :data:`CONTROLS` times it; if there are none either, the most
    accurate weight, with a :class:`SetupWarning`. A choice at an end of the grid extends the
    grid by up to 8 decades beyond it first (two extensions of 4); a choice still at the end
    warns.

    Parameters
    ----------
    model, horizon, ts, qu
        The controller's model, ``N``, sample time and input weight, when no ``controller``
        is given (``controller_kw`` then holds its other keywords, e.g. ``u_min``, ``qdu``).
    reference : array_like, shape (T + N + 1, ny)
        The output reference of a typical run (the task the trade-off is judged on).
    noise_std : array_like
        Nominal measurement-noise standard deviation: per state, ``(nx,)`` or ``(T, nx)``,
        when the state is measured; per output, ``(ny,)`` or ``(T, ny)``, with ``estimator``.
    controller : Controller, optional
        The controller the user will run (its weight ``qy`` and tuning are replaced by the
        sweep's fixed weights; everything else is kept).
    estimator : KalmanFilter, optional
        The filter the user will run: the outputs ``C x + noise`` are measured and the filter's
        estimate fed back (copied; the one passed is left untouched).
    levels : sequence of float, optional
        The fixed weights ``c``, used as given (no extension, no end warning). Default:
        ``q̄ · 10^{-2 … 12}`` in 15 decade steps (``q̄`` the mean diagonal of ``Qu``), extended
        by 4 decades beyond a chosen end (or beyond the top while no weight cuts the error by
        3/4 and the top is the most accurate, or no weight acts at all), twice at most, then 8
        points over ±½ decade around the choice.
    seeds : sequence of int
        Noise seeds (default 0, 1, 2).
    substeps : int
        Plant sub-steps of the robot (default 10).
    x0 : array_like (nx,), optional
        Initial state of the runs (default zeros for a linear model; for the robot, the
        reference's first pose). The do-nothing error is ``RMS ‖w − C x₀‖``.
    backend : module or {"rust", "reference"}, optional
        Which ``Controller`` to use (default that of ``controller``, else the compiled core).

    Returns
    -------
    LevelChoice

    Raises
    ------
    ValueError
        Naming the argument with the wrong shape or value, or if every weight fails.
    TypeError
        ``controller`` that is not a ``Controller``.
    """
    be = _backend_of(controller, model, backend=backend)
    if controller is not None:
        given = [
            n
            for n, v in (("model", model), ("horizon", horizon), ("ts", ts), ("qu", qu))
            if v is not None
        ]
        if given or controller_kw:
            names = given + sorted(controller_kw)
            raise ValueError(
                "controller: give controller= or the keyword form, not both (also given: "
                + ", ".join(names)
                + ")"
            )
        cfg = _config(controller)
        model, horizon, ts, qu = cfg.pop("model"), cfg.pop("horizon"), cfg.pop("ts"), cfg.pop("qu")
        cfg.pop("qy", None)
        cfg.pop("tuning", None)
        controller_kw = {k: v for k, v in cfg.items() if v is not None}
    else:
        unknown = sorted(set(controller_kw) - set(CONTROLLER_KEYWORDS))
        if unknown:
            raise TypeError(f"unexpected keyword argument(s): {', '.join(unknown)}")
        missing = [
            n
            for n, v in (("model", model), ("horizon", horizon), ("ts", ts), ("qu", qu))
            if v is None
        ]
        if missing:
            raise ValueError(
                "controller: give controller=, or model, horizon, ts and qu; missing: "
                + ", ".join(missing)
            )
    for name, v in (("reference", reference), ("noise_std", noise_std)):
        if v is None:
            raise ValueError(f"{name}: required by the set-up sweep")
    model = _as_backend_model(model, be)
    if isinstance(horizon, bool) or not isinstance(horizon, (int, np.integer, float)):
        raise ValueError(f"horizon: expected an integer >= 1 but found {horizon!r}")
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
    n_meas, what = (ny, "output") if estimator is not None else (nx, "state")
    std = np.asarray(noise_std, dtype=float)
    if std.ndim == 1:
        std = np.tile(std, (steps, 1))
    if std.shape != (steps, n_meas):
        raise ValueError(
            f"noise_std: expected one standard deviation per measured {what}, ({n_meas},) or "
            f"({steps}, {n_meas}), but found {np.asarray(noise_std).shape}"
        )
    if not np.all(np.isfinite(std)) or np.any(std < 0):
        raise ValueError("noise_std: expected finite values >= 0")
    if reference.shape[1] != ny:
        raise ValueError(f"reference: has {reference.shape[1]} columns, the model {ny} outputs")
    is_robot = hasattr(model, "simulate_step")
    if estimator is not None:
        if not (hasattr(estimator, "update") and hasattr(estimator, "innovation")):
            raise TypeError(
                f"estimator: expected a KalmanFilter but found {type(estimator).__name__}"
            )
        if int(estimator.ny) != ny:
            raise ValueError(f"estimator: measures {estimator.ny} outputs, the model has {ny}")
        if is_robot or not hasattr(model, "a"):
            raise ValueError("estimator: output feedback in the set-up needs a LinearModel")
    qu = np.asarray(qu, dtype=float)
    # one controller first: bad weights or keywords are the user's error, not a failed loop
    be.Controller(model, horizon, float(ts), np.eye(ny), qu, **controller_kw)
    if x0 is None:
        x0_arr = None if is_robot else np.zeros(nx)
    else:
        x0_arr = np.asarray(x0, dtype=float)
        if x0_arr.shape != (nx,):
            raise ValueError(f"x0: expected ({nx},) but found {x0_arr.shape}")
    core = __import__("mpctune")
    noises = [np.asarray(core.measurement_noise(std, k)) for k in seeds]
    from mpctune.loop import feedback_loop, loop_metrics

    failed: list[float] = []
    first_failure: list[str] = []
    cache: dict[float, tuple[float, float]] = {}

    def runs(ctrl) -> list[dict]:
        if estimator is not None:
            a, b = np.asarray(model.a, dtype=float), np.asarray(model.b, dtype=float)
            kf = copy.deepcopy(estimator)
            return [
                feedback_loop((a, b, c_out), ctrl, reference, n, estimator=kf, x0=x0_arr)
                for n in noises
            ]
        kw = {} if x0_arr is None else {"x0": x0_arr}
        logs = be.closed_loop_many(model, ctrl, reference, std, seeds, substeps=substeps, **kw)
        return [dict(g) for g in logs]

    def point(c: float) -> tuple[float, float]:
        if c in cache:
            return cache[c]
        try:
            ctrl = be.Controller(model, horizon, float(ts), c * np.eye(ny), qu, **controller_kw)
            logs = runs(ctrl)
        except (ValueError, ArithmeticError) as exc:  # e.g. the loop diverges at this weight
            failed.append(c)
            first_failure.append(str(exc))
            cache[c] = (math.nan, math.nan)
            return cache[c]
        m = np.array([loop_metrics(log, None if "y" in log else c_out) for log in logs])
        cache[c] = (float(np.median(m[:, 0])), float(np.median(m[:, 1])))
        return cache[c]

    # the do-nothing error: the output left where it starts (the robot's first pose, C x0)
    y_still = reference[0] if x0_arr is None else c_out @ x0_arr
    e_nothing = float(np.sqrt(np.mean(np.sum((reference[:steps] - y_still) ** 2, axis=1))))

    def choose(grid: list[float]) -> tuple[float, str]:
        pts = [point(c) for c in grid]
        if all(not math.isfinite(p[0]) for p in pts):
            raise ValueError(
                "levels: every closed loop of the set-up sweep failed (c = "
                + ", ".join(f"{c:.3g}" for c in failed)
                + f"; the first: {first_failure[0]})"
            )
        arr = np.array(pts)
        return _guarded(np.asarray(grid), arr[:, 0], arr[:, 1], e_nothing)

    if levels is not None:
        grid = [float(v) for v in np.asarray(levels, dtype=float).ravel()]
        if np.ndim(levels) != 1 or not grid or not all(math.isfinite(v) and v > 0 for v in grid):
            raise ValueError("levels: expected a non-empty sequence of finite numbers > 0")
        q0, reason = choose(grid)
        extend = False
    else:
        diag = np.diag(qu) if qu.ndim == 2 else np.ones(1)
        scale = float(np.mean(diag)) if np.mean(diag) > 0 else 1.0
        grid = [float(v) for v in scale * np.logspace(-2, 12, 15)]
        q0, reason = choose(grid)
        extend = True
    if extend:
        for _ in range(2):  # look beyond a grid end that is chosen or still improving
            lo, hi = min(grid), max(grid)
            ok = [c for c in grid if math.isfinite(point(c)[0])]
            best = min(ok, key=lambda c: point(c)[0])
            idle = all(point(c)[0] > WORKS * e_nothing for c in ok)  # no weight acts yet
            if q0 == hi or (reason in ("halves", "most accurate") and (best == hi or idle)):
                grid += [hi * 10.0**k for k in range(1, 5)]
            elif q0 == lo and reason not in ("halves", "most accurate"):
                grid += [lo * 10.0**-k for k in range(1, 5)]
            else:
                break
            q0, reason = choose(grid)
        fine = [q0 * 10.0**k for k in (-0.5, -0.375, -0.25, -0.125, 0.125, 0.25, 0.375, 0.5)]
        lo, hi = min(grid), max(grid)
        grid += [v for v in fine if lo <= v <= hi]
        q0, reason = choose(grid)
    order = np.argsort(grid)
    g = np.asarray(grid)[order]
    pts = np.array([point(c) for c in g])
    msg = ""
    e_q0 = float(pts[np.flatnonzero(g == q0)[0], 0])
    finite = g[np.isfinite(pts[:, 0])]
    if reason == "static":
        msg = (
            "the reference never moves the output away from where it rests: doing nothing is "
            "optimal, and the level (the front's knee) only trades noise against input motion; "
            "give a reference that exercises the loop"
        )
    elif reason == "most accurate":
        msg = (
            f"no fixed weight cuts the do-nothing error by {100 * (1 - CONTROLS):.0f} % (the "
            f"best reaches {e_q0 / e_nothing:.2f} of it at c = {q0:.3g}): the loop cannot follow "
            "this reference (input limits, a short horizon, a non-minimum-phase or unstable "
            "plant, or sensor noise as large as the task); the most accurate weight is returned"
        )
    elif levels is None and finite.size and q0 in (finite.min(), finite.max()):
        end = "cheapest" if q0 == finite.min() else "largest"
        msg = (
            f"the level is the {end} weight of the grid (c = {q0:.3g}) even after extending it: "
            "the front has no corner in range"
        )
    if msg:
        warnings.warn(SetupWarning(msg), stacklevel=3)
    ctrl = be.Controller(model, horizon, float(ts), q0 * np.eye(ny), qu, **controller_kw)
    pe = np.asarray(runs(ctrl)[0]["prediction_error"], dtype=float)
    return LevelChoice(
        level=float(q0),
        levels=g,
        e=pts[:, 0],
        du=pts[:, 1],
        e_nothing=float(e_nothing),
        reason=reason,
        warning=msg,
        failed=sorted(failed),
        errors=pe[max(1, pe.shape[0] // 10) :],
    )


def choose_level(
    model=None,
    horizon: int | None = None,
    ts: float | None = None,
    qu=None,
    reference=None,
    noise_std=None,
    **kwargs: Any,
) -> float:
    """The nominal level ``q₀`` of the set-up sweep (:func:`sweep_levels`'s ``level``).

    Parameters and errors as :func:`sweep_levels`.

    Returns
    -------
    float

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
    return sweep_levels(model, horizon, ts, qu, reference, noise_std, **kwargs).level


def from_errors(
    errors,
    *,
    controller=None,
    estimator=None,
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
    x0=None,
    backend: ModuleType | str | None = None,
    **overrides: Any,
):
    """The recommended :class:`CovarianceTuning` from nominal prediction errors.

    Parameters
    ----------
    errors : array_like, shape (M, ny), or None
        One-step prediction errors ``e_k`` recorded in nominal operation (a closed-loop log's
        ``"prediction_error"``, or the filter's innovations, start-up dropped). They set ``φ``.
        ``None``: the set-up sweep's own run at the chosen level on the model records them
        (:attr:`LevelChoice.errors`): errors of the nominal noise only, no model error.
    controller : Controller, optional
        The controller that will use the tuning: its model, horizon, sample time, ``Qu`` and
        every other setting (limits, rate weight, solver) make the loop of the set-up sweep.
    estimator : KalmanFilter, optional
        The filter that will feed the controller: the sweep then measures the outputs and runs
        it, and ``noise_std`` is per measured output. Under output feedback the tuning's
        prediction error is the filter's innovation
        (``ctrl.step(x_hat, w, prediction_error=kf.innovation)``), and so should ``errors`` be.
    model, horizon, ts, qu : optional
        The keyword form, instead of ``controller``: the controller's model, ``N``, sample
        time [s] and input weight; the controller's other keywords (``u_min``, ``u_max``,
        ``du_max``, ``qdu``, ``qf``, ``solver``, ``limits``) may be given too.
    reference : array_like, shape (T + N + 1, ny), optional
        The output reference of a typical run (the task the trade-off is judged on).
    noise_std : array_like, optional
        Nominal measurement-noise standard deviation, per state ``(nx,)`` or per output
        ``(ny,)`` with ``estimator``, or per step ``(T, ·)``.
    level : float, optional
        Give ``q₀`` directly and skip the sweep.
    levels, seeds, substeps, x0
        Of the set-up sweep (:func:`sweep_levels`).
    backend : module or {"rust", "reference"}, optional
        Which ``CovarianceTuning`` / ``Controller`` to use (default that of ``controller``,
        else the compiled core).
    **overrides
        Any :class:`CovarianceTuning` keyword replacing the recommendation
        (:data:`RECOMMENDED`), e.g. ``exponent=0.5`` or ``law="precision"`` (then with that
        law's exponent), except ``phi`` and ``level``; checked before the sweep runs.

    Returns
    -------
    CovarianceTuning
        ``law="power"``, ``exponent=0.125``, ``half_time=1``, ``min_dispersion=1``,
        ``phi`` from ``errors`` and ``level`` from the sweep (or as given).

    Raises
    ------
    ValueError
        If ``errors`` are unusable, or neither ``level`` nor everything the sweep needs
        is given (the message lists what is missing).

    Warns
    -----
    SetupWarning
        When no weight halves the do-nothing error, or the choice stays at a grid end.

    Examples
    --------
    >>> import numpy as np, mpctune as mt
    >>> e = np.random.default_rng(0).normal(0, 1e-3, (500, 2))
    >>> t = mt.CovarianceTuning.from_errors(e, level=0.05)
    >>> t.law, t.level, round(float(t.phi * np.mean(np.sum(e * e, 1)) / 2), 12)  # φ = ny / mean eᵀe
    ('power', 0.05, 1.0)
    """
    be = _backend_of(controller, model, backend=backend)
    for name in ("phi", "level"):
        if name in overrides:
            raise ValueError(f"{name}: chosen by the set-up; give level= (not phi) to fix it")
    controller_kw = {k: overrides.pop(k) for k in CONTROLLER_KEYWORDS if k in overrides}
    params = {**RECOMMENDED, **overrides}
    if ("forgetting" in overrides) and ("half_time" not in overrides):
        params.pop("half_time")  # λ given instead of the recommended half-time
    if "law" in overrides and "exponent" not in overrides:
        params.pop("exponent")  # the law's own exponent (precision 1, factor 2, power 0.5)
    sweep_args = {
        "controller": controller,
        "estimator": estimator,
        "model": model,
        "horizon": horizon,
        "ts": ts,
        "qu": qu,
        "reference": reference,
        "noise_std": noise_std,
        **controller_kw,
    }
    if level is not None:
        unused = [k for k, v in sweep_args.items() if v is not None]
        if unused:
            raise ValueError(
                "level: given, so the set-up sweep does not run and these would be ignored: "
                + ", ".join(unused)
            )
    if errors is None:
        if level is not None:
            raise ValueError(
                "errors: give errors= with level=, or let the set-up sweep record them"
            )
        phi = 1.0
    else:
        ny_model = None
        for m in (model, getattr(controller, "model", None)):
            if m is not None and hasattr(m, "ny"):
                ny_model = int(m.ny)
                break
        shape = np.shape(errors)
        if ny_model is not None and len(shape) == 2 and shape[1] != ny_model:
            raise ValueError(f"errors: has {shape[1]} columns, the model {ny_model} outputs")
        phi = float(be.calibrate_phi(errors))
    be.CovarianceTuning(phi=phi, **params)  # bad overrides fail here, before the sweep
    if level is None:
        needed = [("reference", reference), ("noise_std", noise_std)]
        if controller is None:
            needed = [("model", model), ("horizon", horizon), ("ts", ts), ("qu", qu), *needed]
        missing = [name for name, v in needed if v is None]
        if missing:
            raise ValueError(
                "level: give level=, or everything the set-up sweep needs; missing: "
                + ", ".join(missing)
            )
        choice = sweep_levels(
            model,
            horizon,
            ts,
            qu,
            reference,
            noise_std,
            controller=controller,
            estimator=estimator,
            levels=levels,
            seeds=seeds,
            substeps=substeps,
            x0=x0,
            backend=be,
            **controller_kw,
        )
        level = choice.level
        if errors is None:
            phi = float(be.calibrate_phi(choice.errors))
    elif levels is not None:
        raise ValueError("levels: give level= or levels=, not both")
    return be.CovarianceTuning(phi=phi, level=float(level), **params)
