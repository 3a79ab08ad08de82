"""Where and when a benchmark or experiment ran, and where its result file goes.

Every result JSON starts with :func:`run_info`'s fields; :func:`results_path` names the file
``<root>/<benchmark>/<device>.json`` (``experiments/results/bench_vhip/h200.json``), one
current result per benchmark and device.
"""

from __future__ import annotations

import datetime
import importlib.metadata
import os
import platform
import re
import subprocess
from pathlib import Path

import jax

# Distributions whose versions a result records, where installed.
_VERSIONED = (
    "jaxloco",
    "jax",
    "jaxlib",
    "numpy",
    "scipy",
    "flax",
    "mujoco",
    "mujoco-mjx",
    "warp-lang",
    "brax",
    "gymnasium",
    "pyscipopt",
)

RESULTS_ENV = "JAXLOCO_RESULTS"
"""Environment variable that overrides :func:`results_path`'s root folder."""


def device_slug(devices=None) -> str:
    """Short lowercase name of the accelerator: ``cpu``, ``h100``, ``h200``, ``tpu_v5_lite``.

    Args:
        devices: one ``jax.Device``, a list of them, or ``None`` for ``jax.devices()[0]``.
            A list of ``n > 1`` devices of one kind is named ``<kind>x<n>`` (``h100x8``).
    """
    if devices is None:
        devices = [jax.devices()[0]]
    elif not isinstance(devices, (list, tuple)):
        devices = [devices]
    if not devices:
        raise ValueError("device_slug: no devices")
    kinds = {_kind_slug(d) for d in devices}
    kind = "_".join(sorted(kinds))
    return kind if len(devices) == 1 else f"{kind}x{len(devices)}"


def _kind_slug(device) -> str:
    if device.platform == "cpu":
        return "cpu"
    kind = str(device.device_kind).lower()
    match = re.search(r"\b([a-z]\d{2,4}[a-z]?)\b", kind.replace("nvidia", " "))
    if match and device.platform in ("gpu", "cuda", "rocm"):
        return match.group(1)  # "NVIDIA H100 80GB HBM3" -> "h100"
    return re.sub(r"[^a-z0-9]+", "_", kind).strip("_") or device.platform


COMMIT_ENV = "JAXLOCO_GIT_COMMIT"
"""Environment variable naming the commit where the source tree is not a git checkout."""


def _git_commit() -> tuple[str | None, bool | None]:
    """(commit, has uncommitted changes) of the source tree jaxloco runs from, if known."""
    if os.environ.get(COMMIT_ENV):
        return os.environ[COMMIT_ENV], None
    for here in (Path(__file__).resolve().parent, Path.cwd()):
        found = _git_commit_of(here)
        if found[0] is not None:
            return found
    return None, None


def _git_commit_of(here: Path) -> tuple[str | None, bool | None]:
    try:
        rev = subprocess.run(
            ["git", "-C", str(here), "rev-parse", "HEAD"],
            capture_output=True,
            text=True,
            timeout=10,
        )
        if rev.returncode != 0:
            return None, None
        status = subprocess.run(
            ["git", "-C", str(here), "status", "--porcelain", "--untracked-files=no"],
            capture_output=True,
            text=True,
            timeout=10,
        )
    except (OSError, subprocess.SubprocessError):
        return None, None
    return rev.stdout.strip(), bool(status.stdout.strip()) if status.returncode == 0 else None


def package_versions() -> dict[str, str]:
    """Versions of the installed distributions a result depends on."""
    out = {}
    for name in _VERSIONED:
        try:
            out[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            continue
    return out


def run_info() -> dict:
    """The header of every result JSON.

    Returns:
        ``backend``, ``device`` (the device kind), ``device_slug`` (see
        :func:`device_slug`), ``n_devices``, ``host``, ``jax`` (version), ``date`` (UTC, ISO
        8601), ``git_commit`` and ``git_dirty`` (``None`` where unknown: outside a git
        checkout, unless ``$JAXLOCO_GIT_COMMIT`` names the commit) and
        ``versions`` (:func:`package_versions`).
    """
    commit, dirty = _git_commit()
    return {
        "backend": jax.default_backend(),
        "device": str(jax.devices()[0].device_kind),
        "device_slug": device_slug(),
        "n_devices": jax.device_count(),
        "host": platform.node(),
        "jax": jax.__version__,
        "date": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "git_commit": commit,
        "git_dirty": dirty,
        "versions": package_versions(),
    }


def results_path(
    benchmark: str, device: str | None = None, root: str | os.PathLike | None = None
) -> Path:
    """Where the result of ``benchmark`` on ``device`` goes: ``<root>/<benchmark>/<device>.json``.

    Args:
        benchmark: the benchmark's name, usually its script's (``"bench_vhip"``); letters,
            digits, ``_`` and ``-``.
        device: the device slug; defaults to :func:`device_slug` of this process.
        root: the results folder; defaults to ``$JAXLOCO_RESULTS`` or, unset,
            ``experiments/results`` (relative to the working directory: the repository root).

    Returns:
        The ``.json`` path (its folder is not created); the plot goes beside it with
        ``.with_suffix(".png")``.
    """
    for what, value in (("benchmark", benchmark), ("device", device)):
        if value is not None and not re.fullmatch(r"[A-Za-z0-9_\-]+", value):
            raise ValueError(f"results_path: {what} must be a plain name, got {value!r}")
    root = Path(root if root is not None else os.environ.get(RESULTS_ENV, "experiments/results"))
    return root / benchmark / f"{device or device_slug()}.json"
