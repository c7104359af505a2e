"""Exact input limits (issue 13): box and rate limits over the horizon, rate weight ``qdu``.

* (a) core vs the NumPy twin (:mod:`mpctune.reference.qp`, a primal active-set method) on
  closed-loop trajectories with active limits, to 1e-10;
* (b) the core's first input vs OSQP (eps 1e-12, polished) and DAQP on 2000 random feasible
  QPs built here from scratch (condensed Hessian in NumPy), to 1e-7;
* (c) KKT conditions of the core's whole input sequence, multipliers by NNLS, to 1e-9;
* (d) limits that are not active change nothing (1e-12);
* (e) the robot under ±300 N, and the ×100 burst scenario with exact vs clipped limits;
* (f) bad input, rejected calls, "relaxed" set-ups;
* (g) pickling and deep copies continue bit-identically.

The core only returns ``u_k``; its whole input sequence is read from ``prediction`` of an
*augmented* model ``x' = [x; u_prev]``, ``y' = [y; u]`` whose extra outputs are weighted by
zero: the criterion, and so the QP, are unchanged, and the roll-out reproduces ``u_i`` exactly.
"""

from __future__ import annotations

import copy
import pickle
import zlib

import mpctune as mt
import mpctune.reference as ref
import numpy as np
import osqp
import pytest
import scipy.linalg
import scipy.optimize
import scipy.sparse as sp
from mpctune import scenario as sc
from oracles import daqp_solve

RTOL_TWIN = 1e-10
RTOL_QP = 1e-7
KKT_TOL = 1e-9
FORCE = 300.0


# --------------------------------------------------------------------------- helpers
def random_system(rng, nx, nu, ny, radius):
    """Random ``(A, B, C)`` with spectral radius ``radius``."""
    a = rng.standard_normal((nx, nx))
    a *= radius / max(abs(np.linalg.eigvals(a)))
    return a, rng.standard_normal((nx, nu)), rng.standard_normal((ny, nx))


def spd(rng, n, scale=1.0):
    m = rng.standard_normal((n, n))
    return scale * (m @ m.T / n + 0.3 * np.eye(n))


def augmented(a, b, c, qy, qf=None):
    """The model with the last input as extra state and output, weighted by zero."""
    nx, nu = b.shape
    ny = c.shape[0]
    a2 = scipy.linalg.block_diag(a, np.zeros((nu, nu)))
    b2 = np.vstack([b, np.eye(nu)])
    c2 = scipy.linalg.block_diag(c, np.eye(nu))
    qy2 = scipy.linalg.block_diag(qy, np.zeros((nu, nu)))
    qf2 = None if qf is None else scipy.linalg.block_diag(qf, np.zeros((nu, nu)))
    assert c2.shape == (ny + nu, nx + nu)
    return a2, b2, c2, qy2, qf2


def condensed(a, b, c, x, w, qy, qu, qf=None, qdu=None, u_prev=None):
    """``J(u) = ½ uᵀ H u + qᵀ u + const`` of the criterion (halved), built from scratch."""
    n, (nx, nu) = w.shape[0], b.shape
    powers = [np.linalg.matrix_power(a, k) for k in range(n + 1)]
    free = np.vstack([powers[i + 1] for i in range(n)])  # x_{i+1} = free_i x + forced_i u
    forced = np.zeros((n * nx, n * nu))
    for i in range(n):
        for j in range(i + 1):
            forced[i * nx : (i + 1) * nx, j * nu : (j + 1) * nu] = powers[i - j] @ b
    cbar = np.kron(np.eye(n), c)
    qbar = np.kron(np.eye(n), qy)
    gy, y0 = cbar @ forced, cbar @ free @ x
    h = gy.T @ qbar @ gy + np.kron(np.eye(n), qu)
    q = gy.T @ qbar @ (y0 - w.reshape(-1))
    if qdu is not None:  # Δu = D u − e, e = [u_prev; 0]
        d = np.eye(n * nu) - np.eye(n * nu, k=-nu)
        e = np.zeros(n * nu)
        e[:nu] = u_prev
        qd = np.kron(np.eye(n), qdu)
        h += d.T @ qd @ d
        q -= d.T @ qd @ e
    if qf is not None:
        gn, xn = forced[-nx:], free[-nx:] @ x
        h += gn.T @ qf @ gn
        q += gn.T @ qf @ xn
    return 0.5 * (h + h.T), q


def constraint_rows(u_min, u_max, du_max, u_prev, n):
    """``lo ≤ A u ≤ hi``: box per stage (stage 0 met with ``u_prev ± du_max``), rate rows."""
    nu = u_prev.shape[0]
    rows, lo, hi = [], [], []
    for i in range(n):
        for j in range(nu):
            a = np.zeros(n * nu)
            a[i * nu + j] = 1.0
            lo_ij, hi_ij = u_min[j], u_max[j]
            if i == 0:
                lo_ij, hi_ij = max(lo_ij, u_prev[j] - du_max[j]), min(hi_ij, u_prev[j] + du_max[j])
            rows.append(a)
            lo.append(lo_ij)
            hi.append(hi_ij)
            if i > 0 and np.isfinite(du_max[j]):
                a = np.zeros(n * nu)
                a[i * nu + j], a[(i - 1) * nu + j] = 1.0, -1.0
                rows.append(a)
                lo.append(-du_max[j])
                hi.append(du_max[j])
    return np.array(rows), np.array(lo), np.array(hi)


