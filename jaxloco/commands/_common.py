"""What every ``jaxloco`` command shares: argument types, result files, stdout.

Conventions (docs/cli.md):

* stdout carries a human summary; with ``--json`` it carries the command's summary
  document instead (the same dict that goes to ``summary.json``), nothing else.
* Result files are strict JSON (``NaN``/``Infinity`` become ``null``), written atomically
  (a temporary file, then ``os.replace``) with the mode the user's umask gives.
* Bad arguments exit 2 with a message and write nothing (argparse ``type=`` factories
  below, or ``ValueError`` raised before any output folder is created).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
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


def add_json_flag(parser: argparse.ArgumentParser) -> None:
    """``--json``: print the summary document instead of the human summary."""
    parser.add_argument(
        "--json",
        action="store_true",
        help="print the summary document as JSON on stdout instead of the human summary",
    )


def emit(args: argparse.Namespace, doc: Any, human: str) -> None:
    """Print ``human`` (or, with ``--json``, ``doc`` as strict JSON) on stdout."""
    if getattr(args, "json", False):
        sys.stdout.write(dumps(doc) + "\n")
    else:
        sys.stdout.write(human.rstrip("\n") + "\n")
    sys.stdout.flush()


def _number(kind, name_lo, lo, hi, lo_open, integer):
    def parse(text: str):
        try:
            value = int(text) if integer else float(text)
        except ValueError:
            if integer:
                try:  # "1e6" for an integer option
                    f = float(text)
                except ValueError:
                    f = math.nan
                if math.isfinite(f) and f == int(f):
                    value = int(f)
                else:
                    raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}")
            else:
                raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
        if not math.isfinite(value):
            raise argparse.ArgumentTypeError(f"must be finite, got {text!r}")
        if lo is not None and (value <= lo if lo_open else value < lo):
            raise argparse.ArgumentTypeError(f"must be {name_lo} {lo}, got {text!r}")
        if hi is not None and value > hi:
            raise argparse.ArgumentTypeError(f"must be <= {hi}, got {text!r}")
        return value

    parse.__name__ = kind  # argparse names the type in its messages
    return parse


def finite_float(lo: float | None = None, hi: float | None = None, *, open_lo: bool = False):
    """argparse ``type=`` for a finite float in ``[lo, hi]`` (``(lo, hi]`` with ``open_lo``)."""
    return _number("float", ">" if open_lo else ">=", lo, hi, open_lo, False)


def positive_float(hi: float | None = None):
    """argparse ``type=`` for a finite float ``> 0`` (and ``<= hi``)."""
    return finite_float(0.0, hi, open_lo=True)


def bounded_int(lo: int = 0, hi: int | None = None):
    """argparse ``type=`` for an integer in ``[lo, hi]`` (``1e6`` is accepted as 1000000)."""
    return _number("int", ">=", lo, hi, False, True)


__all__ = [
    "add_json_flag",
    "bounded_int",
    "dumps",
    "emit",
    "finite_float",
    "positive_float",
    "to_strict_json",
    "write_json",
    "write_text_atomic",
]
