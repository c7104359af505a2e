"""Core (``mpctune.Controller``) against the NumPy twin (``mpctune.reference``) on output and
state bounds, a control horizon, the soft phase and the box that always holds (DESIGN §2.12).

Every case of the builders of ``tests/test_reference_bounds.py`` (:func:`hard_cases`,
:func:`horizon_cases`, :func:`soft_cases`) is run on both backends, the core with both
solvers, over a few closed-loop steps on the case's own linear model (so that the core's warm
start, the last working set moved on by one stage, is exercised). The twin is an independent
method (an LP for feasibility, a primal active-set method with explicit slacks), the core a
dual active-set method with implicit slacks; the QPs are strictly convex, so their optima are
unique and both must find the same one.

Tolerance: ``TOL = 1e-9`` relative to the scale ``max(1, ‖·‖∞)`` of the twin's value (first
input, prediction, violation). The condensed Hessians of these cases have condition numbers up
to ~3e5 (the DC servo), the soft problems' reduced Hessians ``H + 2ρ AᵀA`` (``ρ = 1e6``) up to
~1e8; a backward-stable solve of either then rounds the plan to ~1e-16 · cond ≲ 1e-8 in the
worst direction, but the directions the tests read (first input, ŷ) are far better
conditioned: the twin agrees with a 50-digit solve of the oracle's KKT system to ≤ 5e-12 on
every soft case. 1e-9 leaves two to three digits of margin over that; a larger difference
is a finding about one backend, not rounding.

One exception, measured and kept visible: the core's *soft* plans. The core never forms the
slacks; it rebuilds ``u = u* − Σ λ y`` from multipliers ``λ = ρ σ`` (≈ 4e6 on
``random-two-sided``), and one step of refinement (``QpWorkspace::refine``) leaves the later
stages of its prediction 2.8e-9 (qr) and 1.3e-9 (riccati) off the twin, whose explicit-slack
solve matches the 50-digit KKT solution to 5e-12. So the prediction of a soft step is held to
``TOL_SOFT = 1e-8`` (the first input and the violation still to ``TOL``): a core precision
limit of the soft phase at ``ρ = 1e6``, not the twin's.

Active sets are compared only on the first step of the hard cases, and only where the
oracle's optimum (DAQP, built here) is non-degenerate (independent active normals, every
multiplier clearly positive, no inactive row at its bound): at a degenerate optimum the
twin's primal and the core's dual method legitimately end on different working sets.
"""

from __future__ import annotations

import pickle

import mpctune as mt
import mpctune.reference as ref
import numpy as np
import pytest
from test_reference_bounds import (
    BAD_ARGS,
    _far_case,
    condensed,
    daqp_solve,
    hard_cases,
    horizon_cases,
    soft_cases,
)

TOL = 1e-9
TOL_SOFT = 1e-8
STEPS = 4
SOLVERS = ("qr", "riccati")


def _all(backend):
    return hard_cases(backend) + horizon_cases(backend) + soft_cases(backend)


TWIN, CORE = _all(ref), _all(mt)
assert [c.name for c in TWIN] == [c.name for c in CORE]
PAIRS = list(zip(TWIN, CORE, strict=True))


def _scale(v):
    return max(1.0, float(np.max(np.abs(v))))


def _plant(case):
    """``x⁺ = A x + B u`` of the case's model (its matrices, read from the twin's case)."""
    a, b = np.asarray(case.model.a), np.asarray(case.model.b)
    return lambda x, u: a @ x + b @ u


def _compare(twin, core, u_t, u_c, where):
    """First input, prediction, status and violation of one step, core against twin."""
    assert core.status == twin.status, (where, twin.status, core.status)
    su = _scale(u_t)
    assert np.max(np.abs(u_c - u_t)) <= TOL * su, (where, u_t, u_c)
    p_t, p_c = twin.prediction, core.prediction
    sy = _scale(p_t)
    err = float(np.max(np.abs(p_c - p_t)))
    tol = TOL_SOFT if twin.status == "soft" else TOL
    assert err <= tol * sy, (where, "prediction", err / sy)
    if twin.status == "soft":
        assert abs(core.violation - twin.violation) <= TOL * sy, (
            where,
            twin.violation,
            core.violation,
        )
    else:
        assert twin.violation <= TOL and core.violation <= TOL, (
            where,
            twin.violation,
            core.violation,
        )


@pytest.mark.parametrize("solver", SOLVERS)
@pytest.mark.parametrize("pair", PAIRS, ids=[c.name for c in TWIN])
def test_closed_loop_core_matches_twin(pair, solver):
    """A few closed-loop steps from the case's state: every step's first input, prediction of
    the whole plan, status and violation agree."""
    case_t, case_c = pair
    twin = ref.Controller(case_t.model, **case_t.kwargs, solver=solver)
    core = mt.Controller(case_c.model, **case_c.kwargs, solver=solver)
    plant = _plant(case_t)
    x = case_t.x.copy()
    for k in range(STEPS):
        extra = case_t.step if k == 0 else {}
        u_t = twin.step(x, case_t.w, **extra)
        u_c = core.step(x, case_c.w, **extra)
        _compare(twin, core, u_t, u_c, (case_t.name, solver, k))
        x = plant(x, u_t)