def kkt_residuals(h, q, rows, lo, hi, u):
    """Relative stationarity, feasibility and complementarity of ``u``, multipliers by NNLS.

    The candidate active sides are those within ``KKT_TOL`` of their bound; the multipliers
    ``λ ≥ 0`` minimise ``‖H u + q + Σ λ_up a − Σ λ_lo a‖`` (NNLS).
    """
    v = rows @ u
    bscale = 1.0 + np.maximum(np.abs(np.where(np.isfinite(lo), lo, 0)), np.abs(hi.clip(-1e300)))
    feas = max(
        float(np.max(np.where(np.isfinite(hi), (v - hi) / bscale, -np.inf), initial=0.0)),
        float(np.max(np.where(np.isfinite(lo), (lo - v) / bscale, -np.inf), initial=0.0)),
    )
    near_up = np.isfinite(hi) & (hi - v <= KKT_TOL * bscale)
    near_lo = np.isfinite(lo) & (v - lo <= KKT_TOL * bscale)  # both sides of lo == hi
    normals = np.vstack([rows[near_up], -rows[near_lo]])
    grad = h @ u + q
    scale = np.linalg.norm(h, np.inf) * np.linalg.norm(u, np.inf) + np.linalg.norm(q, np.inf)
    if normals.shape[0]:
        lam, _ = scipy.optimize.nnls(normals.T, -grad, maxiter=50 * normals.shape[0])
        resid = grad + normals.T @ lam
        slack = np.concatenate([(hi - v)[near_up], (v - lo)[near_lo]])
        comp = float(np.max(lam * np.abs(slack))) / scale
    else:
        resid, comp = grad, 0.0
    return float(np.linalg.norm(resid, np.inf)) / scale, feas, comp


def core_sequence(a, b, c, x, w, qy, qu, *, qf=None, solver="qr", u_prev=None, **limits):
    """The core's step on the augmented model: ``(u_k, whole sequence (N, nu), controller)``."""
    nu = b.shape[1]
    a2, b2, c2, qy2, qf2 = augmented(a, b, c, qy, qf)
    ctrl = mt.Controller(
        mt.LinearModel(a2, b2, c2), w.shape[0], 1.0, qy2, qu, qf=qf2, solver=solver, **limits
    )
    x2 = np.concatenate([x, np.zeros(nu)])
    w2 = np.hstack([w, np.zeros((w.shape[0], nu))])
    u = ctrl.step(x2, w2, u_prev=u_prev)
    return u, ctrl.prediction[:, -nu:], ctrl


# --------------------------------------------------------------------------- (b), (c)
N_QP = 2000
MODES = ("none", "some", "many", "all", "pinned")


