"""Points of the fixed-sequence NLPs in the MINLP's terms (thesis 5.4 with ``z`` fixed).

The walking-like start shared by both NLP builders (footholds at the region centres shifted
to the contact's side, the CoM through the foothold midpoints, forces shared by the
stance contacts), the rows of a piece's CoM dynamics, and the map from an NLP point back to
every variable of the MINLP, which SCIP then checks on the original model.
"""

from __future__ import annotations

import numpy as np

from jaxloco import bezier

from .regions import SWING, local_vertices


def piece_dynamics(c, forces, g, dtsq):
    """A piece's CoM derivatives and its dynamics rows (5.4.4), ``c'' - (g + ftot) dt^2``.

    Args:
      c: the piece's CoM control points, ``(4, 3)`` (numbers or CasADi expressions).
      forces: its contacts' force control points, each ``(2, 3)``.
      g: gravity, ``(3,)``.
      dtsq: the piece's squared duration.

    Returns:
      ``(c1, c2, ftot, rows)``: the Bezier derivatives of ``c`` (of duration-scaled time), the
      total force and the six rows (per force control point and axis) that are zero on
      the dynamics.
    """
    c1 = bezier.derivative(c)
    c2 = bezier.derivative(c1)
    ftot = sum(forces)
    rows = [c2[l, a] - (float(g[a]) + ftot[l, a]) * dtsq for l in range(2) for a in range(3)]
    return c1, c2, ftot, rows


def guess_footholds(sc, seq: np.ndarray, lateral: float = 0.15, footholds=None):
    """Walking-like footholds of ``seq``: region centres shifted to the contact's side.

    Returns ``(r, new)``: world footholds ``(P, J, 3)`` (one per stance segment, copied over
    the segment; a swing piece holds its landing foothold) and ``new[i, j]``, the local
    coordinates ``(2,)`` of each free foothold (``None`` where the foothold is inherited
    or fixed by the initial condition). ``footholds`` (world ``(P, J, 3)``) overrides the
    centres where given.
    """
    n_p, n_c = seq.shape
    r = np.zeros((n_p, n_c, 3))
    new = np.full((n_p, n_c), None, dtype=object)
    d = sc.regions[sc.final_regions[0] or 0].translation - sc.com0
    d[2] = 0
    d /= max(np.linalg.norm(d), 1e-9)
    lat = np.array([-d[1], d[0], 0.0])
    for j, ct in enumerate(sc.contacts):
        for i in range(n_p):
            k = seq[i, j]
            if i == 0 and ct.region is not None:
                r[i, j] = ct.position
                continue
            if i > 0 and k != SWING:
                r[i, j] = r[i - 1, j]
                continue
            k = k if k != SWING else seq[i + 1, j]
            rg = sc.regions[k]
            side = (ct.position - sc.com0) @ lat
            target = rg.translation + np.sign(side) * lateral * lat
            vl = local_vertices(rg)
            if footholds is not None:
                loc = rg.to_local(footholds[i, j])[:2]
            else:
                loc = np.clip(rg.to_local(target)[:2], vl.min(0) + 0.01, vl.max(0) - 0.01)
            new[i, j] = loc
            r[i, j] = rg.to_world(loc)
    return r, new


