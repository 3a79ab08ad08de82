"""Footholds of a contact sequence: the foothold LPs and SCIP's global foothold check.

A contact sequence ``seq`` ``(P, J)`` (region index or ``SWING`` per piece and contact)
fixes which region each foothold lies in. The constraints of the MINLP (5.4) that involve
the footholds alone (polygons (5.4.5), steps of at most ``delta_r_max`` per coordinate
(5.4.7), the cross-over rule, the minimum inter-contact distance) are a projection of the
fixed-sequence problem: a sequence without footholds that satisfy them is infeasible for
the MINLP. :func:`foothold_margin` solves the linear ones as one LP;
:func:`footholds_global` adds the nonconvex distance and lets SCIP prove infeasibility.
"""

from __future__ import annotations

import numpy as np
import pyscipopt as scip
from scipy.optimize import linprog

from .regions import SWING, bounds_box, local_vertices
from .scenario import Scenario


def footholds_feasible(scenario: Scenario, seq: np.ndarray, contacts=None) -> bool:
    """Whether :func:`foothold_margin` is nonnegative (an LP feasibility check)."""
    return foothold_margin(scenario, seq, contacts=contacts) >= 0.0


def _foothold_columns(scenario: Scenario, seq: np.ndarray, contacts, extra: int = 0):
    """Footholds of ``seq`` as affine maps of LP columns (shared by the foothold filters).

    Returns ``(ref, cols, affine)``: ``ref[i, j]`` is ``(region or None or "free", column
    offset or fixed point)``, ``cols`` the number of columns (``extra`` trailing ones
    included) and ``affine(ref[i, j])`` the world point as ``(M (3, cols), m (3,))``.
    """
    n_p, n_c = seq.shape
    cols = 0
    ref = np.empty((n_p, n_c), dtype=object)
    for j, ct in enumerate(scenario.contacts[c] for c in contacts):
        for i in range(n_p):
            k = seq[i, j]
            if i == 0 and ct.region is not None:
                ref[i, j] = (None, ct.position)
            elif i > 0 and k != SWING:
                ref[i, j] = ref[i - 1, j]
            else:
                land = k if k != SWING else (seq[i + 1, j] if i + 1 < n_p else SWING)
                if land == SWING:
                    ref[i, j] = ("free", cols)
                    cols += 3
                else:
                    ref[i, j] = (land, cols)
                    cols += 2
    n_free = cols
    cols += extra

    def affine(rf):
        mm, off = np.zeros((3, cols)), np.zeros(3)
        kind, val = rf
        if kind is None:
            off = np.asarray(val, float)
        elif kind == "free":
            mm[:, val : val + 3] = np.eye(3)
        else:
            rg = scenario.regions[kind]
            mm[:, val : val + 2] = rg.rotation[:, :2]
            off = rg.translation.copy()
        return mm, off

    return ref, n_free, cols, affine


def foothold_margin(scenario: Scenario, seq: np.ndarray, cap: float = 0.1, contacts=None) -> float:
    """Largest slack ``t <= cap`` with which footholds satisfy the linear foothold rules.

    One LP over the footholds of ``seq``: every foothold in its region's polygon, each
    step within ``delta_r_max - t`` per coordinate of the previous foothold (5.4.7 /
    problem.jl Δr), and the cross-over rule with margin ``t`` at every piece after the
    first. ``t < 0`` (returned as ``-inf``) means no footholds exist: the sequence is
    infeasible for the MINLP. ``contacts`` names the contact of each column of
    ``seq`` (default: all, in order); the cross-over rule needs both of its contacts.
    """
    prm = scenario.parameters
    n_p, n_c = seq.shape
    contacts = list(range(len(scenario.contacts))) if contacts is None else list(contacts)
    ref, tcol, cols, affine = _foothold_columns(scenario, seq, contacts, extra=1)
    if tcol == 0:
        return cap

    a_ub, b_ub = [], []
    seen = set()
    for j in range(n_c):
        for i in range(n_p):
            kind, val = ref[i, j]
            if kind not in (None, "free") and (kind, val) not in seen:
                seen.add((kind, val))
                rg = scenario.regions[kind]
                for h in range(len(rg.b)):
                    row = np.zeros(cols)
                    row[val : val + 2] = rg.A[h]
                    a_ub.append(row)
                    b_ub.append(rg.b[h])
            if i > 0 and seq[i, j] == SWING:
                m1, o1 = affine(ref[i, j])
                m0, o0 = affine(ref[i - 1, j])
                for a in range(3):
                    a_ub.append(m1[a] - m0[a])
                    a_ub[-1][tcol] = 1.0
                    b_ub.append(prm["delta_r_max"] - (o1[a] - o0[a]))
                    a_ub.append(m0[a] - m1[a])
                    a_ub[-1][tcol] = 1.0
                    b_ub.append(prm["delta_r_max"] + (o1[a] - o0[a]))
    cross = scenario.crossover
    if cross is not None and all(c in contacts for c in cross["contacts"]):
        ja, jb = (contacts.index(c) for c in cross["contacts"])
        e = np.asarray(cross["axis"], float)
        for i in range(1, n_p):
            ma, oa = affine(ref[i, ja])
            mb, ob = affine(ref[i, jb])
            a_ub.append(-(e @ (ma - mb)))
            a_ub[-1][tcol] = 1.0
            b_ub.append(-(scenario.crossover["min"] - e @ (oa - ob)))
    if not a_ub:
        return cap
    cost = np.zeros(cols)
    cost[tcol] = -1.0
    bounds = [(None, None)] * (cols - 1) + [(None, cap)]
    res = linprog(cost, A_ub=np.array(a_ub), b_ub=np.array(b_ub), bounds=bounds, method="highs")
    return float(res.x[tcol]) if res.status == 0 else -np.inf


