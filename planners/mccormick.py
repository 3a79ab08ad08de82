"""McCormick relaxation warm start (thesis 5.4.9) for the MINLP of 5.4.

Strategy ``"mccormick"`` of :func:`jaxloco.planners.plan`:

1. Relax the built MINLP into a mixed-integer convex program: every bilinear term
   ``x y`` becomes a variable ``w`` with its McCormick envelope, every nonconvex square
   ``x^2`` a variable ``w >= x^2`` below its secant; convex constraints (norm bounds,
   friction cones) are kept. SCIP finds an integer-feasible point of this relaxation fast.
2. Fix the contact indicators ``z`` of the MINLP to that point and solve the rest (a
   nonconvex NLP in the continuous variables): SCIP for a few seconds (it refutes most
   bad sequences at the root), then Ipopt from the relaxation's point, then SCIP again.
3. If step 2 is infeasible, cut that assignment off in the relaxation (a no-good cut) and
   repeat.

Every plan comes from the unmodified MINLP with ``z`` fixed, so it satisfies all of its
constraints; the relaxation only proposes contact sequences.
"""

from __future__ import annotations

import logging
import time

import numpy as np
import pyscipopt as scip

from .model_nlp import CasadiNLP
from .problem import PlanningError, Problem, build
from .scip import first_solution_heuristic

log = logging.getLogger("jaxloco.planners")
SCIP_QUICK_S = 3.0  # CPU s of SCIP on a fixed contact sequence before trying Ipopt
SCIP_ROUND_LIMIT_S = 20.0  # CPU s for SCIP on one fixed contact sequence before cutting it

_INF = 1e19


def _is_convex_quadratic(bilinear, quad, lhs, rhs) -> bool:
    """True for ``sum a_i x_i^2 + lin <= rhs`` with a_i > 0 (ball) or SOC-like (one a_i < 0 on
    a nonnegative variable)."""
    if bilinear or lhs > -_INF:
        return False
    neg = [(v, a) for v, a, _ in quad if a < 0]
    return len(neg) == 0 or (len(neg) == 1 and neg[0][0].getLbOriginal() >= 0)


def mccormick_relaxation(problem: Problem):
    """Build a pyscipopt model relaxing ``problem.model`` (see the module docstring).

    Returns:
        ``(model, z)`` where ``z`` is the (P, J, K) array of relaxation binaries.
    """
    src = problem.model
    m = scip.Model("mccormick")
    vmap = {}
    for v in src.getVars():
        lb, ub = v.getLbOriginal(), v.getUbOriginal()
        vmap[v.name] = m.addVar(v.name, vtype=v.vtype()[0], lb=lb, ub=ub)

    aux: dict = {}

    def w(x, y):
        """Variable for ``x * y`` with McCormick (x != y) or convex/secant (x == y) bounds."""
        key = tuple(sorted((x.name, y.name)))
        if key in aux:
            return aux[key]
        xl, xu, yl, yu = x.getLbOriginal(), x.getUbOriginal(), y.getLbOriginal(), y.getUbOriginal()
        bx, by = vmap[x.name], vmap[y.name]
        if x.name == y.name:
            hi = max(xl * xl, xu * xu)
            lo = 0.0 if xl <= 0 <= xu else min(xl * xl, xu * xu)
            ww = m.addVar(f"w[{key[0]}^2]", lb=lo, ub=hi)
            m.addCons(ww >= bx * bx)
            m.addCons(ww <= (xl + xu) * bx - xl * xu)
        else:
            corners = [xl * yl, xl * yu, xu * yl, xu * yu]
            ww = m.addVar(f"w[{key[0]}*{key[1]}]", lb=min(corners), ub=max(corners))
            m.addCons(ww >= xl * by + yl * bx - xl * yl)
            m.addCons(ww >= xu * by + yu * bx - xu * yu)
            m.addCons(ww <= xu * by + yl * bx - xu * yl)
            m.addCons(ww <= xl * by + yu * bx - xl * yu)
        aux[key] = ww
        return ww

    for cons in src.getConss():
        hdlr = cons.getConshdlrName()
        if hdlr == "linear":
            vals = src.getValsLinear(cons)
            expr = scip.quicksum(a * vmap[n] for n, a in vals.items())
            lhs, rhs = src.getLhs(cons), src.getRhs(cons)
        elif hdlr == "nonlinear":
            bilinear, quad, lin = src.getTermsQuadratic(cons)
            lhs, rhs = src.getLhs(cons), src.getRhs(cons)
            lin_expr = scip.quicksum(a * vmap[v.name] for v, a in lin)
            lin_expr += scip.quicksum(b * vmap[v.name] for v, _, b in quad if b != 0)
            if _is_convex_quadratic(bilinear, quad, lhs, rhs):
                expr = lin_expr + scip.quicksum(a * vmap[v.name] * vmap[v.name] for v, a, _ in quad)
            else:
                expr = lin_expr + scip.quicksum(a * w(x, y) for x, y, a in bilinear)
                expr += scip.quicksum(a * w(v, v) for v, a, _ in quad if a != 0)
        else:
            continue  # SOS1: the linear sum <= 1 is in the model too
        if lhs > -_INF and rhs < _INF and abs(lhs - rhs) < 1e-15:
            m.addCons(expr == rhs)
        else:
            if lhs > -_INF:
                m.addCons(expr >= lhs)
            if rhs < _INF:
                m.addCons(expr <= rhs)
    z = np.vectorize(lambda v: vmap[v.name], otypes=[object])(problem.z)
    m.setObjective(0.0)
    return m, z


