"""The MINLP as a continuous NLP for Ipopt (via CasADi), read from the built SCIP model.

Used twice: the Ipopt baseline of Table 5.3 (binaries relaxed to [0, 1] with the
complementarity constraints ``z (1 - z) = 0``, thesis 5.7.2), and the local solve of the
McCormick warm start (binaries fixed). The constraints are read back from the SCIP model
(linear and quadratic terms), so both solvers see exactly one formulation.
"""

from __future__ import annotations

import time

import casadi as ca
import numpy as np

from .problem import Problem, solution_from_values

_INF = 1e19


class CasadiNLP:
    """``min 0 s.t. lbg <= g(x) <= ubg, lbx <= x <= ubx`` built from a pyscipopt model."""

    def __init__(self, model, complementarity: bool = True):
        vars_ = model.getVars()
        self.names = [v.name for v in vars_]
        self.index = {n: i for i, n in enumerate(self.names)}
        n = len(vars_)
        x = ca.SX.sym("x", n)
        self.x = x
        self.lbx = np.array([max(v.getLbOriginal(), -_INF) for v in vars_])
        self.ubx = np.array([min(v.getUbOriginal(), _INF) for v in vars_])
        self.binary = np.array([v.vtype() == "BINARY" for v in vars_])
        g, lbg, ubg, used = [], [], [], []
        idx = self.index
        for cons in model.getConss():
            hdlr = cons.getConshdlrName()
            if hdlr == "linear":
                expr = 0
                vals = model.getValsLinear(cons)
                for name, a in vals.items():
                    expr += a * x[idx[name]]
                used.append([idx[name] for name in vals])
            elif hdlr == "nonlinear":
                bilinear, quad, lin = model.getTermsQuadratic(cons)
                expr = 0
                for u, v, a in bilinear:
                    expr += a * x[idx[u.name]] * x[idx[v.name]]
                for u, a, b in quad:
                    expr += a * x[idx[u.name]] ** 2 + b * x[idx[u.name]]
                for u, a in lin:
                    expr += a * x[idx[u.name]]
                names = [u.name for u, _, _ in bilinear] + [v.name for _, v, _ in bilinear]
                names += [u.name for u, _, _ in quad] + [u.name for u, _ in lin]
                used.append([idx[nm] for nm in names])
            else:
                continue  # SOS1: sum <= 1 is also a linear constraint of the model
            g.append(expr)
            lbg.append(max(model.getLhs(cons), -np.inf) if model.getLhs(cons) > -_INF else -np.inf)
            ubg.append(model.getRhs(cons) if model.getRhs(cons) < _INF else np.inf)
        self.n_model_constraints = len(g)
        if complementarity:
            for i in np.flatnonzero(self.binary & (self.lbx < self.ubx)):
                g.append(x[i] * (1 - x[i]))
                used.append([i])
                lbg.append(0.0)
                ubg.append(0.0)
        self.g_list, self.used = g, used
        self.g = ca.vertcat(*g)
        self.lbg, self.ubg = np.array(lbg, float), np.array(ubg, float)

    def solve(
        self,
        x0=None,
        fixed: dict | None = None,
        time_limit: float | None = None,
        verbose: bool = False,
    ) -> dict:
        """Run Ipopt; return ``{"values": {name: value}, "success", "status", "time_s"}``."""
        lbx, ubx = self.lbx.copy(), self.ubx.copy()
        for name, val in (fixed or {}).items():
            lbx[self.index[name]] = ubx[self.index[name]] = val
        lbx_s, ubx_s = np.maximum(lbx, -1e20), np.minimum(ubx, 1e20)
        if x0 is None:
            x0 = np.clip(np.zeros(len(lbx)), lbx_s, ubx_s)  # Ipopt's default start, projected
        opts = {
            "print_time": False,
            "ipopt.print_level": 5 if verbose else 0,
            "ipopt.sb": "yes",
            "ipopt.tol": 1e-8,
            "ipopt.constr_viol_tol": 1e-8,
        }
        if time_limit is not None:
            opts["ipopt.max_cpu_time"] = float(time_limit)
        # Rows whose variables are all fixed are constants: drop them (they make the
        # constraint Jacobian rank deficient) and check them separately below.
        free = lbx_s < ubx_s
        keep = np.array([bool(np.any(free[u])) for u in self.used])
        g = ca.vertcat(*[gi for gi, k in zip(self.g_list, keep, strict=True) if k])
        solver = ca.nlpsol("s", "ipopt", {"x": self.x, "f": 0, "g": g}, opts)
        t0 = time.process_time()
        res = solver(x0=x0, lbx=lbx_s, ubx=ubx_s, lbg=self.lbg[keep], ubg=self.ubg[keep])
        cpu = time.process_time() - t0
        stats = solver.stats()
        xs = np.asarray(res["x"]).ravel()
        gv = np.asarray(ca.Function("g", [self.x], [self.g])(xs)).ravel()
        viol = np.maximum(np.maximum(self.lbg - gv, gv - self.ubg), 0.0)
        bviol = np.maximum(np.maximum(lbx_s - xs, xs - ubx_s), 0.0)
        return {
            "values": dict(zip(self.names, xs.tolist(), strict=True)),
            "success": bool(stats["success"]),
            "status": stats["return_status"],
            "time_s": cpu,
            "iterations": int(stats.get("iter_count", -1)),
            "max_violation": float(max(viol.max(initial=0.0), bviol.max(initial=0.0))),
        }


def solve_ipopt_baseline(
    problem: Problem, time_limit: float | None = None, verbose: bool = False
) -> dict:
    """Ipopt on the complementarity reformulation ``z (1 - z) = 0`` (Table 5.3 baseline).

    Returns:
        A solution dict for :func:`jaxloco.planners.make_plan` (binaries rounded); its
        ``solver`` entry says whether Ipopt converged and the largest constraint violation.
    """
    t0 = time.process_time()
    nlp = CasadiNLP(problem.model, complementarity=True)
    res = nlp.solve(time_limit=time_limit, verbose=verbose)
    info = {
        "name": "Ipopt (CasADi, complementarity reformulation)",
        "version": f"casadi {ca.__version__}",
        "status": res["status"],
        "success": res["success"],
        "time_s": res["time_s"],
        "clock": "cpu",
        "setup_time_s": time.process_time() - t0 - res["time_s"],
        "iterations": res["iterations"],
        "max_violation": res["max_violation"],
        "first_feasible_heuristic": None,
        "settings": {"linear_solver": "mumps", "tol": 1e-8, "max_cpu_time": time_limit},
    }
    return solution_from_values(problem, res["values"], info)


__all__ = ["CasadiNLP", "solve_ipopt_baseline"]
