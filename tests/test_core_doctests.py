"""The examples in the compiled core's docstrings run as doctests.

``python -m pytest --doctest-modules python/mpctune`` collects ``.py`` files only, so the
docstrings written in Rust (``mpctune._core``, shown by ``help(mt.Controller)``) are run here:
every public class, its methods and properties, and every public function.
"""

from __future__ import annotations

import doctest
import inspect

import mpctune._core as core
import pytest


def _objects():
    for name in core.__all__:
        obj = getattr(core, name)
        if not (inspect.isclass(obj) or callable(obj)):
            continue
        yield name, obj
        if inspect.isclass(obj):
            for attr in vars(obj):
                if not attr.startswith("_"):
                    yield f"{name}.{attr}", getattr(obj, attr)  # unwrapped (staticmethods)


TESTS = [
    test
    for name, obj in _objects()
    for test in doctest.DocTestFinder(recurse=False).find(
        obj, f"mpctune.{name}", module=False, globs={}
    )
    if test.examples
]


def test_some_core_docstrings_have_examples():
    assert len(TESTS) >= 2


@pytest.mark.parametrize("test", TESTS, ids=[t.name for t in TESTS])
def test_core_docstring_example_runs(test):
    runner = doctest.DocTestRunner(optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    out: list[str] = []
    result = runner.run(test, out=out.append)
    assert result.failed == 0, "".join(out)
