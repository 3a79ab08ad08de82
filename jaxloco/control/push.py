"""Push recovery without stepping: the LIP bound on a rejected pelvis push (thesis 2.2, 3.4).

A push ``F`` for ``D`` seconds moves the ICP; the LIP rejects it without a step iff the ICP
stays inside the support polygon with the CoP held at its edge.
"""

from __future__ import annotations

import numpy as np


def lip_max_impulse(distance, omega, mass, duration):
    """Largest push impulse the LIP rejects without stepping (ICP stays in the polygon).

    With the CoP held at the polygon edge a distance ``d`` from the initial ICP in the push
    direction and a constant push force ``F`` for ``D`` seconds, the ICP error
    ``e = xi - p`` obeys ``e_dot = omega e + F / (m omega)`` (from (2.16) with the push), so
    ``e(D) <= 0`` iff ``F D <= m omega^2 d D e^{omega D} / (e^{omega D} - 1)``; for
    ``D -> 0`` this is ``m omega d``.

    Args:
      distance: ICP-to-edge distance in the push direction, m (broadcasts).
      omega: ``sqrt(g / z0)``, 1/s.
      mass: kg.
      duration: push duration ``D``, s.

    Returns:
      Maximum impulse, N s.
    """
    wD = np.asarray(omega * np.asarray(duration, float))
    factor = np.where(wD > 1e-9, wD * np.exp(wD) / np.expm1(np.maximum(wD, 1e-9)), 1.0)
    return mass * omega * np.asarray(distance) * factor


def edge_distance(origin, direction, lo, hi):
    """Distance from ``origin`` (inside) to the boundary of the box ``[lo, hi]`` along unit
    ``direction``; ``(..., 2)`` arrays."""
    direction = np.asarray(direction, float)
    with np.errstate(divide="ignore", invalid="ignore"):
        t_hi = np.where(direction > 1e-12, (hi - origin) / direction, np.inf)
        t_lo = np.where(direction < -1e-12, (lo - origin) / direction, np.inf)
    return np.min(np.minimum(t_hi, t_lo), axis=-1)
