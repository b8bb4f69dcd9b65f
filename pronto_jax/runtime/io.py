"""Writing result files: atomically, and JSON that other tools can read.

Every file is written to a temporary name in its folder and renamed over the
target only once complete (:func:`atomic_path`), so that an interrupted run
(Ctrl-C, a full disk, a failed plot) leaves either the old file or the new one,
never half of one.  JSON has no NaN or infinity: :func:`json_ready` turns them
into ``null`` (and numpy scalars and arrays into Python numbers and lists).
"""
from __future__ import annotations

import contextlib
import json
import math
import os
import tempfile
from typing import Optional

import numpy as np

__all__ = ["atomic_path", "write_text", "json_ready", "write_json"]


def _umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


@contextlib.contextmanager
def atomic_path(path, suffix: Optional[str] = None):
    """Yield a temporary path in ``path``'s folder; on success it replaces ``path``
    (``os.replace``), on any exception (Ctrl-C included) it is removed.

    ``suffix`` (default: ``path``'s extension) ends the temporary name, for writers
    that pick a format by extension.
    """
    path = os.fspath(path)
    folder, base = os.path.split(os.path.abspath(path))
    suffix = os.path.splitext(base)[1] if suffix is None else suffix
    fd, tmp = tempfile.mkstemp(prefix=f".{base}.", suffix=".tmp" + suffix, dir=folder)
    os.close(fd)
    try:
        yield tmp
        os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes 0600; give the file the usual mode
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def write_text(path, text: str) -> str:
    """Write ``text`` (UTF-8, line endings as given) to ``path`` atomically; returns ``path``."""
    with atomic_path(path) as tmp:
        with open(tmp, "w", encoding="utf-8", newline="") as fh:
            fh.write(text)
    return os.fspath(path)


def json_ready(obj):
    """``obj`` with NaN and ±inf as None, numpy scalars and arrays as Python, tuples as lists,
    dict keys as strings: what :func:`json.dumps` writes as strict JSON."""
    if isinstance(obj, dict):
        return {str(k): json_ready(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_ready(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return json_ready(obj.tolist())
    if isinstance(obj, np.generic):
        obj = obj.item()
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def write_json(path, data) -> str:
    """Write ``data`` as indented strict JSON (:func:`json_ready`) to ``path`` atomically."""
    return write_text(path, json.dumps(json_ready(data), indent=2, allow_nan=False) + "\n")