def solve_mccormick(
    problem: Problem,
    configure,
    time_limit: float | None,
    max_rounds: int = 20,
    verbose: bool = False,
):
    """Run the warm-start loop; return ``(values, info)`` for a feasible point of the MINLP.

    Each round: solve the relaxation for a contact sequence ``z``; solve the MINLP's
    continuous part with ``z`` fixed by Ipopt from the relaxation's point; if Ipopt fails,
    by SCIP; if that is infeasible too, cut ``z`` off.

    Args:
        problem: a built :class:`~jaxloco.planners.problem.Problem`.
        configure: ``configure(model, time_limit) -> settings`` applying the SCIP profile.
        time_limit: CPU seconds for the whole loop.

    Returns:
        ``values`` maps every MINLP variable name to its value; ``info`` has ``rounds``,
        ``settings``, ``time_s`` (CPU seconds of the whole loop, model copies included) and
        ``heuristic``.

    Raises:
        PlanningError: nothing found within the limit or the relaxation became infeasible.
    """
    t_start = time.process_time()

    def left():
        if time_limit is None:
            return None
        return max(time_limit - (time.process_time() - t_start), 0.1)

    if problem.timing == "variable":
        # Relax at nominal durations: the dynamics and C1 conditions are then exact (linear)
        # in the relaxation, which keeps it from proposing sequences that cannot be timed.
        prm = problem.scenario.parameters
        nominal = float(np.sqrt(prm["min_dt"] * prm["max_dt"]))
        n_p = problem.scenario.num_pieces
        src = build(problem.scenario, "fixed", [nominal] * n_p, problem.formulation)
        relax, zr = mccormick_relaxation(src)
        start = {v.name: nominal for v in problem.dt} | {v.name: nominal**2 for v in problem.dtsq}
    else:
        relax, zr = mccormick_relaxation(problem)
        start = {}
    nlp = CasadiNLP(problem.model, complementarity=False)
    free = np.vectorize(lambda v: v.getLbOriginal() != v.getUbOriginal(), otypes=[bool])(problem.z)
    free_idx = list(zip(*np.nonzero(free), strict=True))
    settings = configure(relax, left())
    sub = problem.model
    rounds = []
    for _ in range(max_rounds):
        relax.optimize()
        if relax.getNSols() == 0:
            raise PlanningError(
                f"McCormick relaxation: no contact sequence left (status {relax.getStatus()}, "
                f"{len(rounds)} rounds)"
            )
        sol = relax.getBestSol()
        zval = np.rint(np.vectorize(lambda v, s=sol: relax.getSolVal(s, v), otypes=[float])(zr))
        rv = {v.name: relax.getSolVal(sol, v) for v in relax.getVars()}
        x0 = np.array([rv[n] if n in rv else start[n] for n in nlp.names])
        rnd = {"relaxation_time_s": relax.getSolvingTime()}
        log.info(
            "round %d: relaxation %.2f s, z = %s",
            len(rounds),
            rnd["relaxation_time_s"],
            zval.reshape(len(zval), -1).astype(int).tolist(),
        )
        rounds.append(rnd)
        # SCIP refutes most bad sequences within a second (root propagation): try it first.
        for idx in free_idx:
            sub.chgVarLb(problem.z[idx], zval[idx])
            sub.chgVarUb(problem.z[idx], zval[idx])
        lim = left()
        configure(sub, SCIP_QUICK_S if lim is None else min(lim, SCIP_QUICK_S))
        sub.optimize()
        log.info("round %d: quick scip %s", len(rounds) - 1, sub.getStatus())
        if sub.getStatus() != "infeasible" and sub.getNSols() == 0:
            fixed = {problem.z[idx].name: float(zval[idx]) for idx in np.ndindex(*zval.shape)}
            res = nlp.solve(x0=x0, fixed=fixed, time_limit=left(), verbose=verbose)
            rnd |= {"ipopt_status": res["status"], "ipopt_time_s": res["time_s"]}
            log.info(
                "round %d: ipopt %s in %.2f s, violation %.1e",
                len(rounds) - 1,
                res["status"],
                res["time_s"],
                res["max_violation"],
            )
            # Feasibility problem: any point within tolerance will do, whatever Ipopt's exit.
            if res["max_violation"] <= 1e-7:
                rnd["found_by"] = "ipopt"
                info = {"rounds": rounds, "settings": settings, "heuristic": "mccormick+ipopt"}
                return res["values"], info | {"time_s": time.process_time() - t_start}
            # Ipopt failed: let SCIP search on (it resumes where it stopped).
            lim = left()
            sub.setParam(
                "limits/time", SCIP_ROUND_LIMIT_S if lim is None else min(lim, SCIP_ROUND_LIMIT_S)
            )
            sub.optimize()
        log.info(
            "round %d: scip %s in %.2f s", len(rounds) - 1, sub.getStatus(), sub.getSolvingTime()
        )
        rnd |= {"scip_status": sub.getStatus(), "scip_time_s": sub.getSolvingTime()}
        if sub.getNSols() > 0:
            best = sub.getBestSol()
            values = {v.name: sub.getSolVal(best, v) for v in sub.getVars()}
            rnd["found_by"] = "scip"
            heur = first_solution_heuristic(sub)
            info = {"rounds": rounds, "settings": settings, "heuristic": f"mccormick+scip:{heur}"}
            return values, info | {"time_s": time.process_time() - t_start}
        if left() is not None and left() <= 0.1:
            break
        sub.freeTransform()
        for idx in free_idx:
            sub.chgVarLb(problem.z[idx], 0.0)
            sub.chgVarUb(problem.z[idx], 1.0)
        relax.freeTransform()
        ones = [zr[idx] for idx in free_idx if zval[idx] > 0.5]
        zeros = [zr[idx] for idx in free_idx if zval[idx] < 0.5]
        relax.addCons(sum(1 - v for v in ones) + sum(zeros) >= 1)
        configure(relax, left())
    raise PlanningError(f"McCormick warm start: no feasible plan in {len(rounds)} rounds: {rounds}")


__all__ = ["mccormick_relaxation", "solve_mccormick"]
