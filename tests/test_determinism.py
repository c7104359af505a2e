"""Determinism (issue 6): the same seed gives bit-identical logs — across runs, across processes,
across the thread counts of ``closed_loop_many`` and between ``closed_loop_many`` and
``closed_loop``; different seeds give different logs.
"""

from __future__ import annotations

import hashlib
import os
import subprocess
import sys
import textwrap

import mpctune as mt
import numpy as np
import pytest
from mpctune import scenario as sc

#: 3 s of the paper's experiment with one ×10 burst at 1 s.
S = sc.PaperScenario(duration=3.0, burst_starts=(1.0,))
SEEDS = [0, 1, 2, 3, 17, 12345, 2**63, 2**64 - 1]
KEYS = ("t", "x", "x_meas", "w", "u", "qy", "covariance", "prediction_error")


def _controller(solver="qr", tuned=True):
    return sc.make_controller(S.replace(solver=solver, phi=2e6), tuned=tuned)


def _digest(log):
    """SHA-256 over the bytes of every logged array (keys in a fixed order)."""
    h = hashlib.sha256()
    assert set(KEYS) <= set(log), sorted(log)  # plus "y", "x_hat", "d_hat" (not hashed)
    for key in KEYS:
        arr = np.ascontiguousarray(log[key], dtype=np.float64)
        h.update(key.encode())
        h.update(str(arr.shape).encode())
        h.update(arr.tobytes())
    return h.hexdigest()


def _assert_identical(a, b, what):
    for key in KEYS:
        assert a[key].dtype == b[key].dtype and a[key].shape == b[key].shape, (what, key)
        assert a[key].tobytes() == b[key].tobytes(), f"{what}: {key} differs"


def _single(ctrl, seed, std=None):
    std = sc.noise_std(S) if std is None else std
    return mt.closed_loop(sc.make_plant(S), ctrl, sc.reference_path(S), noise_std=std, seed=seed)


def _many(ctrl, seeds, threads=None):
    return mt.closed_loop_many(
        sc.make_plant(S), ctrl, sc.reference_path(S), sc.noise_std(S), seeds, threads=threads
    )


@pytest.mark.parametrize("solver", ["qr", "riccati"])
@pytest.mark.parametrize("tuned", [True, False], ids=["tuned", "untuned"])
def test_same_seed_same_log_across_runs(solver, tuned):
    ctrl = _controller(solver, tuned)
    first = _single(ctrl, 7)
    for _ in range(3):
        _assert_identical(first, _single(ctrl, 7), "rerun")
    # A fresh but equal controller, and the same controller after it was used elsewhere.
    _assert_identical(first, _single(_controller(solver, tuned), 7), "fresh controller")
    ctrl.step(np.zeros(6), np.zeros(3))
    _assert_identical(first, _single(ctrl, 7), "after the caller stepped the controller")


def test_closed_loop_leaves_the_caller_controller_alone():
    ctrl = _controller()
    _single(ctrl, 3)
    mt.closed_loop_many(sc.make_plant(S), ctrl, sc.reference_path(S), sc.noise_std(S), [1, 2])
    assert ctrl.steps == 0 and ctrl.status == "ok"
    assert np.array_equal(ctrl.covariance, 100.0 * np.eye(3))


@pytest.mark.parametrize("solver", ["qr", "riccati"])
def test_thread_counts_and_single_runs_agree_bit_for_bit(solver):
    ctrl = _controller(solver)
    reference = _many(ctrl, SEEDS, threads=1)
    assert len(reference) == len(SEEDS)
    for threads in (2, 4, None):
        logs = _many(ctrl, SEEDS, threads=threads)
        for seed, a, b in zip(SEEDS, reference, logs, strict=True):
            _assert_identical(a, b, f"seed {seed}, threads={threads} vs 1")
    for seed, log in zip(SEEDS, reference, strict=True):
        _assert_identical(log, _single(ctrl, seed), f"seed {seed}: many vs single")


