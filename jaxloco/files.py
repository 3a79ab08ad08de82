"""Result files: strict JSON and atomic writes with the user's umask.

Every result document jaxloco writes (sweep manifests, summaries, plans, benchmark JSON) goes
through :func:`write_json`: non-finite floats become ``null`` (strict JSON that any parser
reads), NumPy and JAX values become plain numbers and lists, and the file appears at once or not
at all (a temporary file in the same folder, then ``os.replace``), with mode ``0o666 & ~umask``.
"""

from __future__ import annotations

import json
import math
import os
import tempfile
from pathlib import Path
from typing import Any

import numpy as np


def to_strict_json(obj: Any) -> Any:
    """``obj`` with NumPy scalars/arrays made plain and non-finite floats made ``None``."""
    if isinstance(obj, dict):
        return {str(k): to_strict_json(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_strict_json(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return to_strict_json(obj.tolist())
    if isinstance(obj, (np.bool_, bool)):
        return bool(obj)
    if isinstance(obj, (np.integer, int)):
        return int(obj)
    if isinstance(obj, (np.floating, float)):
        f = float(obj)
        return f if math.isfinite(f) else None
    if isinstance(obj, Path):
        return str(obj)
    if hasattr(obj, "__array__"):  # jax arrays
        return to_strict_json(np.asarray(obj))
    return obj


def dumps(obj: Any, indent: int | None = 2) -> str:
    """Strict JSON text of ``obj`` (see :func:`to_strict_json`)."""
    return json.dumps(to_strict_json(obj), indent=indent, allow_nan=False)


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def write_text_atomic(path: str | os.PathLike, text: str) -> Path:
    """Write ``text`` to ``path`` atomically, mode ``0o666 & ~umask``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w") as f:
            f.write(text)
        os.chmod(tmp, 0o666 & ~_umask())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def write_json(path: str | os.PathLike, doc: Any, indent: int | None = 2) -> Path:
    """Write ``doc`` as strict JSON (atomic, umask mode); returns the path."""
    return write_text_atomic(path, dumps(doc, indent) + "\n")


__all__ = ["dumps", "to_strict_json", "write_json", "write_text_atomic"]
