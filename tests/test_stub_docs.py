"""The docstrings of ``python/mpctune/_core.pyi`` are the compiled core's, written once in Rust.

The Rust doc comments of ``rust/python/`` are the one source (``help(mt.Controller)`` shows
them); the stub carries a copy for editors and the documentation site (mkdocstrings reads the
stub). This test holds every class, method, property and function the stub declares to the
compiled ``__doc__``, whitespace normalised. After editing a doc comment, rebuild the core and
run ``python tests/test_stub_docs.py`` to rewrite the stub's docstrings from it.
"""

from __future__ import annotations

import ast
import inspect
import sys
from pathlib import Path

import mpctune
import mpctune._core as core
import pytest

STUB = Path(mpctune.__file__).with_name("_core.pyi")

# What a class without a docstring of its own shows for these (inherited from ``object``).
_INHERITED = {
    getattr(object, name).__doc__ for name in ("__new__", "__init__", "__eq__", "__repr__")
}


def _own_doc(owner: object, name: str | None) -> str | None:
    """The compiled docstring of ``owner`` (a class or function) or of its attribute ``name``."""
    if name is None:
        obj = owner
    else:
        obj = inspect.getattr_static(owner, name)
        if isinstance(obj, staticmethod | classmethod):
            obj = getattr(owner, name)
    doc = getattr(obj, "__doc__", None)
    return None if doc in _INHERITED else doc


def _entries(tree: ast.Module):
    """``(qualified name, stub node, compiled docstring)`` for every stub declaration the
    compiled module also has."""
    for node in tree.body:
        if not isinstance(node, ast.ClassDef | ast.FunctionDef) or not hasattr(core, node.name):
            continue
        owner = getattr(core, node.name)
        yield node.name, node, _own_doc(owner, None)
        if isinstance(node, ast.ClassDef):
            for sub in node.body:
                if isinstance(sub, ast.FunctionDef) and hasattr(owner, sub.name):
                    yield f"{node.name}.{sub.name}", sub, _own_doc(owner, sub.name)


def _norm(doc: str | None) -> str | None:
    return " ".join(inspect.cleandoc(doc).split()) if doc else None


ENTRIES = list(_entries(ast.parse(STUB.read_text(encoding="utf-8"))))


def test_the_stub_declares_the_core_classes_and_functions():
    names = {name for name, _, _ in ENTRIES}
    assert {"Controller", "KalmanFilter", "LinearModel", "MovingSlide", "closed_loop"} <= names
    assert len(ENTRIES) > 80


@pytest.mark.parametrize(("name", "node", "doc"), ENTRIES, ids=[e[0] for e in ENTRIES])
def test_stub_docstring_equals_the_compiled_one(name, node, doc):
    assert _norm(ast.get_docstring(node)) == _norm(doc), (
        f"{name}: the stub's docstring differs from the compiled one; rebuild the core and run "
        "`python tests/test_stub_docs.py` to copy the Rust doc comments into the stub"
    )


def _quoted(doc: str, indent: str) -> list[str]:
    """``doc`` as the lines of a triple-quoted docstring at ``indent``."""
    lines = inspect.cleandoc(doc).splitlines()
    if len(lines) == 1:
        return [f'{indent}"""{lines[0]}"""']
    body = [f"{indent}{line}" if line.strip() else "" for line in lines[1:]]
    return [f'{indent}"""{lines[0]}', *body, f'{indent}"""']


def write_stub() -> int:
    """Rewrites the stub's docstrings from the compiled ones; returns how many changed."""
    text = STUB.read_text(encoding="utf-8")
    lines = text.splitlines()
    edits = []
    for name, node, doc in _entries(ast.parse(text)):
        first = node.body[0]
        has = isinstance(first, ast.Expr) and isinstance(first.value, ast.Constant)
        if _norm(ast.get_docstring(node)) == _norm(doc):
            continue
        if not (has and doc) or first.lineno == node.lineno:
            raise SystemExit(f"{name}: add or remove the stub's docstring by hand")
        indent = " " * first.col_offset
        edits.append((first.lineno - 1, first.end_lineno, _quoted(doc, indent)))
    for start, end, new in sorted(edits, reverse=True):
        lines[start:end] = new
    STUB.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return len(edits)


if __name__ == "__main__":
    print(f"{write_stub()} docstrings of {STUB} rewritten", file=sys.stderr)
