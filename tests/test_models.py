"""Models the user already has: ``LinearModel.from_continuous`` and ``from_control``.

The core (Rust, the robot's Padé ``expm`` at any size) and the twin (``scipy.linalg.expm``)
are compared with ``scipy.signal.cont2discrete(method="zoh")`` and ``control.c2d``, with
closed forms (double integrator, first-order lags), and with each other.
"""

from __future__ import annotations

import subprocess
import sys

import control
import mpctune as mt
import numpy as np
import pytest
from mpctune import reference as ref
from scipy.signal import cont2discrete

BACKENDS = [mt.LinearModel, ref.LinearModel]
IDS = ["rust", "reference"]


def _system(seed, kind):
    """A random ``(A_c, B_c, C, ts)``: ``kind`` sets the spectrum of ``A_c``."""
    rng = np.random.default_rng(seed)
    nx, nu, ny = int(rng.integers(1, 8)), int(rng.integers(1, 4)), int(rng.integers(1, 4))
    q, _ = np.linalg.qr(rng.normal(size=(nx, nx)))
    if kind == "stable":
        lam = -rng.uniform(0.1, 20.0, nx)
    elif kind == "unstable":
        lam = rng.uniform(-5.0, 5.0, nx)
        lam[0] = rng.uniform(0.5, 5.0)
    else:  # marginal: integrators and undamped oscillators, conditioned basis
        lam = np.zeros(nx)
    a = q @ np.diag(lam) @ q.T
    if kind == "marginal" and nx >= 2:
        w = rng.uniform(0.5, 10.0)
        a[:2, :2] += np.array([[0.0, w], [-w, 0.0]])
    if kind == "marginal" and nx >= 4:
        a[2, 3] += 1.0  # a Jordan block: a double integrator inside
    b = rng.normal(size=(nx, nu))
    c = rng.normal(size=(ny, nx))
    ts = float(rng.choice([1e-3, 0.01, 0.05, 0.2, 1.0]))
    return a, b, c, ts


def _rel(x, y):
    return float(np.max(np.abs(x - y)) / np.max(np.abs(y)))


CASES = [(seed, kind) for kind in ("stable", "unstable", "marginal") for seed in range(12)]


@pytest.mark.parametrize("backend", BACKENDS, ids=IDS)
@pytest.mark.parametrize(("seed", "kind"), CASES)
def test_from_continuous_matches_scipy_cont2discrete(backend, seed, kind):
    a, b, c, ts = _system(seed, kind)
    ad, bd, cd, _, _ = cont2discrete((a, b, c, np.zeros((c.shape[0], b.shape[1]))), ts, "zoh")
    m = backend.from_continuous(a, b, c, ts)
    assert isinstance(m, backend)
    assert _rel(m.a, ad) <= 1e-12
    assert _rel(m.b, bd) <= 1e-12
    np.testing.assert_array_equal(m.c, cd)


@pytest.mark.parametrize(("seed", "kind"), CASES)
def test_from_continuous_core_vs_twin(twin, seed, kind):
    a, b, c, ts = _system(seed, kind)
    core, tw = (
        mt.LinearModel.from_continuous(a, b, c, ts),
        ref.LinearModel.from_continuous(a, b, c, ts),
    )
    twin.close("from_continuous A", core.a, tw.a, rtol=1e-12)
    twin.close("from_continuous B", core.b, tw.b, rtol=1e-12)


@pytest.mark.parametrize("backend", BACKENDS, ids=IDS)
@pytest.mark.parametrize("ts", [1e-4, 0.01, 0.1, 1.0, 10.0])
def test_double_integrator_closed_form(backend, ts):
    m = backend.from_continuous([[0.0, 1.0], [0.0, 0.0]], [[0.0], [1.0]], [[1.0, 0.0]], ts)
    np.testing.assert_allclose(m.a, [[1.0, ts], [0.0, 1.0]], rtol=1e-14, atol=0.0)
    np.testing.assert_allclose(m.b, [[ts * ts / 2.0], [ts]], rtol=1e-14, atol=0.0)
    assert (m.nx, m.nu, m.ny) == (2, 1, 1)


