"""Typed errors: the same failing call raises the same ``ValueError`` subclass on both backends.

``mpctune.MpctuneError`` (a ``ValueError``) is the base; ``ShapeError`` and ``NumericalError``
derive from it. The twin (``mpctune.reference``) raises the classes of the compiled core.
Also: ``import mpctune`` does not import SciPy or Matplotlib (the twin is loaded on first use).
"""

from __future__ import annotations

import subprocess
import sys

import mpctune as mt
import numpy as np
import pytest

LIBS = pytest.mark.parametrize("lib", [mt, mt.reference], ids=["core", "reference"])


def _linear(lib, b=((1.0, 0.0), (0.0, 1.0))):
    return lib.LinearModel(np.eye(2), np.array(b), np.eye(2))


def _ill_conditioned(lib, model=None, qu=1e-14):
    """Riccati controller with ``H = Qu + BᵀPB ≈ diag(1, 1e-14)``: past the conditioning limit."""
    model = _linear(lib, b=((1.0, 0.0), (0.0, 1e-8))) if model is None else model
    return lib.Controller(model, 2, 0.1, np.eye(model.ny), qu * np.eye(model.nu), solver="riccati")


def _robot_ill_conditioned(lib):
    """The robot under a Riccati controller whose ``Qu`` is 1e-300 of ``Qy``."""
    return lib.Controller(
        lib.MovingSlide(), 3, 0.02, 1e150 * np.eye(3), 1e-150 * np.eye(4), solver="riccati"
    )


def _closed_loop_numerical(lib):
    reference = np.zeros((4 + 3 + 1, 3))  # T + N + 1 rows, T = 4 steps
    return lib.closed_loop(
        lib.MovingSlide(), _robot_ill_conditioned(lib), reference, np.zeros((4, 6))
    )


def _overflowing_step(lib, solver, robot=False):
    """A step whose given model ``A = 1e200 I`` makes the criterion overflow (robot: the Riccati
    fixed-size path of (6, 4, 3); linear: the general one)."""
    if robot:
        model, a, b = lib.MovingSlide(), 1e200 * np.eye(6), np.ones((6, 4))
    else:
        model, a, b = _linear(lib), 1e200 * np.eye(2), np.eye(2)
    ny, nu = (3, 4) if robot else (2, 2)
    ctrl = lib.Controller(model, 3, 0.02, np.eye(ny), 1e-8 * np.eye(nu), solver=solver)
    return ctrl.step(np.ones(a.shape[0]), np.zeros(ny), a=a, b=b)


# name -> (failing call, class raised, a fragment of the message both backends share); the
# rejected arguments (ShapeError, MpctuneError, TypeError) are rows of tests/test_parity.py.
CASES = {
    "riccati-conditioning": (
        lambda lib: _ill_conditioned(lib).step(np.zeros(2), np.zeros(2)),
        "NumericalError",
        "ill-conditioned",
    ),
    "qr-overflow": (
        lambda lib: _overflowing_step(lib, "qr"),
        "NumericalError",
        "the criterion overflows",
    ),
    "qr-overflow-robot": (
        lambda lib: _overflowing_step(lib, "qr", robot=True),
        "NumericalError",
        "the criterion overflows",
    ),
    "riccati-overflow": (
        lambda lib: _overflowing_step(lib, "riccati"),
        "NumericalError",
        "Riccati: the criterion overflows at stage 1 of 3",
    ),
    "riccati-overflow-robot": (
        lambda lib: _overflowing_step(lib, "riccati", robot=True),
        "NumericalError",
        "Riccati: the criterion overflows at stage 1 of 3",
    ),
    "closed-loop-controller-numerical": (
        _closed_loop_numerical,
        "NumericalError",
        "ill-conditioned",
    ),
}


@pytest.mark.parametrize("case", sorted(CASES))
@LIBS
def test_failing_call_raises_its_class(lib, case):
    call, cls_name, fragment = CASES[case]
    cls = getattr(mt, cls_name)
    with pytest.raises(ValueError) as info:
        call(lib)
    assert type(info.value) is cls, f"{case}: {type(info.value).__name__}: {info.value}"
    assert isinstance(info.value, mt.MpctuneError)
    assert fragment in str(info.value), str(info.value)


def test_hierarchy():
    assert issubclass(mt.MpctuneError, ValueError)
    for cls in (mt.ShapeError, mt.NumericalError):
        assert issubclass(cls, mt.MpctuneError) and cls is not mt.MpctuneError
    assert not issubclass(mt.ShapeError, mt.NumericalError)
    assert not issubclass(mt.NumericalError, mt.ShapeError)
    for name in ("MpctuneError", "ShapeError", "NumericalError"):
        assert name in mt.__all__ and name in mt.reference.__all__
        assert getattr(mt, name) is getattr(mt._core, name) is getattr(mt.reference, name)
        assert getattr(mt, name).__module__ == "mpctune"


def test_closed_loop_keeps_the_kind_and_names_the_step():
    """A numerical failure inside the loop is a NumericalError, not an invalid "controller"."""
    with pytest.raises(mt.NumericalError) as info:
        _closed_loop_numerical(mt)
    msg = str(info.value)
    assert msg.startswith("controller: step 0 failed: numerical failure: Riccati"), msg


def test_except_value_error_still_catches():
    try:
        _ill_conditioned(mt).step(np.zeros(2), np.zeros(2))
    except ValueError as exc:  # the code written before the classes existed
        assert "ill-conditioned" in str(exc)
    else:
        raise AssertionError("no error")


def _run(code):
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=False
    )
    assert out.returncode == 0, out.stdout + out.stderr
    return out.stdout


def test_import_mpctune_imports_neither_scipy_nor_matplotlib():
    _run(
        "import mpctune, sys\n"
        "assert 'scipy' not in sys.modules, 'scipy'\n"
        "assert 'matplotlib' not in sys.modules, 'matplotlib'\n"
        "assert 'mpctune.reference' not in sys.modules\n"
        "assert 'reference' in dir(mpctune) and 'reference' in mpctune.__all__\n"
        "c = mpctune.reference.Controller(mpctune.reference.MovingSlide(), 2, 0.02,"
        " [[1, 0, 0], [0, 1, 0], [0, 0, 1]], [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0],"
        " [0, 0, 0, 1]])\n"
        "assert c.step([0.0] * 6, [0.0] * 3).shape == (4,)\n"
        "assert 'scipy' in sys.modules\n"
    )


def test_from_mpctune_import_reference():
    _run(
        "import sys\n"
        "from mpctune import reference\n"
        "import mpctune\n"
        "assert reference is mpctune.reference is sys.modules['mpctune.reference']\n"
        "assert reference.NumericalError is mpctune.NumericalError\n"
        "try:\n"
        "    mpctune.no_such_name\n"
        "except AttributeError as e:\n"
        "    assert 'no_such_name' in str(e)\n"
        "else:\n"
        "    raise SystemExit('no AttributeError')\n"
    )
