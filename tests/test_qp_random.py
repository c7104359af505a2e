"""The exactly constrained step on random QPs, against DAQP (issue 25).

Two promises of DESIGN §2.9 and §2.12 are checked on random problems:

* ``"max_iter"`` occurs only where DAQP fails too. Random linear plants (stable and unstable,
  ``nx`` 1..6, ``nu`` 1..3, ``ny`` 1..3, horizons 2..30) with an input box, rate limits and a
  rate weight, some with ill-conditioned weights or state scalings, run ten closed-loop steps
  each with ``limits="exact"`` on both solvers (:data:`PLANTS` × :data:`STEPS` ≥ 2000 steps per
  solver). ``u_prev`` is always inside the box, so every QP is feasible. For every step that
  ends ``"max_iter"`` the same QP is built here, condensed from a stacked least-squares problem
  written in this file (not the library's), and handed to ``daqp.solve``: it must fail too. On
  a sample of the other steps the first input must agree with DAQP's (relative ``1e-6`` on the
  well-conditioned ones).
* The box always holds. With absurd states, references and previous inputs (up to ``1e300``,
  ``u_prev`` far outside the box), and any status (or an exception, which returns nothing), the
  returned input lies in ``[u_min, u_max]``, compared exactly.

Seeds are fixed; the file runs in well under 30 s.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field

import mpctune as mt
import numpy as np
import oracles
import pytest

SOLVERS = ("qr", "riccati")
#: Random plants of the feasible study, and closed-loop steps per plant.
PLANTS = 400
STEPS = 10
#: Every ``SAMPLE``-th step not ending ``"max_iter"`` is compared with DAQP.
SAMPLE = 5
#: Relative agreement of the first input with DAQP's on well-conditioned QPs.
RTOL = 1e-6
#: A QP is well conditioned here when ``cond(H) <= WELL``.
WELL = 1e6
#: DAQP's exit flags that mean "solved" (1 optimal, 2 soft optimal).
DAQP_SOLVED = (1, 2)
#: Feasibility tolerance when checking that a "solved" DAQP answer is one.
FEAS_TOL = 1e-6


def _sqrt_psd(q):
    """A square root ``S`` with ``SᵀS = q`` for a symmetric positive semi-definite ``q``.

    Parameters
    ----------
    q : ndarray, shape (n, n)
        Symmetric positive semi-definite matrix.

    Returns
    -------
    ndarray, shape (n, n)
        ``diag(√λ) Vᵀ`` from the eigen-decomposition ``q = V diag(λ) Vᵀ`` (negative rounding
        clipped to zero).
    """
    lam, vec = np.linalg.eigh(0.5 * (q + q.T))
    return np.sqrt(np.clip(lam, 0.0, None))[:, None] * vec.T


def _random_spd(rng, n, cond):
    """A random symmetric positive definite ``n × n`` matrix with condition number ``cond``."""
    q, _ = np.linalg.qr(rng.normal(size=(n, n)))
    lam = np.geomspace(1.0, 1.0 / cond, n) if n > 1 else np.ones(1)
    return (q * lam) @ q.T


@dataclass
class Problem:
    """One random controller set-up: the discrete plant, weights, limits and horizon."""

    a: np.ndarray
    b: np.ndarray
    c: np.ndarray
    horizon: int
    qy: np.ndarray
    qu: np.ndarray
    qdu: np.ndarray
    u_min: np.ndarray
    u_max: np.ndarray
    du_max: np.ndarray
    ill: bool
    x0: np.ndarray
    w: np.ndarray = field(repr=False)

    @property
    def nu(self):
        """Number of inputs."""
        return self.b.shape[1]

    def controller(self, solver, **kw):
        """The library's controller on this problem (``limits="exact"``)."""
        return mt.Controller(
            mt.LinearModel(self.a, self.b, self.c),
            self.horizon,
            0.1,
            self.qy,
            self.qu,
            solver=solver,
            u_min=self.u_min,
            u_max=self.u_max,
            du_max=self.du_max,
            qdu=self.qdu,
            limits="exact",
            **kw,
        )


