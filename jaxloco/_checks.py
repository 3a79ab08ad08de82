"""Input validation shared by the public entry points.

Shape checks use static shapes only, so they run under ``jit``, ``vmap`` and ``grad`` too.
Value checks (finite, positive) need values and run on concrete (host) arrays only; under
``jit`` the arrays are tracers and those checks are skipped, so jitted code reports
problems through status fields instead (see DESIGN.md, "Errors").

The broadcasting rule of the reduced models (:mod:`jaxloco.lip`, :mod:`jaxloco.vhip`):
batch axes in front, physical axes last. The *points* of a call (states, positions, shaped
``(..., n)``) broadcast against each other by NumPy's rules over their batch axes
``shape[:-1]``; their broadcast is the call's batch shape (:func:`batch_shape`). Every
*parameter* (a per-world scalar such as ``omega`` or ``g``) must broadcast to that batch
shape without adding or enlarging an axis (:func:`check_param`): ``()``, ``(n,)`` or
``(n, 1)`` are per-world parameters for points ``(m, n, 2)``, but ``(n, 1)`` against points
``(n, 2)`` is refused (it would make an ``(n, n)`` grid).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np


def is_concrete(x) -> bool:
    """True when ``x`` holds values (not a tracer inside jit/vmap/grad)."""
    return not isinstance(x, jax.core.Tracer)


def check_trailing(x, n: int, name: str) -> jax.Array:
    """Return ``x`` as an array, raising ``ValueError`` unless its last axis has size ``n``
    and (when concrete) all entries are finite."""
    x = jnp.asarray(x)
    if x.ndim == 0 or x.shape[-1] != n:
        raise ValueError(f"{name} must have shape (..., {n}); got shape {tuple(x.shape)}")
    check_finite(x, name)
    return x


def check_finite(x, name: str) -> jax.Array:
    """Raise ``ValueError`` if a concrete ``x`` holds NaN or Inf."""
    x = jnp.asarray(x)
    if is_concrete(x) and not bool(np.all(np.isfinite(np.asarray(x)))):
        raise ValueError(f"{name} must be finite; got non-finite values")
    return x


def check_positive(x, name: str) -> jax.Array:
    """Raise ``ValueError`` unless a concrete ``x`` is finite and strictly positive."""
    x = check_finite(x, name)
    if is_concrete(x) and not bool(np.all(np.asarray(x) > 0)):
        raise ValueError(f"{name} must be > 0; got {np.asarray(x)!r}")
    return x


def check_nonnegative(x, name: str) -> jax.Array:
    """Raise ``ValueError`` unless a concrete ``x`` is finite and ``>= 0``."""
    x = check_finite(x, name)
    if is_concrete(x) and not bool(np.all(np.asarray(x) >= 0)):
        raise ValueError(f"{name} must be >= 0; got {np.asarray(x)!r}")
    return x


def batch_shape(*points: tuple[str, jax.Array, int]) -> tuple[int, ...]:
    """The broadcast batch shape of a call's points.

    Args:
      *points: ``(name, array, core)`` triples; ``array.shape[:-core]`` (the whole shape for
        ``core = 0``) is that array's batch shape.

    Returns:
      The NumPy broadcast of the batch shapes. Raises ``ValueError`` naming every shape when
      they do not broadcast.
    """
    shapes = []
    for name, x, core in points:
        shape = tuple(jnp.shape(x))
        if len(shape) < core:
            raise ValueError(f"{name} needs at least {core} axes; got shape {shape}")
        shapes.append(shape[: len(shape) - core])
    try:
        return tuple(np.broadcast_shapes(*shapes))
    except ValueError:
        got = ", ".join(f"{name} {tuple(jnp.shape(x))}" for name, x, _ in points)
        raise ValueError(
            f"batch shapes do not broadcast (batch axes in front, physical axes last): {got}"
        ) from None


def check_param(
    x, name: str, batch: tuple[int, ...], sign: str | None = None, core: int = 0
) -> jax.Array:
    """Return ``x`` as an array after checking it is a per-world parameter of ``batch``.

    Args:
      x: the parameter.
      name: its name in error messages.
      batch: the call's batch shape (:func:`batch_shape`).
      sign: ``None`` (finite), ``"positive"`` (> 0) or ``"nonnegative"`` (>= 0); value
        checks run on concrete arrays only.
      core: trailing axes of ``x`` that are not batch axes (a per-world vector: 1).

    Raises ``ValueError`` unless ``x.shape[:-core]`` broadcasts to ``batch`` without adding
    or enlarging an axis, or when a concrete ``x`` fails the value check.
    """
    x = jnp.asarray(x)
    own = x.shape[: x.ndim - core]
    try:
        fits = x.ndim >= core and np.broadcast_shapes(batch, own) == tuple(batch)
    except ValueError:
        fits = False
    if not fits:
        raise ValueError(
            f"{name} of shape {tuple(x.shape)} must broadcast to the batch shape "
            f"{tuple(batch)} of the points without adding an axis"
        )
    if sign == "positive":
        return check_positive(x, name)
    if sign == "nonnegative":
        return check_nonnegative(x, name)
    return check_finite(x, name)
