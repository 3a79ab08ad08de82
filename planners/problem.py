"""The MINLP of thesis 5.4 in PySCIPOpt: piecewise-Bézier centroidal trajectory planning.

Decision variables per piece ``i`` (5.4.1): durations ``dt[i]`` and ``dtsq[i] = dt[i]^2``
(variable timing), contact indicators ``z[i, j, k]``, CoM control points ``c[i]`` (cubic),
contact forces ``f[i, j]`` (linear, world) and ``fbar[i, j, k]`` (region frames), their sum
``ftot[i]`` (the slack trajectory of 5.4.4), contact reference points ``r[i, j]`` and
``rbar[i, j, k]``, CoPs ``p[i, j]`` (cubic) and ``pbar[i, j, k]``. Constraints follow
5.4.2-5.4.8 and the thesis's code (``tkoolen/CentroidalTrajOpt.jl``, ``src/problem.jl``).

Two formulations share that model:

* ``"thesis"``: as in the thesis, a single big-M ``M_r`` for the region constraints.
* ``"tight"`` (default): the same feasible set, with per-region, per-coordinate big-M
  values computed from the variable bounds (the smallest valid ones), CoM bounds
  tightened by the kinematic limits they imply, world-force bounds implied by the
  friction cones, and contact-indicator cuts implied by the step length. It only removes
  slack from the relaxation; no constraint is weakened.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import pyscipopt as scip

from jaxloco import bezier

from .regions import STEP_MARGIN, bounds_box, step_graph
from .scenario import Region, Scenario

C_DEGREE, F_DEGREE, P_DEGREE = 3, 1, 3


class PlanningError(ValueError):
    """The solver found no feasible plan (infeasible scenario, or a limit was hit)."""


@dataclass
class Problem:
    """A built SCIP model and the variable arrays needed to read a plan back."""

    model: object
    scenario: Scenario
    timing: str
    formulation: str
    dt: np.ndarray  # (P,) variables or floats
    dtsq: np.ndarray
    z: np.ndarray  # (P, J, K)
    c: np.ndarray  # (P, 4, 3)
    f: np.ndarray  # (P, J, 2, 3)
    p: np.ndarray  # (P, J, 4, 3)
    r: np.ndarray  # (P, J, 3)
    build_time_s: float = 0.0


def _vars(model, name: str, shape, lb, ub, vtype: str = "C") -> np.ndarray:
    lb = np.broadcast_to(np.asarray(lb, dtype=float), shape)
    ub = np.broadcast_to(np.asarray(ub, dtype=float), shape)
    out = np.empty(shape, dtype=object)
    for idx in np.ndindex(*shape):
        tag = ",".join(map(str, idx))
        out[idx] = model.addVar(f"{name}[{tag}]", vtype=vtype, lb=float(lb[idx]), ub=float(ub[idx]))
    return out


def build(
    scenario: Scenario,
    timing: str = "variable",
    durations=None,
    formulation: str = "tight",
    model=None,
    torque_balance: bool = True,
) -> Problem:
    """Build the MINLP of 5.4 for ``scenario``.

    Args:
        scenario: the planning problem.
        timing: ``"variable"`` (``dt`` in ``[min_dt, max_dt]`` are variables, 5.4.2) or
            ``"fixed"`` (``durations`` are data).
        durations: (num_pieces,) piece durations for fixed timing; defaults to the
            scenario's ``fixed_durations``.
        formulation: ``"tight"`` or ``"thesis"`` (see the module docstring).
        model: an existing ``pyscipopt.Model`` to add to (a new one by default).
        torque_balance: include (5.3); ``False`` builds a relaxation (warm start only).

    Returns:
        The :class:`Problem`.
    """
    if timing not in ("variable", "fixed"):
        raise ValueError(f"timing must be 'variable' or 'fixed', got {timing!r}")
    if formulation not in ("tight", "thesis"):
        raise ValueError(f"formulation must be 'tight' or 'thesis', got {formulation!r}")
    t0 = time.perf_counter()
    m = scip.Model(f"jaxloco-{scenario.name}") if model is None else model
    prm = scenario.parameters
    n_p, n_c, n_e = scenario.num_pieces, len(scenario.contacts), len(scenario.regions)
    tight = formulation == "tight"
    g = scenario.gravity
    d_p = prm["max_cop_distance"]
    f_max = prm["max_force"]
    d_c_min, d_c_max = prm["min_com_to_contact_distance"], prm["max_com_to_contact_distance"]
    qsum = scip.quicksum

    # Timing (5.4.2).
    if timing == "fixed":
        durations = scenario.fixed_durations if durations is None else durations
        if durations is None:
            raise ValueError(
                f"fixed timing needs durations: scenario {scenario.name!r} has no "
                "fixed_durations (pass --durations or --durations-from PLAN)"
            )
        durations = np.asarray(durations, dtype=float)
        if (
            durations.shape != (n_p,)
            or not np.all(np.isfinite(durations))
            or np.any(durations <= 0)
        ):
            raise ValueError(f"durations must be {n_p} positive numbers, got {durations.tolist()}")
        dt = durations.astype(object)
        dtsq = (durations**2).astype(object)
    else:
        lo, hi = prm["min_dt"], prm["max_dt"]
        dt = _vars(m, "dt", (n_p,), lo, hi)
        dtsq = _vars(m, "dtsq", (n_p,), lo**2, hi**2)
        for i in range(n_p):
            m.addCons(dtsq[i] == dt[i] * dt[i], name=f"dtsq[{i}]")

    # Bounds (5.4.8).
    r_min, r_max = bounds_box(scenario)
    p_min, p_max = r_min - d_p, r_max + d_p
    c_min = p_min - np.array([prm["com_margin_xy"], prm["com_margin_xy"], -prm["com_margin_z_min"]])
    c_max = p_max + np.array([prm["com_margin_xy"], prm["com_margin_xy"], prm["com_margin_z_max"]])
    if tight:
        # Every CoM control point is within d_c_max of a contact point in the box.
        c_min = np.maximum(c_min, r_min - d_c_max)
        c_max = np.minimum(c_max, r_max + d_c_max)

    z = _vars(m, "z", (n_p, n_c, n_e), 0, 1, "B")
    c = _vars(m, "c", (n_p, C_DEGREE + 1, 3), c_min, c_max)
    r = _vars(m, "r", (n_p, n_c, 3), r_min, r_max)
    p = _vars(m, "p", (n_p, n_c, P_DEGREE + 1, 3), p_min, p_max)
    fbar_lb = np.array([[-rg.mu * f_max, -rg.mu * f_max, 0.0] for rg in scenario.regions])
    fbar_ub = np.array([[rg.mu * f_max, rg.mu * f_max, f_max] for rg in scenario.regions])
    fbar = np.empty((n_p, n_c, n_e, F_DEGREE + 1, 3), dtype=object)
    for k in range(n_e):
        fbar[:, :, k] = _vars(m, f"fbar{k}", (n_p, n_c, F_DEGREE + 1, 3), fbar_lb[k], fbar_ub[k])
    if tight:
        # World force = R_k fbar_k for the single active region: bound by interval arithmetic.
        f_hi = np.max(
            [np.abs(rg.rotation) @ fbar_ub[k] for k, rg in enumerate(scenario.regions)], 0
        )
        f_lo_z = min(_min_world_z(rg, f_max) for rg in scenario.regions)
        f_lb = np.array([-f_hi[0], -f_hi[1], min(0.0, f_lo_z)])
        f_ub = f_hi
    else:
        f_lb, f_ub = -np.inf, np.inf
    f = _vars(m, "f", (n_p, n_c, F_DEGREE + 1, 3), f_lb, f_ub)
    ftot = _vars(m, "ftot", (n_p, F_DEGREE + 1, 3), n_c * np.asarray(f_lb), n_c * np.asarray(f_ub))
    rbar = np.empty((n_p, n_c, n_e, 2), dtype=object)
    pbar = np.empty((n_p, n_c, n_e, P_DEGREE + 1, 2), dtype=object)
    for k, rg in enumerate(scenario.regions):
        v = rg.vertices_local
        rbar[:, :, k] = _vars(m, f"rbar{k}", (n_p, n_c, 2), v.min(0), v.max(0))
        pbar[:, :, k] = _vars(
            m, f"pbar{k}", (n_p, n_c, P_DEGREE + 1, 2), v.min(0) - d_p, v.max(0) + d_p
        )

    def big_m(k: int, lo: np.ndarray, hi: np.ndarray, loc_lo: np.ndarray, loc_hi: np.ndarray):
        """Per-coordinate bounds on ``x - T_k([xbar; 0])`` over the variable boxes."""
        if not tight:
            return np.full(3, prm["big_m"]), np.full(3, prm["big_m"])
        rg = scenario.regions[k]
        rot = rg.rotation[:, :2]
        mid, half = (loc_lo + loc_hi) / 2, (loc_hi - loc_lo) / 2
        w_mid, w_half = rot @ mid + rg.translation, np.abs(rot) @ half
        return hi - (w_mid - w_half), (w_mid + w_half) - lo  # upper, -lower

    z_sum = [[qsum(z[i, j, k] for k in range(n_e)) for j in range(n_c)] for i in range(n_p)]
    for i in range(n_p):
        cp = c[i]
        c1 = bezier.derivative(cp)  # (3, 3) phase derivative
        c2 = bezier.derivative(c1)  # (2, 3)

        # Contact sequence (5.4.5).
        for j in range(n_c):
            if n_e > 1:
                m.addConsSOS1(list(z[i, j]), name=f"sos1[{i},{j}]")
            m.addCons(z_sum[i][j] <= 1, name=f"one_region[{i},{j}]")
            if i == 0:
                k0 = scenario.contacts[j].region
                for k in range(n_e):
                    m.fixVar(z[i, j, k], 1.0 if k == k0 else 0.0)
                for a in range(3):
                    m.fixVar(r[i, j, a], float(scenario.contacts[j].position[a]))
            else:
                s = _vars(m, f"s[{i},{j}]", (n_e,), 0, 1)
                for k in range(n_e):
                    m.addCons(s[k] >= z[i, j, k] - z[i - 1, j, k])
                    m.addCons(s[k] >= z[i - 1, j, k] - z[i, j, k])
                m.addCons(qsum(s) <= 1, name=f"l1[{i},{j}]")
                m.addCons(z_sum[i][j] + z_sum[i - 1][j] >= 1, name=f"no_double_swing[{i},{j}]")
                # r may only move while unassigned (5.4.7 / problem.jl Δr).
                for a in range(3):
                    dr = r[i, j, a] - r[i - 1, j, a]
                    m.addCons(dr <= prm["delta_r_max"] * (1 - z_sum[i][j]))
                    m.addCons(-dr <= prm["delta_r_max"] * (1 - z_sum[i][j]))
            if i == n_p - 1:
                kf = scenario.final_regions[j]
                for k in range(n_e):
                    m.fixVar(z[i, j, k], 1.0 if k == kf else 0.0)
        if not prm["allow_flight"]:
            m.addCons(qsum(z_sum[i]) >= 1, name=f"no_flight[{i}]")

        # Initial and final conditions (5.2.7), continuity (5.4.3).
        if i == 0:
            for a in range(3):
                m.fixVar(cp[0, a], float(scenario.com0[a]))
                m.addCons(c1[0, a] == float(scenario.comd0[a]) * dt[0])
        if i == n_p - 1:
            for a in range(3):
                m.addCons(c1[-1, a] == float(scenario.final_com_velocity[a]) * dt[i])
                m.addCons(c2[-1, a] == float(scenario.final_com_acceleration[a]) * dtsq[i])
        if i > 0:
            c1_prev = bezier.derivative(c[i - 1])
            for a in range(3):
                m.addCons(c[i - 1, -1, a] == cp[0, a], name=f"C0[{i},{a}]")
                m.addCons(c1_prev[-1, a] * dt[i] == c1[0, a] * dt[i - 1], name=f"C1[{i},{a}]")

        # Dynamics (5.4.4): c'' = (g + ftot) dt^2 on control points; ftot = sum_j f_j.
        for l in range(F_DEGREE + 1):
            for a in range(3):
                m.addCons(ftot[i, l, a] == qsum(f[i, j, l, a] for j in range(n_c)))
                m.addCons(c2[l, a] == (g[a] + ftot[i, l, a]) * dtsq[i], name=f"dyn[{i},{l},{a}]")

        # Torque balance (5.3) on Bernstein coefficients of the degree-4 products.
        if torque_balance:
            tau = -bezier.cross(cp, ftot[i])
            for j in range(n_c):
                tau = tau + bezier.cross(p[i, j], f[i, j])
            for l in range(tau.shape[0]):
                for a in range(3):
                    m.addCons(tau[l, a] == 0, name=f"torque[{i},{l},{a}]")

        for j in range(n_c):
            # Forces (5.4.6): f = sum_k R_k fbar_k, friction SOC and normal bounds per region.
            for l in range(F_DEGREE + 1):
                for a in range(3):
                    m.addCons(
                        f[i, j, l, a]
                        == qsum(
                            float(scenario.regions[k].rotation[a, b]) * fbar[i, j, k, l, b]
                            for k in range(n_e)
                            for b in range(3)
                        )
                    )
                for k, rg in enumerate(scenario.regions):
                    fx, fy, fz = fbar[i, j, k, l]
                    m.addCons(fz <= f_max * z[i, j, k])
                    m.addCons(fx * fx + fy * fy <= (rg.mu * rg.mu) * fz * fz, name="friction")
            # Contact positions and CoPs (5.4.7), big-M region constraints.
            for k, rg in enumerate(scenario.regions):
                v = rg.vertices_local
                rot, tr = rg.rotation, rg.translation
                for h in range(len(rg.b)):
                    m.addCons(
                        float(rg.A[h, 0]) * rbar[i, j, k, 0] + float(rg.A[h, 1]) * rbar[i, j, k, 1]
                        <= float(rg.b[h])
                    )
                mu_r, ml_r = big_m(k, r_min, r_max, v.min(0), v.max(0))
                mu_p, ml_p = big_m(k, p_min, p_max, v.min(0) - d_p, v.max(0) + d_p)
                for a in range(3):
                    w = rot[a, 0] * rbar[i, j, k, 0] + rot[a, 1] * rbar[i, j, k, 1] + tr[a]
                    m.addCons(r[i, j, a] - w <= mu_r[a] * (1 - z[i, j, k]))
                    m.addCons(w - r[i, j, a] <= ml_r[a] * (1 - z[i, j, k]))
                    for l in range(P_DEGREE + 1):
                        w = (
                            rot[a, 0] * pbar[i, j, k, l, 0]
                            + rot[a, 1] * pbar[i, j, k, l, 1]
                            + tr[a]
                        )
                        m.addCons(p[i, j, l, a] - w <= mu_p[a] * (1 - z[i, j, k]))
                        m.addCons(w - p[i, j, l, a] <= ml_p[a] * (1 - z[i, j, k]))
            for l in range(P_DEGREE + 1):
                d = [p[i, j, l, a] - r[i, j, a] for a in range(3)]
                m.addCons(qsum(x * x for x in d) <= d_p**2, name=f"cop_dist[{i},{j},{l}]")
            # Approximate kinematics (5.2.6) on every CoM control point.
            for l in range(C_DEGREE + 1):
                d = [cp[l, a] - r[i, j, a] for a in range(3)]
                m.addCons(qsum(x * x for x in d) >= d_c_min**2, name=f"com_min[{i},{j},{l}]")
                m.addCons(qsum(x * x for x in d) <= d_c_max**2, name=f"com_max[{i},{j},{l}]")
        if i > 0:
            for j1 in range(n_c):
                for j2 in range(j1 + 1, n_c):
                    d = [r[i, j1, a] - r[i, j2, a] for a in range(3)]
                    m.addCons(
                        qsum(x * x for x in d) >= prm["min_inter_contact_distance"] ** 2,
                        name=f"foot_dist[{i},{j1},{j2}]",
                    )
            if scenario.crossover is not None:
                ja, jb = scenario.crossover["contacts"]
                e = scenario.crossover["axis"]
                m.addCons(
                    qsum(float(e[a]) * (r[i, ja, a] - r[i, jb, a]) for a in range(3))
                    >= scenario.crossover["min"],
                    name=f"crossover[{i}]",
                )
    if tight:
        _add_implied_cuts(m, scenario, z)
    m.setObjective(0.0)  # feasibility problem (5.2.8)
    return Problem(
        m, scenario, timing, formulation, dt, dtsq, z, c, f, p, r, time.perf_counter() - t0
    )


def _add_implied_cuts(m, scenario: Scenario, z: np.ndarray) -> None:
    """Add constraints on the contact indicators implied by the model (none is weakened).

    * Step length: a contact leaving region k at piece i lands at piece i + 2 (one swing
      piece, r moves only then and by at most delta_r_max per coordinate), so regions
      further apart than delta_r_max in the infinity norm cannot follow each other.
    * Reachability: hence a contact can be in region k only after/before enough steps from
      its initial region/to its final region; those indicators are fixed to 0.
    * Stance pairs: two contacts are each within d_c_max of every CoM control point, so they
      cannot be in regions more than 2 d_c_max apart at the same time.
    """
    prm = scenario.parameters
    n_p, n_c, n_e = z.shape
    dist, step_ok, hops = step_graph(scenario)
    for j, ct in enumerate(scenario.contacts):
        kf = scenario.final_regions[j]
        for i in range(n_p):
            for k in range(n_e):
                early = ct.region is not None and i < 2 * hops[ct.region, k]
                late = kf is not None and i > n_p - 1 - 2 * hops[k, kf]
                if early or late:
                    m.fixVar(z[i, j, k], 0.0)
        for i in range(n_p - 2):
            for k1 in range(n_e):
                for k2 in range(n_e):
                    if k1 != k2 and not step_ok[k1, k2]:
                        m.addCons(
                            z[i, j, k1] + z[i + 2, j, k2] <= 1, name=f"step[{i},{j},{k1},{k2}]"
                        )
    far = dist > 2 * prm["max_com_to_contact_distance"] + STEP_MARGIN
    for i in range(n_p):
        for j1 in range(n_c):
            for j2 in range(j1 + 1, n_c):
                for k1 in range(n_e):
                    for k2 in range(n_e):
                        if far[k1, k2]:
                            m.addCons(z[i, j1, k1] + z[i, j2, k2] <= 1, name=f"pair[{i},{k1},{k2}]")


def _min_world_z(region: Region, f_max: float) -> float:
    """Lower bound of the world z-component of a force in ``region``'s friction cone."""
    n = region.normal
    tang = np.linalg.norm(n[:2])
    # f = fz (n + mu * u) with |u| <= 1 tangent: world z >= fz (n_z - mu * tang).
    return min(0.0, f_max * (n[2] - region.mu * tang))


def solution_from_values(problem: Problem, values: dict, info: dict) -> dict:
    """Solution arrays of a point of the MINLP, the input of :func:`make_plan`.

    Args:
        problem: the built :class:`Problem`.
        values: every variable's value by name (fixed-timing durations are data).
        info: the solver entry of the plan (``name``, ``status``, ``time_s``, ...).

    Returns:
        ``{"dt" (P,), "z" (P, J, K) int, "c" (P, 4, 3), "f" (P, J, 2, 3), "p" (P, J, 4, 3),
        "r" (P, J, 3), "solver": info}``.
    """

    def val(x):
        if isinstance(x, float | int):
            return float(x)
        return values[x.name]

    vec = np.vectorize(val, otypes=[float])
    return {
        "dt": vec(problem.dt),
        "z": np.rint(vec(problem.z)).astype(int),
        "c": vec(problem.c),
        "f": vec(problem.f),
        "p": vec(problem.p),
        "r": vec(problem.r),
        "solver": info,
    }


__all__ = [
    "C_DEGREE",
    "F_DEGREE",
    "P_DEGREE",
    "PlanningError",
    "Problem",
    "build",
    "solution_from_values",
]