def random_problem(rng):
    """Draw a random feasible constrained MPC problem (about a third ill-conditioned).

    Parameters
    ----------
    rng : numpy.random.Generator
        The draws.

    Returns
    -------
    Problem
        Plant with spectral radius in ``[0.3, 1.4]`` (stable and unstable), box around zero
        (sometimes off-centre but always containing zero, so that the initial input is inside),
        rate limits, a positive semi-definite rate weight and an initial state and reference
        that drive some inputs into their limits.
    """
    nx, nu, ny = int(rng.integers(1, 7)), int(rng.integers(1, 4)), int(rng.integers(1, 4))
    horizon = int(rng.integers(2, 31))
    ill = bool(rng.random() < 0.35)
    a = rng.normal(size=(nx, nx))
    a *= rng.uniform(0.3, 1.4) / max(np.abs(np.linalg.eigvals(a)).max(), 1e-12)
    b = rng.normal(size=(nx, nu))
    c = rng.normal(size=(ny, nx))
    if ill:
        kind = rng.integers(0, 3)
        if kind == 0:  # badly scaled states: T⁻¹ A T, T⁻¹ B, C T
            t = 10.0 ** rng.uniform(-3, 3, nx)
            a, b, c = a * t[None, :] / t[:, None], b / t[:, None], c * t[None, :]
        elif kind == 1 and nu > 1:  # nearly collinear input directions
            b[:, 1:] = b[:, :1] + 1e-4 * rng.normal(size=(nx, nu - 1))
        qy = _random_spd(rng, ny, 10.0 ** rng.uniform(2, 6)) * 10.0 ** rng.uniform(0, 6)
        qu = (
            np.zeros((nu, nu))
            if rng.random() < 0.3
            else _random_spd(rng, nu, 10.0 ** rng.uniform(0, 4)) * 10.0 ** rng.uniform(-8, -2)
        )
        qdu = _random_spd(rng, nu, 10.0 ** rng.uniform(0, 3)) * 10.0 ** rng.uniform(-4, 1)
    else:
        qy = _random_spd(rng, ny, 10.0 ** rng.uniform(0, 1))
        qu = _random_spd(rng, nu, 10.0 ** rng.uniform(0, 1)) * 10.0 ** rng.uniform(-3, 0)
        qdu = _random_spd(rng, nu, 10.0 ** rng.uniform(0, 1)) * 10.0 ** rng.uniform(-3, 0)
        if rng.random() < 0.2:  # rank-deficient rate weight
            qdu[:, :] = 0.0
            qdu[0, 0] = 10.0 ** rng.uniform(-2, 0)
    u_max = rng.uniform(0.2, 2.0, nu)
    u_min = -rng.uniform(0.2, 2.0, nu)
    shift = rng.uniform(-0.9, 0.9, nu) * np.minimum(u_max, -u_min) * (rng.random() < 0.3)
    u_min, u_max = u_min + shift, u_max + shift
    du_max = rng.uniform(0.02, 0.8, nu) * (u_max - u_min)
    if nu > 1 and rng.random() < 0.2:
        du_max[int(rng.integers(nu))] = np.inf
    x0 = rng.normal(size=nx) * 10.0 ** rng.uniform(-1, 1)
    w = rng.normal(size=(STEPS + horizon, ny)) * 10.0 ** rng.uniform(-1, 1)
    return Problem(a, b, c, horizon, qy, qu, qdu, u_min, u_max, du_max, ill, x0, w)


