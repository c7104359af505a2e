"""Pickling support of the twin: versioned payloads, checked on restore.

Every ``__reduce__`` of the twin returns ``(cls._from_state, (payload,))`` with ``payload`` a
dict holding ``"format"`` (the class, e.g. ``"mpctune.reference.Controller"``) and
``"version"`` (:data:`FORMAT_VERSION`). A foreign or corrupt payload is a ``ValueError``.
"""

from __future__ import annotations

from mpctune._core import FORMAT_VERSION

__all__ = ["FORMAT_VERSION", "corrupt", "field", "open_payload", "payload", "restoring"]


def payload(format, **fields):
    """``{"format": format, "version": FORMAT_VERSION, **fields}``."""
    return {"format": format, "version": FORMAT_VERSION, **fields}


def corrupt(format, why):
    """``ValueError("cannot restore <format>: <why>")``."""
    return ValueError(f"cannot restore {format}: {why}")


def open_payload(state, format):
    """Check that ``state`` is a payload of ``format`` in a version this twin reads.

    Returns
    -------
    dict
    """
    if not isinstance(state, dict):
        raise corrupt(format, "the pickled state is not a dict")
    found = state.get("format")
    if not isinstance(found, str):
        raise corrupt(format, 'the payload has no "format" string')
    if found != format:
        raise corrupt(format, f"the payload holds a {found!r}")
    version = state.get("version")
    if isinstance(version, bool) or not isinstance(version, int):
        raise corrupt(format, 'the payload has no integer "version"')
    if version != FORMAT_VERSION:
        raise corrupt(format, f"format version {version} is not {FORMAT_VERSION}")
    return state


def field(d, format, key):
    """``d[key]``, or a ``ValueError`` naming the missing key."""
    if not isinstance(d, dict) or key not in d:
        raise corrupt(format, f"the payload has no {key!r}")
    return d[key]


def restoring(format, fn):
    """Call ``fn()`` and turn any error it raises into a ``ValueError`` naming ``format``."""
    try:
        return fn()
    except ValueError as exc:
        if str(exc).startswith("cannot restore"):
            raise
        raise corrupt(format, exc) from None
    except (TypeError, AttributeError, KeyError, IndexError) as exc:
        raise corrupt(format, exc) from None
