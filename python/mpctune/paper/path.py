"""The reference path of the paper's experiment: a figure-eight driven ``cycles`` times.

* :func:`time_law` — the septic smoothstep that drives one cycle;
* :func:`path_amplitude` — the half-width giving the scenario's peak speed;
* :func:`reference_path` / :func:`reference_velocity` — the pose reference previewed by
  the horizon, and its analytic velocity and acceleration.
"""

from __future__ import annotations

import numpy as np

from .scenario import PaperScenario, steps

__all__ = ["path_amplitude", "reference_path", "reference_velocity", "time_law"]


def time_law(tau: np.ndarray | float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Septic smoothstep ``σ(τ) = 35τ⁴ − 84τ⁵ + 70τ⁶ − 20τ⁷`` on ``τ ∈ [0, 1]``.

    Zero velocity, acceleration and jerk at both ends, so the driven path is C³ in time
    across cycle boundaries.

    Parameters
    ----------
    tau : float or ndarray
        ``τ``, clipped to ``[0, 1]``.

    Returns
    -------
    tuple of ndarray
        ``(σ, σ', σ'')``, the derivatives with respect to ``τ``.

    Examples
    --------
    >>> from mpctune.paper import time_law
    >>> s, d1, d2 = time_law([0.0, 0.5, 1.0])
    >>> s.tolist(), d1.tolist(), abs(d2).tolist()
    ([0.0, 0.5, 1.0], [0.0, 2.1875, 0.0], [0.0, 0.0, 0.0])
    """
    t = np.clip(np.asarray(tau, dtype=float), 0.0, 1.0)
    s = t**4 * (35.0 + t * (-84.0 + t * (70.0 - 20.0 * t)))
    d1 = 140.0 * t**3 * (1.0 - t) ** 3
    d2 = 420.0 * t**2 * (1.0 - t) ** 2 * (1.0 - 2.0 * t)
    return s, d1, d2


def _shape(theta: np.ndarray, aspect: float):
    """Unit figure-eight ``(sin 2πθ, a sin 4πθ)`` and its θ-derivatives."""
    w1, w2 = 2.0 * np.pi, 4.0 * np.pi
    p = np.stack([np.sin(w1 * theta), aspect * np.sin(w2 * theta)], axis=-1)
    dp = np.stack([w1 * np.cos(w1 * theta), aspect * w2 * np.cos(w2 * theta)], axis=-1)
    ddp = np.stack([-(w1**2) * np.sin(w1 * theta), -aspect * w2**2 * np.sin(w2 * theta)], -1)
    return p, dp, ddp


def path_amplitude(s: PaperScenario) -> float:
    """Half-width [m] of the figure-eight giving peak tangential speed ``s.peak_speed``.

    The speed is linear in the amplitude, so the unit path's peak speed is found on a
    fine grid (which contains the analytic maximum at mid-cycle) and scaled.

    Parameters
    ----------
    s : PaperScenario

    Returns
    -------
    float

    Examples
    --------
    >>> from mpctune.paper import PaperScenario, path_amplitude
    >>> a = path_amplitude(PaperScenario())
    >>> round(a / path_amplitude(PaperScenario(peak_speed=0.12)), 12)  # linear in the speed
    0.5
    """
    tau = np.linspace(0.0, 1.0, 200_001)
    sig, dsig, _ = time_law(tau)
    _, dp, _ = _shape(sig, s.path_aspect)
    speed = np.linalg.norm(dp, axis=1) * dsig / s.cycle
    return float(s.peak_speed / speed.max())


def _kinematics(s: PaperScenario):
    """Position, velocity and acceleration (xy) at ``t_k = k·ts``, ``k = 0..T+N``."""
    t = s.ts * np.arange(steps(s) + s.horizon + 1)
    amp = path_amplitude(s)
    end = s.cycles * s.cycle
    tc = np.clip(t, 0.0, end)
    n_cyc = np.minimum(np.floor(tc / s.cycle), s.cycles - 1)
    tau = tc / s.cycle - n_cyc
    sig, dsig, ddsig = time_law(tau)
    theta = n_cyc + sig
    p, dp, ddp = _shape(theta, s.path_aspect)
    thd = (dsig / s.cycle)[:, None]
    thdd = (ddsig / s.cycle**2)[:, None]
    pos = amp * p + np.asarray(s.path_centre, dtype=float)
    vel = amp * dp * thd
    acc = amp * (ddp * thd**2 + dp * thdd)
    outside = t > end  # after the last cycle: at rest
    vel[outside] = 0.0
    acc[outside] = 0.0
    return pos, vel, acc


def reference_path(s: PaperScenario) -> np.ndarray:
    """Pose reference ``(T + N + 1, 3)``: row ``k`` is ``[x, y, ψ]`` at ``t_k = k·ts``.

    A figure-eight ``x = A sin 2πθ``, ``y = aA sin 4πθ`` through the workspace centre
    (an S-shaped crossing at the centre), driven ``cycles`` times; within each cycle
    ``θ`` follows the septic smoothstep :func:`time_law`, so the motion starts and ends
    at rest at the centre and is C² (even C³) in time. ``A`` is scaled so the peak
    tangential speed is exactly ``peak_speed``; ``ψ_ref = 0``. After the last cycle the
    reference holds at the centre.

    Parameters
    ----------
    s : PaperScenario

    Returns
    -------
    ndarray, shape (T + N + 1, 3)

    Examples
    --------
    >>> from mpctune.paper import PaperScenario, reference_path
    >>> w = reference_path(PaperScenario(duration=1.0))
    >>> w.shape, w[0].tolist()
    ((61, 3), [0.0, 0.0, 0.0])
    """
    pos, _, _ = _kinematics(s)
    return np.column_stack([pos, np.zeros(len(pos))])


def reference_velocity(s: PaperScenario) -> tuple[np.ndarray, np.ndarray]:
    """Analytic xy velocity and acceleration of :func:`reference_path`.

    Parameters
    ----------
    s : PaperScenario

    Returns
    -------
    velocity, acceleration : ndarray, shape (T + N + 1, 2)

    Examples
    --------
    >>> import numpy as np
    >>> from mpctune.paper import PaperScenario, reference_velocity
    >>> s = PaperScenario()
    >>> v, a = reference_velocity(s)
    >>> round(float(np.linalg.norm(v, axis=1).max()), 6) == s.peak_speed
    True
    """
    _, vel, acc = _kinematics(s)
    return vel, acc
