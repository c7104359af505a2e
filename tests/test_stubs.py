"""The type stubs ``python/mpctune/_core.pyi`` match the compiled module (``mypy.stubtest``)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import mpctune
import pytest

pytest.importorskip("mypy.stubtest")

STUB = Path(mpctune.__file__).with_name("_core.pyi")


def test_stub_file_ships_with_the_package():
    assert STUB.is_file()
    assert STUB.with_name("py.typed").is_file()


def test_stubtest_passes(tmp_path):
    env = dict(os.environ, MYPY_CACHE_DIR=str(tmp_path / "mypy-cache"))
    out = subprocess.run(
        [sys.executable, "-m", "mypy.stubtest", "mpctune._core"],
        capture_output=True,
        text=True,
        timeout=600,
        check=False,
        cwd=tmp_path,
        env=env,
    )
    assert out.returncode == 0, out.stdout + out.stderr
