"""Fixed-step Runge-Kutta integration shared by the models, plants and environments.

``rk4_step`` is the one classical RK4 step of the project; models build their steppers on it
(:func:`jaxloco.vhip.held_input_step`, the LIP stance of :mod:`jaxloco.lip`) so that every
fixed-step integration of a reduced model is the same code. The VHIP's Sundman-rescaled step
(:func:`jaxloco.vhip.sundman_rk4_step`) is RK4 in a rescaled time with a truncated last step
and stays with the model.
"""

from __future__ import annotations

from collections.abc import Callable

import jax
from jax import lax


def _axpy(a, x, y):
    return jax.tree.map(lambda xi, yi: yi + a * xi, x, y)


def rk4_step(f: Callable, x, h):
    """One classical RK4 step of ``x' = f(x)`` for a pytree state ``x``.

    ``x + h/6 (k1 + 2 k2 + 2 k3 + k4)`` with ``k1 = f(x)``, ``k2 = f(x + h/2 k1)``,
    ``k3 = f(x + h/2 k2)``, ``k4 = f(x + h k3)``; ``h`` broadcasts against every leaf.
    """
    k1 = f(x)
    k2 = f(_axpy(0.5 * h, k1, x))
    k3 = f(_axpy(0.5 * h, k2, x))
    k4 = f(_axpy(h, k3, x))
    return jax.tree.map(
        lambda xi, a, b, c, d: xi + h / 6.0 * (a + 2.0 * b + 2.0 * c + d), x, k1, k2, k3, k4
    )


def rk4(f: Callable, x, h, n_steps: int, unroll: int = 1):
    """``n_steps`` fixed RK4 steps of size ``h`` (a ``lax.scan``); returns the final state."""
    if int(n_steps) < 1:
        raise ValueError(f"n_steps must be >= 1; got {n_steps}")

    def body(y, _):
        return rk4_step(f, y, h), None

    return lax.scan(body, x, None, length=int(n_steps), unroll=unroll)[0]


__all__ = ["rk4", "rk4_step"]