def test_the_case_kinds_are_what_their_builders_say():
    """The first step of a hard or horizon case is ``"ok"``, of a soft case ``"soft"``, on
    both backends (the parity above would pass on two backends wrong alike)."""
    n_hard = len(hard_cases(ref)) + len(horizon_cases(ref))
    for k, (case_t, case_c) in enumerate(PAIRS):
        expected = "ok" if k < n_hard else "soft"
        for backend, case in ((ref, case_t), (mt, case_c)):
            ctrl = backend.Controller(case.model, **case.kwargs)
            ctrl.step(case.x, case.w, **case.step)
            assert ctrl.status == expected, (case.name, backend.__name__, ctrl.status)


# --------------------------------------------------------------------------- active sets
def _labels(case, cond, u, tol):
    """The oracle's active rows at ``u`` as ``(stage, index, kind)``, read from the rows'
    structure (unit vector: the box, at stage 0 met with the rate interval; a difference: a
    rate row; dense: the bound row of ``ŷ`` or ``x`` it equals), and whether the optimum is
    non-degenerate."""
    nu = case.model.nu
    ny, nx = np.asarray(case.model.c).shape
    v = cond.rows @ u
    up = np.isfinite(cond.hi) & (np.abs(v - cond.hi) <= tol * (1 + np.abs(cond.hi)))
    down = np.isfinite(cond.lo) & (np.abs(v - cond.lo) <= tol * (1 + np.abs(cond.lo)))
    active = np.flatnonzero(up | down)
    out = []
    for r in active:
        a = cond.rows[r]
        nz = np.flatnonzero(a)
        side = 1 if up[r] else -1
        if r < cond.n_input and nz.size == 1:
            i, j = divmod(int(nz[0]), nu)
            out.append((i, j, "upper" if side > 0 else "lower"))
        elif r < cond.n_input:
            i, j = divmod(int(nz.max()), nu)
            out.append((i, j, "rate_up" if side > 0 else "rate_down"))
        else:
            for g, size, kinds in (
                (cond.gy, ny, ("y_max", "y_min")),
                (cond.gx, nx, ("x_max", "x_min")),
            ):
                hit = np.flatnonzero(np.all(g == a, axis=1))
                if hit.size:
                    i, j = divmod(int(hit[0]), size)
                    out.append((i, j, kinds[0] if side > 0 else kinds[1]))
                    break
            else:
                raise AssertionError(f"row {r} is no bound row")
    normals = cond.rows[active] * np.where(up[active], 1.0, -1.0)[:, None]
    independent = np.linalg.matrix_rank(normals) == active.size
    lam = np.linalg.lstsq(normals.T, -(cond.h @ u + cond.q), rcond=None)[0]
    strict = bool(np.all(lam > 1e-6 * (1 + np.max(np.abs(lam), initial=0.0))))
    near = np.isfinite(cond.hi) & (np.abs(v - cond.hi) <= 1e-6 * (1 + np.abs(cond.hi)))
    near |= np.isfinite(cond.lo) & (np.abs(v - cond.lo) <= 1e-6 * (1 + np.abs(cond.lo)))
    isolated = int(np.count_nonzero(near)) == active.size
    return sorted(set(out)), independent and strict and isolated


HARD_PAIRS = list(zip(hard_cases(ref), hard_cases(mt), strict=True))


def _non_degenerate_pairs():
    """The hard cases whose oracle optimum is non-degenerate, with its active set."""
    out = []
    for case_t, case_c in HARD_PAIRS:
        cond = condensed(case_t)
        u, flag = daqp_solve(cond.h, cond.q, cond.rows, cond.lo, cond.hi)
        assert flag == 1, case_t.name
        expected, non_degenerate = _labels(case_t, cond, u, 1e-9)
        if non_degenerate:
            out.append((case_t, case_c, expected))
    return out


NON_DEGENERATE = _non_degenerate_pairs()


def test_enough_non_degenerate_cases():
    # Degenerate optima (rows tight but not needed) may legitimately get different working
    # sets from the twin's primal and the core's dual method; the first inputs decide there
    # (test_closed_loop_core_matches_twin). The rest must be enough to mean something.
    assert len(NON_DEGENERATE) >= 4, [c.name for c, _, _ in NON_DEGENERATE]


@pytest.mark.parametrize("solver", SOLVERS)
@pytest.mark.parametrize("triple", NON_DEGENERATE, ids=[c.name for c, _, _ in NON_DEGENERATE])
def test_active_constraints_agree_where_the_optimum_is_non_degenerate(triple, solver):
    case_t, case_c, expected = triple
    twin = ref.Controller(case_t.model, **case_t.kwargs, solver=solver)
    core = mt.Controller(case_c.model, **case_c.kwargs, solver=solver)
    twin.step(case_t.x, case_t.w, **case_t.step)
    core.step(case_c.x, case_c.w, **case_c.step)
    assert sorted(twin.active_constraints) == expected
    assert sorted(core.active_constraints) == expected