def condensed_qp(p, x, w, u_prev):
    """The step's QP, condensed from its stacked least squares, in DAQP's form.

    The criterion (DESIGN §2.9) ``Σ_{i=1..N} ‖C x_i − w_i‖²_Qy + Σ_{i=0..N−1} ‖u_i‖²_Qu +
    ‖u_i − u_{i−1}‖²_Qdu`` is ``‖M u − r‖²`` with square-root weights, ``u = (u_0, …, u_{N−1})``
    stage-major, ``x_i = Aⁱ x + Σ_{j<i} A^{i−1−j} B u_j``; ``H = MᵀM``, ``f = −Mᵀr``. Limits:
    ``u_min ≤ u_i ≤ u_max`` (simple bounds), ``|u_i − u_{i−1}| ≤ du_max`` (general rows, infinite
    ones left out), ``u_{−1} = u_prev``.

    Parameters
    ----------
    p : Problem
        The set-up.
    x : ndarray, shape (nx,)
        State of the step.
    w : ndarray, shape (N, ny)
        Reference window ``w_1..w_N``.
    u_prev : ndarray, shape (nu,)
        The previous input.

    Returns
    -------
    h, f, rows, upper, lower : ndarray
        ``daqp.solve(h, f, rows, upper, lower, sense)`` solves the QP; the first ``N·nu``
        entries of ``upper``/``lower`` are the simple bounds.
    """
    n, nu, ny = p.horizon, p.nu, p.c.shape[0]
    nv = n * nu
    sy, su, sdu = _sqrt_psd(p.qy), _sqrt_psd(p.qu), _sqrt_psd(p.qdu)
    blocks, rhs = [], []
    # outputs: rows i = 1..N
    gain = np.zeros((n * ny, nv))
    free = np.zeros(n * ny)
    ai_b = [p.b]  # A^k B for k = 0..N−1
    for _ in range(n - 1):
        ai_b.append(p.a @ ai_b[-1])
    xi = x.copy()
    for i in range(n):
        xi = p.a @ xi
        free[i * ny : (i + 1) * ny] = p.c @ xi
        for j in range(i + 1):
            gain[i * ny : (i + 1) * ny, j * nu : (j + 1) * nu] = p.c @ ai_b[i - j]
    blocks.append(np.kron(np.eye(n), sy) @ gain)
    rhs.append(np.kron(np.eye(n), sy) @ (w.reshape(-1) - free))
    blocks.append(np.kron(np.eye(n), su))
    rhs.append(np.zeros(nv))
    diff = np.eye(nv) - np.eye(nv, k=-nu)  # (D u)_i = u_i − u_{i−1}
    blocks.append(np.kron(np.eye(n), sdu) @ diff)
    first = np.zeros(nv)
    first[:nu] = u_prev
    rhs.append(np.kron(np.eye(n), sdu) @ first)
    m, r = np.vstack(blocks), np.concatenate(rhs)
    h = m.T @ m
    h = 0.5 * (h + h.T)
    f = -m.T @ r
    keep = np.tile(np.isfinite(p.du_max), n)
    rows = diff[keep]
    du = np.tile(p.du_max, n)[keep]
    shift = first[keep]
    upper = np.concatenate([np.tile(p.u_max, n), du + shift])
    lower = np.concatenate([np.tile(p.u_min, n), -du + shift])
    return h, f, rows, upper, lower


def daqp_solve(qp):
    """DAQP on a condensed QP: ``(u, flag)``, ``flag`` DAQP's exit flag.

    A "solved" flag whose answer violates a limit by more than :data:`FEAS_TOL` (relative to
    ``1 + |bound|``) is reported as ``-100`` (not solved).
    """
    h, f, rows, upper, lower = qp
    u, flag = oracles.daqp_solve(h, f, rows.reshape(-1, h.shape[0]), lower, upper)
    u = np.asarray(u)
    if flag in DAQP_SOLVED:
        val = np.concatenate([u, rows @ u])
        scale = 1.0 + np.maximum(np.abs(upper), np.abs(lower))
        over = np.maximum(val - upper, lower - val) / scale
        if not (np.all(np.isfinite(u)) and over.max() <= FEAS_TOL):
            flag = -100
    return u, int(flag)


