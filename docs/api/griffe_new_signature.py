"""Griffe extension for the API pages: a class built in ``__new__`` shows its signature.

The compiled classes (``mpctune._core``, documented from ``python/mpctune/_core.pyi``) are
constructed by pyo3's ``__new__``; griffe and mkdocstrings-python take a class's signature from
``__init__`` only, so the pages showed headings without parameters ("mpctune.Controller").
For a class that defines ``__new__`` and no ``__init__``, this adds an ``__init__`` with the
same parameters (``self`` for ``cls``, returning None), which ``merge_init_into_class`` then
renders as the class signature, e.g. ``Controller(model, horizon, ts, qy, qu, ...)``; the
documented parameters are then checked against it.

Loaded by ``mkdocs.yml`` (``extensions: [docs/api/griffe_new_signature.py]``), which also
sets ``allow_inspection: false``: the compiled module, when built, is then still read from its
stub (inspected, it would be aliases to ``mpctune.*`` without the stub's ``__new__``).
"""

from __future__ import annotations

from typing import Any

import griffe


class NewAsInit(griffe.Extension):
    """Give a class with ``__new__`` and no ``__init__`` an ``__init__`` of the same signature."""

    def on_class(self, *, cls: griffe.Class, **kwargs: Any) -> None:
        """Run when a class is loaded; adds the ``__init__`` where there is none."""
        new = cls.members.get("__new__")
        if "__init__" in cls.members or new is None or new.is_alias or not new.is_function:
            return
        params = list(new.parameters)
        if not params:
            return
        self_param = griffe.Parameter("self", kind=params[0].kind)
        init = griffe.Function(
            "__init__",
            lineno=new.lineno,
            endlineno=new.endlineno,
            parameters=griffe.Parameters(self_param, *params[1:]),
            returns="None",
        )
        cls.set_member("__init__", init)
