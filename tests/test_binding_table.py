"""The stub's ``__new__`` and configuration attributes of ``Controller`` and ``KalmanFilter``
are the binding's tables.

``rust/python/controller.rs`` and ``estimator.rs`` declare each constructor's parameters once
(``params_class!``): signature, defaults, conversion, getters, pickled configuration. The
compiled class exposes its table as ``_PARAMS``, rows ``(name, stub annotation, stub default or
None, attribute type or None)``; this test holds ``python/mpctune/_core.pyi`` and the runtime
signature to it. After adding a row, rebuild the core and run
``python tests/test_binding_table.py``: it rewrites the stubs' ``__new__`` and adds the missing
properties, whose docstrings ``python tests/test_stub_docs.py`` then copies from the Rust doc
comments.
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
CLASSES = ["Controller", "KalmanFilter"]
# The first argument is outside the table (it is pickled beside the configuration).
MODEL = ("model", "LinearModel | MovingSlide | _ModelProtocol")


def _expr(text: str) -> str:
    """A Python expression in one canonical spelling (quotes, spaces, `1e6` = `1000000.0`)."""
    node = ast.parse(text, mode="eval").body
    try:
        return repr(ast.literal_eval(node))
    except ValueError:
        return ast.dump(node)


def _class(tree: ast.Module, name: str) -> ast.ClassDef:
    return next(n for n in tree.body if isinstance(n, ast.ClassDef) and n.name == name)


def _method(cls: ast.ClassDef, name: str) -> ast.FunctionDef:
    return next(n for n in cls.body if isinstance(n, ast.FunctionDef) and n.name == name)


def _properties(cls: ast.ClassDef) -> dict[str, ast.FunctionDef]:
    return {
        n.name: n
        for n in cls.body
        if isinstance(n, ast.FunctionDef)
        and any(isinstance(d, ast.Name) and d.id == "property" for d in n.decorator_list)
    }


def _stub_class(name: str) -> ast.ClassDef:
    return _class(ast.parse(STUB.read_text(encoding="utf-8")), name)


@pytest.mark.parametrize("cls", CLASSES)
def test_the_table_is_the_runtime_signature(cls):
    table = getattr(core, cls)._PARAMS
    sig = inspect.signature(getattr(core, cls))
    params = list(sig.parameters.values())
    assert [p.name for p in params] == [MODEL[0]] + [row[0] for row in table]
    for p, (name, _, default, _) in zip(params[1:], table, strict=True):
        if default is None:
            assert p.kind is p.POSITIONAL_OR_KEYWORD and p.default is p.empty, name
        else:
            assert p.kind is p.KEYWORD_ONLY, name
            assert repr(p.default) == _expr(default), name


@pytest.mark.parametrize("cls", CLASSES)
def test_stub_new_is_the_table(cls):
    table = getattr(core, cls)._PARAMS
    new = _method(_stub_class(cls), "__new__")
    args = new.args
    assert [a.arg for a in args.args[:1]] == ["cls"]
    got = [(a.arg, _expr(ast.unparse(a.annotation))) for a in args.args[1:]]
    got_kw = [
        (a.arg, _expr(ast.unparse(a.annotation)), _expr(ast.unparse(d)))
        for a, d in zip(args.kwonlyargs, args.kw_defaults, strict=True)
    ]
    positional = [(MODEL[0], _expr(MODEL[1]))] + [
        (name, _expr(stub)) for name, stub, default, _ in table if default is None
    ]
    keyword = [
        (name, _expr(stub), _expr(default))
        for name, stub, default, _ in table
        if default is not None
    ]
    assert got == positional, "run `python tests/test_binding_table.py`"
    assert got_kw == keyword, "run `python tests/test_binding_table.py`"
    assert ast.unparse(new.returns) == cls


@pytest.mark.parametrize("cls", CLASSES)
def test_stub_attributes_are_the_tables(cls):
    table = getattr(core, cls)._PARAMS
    props = _properties(_stub_class(cls))
    for name, _, _, attr in table:
        if attr is None:  # no getter from the table (`qy` is the current weight, by hand)
            continue
        assert name in props, f"{name}: not in the stub; run `python tests/test_binding_table.py`"
        assert _expr(ast.unparse(props[name].returns)) == _expr(attr), name
        getter = inspect.getattr_static(getattr(core, cls), name)
        assert isinstance(getter, type(core.Controller.nx)), name


def test_repr_shows_the_table_s_given_parameters():
    import numpy as np

    m = core.LinearModel([[1.0, 0.1], [0.0, 1.0]], [[0.005], [0.1]], [[1.0, 0.0]])
    plain = core.Controller(m, 5, 0.1, np.eye(1), np.eye(1))
    assert repr(plain) == "Controller(nx=2, nu=1, ny=1, horizon=5, ts=0.1)"
    ctrl = core.Controller(
        m, 5, 0.1, np.eye(1), np.eye(1), solver="riccati", u_max=0.5, y_min=-1.0,
        control_horizon=2, soft_weight=3.0, qdu=np.eye(1),
    )  # fmt: skip
    assert repr(ctrl) == (
        "Controller(nx=2, nu=1, ny=1, horizon=5, ts=0.1, solver='riccati', u_max=array([0.5]), "
        "y_min=array([-1.]), control_horizon=2, soft_weight=3.0)"
    )  # the matrix qdu is left out
    kf = core.KalmanFilter(m, 0.1, np.eye(2), np.eye(1), disturbance="input", qd=np.eye(1))
    assert repr(kf) == "KalmanFilter(nx=2, nu=1, ny=1, nd=1, ts=0.1, disturbance='input', steps=0)"


def _new_text(cls: str, table, indent: str) -> list[str]:
    lines = [f"{indent}def __new__(", f"{indent}    cls,", f"{indent}    {MODEL[0]}: {MODEL[1]},"]
    star = False
    for name, stub, default, _ in table:
        if default is None:
            lines.append(f"{indent}    {name}: {stub},")
            continue
        if not star:
            lines.append(f"{indent}    *,")
            star = True
        lines.append(f"{indent}    {name}: {stub} = {default},")
    lines.append(f"{indent}) -> {cls}: ...")
    return lines


def write_stub(name: str) -> None:
    """Rewrites the stub's ``__new__`` of class ``name`` from its table, sets the return types
    of the table's properties and adds the missing ones (with a placeholder docstring)."""
    table = getattr(core, name)._PARAMS
    text = STUB.read_text(encoding="utf-8")
    lines = text.splitlines()
    cls = _class(ast.parse(text), name)
    props = _properties(cls)
    edits = []
    new = _method(cls, "__new__")
    indent = " " * new.col_offset
    edits.append((new.lineno - 1, new.end_lineno, _new_text(name, table, indent)))
    last = max(p.end_lineno for p in props.values())
    added = []
    for name, _, _, attr in table:
        if attr is None:
            continue
        if name in props:
            node = props[name]
            line = f"{indent}def {name}(self) -> {attr}:"
            if lines[node.lineno - 1].strip().endswith(":"):
                edits.append((node.lineno - 1, node.lineno, [line]))
            continue
        added += [f"{indent}@property", f"{indent}def {name}(self) -> {attr}:"]
        added.append(f'{indent}    """."""')
    if added:
        edits.append((last, last, added))
    for start, end, repl in sorted(edits, reverse=True):
        lines[start:end] = repl
    STUB.write_text("\n".join(lines) + "\n", encoding="utf-8")


if __name__ == "__main__":
    for name in CLASSES:
        write_stub(name)
    print(f"{STUB}: __new__ and properties of {CLASSES} written from the tables", file=sys.stderr)
