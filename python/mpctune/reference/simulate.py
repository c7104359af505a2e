"""Closed-loop simulation of a plant under a controller (DESIGN §4): the NumPy twin of
``mpctune.closed_loop``, ``mpctune.closed_loop_many`` and ``mpctune.measurement_noise``, with the
core's arguments, results, shape rules and errors.

The noise is the core's own stream: ChaCha8 seeded by ``seed`` (the key expanded from the
``u64`` by PCG32, as ``rand_core``'s ``seed_from_u64``), turned into normal draws by the
Box–Muller transform with the C library's ``log``/``cos``/``sin`` (the functions the compiled
core calls), so that the same ``(noise_std, seed)`` gives bit-identical samples in both.

With an ``estimator`` (a :class:`~mpctune.reference.KalmanFilter`) the loop is output feedback,
as :func:`mpctune.loop.feedback_loop`: the noise is on the outputs ``y = C x + v``, the filter's
estimate (and, with a disturbance model, its ``d̂``) is fed back and its innovation tunes;
``load`` is an input disturbance added at the plant (DESIGN §2.10, §2.11).
"""

from __future__ import annotations

import copy
import math

import numpy as np

from mpctune import _core

from ._validate import (
    MpctuneError,
    NumericalError,
    ShapeError,
    as_real_array,
    check_positive_int,
)
from .model import LinearModel
from .robot import MovingSlide

__all__ = ["closed_loop", "closed_loop_many", "measurement_noise"]

#: The core's limits and default (``mpctune._core``).
MAX_SUBSTEPS, MAX_THREADS, DEFAULT_SUBSTEPS = (
    _core.MAX_SUBSTEPS,
    _core.MAX_THREADS,
    _core.DEFAULT_SUBSTEPS,
)
_U64_MAX = (1 << 64) - 1
_MASK64 = (1 << 64) - 1


# ------------------------------------------------------------------ argument rules of the core
def _int_arg(value, name, lo, hi):
    """An integer (``__index__``, not ``bool``) in ``[lo, hi]``, with the core's messages."""
    return check_positive_int(name, value, lo, hi)


def _as_f64(value, name):
    """Any real array-like as a float64 array (``TypeError`` otherwise), as the core reads it."""
    return as_real_array(name, value)


def _table(value, name, cols):
    """A ``(T, cols)`` array; its rows are returned with it."""
    arr = _as_f64(value, name)
    if arr.ndim != 2 or arr.shape[1] != cols:
        raise ShapeError(f"{name}: expected (T, {cols}) but found {arr.shape}")
    return arr


def _finite(name, arr):
    if not np.all(np.isfinite(arr)):
        raise MpctuneError(f"{name}: contains NaN or Inf")


# ------------------------------------------------------------------ the noise: ChaCha8 + Box–Muller
def _pcg32_key(seed):
    """The 8 key words ``seed_from_u64(seed)`` gives (PCG32 steps of the ``u64`` state)."""
    state, words = seed, []
    for _ in range(8):
        state = (state * 0x5851_F42D_4C95_7F2D + 0xA176_54E4_6FBE_17F3) & _MASK64
        xorshifted = (((state >> 18) ^ state) >> 27) & 0xFFFF_FFFF
        rot = state >> 59
        words.append(((xorshifted >> rot) | (xorshifted << ((32 - rot) % 32))) & 0xFFFF_FFFF)
    return words


def _rotl(v, r):
    return (v << np.uint32(r)) | (v >> np.uint32(32 - r))


