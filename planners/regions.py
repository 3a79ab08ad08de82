"""Region geometry shared by the MINLP model and the contact-sequence search (thesis 5.2.2).

The world box that holds every region, the regions' local vertices (cached: a polygon is
recomputed from ``A x <= b`` on every access of :attr:`Region.vertices_local`), the least
infinity-norm distance between two region polygons, and the step graph it implies: a
contact that leaves region ``k1`` lands in ``k2`` after one swing piece only if the two
are at most ``delta_r_max`` apart (5.4.7).
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import linprog

from .scenario import Region, Scenario

SWING = -1  # region index of a contact in swing (no region) in a contact sequence (P, J)
STEP_MARGIN = 1e-6  # m: distances within this of delta_r_max count as a possible step

_VERTS: dict = {}


def local_vertices(region: Region) -> np.ndarray:
    """``region.vertices_local`` (counter-clockwise, (n, 2)), cached by the polygon's data."""
    key = (region.A.tobytes(), region.b.tobytes())
    if key not in _VERTS:
        _VERTS[key] = region.vertices_local
    return _VERTS[key]


def bounds_box(scenario: Scenario) -> tuple[np.ndarray, np.ndarray]:
    """World box ``(lo (3,), hi (3,))`` of all region vertices: the bounds of ``r`` (5.4.8)."""
    verts = np.concatenate([r.vertices_world for r in scenario.regions])
    return verts.min(axis=0), verts.max(axis=0)


def region_inf_distances(scenario: Scenario) -> np.ndarray:
    """``D[k1, k2]``: least infinity-norm distance between the world polygons P_k1 and P_k2.

    A small LP per pair: min t s.t. |T_k1(u1) - T_k2(u2)| <= t, A_k u_k <= b_k.
    """
    regs = scenario.regions
    n_e = len(regs)
    out = np.zeros((n_e, n_e))
    for k1 in range(n_e):
        for k2 in range(k1 + 1, n_e):
            r1, r2 = regs[k1], regs[k2]
            # x = (u1 (2), u2 (2), t)
            diff = np.hstack([r1.rotation[:, :2], -r2.rotation[:, :2]])  # (3, 4)
            off = r1.translation - r2.translation
            a_ub = np.vstack(
                [
                    np.hstack([diff, -np.ones((3, 1))]),
                    np.hstack([-diff, -np.ones((3, 1))]),
                    np.hstack([r1.A, np.zeros((len(r1.b), 3))]),
                    np.hstack([np.zeros((len(r2.b), 2)), r2.A, np.zeros((len(r2.b), 1))]),
                ]
            )
            b_ub = np.concatenate([-off, off, r1.b, r2.b])
            res = linprog(
                np.r_[0, 0, 0, 0, 1.0],
                A_ub=a_ub,
                b_ub=b_ub,
                bounds=[(None, None)] * 5,
                method="highs",
            )
            out[k1, k2] = out[k2, k1] = res.fun if res.status == 0 else 0.0
    return out


def step_graph(scenario: Scenario) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Which regions one step connects, and how many steps apart the regions are.

    Returns:
        ``(dist, step_ok, hops)``: the (K, K) distances of :func:`region_inf_distances`,
        ``step_ok[k1, k2]`` (one step of at most ``delta_r_max`` per coordinate reaches
        ``k2`` from ``k1``) and ``hops[k1, k2]``, the fewest steps (``inf``: unreachable),
        by breadth-first search on ``step_ok``.
    """
    dist = region_inf_distances(scenario)
    step_ok = dist <= scenario.parameters["delta_r_max"] + STEP_MARGIN
    n_e = len(scenario.regions)
    hops = np.full((n_e, n_e), np.inf)
    for k in range(n_e):
        hops[k, k], frontier = 0, [k]
        while frontier:
            nxt = []
            for a in frontier:
                for b in range(n_e):
                    if step_ok[a, b] and not np.isfinite(hops[k, b]):
                        hops[k, b] = hops[k, a] + 1
                        nxt.append(b)
            frontier = nxt
    return dist, step_ok, hops


__all__ = [
    "STEP_MARGIN",
    "SWING",
    "bounds_box",
    "local_vertices",
    "region_inf_distances",
    "step_graph",
]