def random_qp(seed):
    """A random feasible constrained step; returns its arguments and the mode."""
    rng = np.random.default_rng(seed)
    shape = ("nu>ny", "nu<ny", "square")[seed % 3]
    nu, ny = {"nu>ny": (3, rng.integers(1, 3)), "nu<ny": (rng.integers(1, 3), 3)}.get(shape, (2, 2))
    nx = int(rng.integers(max(nu, ny), 7))
    radius = (0.6, 0.95, 1.2, 1.4)[(seed // 3) % 4]  # stable to unstable
    n = int(rng.integers(2, 13))
    a, b, c = random_system(rng, nx, int(nu), int(ny), radius)
    qy = spd(rng, int(ny))
    qu = spd(rng, int(nu), 10.0 ** rng.uniform(-2, 0))
    qf = spd(rng, nx) if rng.random() < 0.3 else None
    qdu = spd(rng, int(nu), 10.0 ** rng.uniform(-2, 0)) if rng.random() < 0.4 else None
    # (with a rate weight the solver alternates by seed: no extra draw, the same QPs)
    solver = (
        "riccati"
        if (qdu is None and rng.random() < 0.5) or (qdu is not None and seed % 2)
        else "qr"
    )
    x = rng.standard_normal(nx)
    w = rng.standard_normal((n, int(ny)))
    u_prev = 0.3 * rng.standard_normal(int(nu))
    h, q = condensed(a, b, c, x, w, qy, qu, qf, qdu, u_prev)
    u_star = np.linalg.solve(h, -q)
    scale = max(np.abs(u_star).max(), 1e-12)  # normalise: the unconstrained |u| ≈ 1
    x, w, u_prev = x / scale, w / scale, u_prev / scale
    mode = MODES[(seed // 12) % len(MODES)]
    big = 1.0 + np.abs(u_prev).max()
    if mode == "none":
        u_max = np.full(int(nu), 10.0 * big)
        u_min = -u_max
    elif mode == "some":
        u_max = rng.uniform(0.5, 1.2, int(nu))
        u_min = -rng.uniform(0.5, 1.2, int(nu))
    elif mode == "many":
        u_max = rng.uniform(0.05, 0.5, int(nu))
        u_min = -rng.uniform(0.05, 0.5, int(nu))
    elif mode == "all":  # a far reference and state (|u*| ≈ 300): every box bound active
        u_max = rng.uniform(0.5, 1.0, int(nu))
        u_min = -u_max
        w, x, u_prev = 300.0 * w, 300.0 * x, 300.0 * u_prev
    else:  # u_min == u_max on one input
        u_max = rng.uniform(0.2, 0.8, int(nu))
        u_min = -rng.uniform(0.2, 0.8, int(nu))
        u_min[0] = u_max[0]
    u_prev = np.clip(u_prev, u_min, u_max)
    du_max = np.full(int(nu), np.inf)
    if mode != "all" and rng.random() < 0.4:
        du_max = rng.uniform(0.05, 0.6, int(nu))
        if mode == "none":
            du_max *= 100.0
    if mode == "pinned":
        u_prev[0] = u_min[0]
    args = dict(a=a, b=b, c=c, x=x, w=w, qy=qy, qu=qu, qf=qf, qdu=qdu, u_prev=u_prev)
    args["radius"] = radius
    limits = dict(u_min=u_min, u_max=u_max, du_max=du_max)
    return args, limits, solver, mode


def osqp_solve(h, q, rows, lo, hi):
    solver = osqp.OSQP()
    solver.setup(
        sp.csc_matrix(np.triu(h)),
        q,
        sp.csc_matrix(rows),
        np.where(np.isfinite(lo), lo, -np.inf),
        np.where(np.isfinite(hi), hi, np.inf),
        eps_abs=1e-12,
        eps_rel=1e-12,
        polishing=True,
        max_iter=1_000_000,
        scaling=0,  # with its default Ruiz scaling OSQP stops ~1e-6 short on a few QPs here
        verbose=False,
    )
    return solver.solve(raise_error=False)


@pytest.fixture(scope="module")
def random_qps():
    """The 2000 random QPs, each with the core's sequence and both reference solutions."""
    out = []
    for seed in range(N_QP):
        args, limits, solver, mode = random_qp(seed)
        a, b, c, x, w = (args[k] for k in "abcxw")
        n, nu = w.shape[0], b.shape[1]
        h, q = condensed(
            a, b, c, x, w, args["qy"], args["qu"], args["qf"], args["qdu"], args["u_prev"]
        )
        rows, lo, hi = constraint_rows(
            limits["u_min"], limits["u_max"], limits["du_max"], args["u_prev"], n
        )
        kw = dict(limits)
        if np.all(np.isinf(kw["du_max"])):
            del kw["du_max"]
        if args["qdu"] is not None:
            kw["qdu"] = args["qdu"]
        u0, useq, ctrl = core_sequence(
            a,
            b,
            c,
            x,
            w,
            args["qy"],
            args["qu"],
            qf=args["qf"],
            solver=solver,
            u_prev=args["u_prev"],
            **kw,
        )
        out.append(
            dict(
                seed=seed,
                mode=mode,
                solver=solver,
                h=h,
                q=q,
                rows=rows,
                lo=lo,
                hi=hi,
                u0=u0,
                useq=useq.reshape(-1),
                status=ctrl.status,
                n=n,
                nu=nu,
                active=len(ctrl.active_constraints),
                box=limits["u_max"],
                daqp=daqp_solve(h, q, rows, lo, hi),
                osqp=osqp_solve(h, q, rows, lo, hi),
                radius=args["radius"],
                ny=c.shape[0],
                rate=bool(np.any(np.isfinite(limits["du_max"]))),
                qdu=args["qdu"] is not None,
            )
        )
    return out


def test_random_qps_cover_the_cases(random_qps):
    """Stable and unstable, nu > ny and nu < ny, rate limits and weights, 0 to all active."""
    assert len(random_qps) >= 2000
    box_active = []
    counts = []
    for p in random_qps:
        x, flag = p["daqp"]
        assert flag == 1, f"seed {p['seed']}: DAQP exit flag {flag}"
        # the oracle's solution: how many of the N·nu box bounds are active
        box = np.tile(p["box"], p["n"])
        at = np.isclose(np.abs(x), box, rtol=1e-9, atol=0.0)
        counts.append(int(at.sum()))
        if p["mode"] == "all":
            box_active.append(bool(np.all(at)))
    assert sum(box_active) >= 0.9 * len(box_active), "the 'all' set-ups do not saturate"
    assert min(counts) == 0 and sum(c == 0 for c in counts) >= 300
    assert sum(c == p["n"] * p["nu"] for c, p in zip(counts, random_qps, strict=True)) >= 300
    assert sum(0 < c < p["n"] * p["nu"] for c, p in zip(counts, random_qps, strict=True)) >= 500
    assert {p["mode"] for p in random_qps} == set(MODES)
    radii = {p["radius"] for p in random_qps}
    assert min(radii) < 1.0 < max(radii)
    assert any(p["nu"] > p["ny"] for p in random_qps) and any(p["nu"] < p["ny"] for p in random_qps)
    assert sum(p["rate"] for p in random_qps) >= 300 and sum(p["qdu"] for p in random_qps) >= 300
    assert {p["solver"] for p in random_qps} == {"qr", "riccati"}


def test_every_random_qp_is_solved(random_qps):
    """Every QP here is feasible and strictly convex: the core must not stop at its cap."""
    failed = [(p["seed"], p["mode"], p["solver"], p["status"]) for p in random_qps]
    failed = [f for f in failed if f[3] != "ok"]
    assert not failed, f"{len(failed)} of {len(random_qps)} not solved: {failed[:12]}"


def test_first_input_matches_daqp(random_qps):
    worst, bad = 0.0, []
    for p in random_qps:
        x, flag = p["daqp"]
        assert flag == 1, f"seed {p['seed']}: DAQP exit flag {flag}"
        nu = p["nu"]
        err = np.abs(p["u0"] - x[:nu]).max() / max(np.abs(x).max(), 1e-300)
        worst = max(worst, err)
        if err > RTOL_QP:
            bad.append((p["seed"], p["mode"], p["solver"], err))
    print(f"\ncore vs DAQP, first input: worst relative error {worst:.2e} over {len(random_qps)}")
    assert not bad, bad[:10]


def test_first_input_matches_osqp(random_qps):
    worst, bad = 0.0, []
    for p in random_qps:
        res = p["osqp"]
        assert res.info.status == "solved", f"seed {p['seed']}: OSQP {res.info.status}"
        x = res.x
        nu = p["nu"]
        err = np.abs(p["u0"] - x[:nu]).max() / max(np.abs(x).max(), 1e-300)
        worst = max(worst, err)
        if err > RTOL_QP:
            bad.append((p["seed"], p["mode"], p["solver"], err, res.info.status_polish))
    print(f"\ncore vs OSQP, first input: worst relative error {worst:.2e} over {len(random_qps)}")
    assert not bad, bad[:10]


def test_the_oracles_agree(random_qps):
    """DAQP and OSQP agree with each other (else the comparisons below would mean little)."""
    worst = 0.0
    for p in random_qps:
        x_d, x_o = p["daqp"][0], p["osqp"].x
        worst = max(worst, np.abs(x_d - x_o).max() / np.abs(x_d).max())
    print(f"\nDAQP vs OSQP, whole sequence: worst relative difference {worst:.2e}")
    assert worst <= RTOL_QP


def test_kkt_conditions_of_the_core_sequence(random_qps):
    worst = np.zeros(3)
    bad = []
    solved = [p for p in random_qps if p["status"] == "ok"]  # "max_iter": the test above
    assert len(solved) >= 0.9 * len(random_qps)
    for p in solved:
        res = np.array(kkt_residuals(p["h"], p["q"], p["rows"], p["lo"], p["hi"], p["useq"]))
        worst = np.maximum(worst, res)
        if np.any(res > KKT_TOL):
            bad.append((p["seed"], p["mode"], p["solver"], res))
        # the returned first input is the sequence's first block
        # the returned first input is the sequence's first block (clipped: within the
        # core's primal tolerance 1e-11 relative to 1 + |bound|)
        assert np.abs(p["u0"] - p["useq"][: p["nu"]]).max() <= 1e-11 * (1 + np.abs(p["u0"]).max())
    print(
        f"\nKKT of the core: stationarity {worst[0]:.1e}, feasibility {worst[1]:.1e}, "
        f"complementarity {worst[2]:.1e} over {len(solved)} solved QPs"
    )
    assert not bad, bad[:10]


# --------------------------------------------------------------------------- (a) twin
def compare(rust, twin, tag, u_rust, u_twin):
    scale = max(1.0, np.abs(u_twin).max())
    assert np.abs(u_rust - u_twin).max() <= RTOL_TWIN * scale, (tag, u_rust, u_twin)
    p_scale = max(1.0, np.abs(twin.prediction).max())
    assert np.abs(rust.prediction - twin.prediction).max() <= RTOL_TWIN * p_scale, tag
    assert rust.status == twin.status, (tag, rust.status, twin.status)


LINEAR_CASES = [
    # (name, nx, nu, ny, radius, solver, extra keywords)
    ("box-qr", 4, 3, 2, 1.1, "qr", {}),
    ("box-riccati", 4, 3, 2, 1.1, "riccati", {}),
    ("rate-qr", 3, 2, 3, 0.9, "qr", {"du_max": 0.15}),
    ("rate-riccati", 3, 2, 3, 0.9, "riccati", {"du_max": [0.1, 0.3]}),
    ("qdu-rate-qr", 4, 3, 2, 1.2, "qr", {"du_max": 0.2, "qdu": "spd"}),
    ("qdu-box-qr", 4, 2, 3, 0.8, "qr", {"qdu": "spd"}),
]


@pytest.mark.parametrize("case", LINEAR_CASES, ids=[c[0] for c in LINEAR_CASES])
def test_core_matches_twin_closed_loop(case):
    name, nx, nu, ny, radius, solver, extra = case
    rng = np.random.default_rng(zlib.crc32(name.encode()))
    a, b, c = random_system(rng, nx, nu, ny, radius)
    extra = dict(extra)
    if extra.get("qdu") == "spd":
        extra["qdu"] = spd(rng, nu, 0.3)
    kw = dict(u_min=-0.4, u_max=rng.uniform(0.2, 0.6, nu), solver=solver, **extra)
    n = 8
    qy, qu = spd(rng, ny), 0.05 * np.eye(nu)
    tuning = dict(forgetting=0.9, phi=1.0, initial_dispersion=1.0, min_dispersion=1e-6)
    rust = mt.Controller(
        mt.LinearModel(a, b, c), n, 0.1, qy, qu, tuning=mt.CovarianceTuning(**tuning), **kw
    )
    twin = ref.Controller(
        ref.LinearModel(a, b, c), n, 0.1, qy, qu, tuning=ref.CovarianceTuning(**tuning), **kw
    )
    x = 2.0 * rng.standard_normal(nx)
    active_steps, same_sets = 0, 0
    for k in range(40):
        w = 2.0 * rng.standard_normal((n, ny))
        up = None if k % 7 else np.clip(rust.last_input + 0.05 * rng.standard_normal(nu), -0.4, 0.2)
        used = twin.last_input if up is None else up
        u_rust, u_twin = rust.step(x, w, u_prev=up), twin.step(x, w, u_prev=up)
        compare(rust, twin, f"{name} step {k}", u_rust, u_twin)
        if rust.active_constraints:
            active_steps += 1
            same_sets += check_active_sets(rust, twin, used, **kw)
        x = a @ x + b @ u_rust + 0.1 * rng.standard_normal(nx)
    assert active_steps >= 20, "the limits were not active"
    assert same_sets >= active_steps // 4, (same_sets, active_steps)


@pytest.mark.parametrize("solver", ["qr", "riccati"])
def test_clip_mode_core_matches_twin(solver):
    """``limits="clip"``: the unconstrained first input into the box, then ``u_prev ± du_max``."""
    rng = np.random.default_rng(77)
    a, b, c = random_system(rng, 4, 3, 2, 1.0)
    qdu = spd(rng, 3, 0.2) if solver == "qr" else None
    kw = dict(u_min=-0.3, u_max=0.4, du_max=[0.05, 0.1, np.inf], limits="clip", qdu=qdu)
    pair = [
        be.Controller(
            be.LinearModel(a, b, c), 6, 0.1, np.eye(2), 0.1 * np.eye(3), solver=solver, **kw
        )
        for be in (mt, ref)
    ]
    x, rate_clipped = rng.standard_normal(4), 0
    for k in range(30):
        w = rng.standard_normal((6, 2))
        prev = pair[0].last_input
        u_rust, u_twin = (ctrl.step(x, w) for ctrl in pair)
        compare(*pair, f"clip step {k}", u_rust, u_twin)
        assert pair[0].active_constraints == [] and pair[0].limits == "clip"
        assert np.all(u_rust >= -0.3) and np.all(u_rust <= 0.4)
        assert np.all(np.abs(u_rust - prev)[:2] <= np.array([0.05, 0.1]) * (1 + 1e-12))
        rate_clipped += int(np.any(np.isclose(np.abs(u_rust - prev)[:2], [0.05, 0.1], rtol=1e-12)))
        x = a @ x + b @ u_rust
    assert rate_clipped >= 5


def binding(twin, u_prev, u_min, u_max, du_max=np.inf, **_):
    """``(stage, input, kind)`` of every limit that holds with equality (to 1e-9) at the twin's
    whole input sequence (the private ``_u_seq``; the core exposes only ``u_k``)."""
    nu, n = twin.nu, twin.horizon
    u_prev = np.asarray(u_prev, dtype=float)
    useq = twin._u_seq
    lo, hi = np.broadcast_to(u_min, (nu,)), np.broadcast_to(u_max, (nu,))
    du = np.broadcast_to(du_max, (nu,))
    out = set()
    for i in range(n):
        for j in range(nu):
            top, bottom = hi[j], lo[j]
            if i == 0:
                top, bottom = min(top, u_prev[j] + du[j]), max(bottom, u_prev[j] - du[j])
            tol = 1e-9 * (1 + abs(useq[i, j]))
            if abs(useq[i, j] - top) <= tol:
                out.add((i, j, "upper"))
            if abs(useq[i, j] - bottom) <= tol:
                out.add((i, j, "lower"))
            if i > 0 and np.isfinite(du[j]):
                d = useq[i, j] - useq[i - 1, j]
                if abs(d - du[j]) <= tol:
                    out.add((i, j, "rate_up"))
                if abs(d + du[j]) <= tol:
                    out.add((i, j, "rate_down"))
    return out


def check_active_sets(rust, twin, u_prev, **limits):
    """Both report limits that bind at the common solution; where nothing else binds (the
    solution is not degenerate) the two sets are the same. Returns whether they are."""
    bind = binding(twin, u_prev, **limits)
    core_set, twin_set = set(rust.active_constraints), set(twin.active_constraints)
    assert len(core_set) == len(rust.active_constraints), "duplicates in the core's set"
    assert core_set <= bind, sorted(core_set - bind)
    assert twin_set <= bind, sorted(twin_set - bind)
    if len(bind) == len(core_set):
        assert core_set == twin_set
    return core_set == twin_set


ROBOT_BASE = sc.PaperScenario(
    duration=1.6, burst_starts=(0.4,), burst_gain=300.0, saturate=True, limits="exact"
)


@pytest.mark.parametrize("solver", ["qr", "riccati"])
@pytest.mark.parametrize("rate", [False, True])
def test_core_matches_twin_on_the_robot(solver, rate):
    """Untuned robot with a ×100 burst: the forces saturate; both backends on the same states."""
    s = ROBOT_BASE.replace(solver=solver)
    (log,) = sc.simulate(s, sc.make_controller(s, tuned=False), [0])
    extra = {}
    if rate:
        extra = {"du_max": 60.0}
        if solver == "qr":
            extra["qdu"] = 1e-9 * np.eye(4)
    ctrls = []
    for be in (mt, ref):
        robot = sc.make_robot(s, be)
        ctrls.append(
            be.Controller(
                robot,
                s.horizon,
                s.ts,
                s.qy * np.eye(3),
                s.qu * np.eye(4),
                solver=solver,
                u_min=-FORCE,
                u_max=FORCE,
                **extra,
            )
        )
    rust, twin = ctrls
    w_all = sc.reference_path(s)
    saturated = 0
    for k in range(log["x_meas"].shape[0]):
        xm, w = log["x_meas"][k], w_all[k + 1 : k + 1 + s.horizon]
        u_rust, u_twin = rust.step(xm, w), twin.step(xm, w)
        scale = FORCE
        assert np.abs(u_rust - u_twin).max() <= RTOL_TWIN * scale, k
        assert np.abs(rust.prediction - twin.prediction).max() <= RTOL_TWIN * max(
            1.0, np.abs(twin.prediction).max()
        ), k
        assert rust.status == twin.status == "ok", (k, rust.status, twin.status)
        saturated += bool(rust.active_constraints)
    assert saturated >= 10


# --------------------------------------------------------------------------- (d)
@pytest.mark.parametrize("backend", [mt, ref], ids=["core", "twin"])
@pytest.mark.parametrize("solver", ["qr", "riccati"])
def test_inactive_limits_change_nothing(backend, solver):
    rng = np.random.default_rng(5)
    nx, nu, ny, n = 4, 3, 2, 9
    a, b, c = random_system(rng, nx, nu, ny, 1.1)
    qy, qu = spd(rng, ny), 0.1 * np.eye(nu)
    qdu = spd(rng, nu, 0.2) if solver == "qr" else None
    model = backend.LinearModel(a, b, c)
    free = backend.Controller(model, n, 0.1, qy, qu, solver=solver, qdu=qdu)
    limited = backend.Controller(
        model, n, 0.1, qy, qu, solver=solver, qdu=qdu, u_min=-0.5, u_max=0.5, du_max=0.4
    )
    checked = active = 0
    for k in range(60):
        x = rng.standard_normal(nx) * (3.0 if k % 3 == 0 else 0.05)  # some steps saturate
        w = rng.standard_normal((n, ny)) * (3.0 if k % 3 == 0 else 0.05)
        up = rng.uniform(-0.2, 0.2, nu)
        u_free = free.step(x, w, u_prev=up)
        u_lim = limited.step(x, w, u_prev=up)
        if limited.active_constraints:
            active += 1
            continue
        # the unconstrained sequence strictly inside the limits: the same step
        useq = free.prediction  # (not the inputs; compare outputs and the first input)
        assert np.abs(u_lim - u_free).max() <= 1e-12 * max(1e-300, np.abs(u_free).max())
        assert np.abs(limited.prediction - useq).max() <= 1e-12 * np.abs(useq).max()
        assert limited.status == "ok"
        checked += 1
    assert checked >= 30 and active >= 10, (checked, active)


# --------------------------------------------------------------------------- (e) robot
class InputsAsOutputs:
    """A model wrapper (protocol model) whose extra states and outputs are the inputs."""

    def __init__(self, robot):
        self.robot = robot
        self.nx, self.nu, self.ny = robot.nx + robot.nu, robot.nu, robot.ny + robot.nu
        self.c = scipy.linalg.block_diag(np.asarray(robot.c), np.eye(robot.nu))

    def linearize(self, x, ts):
        a, b = self.robot.linearize(np.asarray(x)[: self.robot.nx], ts)
        a2 = scipy.linalg.block_diag(np.asarray(a), np.zeros((self.nu, self.nu)))
        return a2, np.vstack([np.asarray(b), np.eye(self.nu)])


@pytest.mark.parametrize("backend", [mt, ref], ids=["core", "twin"])
def test_robot_limits_hold_over_the_whole_horizon(backend):
    s = ROBOT_BASE
    (log,) = sc.simulate(s, sc.make_controller(s, tuned=False), [0])
    model = InputsAsOutputs(sc.make_robot(s, backend))
    qy = scipy.linalg.block_diag(s.qy * np.eye(3), np.zeros((4, 4)))
    ctrl = backend.Controller(
        model, s.horizon, s.ts, qy, s.qu * np.eye(4), u_min=-FORCE, u_max=FORCE
    )
    plain = backend.Controller(
        sc.make_robot(s, backend),
        s.horizon,
        s.ts,
        s.qy * np.eye(3),
        s.qu * np.eye(4),
        u_min=-FORCE,
        u_max=FORCE,
    )
    w_all = sc.reference_path(s)
    at_limit = 0
    for k in range(log["x_meas"].shape[0]):
        xm, w = log["x_meas"][k], w_all[k + 1 : k + 1 + s.horizon]
        u = ctrl.step(np.concatenate([xm, np.zeros(4)]), np.hstack([w, np.zeros((s.horizon, 4))]))
        useq = ctrl.prediction[:, 3:]
        assert np.array_equal(useq[0], u)
        assert np.abs(useq).max() <= FORCE * (1 + 1e-12), k
        at_limit += int(np.sum(np.abs(useq) >= FORCE * (1 - 1e-12)))
        # the augmented model is the same problem: the same first input as the plain model
        u_plain = plain.step(xm, w)
        assert np.abs(u - u_plain).max() <= 1e-9 * FORCE, k
        assert np.abs(u_plain).max() <= FORCE
    assert at_limit >= 50


FAULT = sc.PaperScenario(duration=7.0, burst_starts=(2.0, 4.0), saturate=True)


@pytest.fixture(scope="module")
def fault_phi():
    return sc.calibrate_phi(FAULT)


@pytest.mark.parametrize("gain", [100.0, 300.0])
@pytest.mark.parametrize("tuned", [False, True], ids=["untuned", "tuned"])
def test_fault_scenario_exact_vs_clip(fault_phi, tuned, gain):
    """Noise bursts (×100: the untuned forces just reach ±300 N; ×300: they saturate often):
    exact limits hold, and track no worse than clipping the unconstrained first input."""
    rms = {}
    for limits in ("clip", "exact"):
        s = FAULT.replace(limits=limits, burst_gain=gain)
        ctrl = sc.make_controller(s.replace(phi=fault_phi), tuned=tuned)
        assert ctrl.limits == limits
        (log,) = sc.simulate(s, ctrl, [0])
        assert np.all(np.isfinite(log["x"]))
        assert np.abs(log["u"]).max() <= FORCE
        e = log["x"][:-1, :3] - log["w"]
        rms[limits] = (
            float(np.sqrt(np.mean(e[:, 0] ** 2 + e[:, 1] ** 2))),
            float(np.mean(np.abs(log["u"]) >= FORCE * (1 - 1e-12))),
        )
    name = "tuned" if tuned else "untuned"
    print(
        f"\n×{gain:g} {name}: RMS position error clip {rms['clip'][0]:.4e} m, "
        f"exact {rms['exact'][0]:.4e} m; forces at ±300 N: clip {100 * rms['clip'][1]:.2f} %, "
        f"exact {100 * rms['exact'][1]:.2f} %"
    )
    if not tuned:  # the untuned controller reaches the limit (×300: in > 1 % of the forces)
        assert rms["clip"][1] > (0.01 if gain > 100 else 0.0)
    assert rms["exact"][0] <= 1.05 * rms["clip"][0]


# --------------------------------------------------------------------------- (f) bad input
def _small(backend, **kw):
    a = np.array([[1.0, 0.1], [0.0, 1.0]])
    b = np.array([[0.005, 0.0], [0.1, 0.05]])
    c = np.eye(1, 2)
    return backend.Controller(
        backend.LinearModel(a, b, c), 6, 0.1, np.eye(1), 0.01 * np.eye(2), **kw
    )


BAD = [
    ("u_min", dict(u_min=[1.0, 0.0], u_max=[0.5, 1.0])),
    ("u_min", dict(u_min=[np.nan, 0.0])),
    ("u_max", dict(u_max=np.nan)),
    ("u_min", dict(u_min=[0.0, 0.0, 0.0])),
    ("du_max", dict(du_max=-0.1)),
    ("du_max", dict(du_max=[0.1, np.nan])),
    ("du_max", dict(du_max=[0.1, -np.inf])),
    ("du_max", dict(du_max=[0.1, 0.2, 0.3])),
    ("qdu", dict(qdu=-np.eye(2))),
    ("qdu", dict(qdu=np.eye(3))),
    ("qdu", dict(qdu=[[1.0, 2.0], [0.0, 1.0]])),
    ("limits", dict(limits="soft", u_max=1.0)),
]


@pytest.mark.parametrize("backend", [mt, ref], ids=["core", "twin"])
@pytest.mark.parametrize("name, kw", BAD, ids=[f"{n}-{i}" for i, (n, _) in enumerate(BAD)])
def test_bad_limits_raise_naming_the_argument(backend, name, kw):
    with pytest.raises(ValueError, match=rf"^{name}\b") as err:
        _small(backend, **kw)
    assert name in str(err.value)


@pytest.mark.parametrize("backend", [mt, ref], ids=["core", "twin"])
def test_rejected_step_leaves_the_controller_unchanged(backend):
    ctrl = _small(backend, u_min=-0.2, u_max=0.3, du_max=0.05, qdu=0.1 * np.eye(2))
    for k in range(4):
        ctrl.step([1.0 - 0.1 * k, 0.0], [2.0])
    before = pickle.dumps(ctrl)
    for bad in ([np.nan, 0.0], [0.0], [0.0, np.inf]):
        with pytest.raises(ValueError, match=r"^u_prev"):
            ctrl.step([0.5, 0.0], [2.0], u_prev=bad)
    assert pickle.dumps(ctrl) == before
    twin = pickle.loads(before)
    assert np.array_equal(ctrl.step([0.5, 0.0], [2.0]), twin.step([0.5, 0.0], [2.0]))
    assert ctrl.active_constraints == twin.active_constraints


@pytest.mark.parametrize("backend", [mt, ref], ids=["core", "twin"])
@pytest.mark.parametrize("solver", ["qr", "riccati"])
@pytest.mark.parametrize("du", [0.0, 0.01, 0.2])
def test_far_outside_the_box_is_relaxed(backend, solver, du):
    ctrl = _small(backend, u_min=-1.0, u_max=1.0, du_max=du, solver=solver)
    u_prev = np.array([5.0, -3.0])
    u = ctrl.step([0.0, 0.0], [100.0], u_prev=u_prev)
    assert ctrl.status == "relaxed"
    assert np.all(np.isfinite(u)) and np.all(np.isfinite(ctrl.prediction))
    # the box wins (DESIGN §2.12; before issue 25 the box was widened to the rate limit's
    # reach, u_prev ∓ du): the box's end nearest u_prev, the rate limit gives way
    assert np.array_equal(u, np.array([1.0, -1.0]))
    # and from inside the box the rate limit holds again, step after step
    for _ in range(3):
        prev = ctrl.last_input
        u = ctrl.step([0.0, 0.0], [100.0])
        assert np.all(np.abs(u - prev) <= du * (1 + 1e-12))
        assert np.all(np.isfinite(u))


def test_relaxed_core_matches_twin():
    kw = dict(u_min=[-1.0, -0.5], u_max=[1.0, 0.5], du_max=[0.1, 0.4], qdu=0.05 * np.eye(2))
    rust, twin = _small(mt, **kw), _small(ref, **kw)
    up = np.array([2.0, -3.0])
    statuses = []
    for k in range(20):
        x, w = [0.2 * np.sin(k), 0.0], [1.0 + np.cos(k)]
        u_r = rust.step(x, w, u_prev=up if k == 0 else None)
        u_t = twin.step(x, w, u_prev=up if k == 0 else None)
        compare(rust, twin, f"relaxed step {k}", u_r, u_t)
        statuses.append(rust.status)
    assert statuses[0] == "relaxed" and statuses[-1] == "ok"


# --------------------------------------------------------------------------- (g) pickling
@pytest.mark.parametrize("backend", [mt, ref], ids=["core", "twin"])
@pytest.mark.parametrize("how", ["pickle", "deepcopy"])
def test_pickle_and_deepcopy_continue_bit_identically(backend, how):
    rng = np.random.default_rng(9)
    a, b, c = random_system(rng, 4, 3, 2, 1.1)
    kw = dict(u_min=-0.3, u_max=0.3, du_max=0.1, qdu=spd(rng, 3, 0.1), limits="exact")
    ctrl = backend.Controller(
        backend.LinearModel(a, b, c), 8, 0.1, np.eye(2), 0.05 * np.eye(3), **kw
    )
    xs = 2.0 * rng.standard_normal((30, 4))
    ws = 2.0 * rng.standard_normal((30, 8, 2))
    for k in range(10):
        ctrl.step(xs[k], ws[k])
    assert ctrl.active_constraints and ctrl.qp_iterations > 0
    other = pickle.loads(pickle.dumps(ctrl)) if how == "pickle" else copy.deepcopy(ctrl)
    attrs = ("limits", "qdu", "du_max", "u_min", "u_max", "active_constraints", "status")
    for attr in (*attrs, "qp_iterations"):
        va, vb = getattr(ctrl, attr), getattr(other, attr)
        assert np.array_equal(va, vb) if isinstance(va, np.ndarray) else va == vb, attr
    for k in range(10, 30):
        u1, u2 = ctrl.step(xs[k], ws[k]), other.step(xs[k], ws[k])
        assert np.array_equal(u1, u2), k
        assert np.array_equal(ctrl.prediction, other.prediction), k
        assert ctrl.active_constraints == other.active_constraints, k
        assert ctrl.qp_iterations == other.qp_iterations, k


@pytest.mark.parametrize("backend", [mt, ref], ids=["core", "twin"])
def test_qp_iterations_are_state(backend):
    """The count of the last constrained solve is part of the state: ``reset`` clears it and a
    payload written before it was (no ``"qp_iterations"`` key) restores it as 0."""
    ctrl = _small(backend, u_min=-0.2, u_max=0.3, du_max=0.05)
    for k in range(4):
        ctrl.step([1.0 - 0.1 * k, 0.0], [2.0])
    assert ctrl.qp_iterations > 0
    func, args = ctrl.__reduce__()[:2]
    payload = copy.deepcopy(args[0])
    assert payload["state"]["qp_iterations"] == ctrl.qp_iterations
    del payload["state"]["qp_iterations"]
    assert func(payload).qp_iterations == 0
    ctrl.reset()
    assert ctrl.qp_iterations == 0


def test_a_step_failing_after_its_qp_keeps_the_last_count():
    """The roll-out after the QP overflows: the step is rejected and ``qp_iterations`` still
    reports the last committed solve, not the rejected one's."""
    ctrl = _small(mt, u_min=-0.2, u_max=0.3, du_max=0.05)
    for k in range(4):
        ctrl.step([1.0 - 0.1 * k, 0.0], [2.0])
    before, count = pickle.dumps(ctrl), ctrl.qp_iterations
    with pytest.raises(mt.NumericalError, match="roll-out"):
        ctrl.step([1e307, 1e307], [2.0])
    assert ctrl.qp_iterations == count and pickle.dumps(ctrl) == before


@pytest.mark.parametrize("backend", [mt, ref], ids=["core", "twin"])
def test_pickle_after_a_relaxed_step(backend):
    """A relaxed step leaves ``last_input`` at the box's end nearest ``u_prev`` (the box wins,
    DESIGN §2.12; before issue 25 the rate limit held it outside, at 2.9)."""
    ctrl = _small(backend, u_min=-1.0, u_max=1.0, du_max=0.1)
    ctrl.step([0.0, 0.0], [1.0], u_prev=[3.0, 0.0])
    assert ctrl.status == "relaxed" and ctrl.last_input[0] == 1.0
    other = pickle.loads(pickle.dumps(ctrl))
    assert np.array_equal(ctrl.step([0.0, 0.0], [1.0]), other.step([0.0, 0.0], [1.0]))