def test_seed_order_and_duplicates_do_not_matter():
    ctrl = _controller()
    logs = _many(ctrl, [5, 9, 5, 0], threads=4)
    _assert_identical(logs[0], logs[2], "duplicate seed")
    back = _many(ctrl, [0, 5, 9], threads=2)
    _assert_identical(logs[3], back[0], "seed 0")
    _assert_identical(logs[0], back[1], "seed 5")
    _assert_identical(logs[1], back[2], "seed 9")


def test_seeded_noise_is_measurement_noise():
    """closed_loop(noise_std=, seed=) uses exactly measurement_noise(noise_std, seed)."""
    ctrl = _controller()
    std = sc.noise_std(S)
    for seed in (0, 99, 2**64 - 1):
        noise = mt.measurement_noise(std, seed)
        assert noise.tobytes() == mt.measurement_noise(std, seed).tobytes()
        explicit = mt.closed_loop(sc.make_plant(S), ctrl, sc.reference_path(S), noise)
        _assert_identical(explicit, _single(ctrl, seed, std), f"seed {seed}")
        # The measurement is the true state plus that noise.
        assert np.allclose(explicit["x_meas"] - explicit["x"][:-1], noise, rtol=0, atol=1e-15)


def test_different_seeds_differ():
    ctrl = _controller()
    logs = _many(ctrl, SEEDS)
    digests = [_digest(log) for log in logs]
    assert len(set(digests)) == len(SEEDS)
    for key in ("x_meas", "u", "x", "covariance"):
        for i in range(len(SEEDS) - 1):
            assert not np.array_equal(logs[i][key], logs[i + 1][key]), (key, SEEDS[i])
    std = np.ones((50, 6))
    draws = [mt.measurement_noise(std, seed).tobytes() for seed in range(32)]
    assert len(set(draws)) == 32
    # Seeds are not just offsets into one stream: no draw is a shifted copy of seed 0's.
    z0 = mt.measurement_noise(std, 0).ravel()
    z1 = mt.measurement_noise(std, 1).ravel()
    assert not np.isin(z1[:8], z0).any()


def test_controller_steps_are_deterministic_and_reset_is_exact():
    xs = mt.measurement_noise(np.tile([2e-3, 2e-3, 2e-3, 1e-2, 1e-2, 1e-2], (40, 1)), 4)
    w = np.tile([0.01, -0.005, 0.0], (S.horizon, 1))
    a, b = _controller(), _controller()
    first = [a.step(x, w).tobytes() for x in xs]
    assert first == [b.step(x, w).tobytes() for x in xs]
    a.reset()
    assert first == [a.step(x, w).tobytes() for x in xs]


_CHILD = textwrap.dedent(
    """
    import hashlib, sys
    import numpy as np
    import mpctune as mt
    from mpctune import scenario as sc

    sys.path.insert(0, sys.argv[1])
    from test_determinism import S, SEEDS, _digest, _controller

    ctrl = _controller()
    logs = mt.closed_loop_many(
        sc.make_plant(S), ctrl, sc.reference_path(S), sc.noise_std(S), SEEDS
    )
    print(" ".join(_digest(log) for log in logs))
    """
)


@pytest.mark.parametrize("rayon_threads", ["1", "3"])
def test_same_logs_in_a_fresh_process(rayon_threads):
    """A new interpreter (another rayon pool size, another hash seed) gives the same bytes."""
    here = os.path.dirname(os.path.abspath(__file__))
    env = dict(os.environ, RAYON_NUM_THREADS=rayon_threads, PYTHONHASHSEED=rayon_threads)
    out = subprocess.run(
        [sys.executable, "-c", _CHILD, here],
        capture_output=True,
        text=True,
        timeout=300,
        check=True,
        env=env,
    )
    expected = [_digest(log) for log in _many(_controller(), SEEDS)]
    assert out.stdout.split() == expected