ATTRS = ("y_min", "y_max", "x_min", "x_max", "control_horizon", "soft_weight")


@pytest.mark.parametrize("pair", PAIRS, ids=[c.name for c in TWIN])
def test_bound_attributes_agree(pair):
    """The read-only attributes of §2.12: the given bounds broadcast (``None`` when not
    given), ``Nc`` (``N`` by default) and ``ρ``, equal on both backends and to the arguments."""
    case_t, case_c = pair
    twin = ref.Controller(case_t.model, **case_t.kwargs)
    core = mt.Controller(case_c.model, **case_c.kwargs)
    ny, nx = np.asarray(case_t.model.c).shape
    for name in ATTRS:
        t, c = getattr(twin, name), getattr(core, name)
        given = case_t.kwargs.get(name)
        if name == "control_horizon":
            assert t == c == (case_t.kwargs["horizon"] if given is None else given)
        elif name == "soft_weight":
            assert t == c == (ref.SOFT_WEIGHT if given is None else given)
        elif given is None:
            assert t is None and c is None, name
        else:
            size = ny if name[0] == "y" else nx
            expected = np.broadcast_to(np.asarray(given, float), (size,))
            assert np.array_equal(t, expected) and np.array_equal(c, expected), name
        with pytest.raises(AttributeError):
            setattr(core, name, getattr(core, name))
        with pytest.raises(AttributeError):
            setattr(twin, name, getattr(twin, name))


# --------------------------------------------------------------------------- validation
@pytest.mark.parametrize(
    "kwargs, cls, name", [r[1:] for r in BAD_ARGS], ids=[r[0] for r in BAD_ARGS]
)
def test_bad_arguments_are_refused_alike(kwargs, cls, name):
    """The same exception type on both backends, and the message names the argument."""
    errors = []
    for backend in (ref, mt):
        case = hard_cases(backend)[-1]
        with pytest.raises(BaseException) as info:
            backend.Controller(case.model, **{**case.kwargs, **kwargs})
        errors.append(info.value)
    twin, core = errors
    assert type(core) is type(twin) is cls, (type(twin).__name__, type(core).__name__, str(core))
    assert name in str(twin) and name in str(core), (str(twin), str(core))


# --------------------------------------------------------------------------- the box wins
@pytest.mark.parametrize("solver", SOLVERS)
def test_the_box_wins_on_both_backends(solver):
    """``u_prev`` far outside the box, with a rate limit: both give the box's end nearest
    ``u_prev`` (exactly, the numbers of the box), status ``"relaxed"``, the same plan; then
    back inside the box, the same steps."""
    u_prev = np.array([5.0, -3.0])
    case = _far_case()
    twin = ref.Controller(case.model, **case.kwargs, solver=solver)
    core = mt.Controller(
        mt.LinearModel(case.model.a, case.model.b, case.model.c), **case.kwargs, solver=solver
    )
    u_t = twin.step(case.x, case.w, u_prev=u_prev)
    u_c = core.step(case.x, case.w, u_prev=u_prev)
    assert np.array_equal(u_t, [1.0, -0.5]) and np.array_equal(u_c, [1.0, -0.5])
    assert twin.status == core.status == "relaxed"
    _compare(twin, core, u_t, u_c, "relaxed")
    plant = _plant(case)
    x = plant(case.x, u_t)
    for k in range(3):
        u_t, u_c = twin.step(x, case.w), core.step(x, case.w)
        _compare(twin, core, u_t, u_c, k)
        x = plant(x, u_t)


# --------------------------------------------------------------------------- pickling
@pytest.mark.parametrize("before", [0, 3])
@pytest.mark.parametrize("name", ["afti16-attack-nc2", "random-two-sided-wide", "dc-servo-torque"])
@pytest.mark.parametrize("solver", SOLVERS)
def test_core_pickle_continues_bit_identically(name, solver, before):
    """A bounded core controller (a control horizon, a soft case, output bounds), stepped
    ``before`` times, pickled and restored: both copies then step to the same bits (inputs,
    predictions, status, violation, active rows)."""
    case = {c.name: c for c in CORE}[name]
    ctrl = mt.Controller(case.model, **case.kwargs, solver=solver)
    plant = _plant({c.name: c for c in TWIN}[name])
    x = case.x.copy()
    for k in range(before):
        x = plant(x, ctrl.step(x, case.w, **(case.step if k == 0 else {})))
    other = pickle.loads(pickle.dumps(ctrl))
    for attr in ("status", "violation", "active_constraints", "steps", *ATTRS):
        assert np.array_equal(getattr(other, attr), getattr(ctrl, attr)), attr
    for k in range(4):
        extra = case.step if before == 0 and k == 0 else {}
        u, u_o = ctrl.step(x, case.w, **extra), other.step(x, case.w, **extra)
        assert np.array_equal(u, u_o), k
        assert np.array_equal(ctrl.prediction, other.prediction), k
        assert ctrl.status == other.status and ctrl.violation == other.violation, k
        assert ctrl.active_constraints == other.active_constraints, k
        x = plant(x, u)
