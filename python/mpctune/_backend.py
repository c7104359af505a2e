"""Which implementation a call runs on: the compiled core or the NumPy twin.

A small module of its own so that the twin (:mod:`mpctune.reference`), the set-up
(:mod:`mpctune.autosetup`) and the applications (:mod:`mpctune.paper`, :mod:`mpctune.plants`,
the sweeps) all import it from below, never from each other.
"""

from __future__ import annotations

import importlib
from types import ModuleType

__all__ = ["resolve_backend"]


def resolve_backend(backend: ModuleType | str | None = None) -> ModuleType:
    """Return the module providing ``Controller``, ``MovingSlide``, ... .

    Parameters
    ----------
    backend : module, {"rust", "mpctune", "reference"} or None
        ``None``/``"rust"``/``"mpctune"``: the compiled core (the ``mpctune`` package if
        it exports ``closed_loop_many``, else ``mpctune._core``); ``"reference"``: the
        NumPy twin ``mpctune.reference``; a module is returned unchanged.

    Returns
    -------
    module

    Raises
    ------
    ValueError
        ``backend`` is none of these.

    Examples
    --------
    >>> from mpctune._backend import resolve_backend
    >>> resolve_backend().__name__, resolve_backend("reference").__name__
    ('mpctune', 'mpctune.reference')
    """
    if isinstance(backend, ModuleType):
        return backend
    if backend in (None, "rust", "mpctune"):
        pkg = importlib.import_module("mpctune")
        if hasattr(pkg, "closed_loop_many") and hasattr(pkg, "Controller"):
            return pkg
        return importlib.import_module("mpctune._core")
    if backend == "reference":
        return importlib.import_module("mpctune.reference")
    raise ValueError(f"backend: must be a module, 'rust' or 'reference' but found {backend!r}")