@dataclass
class StepRecord:
    """What one library step did and what it was given."""

    plant: int
    step: int
    x: np.ndarray
    w: np.ndarray
    u_prev: np.ndarray
    u: np.ndarray
    status: str


@functools.cache
def feasible_run(solver):
    """Run the random feasible closed loops on one solver.

    Parameters
    ----------
    solver : {"qr", "riccati"}
        The library's solver.

    Returns
    -------
    problems : list of Problem
    records : list of StepRecord
    refused : int
        Steps refused with :class:`mpctune.NumericalError` (the Riccati solver refuses
        ill-conditioned stages, DESIGN §5); the plant's loop stops there.
    """
    problems, records, refused = [], [], 0
    for k in range(PLANTS):
        rng = np.random.default_rng([25, k])
        p = random_problem(rng)
        problems.append(p)
        ctrl = p.controller(solver)
        x = p.x0.copy()
        u_prev = np.zeros(p.nu)
        noise = np.random.default_rng([2025, k])
        for s in range(STEPS):
            w = p.w[s : s + p.horizon]
            try:
                u = np.array(ctrl.step(x, w, u_prev=u_prev))
            except mt.NumericalError:
                refused += 1
                break
            records.append(StepRecord(k, s, x.copy(), w, u_prev.copy(), u, ctrl.status))
            u_prev = np.clip(u, p.u_min, p.u_max)  # the applied input: inside the box
            x = p.a @ x + p.b @ u_prev + 0.1 * noise.normal(size=x.size)
            x = np.clip(x, -1e3, 1e3)  # unstable plants: keep the states finite
    return problems, records, refused


@pytest.mark.parametrize("solver", SOLVERS)
def test_enough_random_steps(solver):
    """At least 2000 constrained steps, some of them ill-conditioned and some saturated."""
    problems, records, _ = feasible_run(solver)
    assert len(records) >= 2000
    assert sum(problems[r.plant].ill for r in records) >= 400
    on_limit = sum(
        np.any(np.isclose(r.u, problems[r.plant].u_min) | np.isclose(r.u, problems[r.plant].u_max))
        for r in records
    )
    assert on_limit >= 200


@pytest.mark.parametrize("solver", SOLVERS)
def test_max_iter_only_where_daqp_fails(solver):
    """Every ``"max_iter"`` step's QP is one DAQP cannot solve either (issue 25)."""
    problems, records, _ = feasible_run(solver)
    max_iter = [r for r in records if r.status == "max_iter"]
    solved = []
    for r in max_iter:
        p = problems[r.plant]
        u, flag = daqp_solve(condensed_qp(p, r.x, r.w, r.u_prev))
        if flag in DAQP_SOLVED:
            solved.append((r.plant, r.step, p.ill, np.abs(u[: p.nu] - r.u).max()))
    assert not solved, (
        f"{solver}: {len(max_iter)} of {len(records)} steps ended max_iter, DAQP solved "
        f"{len(solved)} of them (plant, step, ill, |u − u_daqp|): {solved[:10]}"
    )


@pytest.mark.parametrize("solver", SOLVERS)
def test_solved_steps_match_daqp(solver):
    """On a sample of the steps not ending ``"max_iter"``, the first input is DAQP's."""
    problems, records, _ = feasible_run(solver)
    sample = [r for r in records if r.status != "max_iter"][::SAMPLE]
    assert len(sample) >= 300
    compared, bad = 0, []
    for r in sample:
        p = problems[r.plant]
        qp = condensed_qp(p, r.x, r.w, r.u_prev)
        if np.linalg.cond(qp[0]) > WELL:
            continue
        u, flag = daqp_solve(qp)
        assert flag in DAQP_SOLVED, (r.plant, r.step, flag)  # a well-conditioned feasible QP
        compared += 1
        ref = u[: p.nu]
        err = np.abs(r.u - ref).max() / max(1.0, np.abs(ref).max())
        if not err <= RTOL:
            bad.append((r.plant, r.step, r.status, float(err)))
    assert compared >= 150
    assert not bad, f"{solver}: {len(bad)} of {compared} differ from DAQP: {bad[:10]}"