@pytest.mark.parametrize("backend", BACKENDS, ids=IDS)
def test_first_order_lags_closed_form(backend):
    lam, ts = np.array([-30.0, -1.0, 0.0, 0.5, 3.0]), 0.25
    m = backend.from_continuous(np.diag(lam), np.ones((5, 1)), np.eye(5), ts)
    e = np.exp(lam * ts)
    want_b = np.where(lam == 0.0, ts, (e - 1.0) / np.where(lam == 0.0, 1.0, lam))
    np.testing.assert_allclose(np.diag(m.a), e, rtol=1e-14, atol=0.0)
    np.testing.assert_allclose(m.b[:, 0], want_b, rtol=1e-14, atol=0.0)


_A, _B, _C = np.zeros((2, 2)), np.ones((2, 1)), np.ones((1, 2))
BAD = [
    ({"a": np.zeros((2, 3))}, ValueError, "a: expected"),
    ({"a": np.zeros(2)}, ValueError, "a:"),
    ({"b": np.ones((3, 1))}, ValueError, "b: expected"),
    ({"c": np.ones((1, 3))}, ValueError, "c: expected"),
    ({"a": [[0.0, np.nan], [0.0, 0.0]]}, ValueError, "a: contains NaN"),
    ({"b": [[np.inf], [0.0]]}, ValueError, "b: contains NaN"),
    ({"c": [[np.nan, 0.0]]}, ValueError, "c: contains NaN"),
    ({"ts": 0.0}, ValueError, "ts: must be positive"),
    ({"ts": -0.1}, ValueError, "ts: must be positive"),
    ({"ts": np.nan}, ValueError, "ts:"),
    ({"ts": np.inf}, ValueError, "ts:"),
    ({"ts": "0.1"}, TypeError, "ts"),
    ({"a": [[1e3]], "b": [[1.0]], "c": [[1.0]], "ts": 10.0}, ValueError, "ts: the discretised"),
]


@pytest.mark.parametrize("backend", BACKENDS, ids=IDS)
@pytest.mark.parametrize(("over", "exc", "fragment"), BAD)
def test_from_continuous_rejects(backend, over, exc, fragment):
    kw = {"a": _A, "b": _B, "c": _C, "ts": 0.1, **over}
    with pytest.raises(exc) as info:
        backend.from_continuous(kw["a"], kw["b"], kw["c"], kw["ts"])
    assert fragment in str(info.value)


# --- python-control ------------------------------------------------------------------------


def _two_mass(k=40.0, d=0.4):
    a = [[0, 0, 1, 0], [0, 0, 0, 1], [-k, k, -d, d], [k / 2, -k / 2, d / 2, -d / 2]]
    b = [[0, 0], [0, 0], [1, 0], [0, 0.5]]
    return control.ss(a, b, [[1, 0, 0, 0], [0, 1, 0, 0]], np.zeros((2, 2)))


@pytest.mark.parametrize("backend", BACKENDS, ids=IDS)
@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("kind", ["stable", "unstable", "marginal"])
def test_from_control_continuous_matches_c2d(backend, seed, kind):
    a, b, c, ts = _system(100 + seed, kind)
    sys_c = control.ss(a, b, c, np.zeros((c.shape[0], b.shape[1])))
    want = control.c2d(sys_c, ts, method="zoh")
    m = backend.from_control(sys_c, ts=ts)
    assert isinstance(m, backend)
    assert _rel(m.a, want.A) <= 1e-12
    assert _rel(m.b, want.B) <= 1e-12
    np.testing.assert_array_equal(m.c, want.C)


@pytest.mark.parametrize("backend", BACKENDS, ids=IDS)
def test_from_control_two_mass_spring(backend):
    sys_c = _two_mass()
    want = control.c2d(sys_c, 0.02)
    m = backend.from_control(sys_c, ts=0.02)
    assert (m.nx, m.nu, m.ny) == (4, 2, 2)
    assert _rel(m.a, want.A) <= 1e-12 and _rel(m.b, want.B) <= 1e-12


