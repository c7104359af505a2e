"""Checkpoint files of a controller: ``Controller.save(path)`` / ``Controller.load(path)``.

A checkpoint is the line :data:`MAGIC` followed by the pickle of the controller (its
``__reduce__`` payload carries its own format version). :func:`save` writes a temporary file
in the target directory, flushes it to disk and renames it over ``path`` (``os.replace``), so
a crash never leaves a half-written checkpoint. :func:`load` checks the header and the class
before returning. Pure Python (no compiled code), shared by the core and the reference twin.

A checkpoint is a pickle: load only files you trust.
"""

from __future__ import annotations

import os
import pickle
import tempfile

#: First line of every checkpoint file (its version is the checkpoint layout).
MAGIC = b"mpctune-checkpoint 1\n"


def save(obj, path):
    """Write ``obj`` to ``path`` atomically: temporary file, fsync, ``os.replace``.

    Parameters
    ----------
    obj : object
        A picklable controller.
    path : str or os.PathLike
        Target file; its directory must exist. An existing file is replaced.
    """
    path = os.fspath(path)
    data = MAGIC + pickle.dumps(obj, protocol=pickle.HIGHEST_PROTOCOL)
    directory = os.path.dirname(os.path.abspath(path))
    fd, tmp = tempfile.mkstemp(prefix=".mpctune-", suffix=".tmp", dir=directory)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise


def load(cls, path):
    """Read a checkpoint written by :func:`save` and check that it holds a ``cls``.

    Parameters
    ----------
    cls : type
        The expected class (``mpctune.Controller`` or ``mpctune.reference.Controller``).
    path : str or os.PathLike

    Returns
    -------
    cls
        The restored object.

    Raises
    ------
    ValueError
        If the file is not an mpctune checkpoint, is truncated or corrupt, or holds another
        class.
    """
    with open(os.fspath(path), "rb") as f:
        data = f.read()
    if not data.startswith(MAGIC):
        if data.startswith(MAGIC.split(b" ")[0]):
            raise ValueError(f"path: {path!s} is a checkpoint of another layout, not {MAGIC!r}")
        raise ValueError(f"path: {path!s} is not an mpctune checkpoint")
    try:
        obj = pickle.loads(data[len(MAGIC) :])
    except ValueError:
        raise
    except Exception as exc:  # truncated or corrupt pickle stream
        raise ValueError(f"path: {path!s} is a corrupt checkpoint ({exc!r})") from None
    if not isinstance(obj, cls):
        raise ValueError(
            f"path: {path!s} holds a {type(obj).__module__}.{type(obj).__qualname__}, "
            f"not a {cls.__module__}.{cls.__qualname__}"
        )
    return obj