def footholds_global(scenario: Scenario, seq: np.ndarray, target=None, time_limit: float = 2.0):
    """Footholds of ``seq`` under every foothold-only constraint, solved globally by SCIP.

    The constraints of the MINLP with ``z`` fixed that involve only the footholds: polygons
    (5.4.5), the world box, steps within ``delta_r_max`` per coordinate, the cross-over rule
    and the nonconvex minimum inter-contact distance ``|r_a - r_b| >= d_min`` at every piece
    after the first. SCIP's spatial branch and bound proves infeasibility, so a ``None``
    return means the sequence has no feasible point in the MINLP; it is not a relaxation
    of anything beyond dropping the other variables (a projection).

    Args:
        scenario: the planning problem.
        seq: the contact sequence ``(P, J)``.
        target: footholds ``(P, J, 3)`` to stay near (squared distance minimised), e.g. the
            walking-like guess of the sequence NLPs' ``initial_guess``; ``None``: any point.
        time_limit: SCIP's limit (s).

    Returns:
        ``(feasible, r)``: ``feasible`` is False only when SCIP proved infeasibility (a time
        limit counts as feasible); ``r`` the footholds ``(P, J, 3)`` found (or ``None``).
    """
    prm = scenario.parameters
    n_p, n_c = seq.shape
    ref, cols, _, _ = _foothold_columns(scenario, seq, list(range(n_c)))
    if cols == 0:
        return True, None
    r_lo, r_hi = bounds_box(scenario)
    m = scip.Model()
    m.hideOutput()
    m.setParam("limits/time", float(time_limit))
    m.setParam("parallel/maxnthreads", 1)
    xs = {}

    def point(rf):
        kind, val = rf
        if kind is None:
            return [float(x) for x in val]
        if kind == "free":
            if val not in xs:
                xs[val] = [m.addVar(lb=r_lo[a], ub=r_hi[a]) for a in range(3)]
            return xs[val]
        rg = scenario.regions[kind]
        if val not in xs:
            v = local_vertices(rg)
            u = [m.addVar(lb=v.min(0)[a], ub=v.max(0)[a]) for a in range(2)]
            for h in range(len(rg.b)):
                m.addCons(rg.A[h][0] * u[0] + rg.A[h][1] * u[1] <= float(rg.b[h]))
            w = [m.addVar(lb=r_lo[a], ub=r_hi[a]) for a in range(3)]  # world point, in the box
            for a in range(3):
                rot = rg.rotation[a]
                m.addCons(w[a] == rot[0] * u[0] + rot[1] * u[1] + float(rg.translation[a]))
            xs[val] = w
        return xs[val]

    pts = np.empty((n_p, n_c), dtype=object)
    for j in range(n_c):
        for i in range(n_p):
            pts[i, j] = point(ref[i, j])
            if i > 0 and seq[i, j] == SWING:
                for a in range(3):
                    dr = pts[i, j][a] - pts[i - 1, j][a]
                    if not isinstance(dr, float):
                        m.addCons(dr <= prm["delta_r_max"])
                        m.addCons(dr >= -prm["delta_r_max"])
    d_min = prm["min_inter_contact_distance"]
    cross = scenario.crossover
    for i in range(1, n_p):
        for j1 in range(n_c):
            for j2 in range(j1 + 1, n_c):
                d = [pts[i, j1][a] - pts[i, j2][a] for a in range(3)]
                if all(isinstance(x, float) for x in d):
                    continue
                m.addCons(sum(x * x for x in d) >= d_min**2)
        if cross is not None:
            ja, jb = cross["contacts"]
            e = cross["axis"]
            expr = sum(e[a] * (pts[i, ja][a] - pts[i, jb][a]) for a in range(3) if e[a])
            if not isinstance(expr, float):
                m.addCons(expr >= cross["min"])
    if target is not None:
        # nearest footholds to the target (squared distance, epigraph form)
        obj = m.addVar(lb=0.0, ub=None)
        m.addCons(
            obj
            >= sum(
                (x - float(target[i, j, a])) * (x - float(target[i, j, a]))
                for i in range(n_p)
                for j in range(n_c)
                for a, x in enumerate(pts[i, j])
                if not isinstance(x, float) and (i == 0 or seq[i, j] == SWING)
            )
        )
        m.setObjective(obj)
        m.setParam("limits/gap", 1e-2)
    m.optimize()
    if m.getStatus() == "infeasible":
        return False, None
    if m.getNSols() == 0:
        return True, None
    sol = m.getBestSol()
    r = np.array(
        [
            [[x if isinstance(x, float) else sol[x] for x in pts[i, j]] for j in range(n_c)]
            for i in range(n_p)
        ]
    )
    return True, r


__all__ = ["foothold_margin", "footholds_feasible", "footholds_global"]