def _chacha8_words(seed, n_words):
    """The first ``n_words`` 32-bit words of the ChaCha8 keystream (counter from 0, stream 0)."""
    blocks = max(1, -(-n_words // 16))
    ctr = np.arange(blocks, dtype=np.uint64)
    init = np.zeros((16, blocks), dtype=np.uint32)
    init[:4] = np.array([0x6170_7865, 0x3320_646E, 0x7962_2D32, 0x6B20_6574], np.uint32)[:, None]
    init[4:12] = np.array(_pcg32_key(seed), dtype=np.uint32)[:, None]
    init[12] = (ctr & np.uint64(0xFFFF_FFFF)).astype(np.uint32)
    init[13] = (ctr >> np.uint64(32)).astype(np.uint32)
    x = [init[i].copy() for i in range(16)]

    def quarter(a, b, c, d):
        x[a] += x[b]
        x[d] = _rotl(x[d] ^ x[a], 16)
        x[c] += x[d]
        x[b] = _rotl(x[b] ^ x[c], 12)
        x[a] += x[b]
        x[d] = _rotl(x[d] ^ x[a], 8)
        x[c] += x[d]
        x[b] = _rotl(x[b] ^ x[c], 7)

    for _ in range(4):  # 8 rounds: 4 double rounds
        quarter(0, 4, 8, 12)
        quarter(1, 5, 9, 13)
        quarter(2, 6, 10, 14)
        quarter(3, 7, 11, 15)
        quarter(0, 5, 10, 15)
        quarter(1, 6, 11, 12)
        quarter(2, 7, 8, 13)
        quarter(3, 4, 9, 14)
    out = np.stack(x) + init  # (16, blocks), wrapping
    return out.T.reshape(-1)[:n_words]


def measurement_noise(noise_std, seed):
    """The measurement noise that :func:`closed_loop` draws for ``noise_std`` and ``seed``.

    Standard-normal draws by the Box–Muller transform of a ChaCha8 stream seeded with
    ``seed``, scaled elementwise by ``noise_std``: the same samples as
    ``mpctune.measurement_noise`` (bit for bit).

    Parameters
    ----------
    noise_std : array_like, shape (T, nx)
        Standard deviation per step and state, ``>= 0``.
    seed : int
        In ``[0, 2**64 - 1]``.

    Returns
    -------
    ndarray, shape (T, nx)

    Raises
    ------
    ValueError
        Negative or non-finite ``noise_std``, a ``seed`` out of range, naming the argument
        (:class:`ShapeError` for ``noise_std`` not 2-D).
    TypeError
        A ``seed`` that is not an integer, a ``noise_std`` that is not a real array.

    Examples
    --------
    >>> import numpy as np
    >>> from mpctune.reference import measurement_noise
    >>> n = measurement_noise(np.full((1000, 2), 0.01), 7)
    >>> n.shape, bool(np.array_equal(n, measurement_noise(np.full((1000, 2), 0.01), 7)))
    ((1000, 2), True)
    >>> bool(0.009 < n.std() < 0.011)
    True
    """
    seed = _int_arg(seed, "seed", 0, _U64_MAX)
    std = _as_f64(noise_std, "noise_std")
    if std.ndim != 2:
        raise ShapeError(f"noise_std: expected (T, nx) but found {std.shape}")
    return _noise(std, seed)


def _noise(std, seed):
    """:func:`measurement_noise` of a checked 2-D ``std``."""
    _finite("noise_std", std)
    if np.any(std < 0.0):
        raise MpctuneError("noise_std: must be >= 0 everywhere")
    flat = std.reshape(-1)
    n = flat.size
    pairs = -(-n // 2)
    words = _chacha8_words(seed, 4 * pairs).astype(np.uint64)
    u64 = words[0::2] | (words[1::2] << np.uint64(32))  # next_u64: lo word, then hi word
    unit = ((u64 >> np.uint64(11)).astype(np.float64) + 0.5) * (1.0 / float(1 << 53))
    out = np.empty(2 * pairs)
    tau = 2.0 * math.pi
    for i in range(pairs):
        rad = math.sqrt(-2.0 * math.log(unit[2 * i]))
        ang = tau * unit[2 * i + 1]
        out[2 * i] = rad * math.cos(ang)
        out[2 * i + 1] = rad * math.sin(ang)
    with np.errstate(over="ignore", invalid="ignore"):
        out = out[:n] * flat
    if not np.all(np.isfinite(out)):
        raise MpctuneError("noise_std: too large: the scaled noise overflows")
    return out.reshape(std.shape)


# ------------------------------------------------------------------ the plant seam
def _plant_of(plant, nx, nu):
    """``(step(x, u, ts, substeps) -> x_next, (plant_nx, plant_nu))`` of a ``plant`` argument,
    by the core's rules: the robot (RK4, sizes 6/4), a ``LinearModel`` (exact), an object with
    ``step(x, u, ts)``, or one with ``simulate_step(x, u, ts, substeps)`` (sizes: the
    controller's)."""
    if isinstance(plant, MovingSlide):
        return (lambda x, u, ts, sub: plant.simulate_step(x, u, ts, sub)), (6, 4)  # its x, u
    if isinstance(plant, LinearModel):
        a, b = plant.a, plant.b

        def linear(x, u, ts, sub):
            with np.errstate(over="ignore", invalid="ignore"):
                x_next = a @ x + b @ u
            if not np.all(np.isfinite(x_next)):
                raise NumericalError("numerical failure: linear plant: the state is not finite")
            return x_next

        return linear, (plant.nx, plant.nu)
    if hasattr(plant, "step"):
        return _checked(lambda x, u, ts, sub: plant.step(x, u, ts), "plant.step()", nx), (nx, nu)
    if hasattr(plant, "simulate_step"):
        name = "plant.simulate_step()"
        return _checked(lambda x, u, ts, sub: plant.simulate_step(x, u, ts, sub), name, nx), (
            nx,
            nu,
        )
    raise TypeError(
        "plant: expected mpctune.MovingSlide, mpctune.LinearModel or an object with "
        f'step(x, u, ts); {type(plant).__name__} has no "step"'
    )


def _checked(call, name, nx):
    """A Python plant's step whose result must be a finite ``(nx,)`` array."""

    def step(x, u, ts, sub):
        out = _as_f64(call(x, u, ts, sub), name)
        if out.shape != (nx,):
            raise ShapeError(f"{name}: expected ({nx},) but found {out.shape}")
        _finite(name, out)
        return out

    return step


def _prepare(controller, plant, reference, x0, steps, substeps):
    """Plant step and the checked reference and ``x0`` of a run of ``steps`` steps."""
    nx, nu, ny, n = controller.nx, controller.nu, controller.ny, controller.horizon
    reference = _table(reference, "reference", ny)
    if reference.shape[0] < steps + n:
        raise ShapeError(
            f"reference: expected at least T+N = {steps + n} rows but found {reference.shape[0]}"
        )
    if x0 is None:
        if nx < ny:
            raise MpctuneError("x0: required when nx < ny")
        x0 = np.concatenate([reference[0], np.zeros(nx - ny)])
    else:
        x0 = _as_f64(x0, "x0")
        if x0.shape != (nx,):
            raise ShapeError(f"x0: expected ({nx},) but found {x0.shape}")
    step, (pnx, pnu) = plant
    if (pnx, pnu) != (nx, nu):
        raise MpctuneError(
            f"plant: has {pnx} states and {pnu} inputs but the controller {nx} and {nu}"
        )
    _finite("reference", reference[: steps + n])
    _finite("x0", x0)
    return step, reference, x0


def _copy(controller):
    """A deep copy of ``controller`` that shares its model object (as the core's clone does)."""
    model = getattr(controller, "model", getattr(controller, "_model", None))
    memo = {} if model is None else {id(model): model}
    return copy.deepcopy(controller, memo)


def _check_estimator(estimator, controller):
    """The ``estimator`` argument: the controller's sizes and, when the controller has a
    disturbance model, one of the same ``nd`` (as :func:`mpctune.loop.feedback_loop`);
    ``(estimator, nd)`` with ``nd`` the controller's (0 without a disturbance model)."""
    nd = int(getattr(controller, "nd", 0))
    if estimator is None:
        return None, nd
    try:
        sizes = (int(estimator.nx), int(estimator.nu), int(estimator.ny))
        estimator.update, estimator.reset, estimator.innovation  # noqa: B018
    except AttributeError:
        raise TypeError(
            "estimator: expected mpctune.KalmanFilter or an object with nx, nu, ny, "
            f"update(y, u_prev), reset() and innovation; found {type(estimator).__name__}"
        ) from None
    want = (controller.nx, controller.nu, controller.ny)
    if sizes != want:
        raise MpctuneError(f"estimator: has nx, nu, ny = {sizes} but the controller {want}")
    nd_kf = int(getattr(estimator, "nd", 0))
    if nd and nd_kf != nd:
        raise MpctuneError(
            f"estimator: the controller has a disturbance model with nd = {nd}, the filter "
            f"nd = {nd_kf} (give both the same disturbance=)"
        )
    return estimator, nd


def _check_load(load, t_len, nu):
    """The ``load`` argument: ``None`` or a finite ``(T, nu)`` array."""
    if load is None:
        return None
    load = _table(load, "load", nu)
    if load.shape[0] != t_len:
        raise ShapeError(f"load: expected ({t_len}, {nu}) but found {load.shape}")
    _finite("load", load)
    return load


def _run(step, controller, reference, noise, x0, substeps, estimator=None, load=None, nd=0):
    """The loop itself on ``controller`` (reset first), with checked arguments. A failure at
    step ``k`` is the core's: mpctune's own classes get the prefix ``"{stage}: step {k}
    failed: "`` (same class, the original as cause), any other exception keeps its message and
    gets that context as a note."""
    nx, ny, nu = controller.nx, controller.ny, controller.nu
    n, ts = controller.horizon, controller.ts
    t_len = noise.shape[0]
    c = np.asarray(controller.model.c, dtype=float)
    controller.reset()
    if estimator is not None:
        estimator.reset()
    u_prev = np.zeros(nu)
    out = {
        "t": ts * np.arange(t_len, dtype=float),
        "x": np.zeros((t_len + 1, nx)),
        "x_meas": np.zeros((t_len, nx)),
        "w": reference[:t_len].copy(),
        "u": np.zeros((t_len, nu)),
        "qy": np.zeros((t_len, ny, ny)),
        "covariance": np.zeros((t_len, ny, ny)),
        "prediction_error": np.zeros((t_len, ny)),
        "y": np.zeros((t_len, ny)),
        "x_hat": np.zeros((t_len, nx)),
        "d_hat": np.zeros((t_len, nd)),
    }
    out["x"][0] = x0
    for k in range(t_len):
        kw = {}
        if estimator is None:
            with np.errstate(over="ignore", invalid="ignore"):
                x_meas = out["x"][k] + noise[k]
            if not np.all(np.isfinite(x_meas)):  # as the core: a bad noise argument
                raise MpctuneError(
                    f"noise: too large: the measured state x + noise overflows at step {k}"
                )
        else:
            with np.errstate(over="ignore", invalid="ignore"):
                y_meas = c @ out["x"][k] + noise[k]
            if not np.all(np.isfinite(y_meas)):
                raise MpctuneError(
                    f"noise: too large: the measured output C x + noise overflows at step {k}"
                )
            try:
                x_meas = np.asarray(estimator.update(y_meas, u_prev), dtype=float)
            except MpctuneError as exc:
                raise type(exc)(f"estimator: step {k} failed: {exc}") from exc
            except Exception as exc:
                _add_note(exc, f"estimator: step {k} failed")
                raise
            kw["prediction_error"] = np.asarray(estimator.innovation, dtype=float)
            if nd:
                kw["d"] = np.asarray(estimator.d, dtype=float)
                out["d_hat"][k] = kw["d"]
        try:
            u = np.asarray(controller.step(x_meas, reference[k + 1 : k + 1 + n], **kw), dtype=float)
        except MpctuneError as exc:
            raise type(exc)(f"controller: step {k} failed: {exc}") from exc
        except Exception as exc:
            _add_note(exc, f"controller: step {k} failed")
            raise
        out["x_meas"][k] = x_meas
        out["u"][k] = u
        out["qy"][k] = controller.qy
        cov = controller.covariance
        if cov is not None:
            out["covariance"][k] = cov
        out["prediction_error"][k] = controller.prediction_error
        out["x_hat"][k] = x_meas
        out["y"][k] = c @ out["x"][k]
        applied = u.copy() if load is None else u + load[k]
        u_prev = u
        try:
            out["x"][k + 1] = step(out["x"][k].copy(), applied, ts, substeps)
        except MpctuneError as exc:
            raise type(exc)(f"plant: step {k} failed: {exc}") from exc
        except Exception as exc:
            _add_note(exc, f"plant: step {k} failed")
            raise
    return out


def _add_note(exc: BaseException, note: str) -> None:
    """``exc.add_note(note)`` (PEP 678); on Python 3.10, which has no ``add_note``, the same
    ``__notes__`` list by hand (as the core does)."""
    if hasattr(exc, "add_note"):
        exc.add_note(note)
    else:
        exc.__notes__ = [*getattr(exc, "__notes__", []), note]  # type: ignore[attr-defined]


def closed_loop(
    plant,
    controller,
    reference,
    noise=None,
    *,
    noise_std=None,
    seed=None,
    x0=None,
    substeps=None,
    estimator=None,
    load=None,
):
    """One closed-loop run of a copy of ``controller`` on ``plant`` with measurement noise.

    The copy is reset first; ``controller`` itself is left untouched (its state, e.g.
    ``covariance``, is as before the call; the copy shares its model object). For
    ``k = 0..T−1``::

        x_meas[k] = x[k] + noise[k]
        u[k]      = copy.step(x_meas[k], reference[k+1 : k+1+N])
        x[k+1]    = plant step from x[k] under u[k] held over ts

    with ``ts = controller.ts`` and ``N = controller.horizon``. With an ``estimator`` (output
    feedback, as :func:`mpctune.loop.feedback_loop`; a reset copy is driven)::

        y[k]      = C x[k] + noise[k]               (C = controller.model.c)
        x_hat[k]  = est.update(y[k], u[k−1])        (u[−1] = 0)
        u[k]      = copy.step(x_hat[k], reference[k+1 : k+1+N],
                              prediction_error=est.innovation, d=est.d)

    (``d=`` only when the controller has a disturbance model, and then the filter must have
    one of the same ``nd``; a filter's ``d̂`` is otherwise not used), and with ``load`` the
    plant is stepped under ``u[k] + load[k]``. The plant step is
    ``plant.simulate_step(x, u, ts, substeps)`` (RK4) for a :class:`MovingSlide`, the exact
    ``A x + B u`` for a :class:`LinearModel`, ``plant.step(x, u, ts)`` for any other object (or
    ``plant.simulate_step(x, u, ts, substeps)`` when it has no ``step``). The twin of
    ``mpctune.closed_loop``: same arguments, results and errors.

    Parameters
    ----------
    plant : MovingSlide, LinearModel or plant object
        The simulated plant (may differ from the controller's model), with the controller's
        ``nx`` states and ``nu`` inputs; a Python plant must return a finite ``(nx,)`` array.
    controller : Controller
        Reference (or compiled) controller; copied, the copy is driven.
    reference : array_like, shape (>= T+N, ny)
        ``reference[k]`` is the output reference at ``t_k = k·ts``; rows after ``T+N`` are
        not read (the last step previews ``reference[T : T+N]``).
    noise : array_like, shape (T, nx), optional
        Additive measurement noise; its rows set ``T``. Or give ``noise_std`` and ``seed``.
        With an ``estimator``: noise on the outputs, shape (T, ny).
    noise_std : array_like, shape (T, nx), optional
        Standard deviation of the Gaussian noise drawn with ``seed`` (:func:`measurement_noise`).
    seed : int, optional
        Seed of the noise drawn from ``noise_std``.
    x0 : array_like, shape (nx,), optional
        Initial true state; default ``[reference[0], 0, .., 0]`` (outputs are assumed to
        be the first ``ny`` states, as for ``C = [I 0]``; needs ``nx >= ny``).
    substeps : int, optional
        Integrator sub-steps per sampling period of a continuous-time plant (default
        ``DEFAULT_SUBSTEPS``, 10).
    estimator : KalmanFilter, optional
        Output feedback: a copy of it (reset first; ``estimator`` itself is untouched) is
        updated every step with the noisy outputs and the previous input; its sizes must be
        the controller's and, when the controller has a disturbance model, so must its ``nd``
        (its ``d̂`` is then passed as ``d=``). Default: the state is measured.
    load : array_like, shape (T, nu), optional
        Input disturbance added to ``u[k]`` at the plant (not seen by the controller or the
        filter). Default none.

    Returns
    -------
    dict of ndarray
        ``"t"`` (T,) ``k·ts``; ``"x"`` (T+1, nx) true states; ``"x_meas"`` (T, nx) the state
        fed back (as ``"x_hat"``); ``"w"`` (T, ny) ``= reference[:T]``; ``"u"`` (T, nu) the
        controller's inputs (without ``load``); ``"qy"`` (T, ny, ny) the ``Qy`` used at step
        ``k``; ``"covariance"`` (T, ny, ny) ``C̃`` after step ``k``'s update (zeros for an
        untuned controller); ``"prediction_error"`` (T, ny), row 0 zeros without an
        estimator (with one, the filter's innovation); ``"y"`` (T, ny) the true outputs
        ``C x[k]``; ``"x_hat"`` (T, nx) the state fed back (measured, or estimated);
        ``"d_hat"`` (T, nd) the disturbance estimate the controller was given (``nd`` the
        controller's; 0 without a disturbance model, zeros without an estimator).

    Raises
    ------
    ValueError
        Naming the argument: shapes that do not fit the controller (a plant of other sizes, a
        reference shorter than ``T+N`` rows), both or neither of ``noise`` and ``noise_std``,
        a missing ``seed``, or a run that fails at step ``k`` (``"controller: step k failed:
        …"`` or ``"plant: step k failed: …"``, of the failure's class). Any other exception
        of the model or plant propagates as it is (with that context as a note).
    TypeError
        A ``plant`` of no kind above, a non-integer ``seed`` or ``substeps``.

    Examples
    --------
    >>> import numpy as np
    >>> from types import SimpleNamespace
    >>> from mpctune.reference import Controller, LinearModel, closed_loop
    >>> model = LinearModel([[1, 0.1], [0, 1]], [[0.005], [0.1]], [[1, 0]])
    >>> ctrl = Controller(model, 10, 0.1, np.eye(1), 1e-2 * np.eye(1))
    >>> log = closed_loop(model, ctrl, np.ones((60, 1)), np.zeros((50, 2)), x0=np.zeros(2))
    >>> log["x"].shape, log["u"].shape, round(float(log["x"][-1, 0]), 3)
    ((51, 2), (50, 1), 1.0)
    >>> plant = SimpleNamespace(step=lambda x, u, ts: model.a @ x + model.b @ u)
    >>> again = closed_loop(plant, ctrl, np.ones((60, 1)), np.zeros((50, 2)), x0=np.zeros(2))
    >>> bool(np.allclose(again["x"], log["x"], rtol=0, atol=1e-12))
    True
    """
    if seed is not None:
        seed = _int_arg(seed, "seed", 0, _U64_MAX)
    substeps = (
        DEFAULT_SUBSTEPS if substeps is None else _int_arg(substeps, "substeps", 1, MAX_SUBSTEPS)
    )
    nx, nu = controller.nx, controller.nu
    plant = _plant_of(plant, nx, nu)
    estimator, nd = _check_estimator(estimator, controller)
    n_meas = nx if estimator is None else controller.ny
    if noise is not None and noise_std is None and seed is None:
        noise = _table(noise, "noise", n_meas)
    elif noise is None and noise_std is not None and seed is not None:
        noise = _noise(_table(noise_std, "noise_std", n_meas), seed)
    else:
        raise MpctuneError("noise: give either noise, or noise_std and seed")
    step, reference, x0 = _prepare(controller, plant, reference, x0, noise.shape[0], substeps)
    _finite("noise", noise)
    load = _check_load(load, noise.shape[0], nu)
    est = None if estimator is None else _copy(estimator)
    return _run(step, _copy(controller), reference, noise, x0, substeps, est, load, nd)


def closed_loop_many(
    plant,
    controller,
    reference,
    noise_std,
    seeds,
    *,
    x0=None,
    substeps=None,
    threads=None,
    estimator=None,
    load=None,
):
    """One :func:`closed_loop` per seed, each on its own copy of ``controller``.

    Result ``i`` equals ``closed_loop(plant, controller, reference, noise_std=noise_std,
    seed=seeds[i], ...)``; ``controller`` is left untouched. The twin of
    ``mpctune.closed_loop_many`` (which runs the seeds in parallel): the runs here are
    sequential and ``threads`` is only checked.

    Parameters
    ----------
    plant, controller, reference, x0, substeps, estimator, load
        As :func:`closed_loop` (each run on its own copy of ``estimator``).
    noise_std : array_like, shape (T, nx)
        Noise standard deviation per step; its rows set ``T``. With an ``estimator``: of
        the outputs, shape (T, ny).
    seeds : iterable of int
        One run per seed.
    threads : int, optional
        Worker threads of the core, in ``[1, 1024]``; unused here.

    Returns
    -------
    list of dict
        The logs, in the order of ``seeds``.

    Raises
    ------
    ValueError, TypeError
        As :func:`closed_loop`.

    Examples
    --------
    >>> import numpy as np
    >>> from mpctune.reference import Controller, LinearModel, closed_loop, closed_loop_many
    >>> model = LinearModel([[1, 0.1], [0, 1]], [[0.005], [0.1]], [[1, 0]])
    >>> ctrl = Controller(model, 10, 0.1, np.eye(1), 1e-2 * np.eye(1))
    >>> std, w = np.full((20, 2), 1e-3), np.ones((30, 1))
    >>> logs = closed_loop_many(model, ctrl, w, std, [0, 1])
    >>> one = closed_loop(model, ctrl, w, noise_std=std, seed=1)
    >>> len(logs), bool(np.array_equal(logs[1]["u"], one["u"]))
    (2, True)
    """
    try:
        items = iter(seeds)
    except TypeError:
        raise TypeError("seeds: expected an iterable of integers") from None
    seeds = [_int_arg(s, "seeds", 0, _U64_MAX) for s in items]
    substeps = (
        DEFAULT_SUBSTEPS if substeps is None else _int_arg(substeps, "substeps", 1, MAX_SUBSTEPS)
    )
    if threads is not None:
        _int_arg(threads, "threads", 1, MAX_THREADS)
    nx, nu = controller.nx, controller.nu
    plant = _plant_of(plant, nx, nu)
    estimator, nd = _check_estimator(estimator, controller)
    std = _table(noise_std, "noise_std", nx if estimator is None else controller.ny)
    step, reference, x0 = _prepare(controller, plant, reference, x0, std.shape[0], substeps)
    load = _check_load(load, std.shape[0], nu)
    logs = []
    for seed in seeds:
        noise = _noise(std, seed)
        est = None if estimator is None else _copy(estimator)
        logs.append(_run(step, _copy(controller), reference, noise, x0, substeps, est, load, nd))
    return logs