@pytest.mark.parametrize("solver", SOLVERS)
def test_box_holds_on_random_steps(solver):
    """Every returned input of the feasible study lies in ``[u_min, u_max]``."""
    problems, records, _ = feasible_run(solver)
    out = [
        (r.plant, r.step, r.status)
        for r in records
        if not (np.all(problems[r.plant].u_min <= r.u) and np.all(r.u <= problems[r.plant].u_max))
    ]
    assert not out, f"{solver}: {len(out)} inputs outside the box: {out[:10]}"


#: Controllers of the absurd fuzz, and steps each.
FUZZ_PLANTS = 400
FUZZ_STEPS = 5


def _absurd(rng, shape):
    """Values of any magnitude up to ``1e300``, either sign (a few exactly zero)."""
    mag = 10.0 ** rng.uniform(-3, 300, shape)
    return np.where(rng.random(shape) < 0.1, 0.0, mag * rng.choice([-1.0, 1.0], shape))


@functools.cache
def absurd_run(solver):
    """The absurd fuzz on one solver: ``(records, box, exceptions)``.

    ``box[i]`` is the ``(u_min, u_max)`` of ``records[i]``; ``exceptions`` counts steps that
    raised (no input returned). Boxes need not contain zero; ``du_max`` may be tiny;
    ``on_invalid`` is ``"raise"`` or ``"hold"``.
    """
    records, boxes, exceptions = [], [], 0
    for k in range(FUZZ_PLANTS):
        rng = np.random.default_rng([2513, k])
        p = random_problem(rng)
        lo = rng.uniform(-5, 5, p.nu)
        p.u_min, p.u_max = lo, lo + 10.0 ** rng.uniform(-3, 1, p.nu)
        p.du_max = 10.0 ** rng.uniform(-6, 0, p.nu) * (p.u_max - p.u_min)
        ctrl = p.controller(solver, on_invalid=str(rng.choice(["raise", "hold"])))
        for s in range(FUZZ_STEPS):
            x = _absurd(rng, p.a.shape[0]) if rng.random() < 0.8 else rng.normal(size=p.a.shape[0])
            w = _absurd(rng, (p.horizon, p.c.shape[0]))
            u_prev = _absurd(rng, p.nu) if rng.random() < 0.8 else None
            try:
                u = np.array(ctrl.step(x, w, u_prev=u_prev))
            except (mt.MpctuneError, ValueError, ArithmeticError):
                exceptions += 1
                continue
            prev = np.zeros(p.nu) if u_prev is None else u_prev
            records.append(StepRecord(k, s, x, w, prev, u, ctrl.status))
            boxes.append((p.u_min, p.u_max))
    return records, boxes, exceptions


@pytest.mark.parametrize("solver", SOLVERS)
def test_box_holds_in_absurd_fuzz(solver):
    """Whatever the status, the returned input lies inside ``[u_min, u_max]`` (issue 25)."""
    records, boxes, exceptions = absurd_run(solver)
    assert len(records) >= 500
    out = []
    for r, (lo, hi) in zip(records, boxes, strict=True):
        if not (np.all(lo <= r.u) and np.all(r.u <= hi)):
            size = np.nan_to_num(np.maximum(r.u - hi, lo - r.u), nan=np.inf).max()
            out.append((r.status, float(size)))
    statuses = sorted({s for s, _ in out})
    worst = max((v for _, v in out), default=0.0)
    assert not out, (
        f"{solver}: {len(out)} of {len(records)} returned inputs outside the box "
        f"(statuses {statuses}, worst by {worst:.3g}; {exceptions} steps raised)"
    )