@pytest.mark.parametrize("backend", BACKENDS, ids=IDS)
def test_from_control_discrete_takes_the_matrices(backend):
    a, b, c = [[1.0, 0.1], [0.0, 0.9]], [[0.0], [0.1]], [[1.0, 0.0]]
    sys_d = control.ss(a, b, c, 0, 0.1)
    for ts in (None, 0.1, 0.1 * (1 + 1e-14)):
        m = backend.from_control(sys_d, ts=ts)
        np.testing.assert_array_equal(m.a, a)
        np.testing.assert_array_equal(m.b, b)
        np.testing.assert_array_equal(m.c, c)
    m = backend.from_control(control.ss(a, b, c, 0, True), ts=0.1)  # dt unspecified
    np.testing.assert_array_equal(m.a, a)


@pytest.mark.parametrize("backend", BACKENDS, ids=IDS)
def test_from_control_positional_ts(backend):
    m = backend.from_control(control.ss([[0.0]], [[1.0]], [[1.0]], 0), 0.5)
    np.testing.assert_allclose(m.b, [[0.5]], rtol=1e-15)


CONTROL_BAD = [
    (lambda: control.tf([1], [1, 2, 1]), None, TypeError, "control.ss("),
    (lambda: control.ss([[0.0]], [[1.0]], [[1.0]], [[0.5]]), 0.1, ValueError, "no feedthrough"),
    (lambda: np.eye(2), 0.1, TypeError, "sys: expected a python-control StateSpace"),
    (lambda: mt.LinearModel([[1.0]], [[1.0]], [[1.0]]), 0.1, TypeError, "found LinearModel"),
    (lambda: control.ss([[0.0]], [[1.0]], [[1.0]], 0), None, ValueError, "ts: required"),
    (lambda: control.ss([[0.0]], [[1.0]], [[1.0]], 0), 0.0, ValueError, "ts: must be positive"),
    (lambda: control.ss([[0.0]], [[1.0]], [[1.0]], 0), np.nan, ValueError, "ts:"),
    (lambda: control.ss([[0.0]], [[1.0]], [[1.0]], 0), "1", TypeError, "ts:"),
    (lambda: control.ss([[0.0]], [[1.0]], [[1.0]], 0), True, TypeError, "ts:"),
    (lambda: control.ss([[1.0]], [[1.0]], [[1.0]], 0, 0.1), 0.2, ValueError, "disagrees"),
    (lambda: control.ss([[1.0]], [[1.0]], [[1.0]], 0, True), None, ValueError, "dt=True"),
    (lambda: control.ss([[1.0]], [[1.0]], [[1.0]], 0, True), -1.0, ValueError, "ts:"),
    (lambda: control.ss([[1.0]], [[1.0]], [[1.0]], 0, None), 0.1, ValueError, "dt=None"),
    (lambda: control.ss([[1e3]], [[1.0]], [[1.0]], 0), 10.0, ValueError, "ts: the discretised"),
]


@pytest.mark.parametrize("backend", BACKENDS, ids=IDS)
@pytest.mark.parametrize(("make", "ts", "exc", "fragment"), CONTROL_BAD)
def test_from_control_rejects(backend, make, ts, exc, fragment):
    with pytest.raises(exc) as info:
        backend.from_control(make(), ts=ts)
    assert fragment in str(info.value)


def test_import_mpctune_does_not_import_python_control():
    code = "import sys, mpctune; mpctune.LinearModel; print('control' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_a_controller_runs_on_a_model_from_control():
    m = mt.LinearModel.from_control(_two_mass(), ts=0.02)
    ctrl = mt.Controller(m, 15, 0.02, np.eye(2), 1e-3 * np.eye(2))
    u = ctrl.step(np.zeros(4), np.ones(2))
    assert u.shape == (2,) and np.all(np.isfinite(u)) and np.all(u > 0.0)