def walking_guess(problem, seq: np.ndarray, r: np.ndarray, height: float, dt0: float):
    """CoM through the foothold midpoints (Catmull-Rom), forces shared by the stance feet.

    Returns ``(dts (P,), com (P, 4, 3), fbar (P, J, 2, 3), cop_local (P, J, 2))``: the
    durations, CoM control points, local-frame force control points (gravity plus the
    guess's acceleration split evenly, normal part clamped at zero) and the local CoP,
    at the foothold, for every stance contact (zeros elsewhere).
    """
    sc = problem.scenario
    n_p, n_c = seq.shape
    mid = r.mean(axis=1) + np.array([0, 0, height])
    b = np.array([sc.com0] + [(mid[i] + mid[i + 1]) / 2 for i in range(n_p - 1)] + [mid[-1]])
    if problem.timing == "variable":
        dts = np.full(n_p, dt0)
    else:
        dts = np.array([float(x) for x in problem.dt])
    t = np.concatenate([[0], np.cumsum(dts)])
    vel = np.zeros_like(b)
    for n in range(1, n_p):
        vel[n] = (b[n + 1] - b[n - 1]) / (t[n + 1] - t[n - 1])
    vel[0] = sc.comd0
    com = np.zeros((n_p, 4, 3))
    fbar = np.zeros((n_p, n_c, 2, 3))
    cop = np.zeros((n_p, n_c, 2))
    for i in range(n_p):
        com[i] = [b[i], b[i] + vel[i] * dts[i] / 3, b[i + 1] - vel[i + 1] * dts[i] / 3, b[i + 1]]
        ftot = bezier.derivative(bezier.derivative(com[i])) / dts[i] ** 2 - sc.gravity
        st = [j for j in range(n_c) if seq[i, j] != SWING]
        for j in st:
            rg = sc.regions[seq[i, j]]
            fbar[i, j] = (ftot / len(st)) @ rg.rotation
            fbar[i, j, :, 2] = np.maximum(fbar[i, j, :, 2], 0.0)
            cop[i, j] = rg.to_local(r[i, j])[:2]
    return dts, com, fbar, cop


def minlp_values(problem, seq, dt, cv, rv, pv, fv) -> dict:
    """Values of every variable of the MINLP (``problem.model``) at a fixed-sequence point.

    ``dt (P,)``, ``cv (P, 4, 3)``, ``rv (P, J, 3)``, ``pv (P, J, 4, 3)``, ``fv (P, J, 2, 3)``
    are the NLP's world-frame values; the binaries come from ``seq``, the slack and
    auxiliary variables are computed, and the inactive regions' local variables are
    projected into their boxes.
    """
    prob, sc = problem, problem.scenario
    n_p, n_c = seq.shape
    n_e = len(sc.regions)
    vals = {}

    def put(sym_arr, num):
        for idx in np.ndindex(*np.shape(sym_arr)):
            v = sym_arr[idx]
            if not isinstance(v, float | int):
                vals[v.name] = float(num[idx])

    if prob.timing == "variable":
        put(prob.dt, dt)
        put(prob.dtsq, dt * dt)
    z = np.zeros(prob.z.shape)
    for i in range(n_p):
        for j in range(n_c):
            if seq[i, j] != SWING:
                z[i, j, seq[i, j]] = 1.0
    put(prob.z, z)
    put(prob.c, cv)
    put(prob.r, rv)
    put(prob.p, pv)
    put(prob.f, fv)
    names = {v.name: v for v in prob.model.getVars()}
    for i in range(n_p):
        for l in range(2):
            for a in range(3):
                vals[f"ftot[{i},{l},{a}]"] = float(fv[i, :, l, a].sum())
        for j in range(n_c):
            if i > 0:
                for k in range(n_e):
                    key = f"s[{i},{j}][{k}]"
                    if key in names:
                        vals[key] = abs(z[i, j, k] - z[i - 1, j, k])
            for k, rg in enumerate(sc.regions):
                active = z[i, j, k] > 0.5
                fb = fv[i, j] @ rg.rotation if active else np.zeros((2, 3))
                for l in range(2):
                    for a in range(3):
                        vals[f"fbar{k}[{i},{j},{l},{a}]"] = float(fb[l, a])
                for a, x in enumerate(rg.to_local(rv[i, j])[:2]):
                    nm = f"rbar{k}[{i},{j},{a}]"
                    v = names[nm]
                    vals[nm] = float(np.clip(x, v.getLbOriginal(), v.getUbOriginal()))
                for l in range(4):
                    for a, x in enumerate(rg.to_local(pv[i, j, l])[:2]):
                        nm = f"pbar{k}[{i},{j},{l},{a}]"
                        v = names[nm]
                        vals[nm] = float(np.clip(x, v.getLbOriginal(), v.getUbOriginal()))
    return vals


__all__ = ["guess_footholds", "minlp_values", "piece_dynamics", "walking_guess"]
