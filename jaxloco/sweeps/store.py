"""Sweep result folders: manifest, one Parquet file per chunk, fingerprints, resumption.

Layout of a sweep folder ``DIR``::

    DIR/manifest.json            the sweep config and its fingerprint, the chunk size and count
    DIR/outcomes.parquet/        a Parquet dataset: part-000000.parquet, one file per chunk
    DIR/summary.json             written when the sweep completes
    DIR/slice.png                the sampled slice with the analytic boundary

Chunk files are written to a temporary name and renamed (atomic on POSIX), so a file that
exists is complete; an interrupted sweep (Ctrl-C, crash) keeps every finished chunk and a rerun
with the same config computes only the missing ones. Every chunk file carries the sweep's
fingerprint (a hash of its config) in its Parquet metadata, so a folder never mixes two
sweeps, even when ``manifest.json`` was deleted. JSON files are strict (no ``NaN``).
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import shutil
import warnings
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from jaxloco.files import dumps, to_strict_json, write_json

MANIFEST_VERSION = 2
OUTCOMES = "outcomes.parquet"
MANIFEST = "manifest.json"
_FINGERPRINT_KEY = b"jaxloco.sweep.fingerprint"
_PART = re.compile(r"part-(\d{6,})\.parquet")
_MANIFEST_KEYS = {"version", "fingerprint", "config", "n_samples", "chunk_size", "n_chunks"}


class IncompleteSweepWarning(UserWarning):
    """:func:`read_outcomes` read a sweep whose chunks are not all finished."""


class Outcomes(dict):
    """Columns of a sweep (``name -> ndarray``) and whether the sweep is complete.

    Attributes:
      complete: every chunk of the sweep is finished.
      missing_chunks: indices of the chunks not finished yet.
    """

    complete: bool = True
    missing_chunks: tuple[int, ...] = ()


def part_name(k: int) -> str:
    """File name of chunk ``k`` inside ``outcomes.parquet/``."""
    return f"part-{k:06d}.parquet"


def fingerprint(config: dict) -> str:
    """A hash of the strict-JSON form of ``config`` (what identifies a sweep)."""
    text = dumps(config, indent=None)
    return hashlib.sha256(text.encode()).hexdigest()[:20]


def prepare_folder(out: str | os.PathLike, overwrite: bool = False) -> Path:
    """Create ``out`` (and check that it is writable); ``overwrite`` clears an old sweep."""
    out = Path(out)
    try:
        if overwrite and out.exists():
            for name in (MANIFEST, "summary.json", "slice.png", OUTCOMES):
                p = out / name
                if p.is_dir():
                    shutil.rmtree(p)
                elif p.exists():
                    p.unlink()
        (out / OUTCOMES).mkdir(parents=True, exist_ok=True)
        probe = out / ".write_test"
        probe.write_text("ok")
        probe.unlink()
    except OSError as e:
        raise ValueError(f"output folder {str(out)!r} is not writable: {e}") from e
    return out


def _different(out: Path, why: str) -> ValueError:
    return ValueError(
        f"{str(out)!r} holds a different sweep ({why}); use another --out or pass --overwrite"
    )


def load_manifest(out: Path, config: dict) -> dict | None:
    """The manifest of the sweep in ``out`` (None if there is none yet).

    Raises:
      ValueError: ``out`` holds a different sweep.
    """
    path = out / MANIFEST
    if not path.exists():
        return None
    config = to_strict_json(config)
    try:
        manifest = json.loads(path.read_text())
    except (OSError, ValueError) as e:
        raise ValueError(f"cannot read {str(path)!r}: {e}") from e
    old = manifest.get("config", {})
    if old != config or manifest.get("version") != MANIFEST_VERSION:
        diff = sorted(k for k in set(old) | set(config) if old.get(k) != config.get(k))
        raise _different(out, f"differs in: {', '.join(diff) or 'version'}")
    return manifest


def open_sweep(out: Path, config: dict, chunk_size: int, n_samples: int) -> tuple[dict, set[int]]:
    """Start or resume the sweep in ``out``.

    Returns the manifest (a resumed sweep keeps its original chunk size) and the set of
    finished chunk indices.

    Raises:
      ValueError: ``out`` holds a different sweep (its manifest, or a chunk file with
        another fingerprint).
    """
    manifest = load_manifest(out, config)
    if manifest is None:
        manifest = {
            "version": MANIFEST_VERSION,
            "fingerprint": fingerprint(config),
            "config": to_strict_json(config),
            "n_samples": int(n_samples),
            "chunk_size": int(chunk_size),
            "n_chunks": -(-int(n_samples) // int(chunk_size)),
        }
        # Chunk files left by another sweep (e.g. its manifest was deleted) are refused
        # before this sweep's manifest is written.
        finished_chunks(out, manifest)
        write_json(out / MANIFEST, manifest)
    return manifest, finished_chunks(out, manifest)


def _part_files(out: Path) -> dict[int, Path]:
    folder = out / OUTCOMES
    if not folder.is_dir():
        return {}
    parts = {}
    with os.scandir(folder) as it:
        for entry in it:
            m = _PART.fullmatch(entry.name)
            if m:
                parts[int(m.group(1))] = Path(entry.path)
    return parts


def finished_chunks(out: Path, manifest: dict) -> set[int]:
    """Indices of chunks whose Parquet file exists with the expected row count.

    A damaged or truncated file is not finished (it is recomputed).

    Raises:
      ValueError: a chunk file carries another sweep's fingerprint.
    """
    size, n = manifest["chunk_size"], manifest["n_samples"]
    want = manifest["fingerprint"]
    done = set()
    for k, p in sorted(_part_files(out).items()):
        try:
            meta = pq.ParquetFile(p).metadata
        except Exception:  # noqa: BLE001  (a damaged file is recomputed)
            continue
        got = (meta.metadata or {}).get(_FINGERPRINT_KEY, b"").decode()
        if got != want:
            raise _different(out, f"{p.name} has fingerprint {got or 'none'}, not {want}")
        if k < manifest["n_chunks"] and meta.num_rows == min(size, n - k * size):
            done.add(k)
    return done


def write_chunk(out: Path, k: int, columns: dict[str, np.ndarray], fingerprint: str) -> Path:
    """Write chunk ``k`` atomically as ``outcomes.parquet/part-<k>.parquet``."""
    table = pa.table({name: np.asarray(col) for name, col in columns.items()})
    table = table.replace_schema_metadata({_FINGERPRINT_KEY: fingerprint.encode()})
    path = out / OUTCOMES / part_name(k)
    tmp = path.with_name("." + path.name + ".tmp")  # dot files are ignored by readers
    pq.write_table(table, tmp, compression="snappy")
    os.replace(tmp, path)
    return path


def read_chunk(out: Path, k: int, columns: list[str] | None = None) -> dict[str, np.ndarray]:
    """Columns of chunk ``k`` as NumPy arrays."""
    t = pq.read_table(out / OUTCOMES / part_name(k), columns=columns)
    return {name: t.column(name).to_numpy() for name in t.column_names}


def read_manifest(out: str | os.PathLike) -> dict:
    """The manifest of the sweep folder ``out``.

    Raises:
      ValueError: ``out`` is not a sweep folder.
    """
    path = Path(out) / MANIFEST
    try:
        manifest = json.loads(path.read_text())
    except (OSError, ValueError) as e:
        raise ValueError(f"{str(out)!r} is not a sweep folder (no readable {MANIFEST}): {e}") from e
    if not isinstance(manifest, dict) or manifest.get("version") != MANIFEST_VERSION:
        version = manifest.get("version") if isinstance(manifest, dict) else None
        raise ValueError(
            f"{str(path)!r} has manifest version {version!r}; this jaxloco reads version "
            f"{MANIFEST_VERSION}"
        )
    missing = sorted(_MANIFEST_KEYS - set(manifest))
    if missing:
        raise ValueError(f"{str(path)!r} lacks {', '.join(missing)}")
    return manifest


def read_outcomes(out: str | os.PathLike, columns: list[str] | None = None) -> Outcomes:
    """The finished chunks of the sweep folder ``out`` as NumPy columns.

    The result's ``complete`` flag says whether every chunk is finished; when some are not,
    an :class:`IncompleteSweepWarning` names them.

    Raises:
      ValueError: ``out`` is not a sweep folder, or holds chunks of another sweep.
    """
    out = Path(out)
    manifest = read_manifest(out)
    done = sorted(finished_chunks(out, manifest))
    missing = tuple(sorted(set(range(manifest["n_chunks"])) - set(done)))
    tables = [pq.read_table(out / OUTCOMES / part_name(k), columns=columns) for k in done]
    res = Outcomes()
    if tables:
        t = pa.concat_tables(tables)
        res.update({name: t.column(name).to_numpy() for name in t.column_names})
    res.complete = not missing
    res.missing_chunks = missing
    if missing:
        warnings.warn(
            f"{str(out)!r}: the sweep is not finished ({len(missing)} of "
            f"{manifest['n_chunks']} chunks missing); rerun it to complete",
            IncompleteSweepWarning,
            stacklevel=2,
        )
    return res


__all__ = [
    "MANIFEST",
    "OUTCOMES",
    "IncompleteSweepWarning",
    "Outcomes",
    "finished_chunks",
    "fingerprint",
    "load_manifest",
    "open_sweep",
    "part_name",
    "prepare_folder",
    "read_chunk",
    "read_manifest",
    "read_outcomes",
    "write_chunk",
    "write_json",
]
