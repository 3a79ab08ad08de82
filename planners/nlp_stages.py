"""Ipopt stages of the fixed-sequence NLPs: options, one solve, least squares, homotopy.

A contact sequence's NLP (the MINLP of 5.4 with ``z`` fixed, :mod:`.sequence_nlp` and
:mod:`.parametric_nlp`) is solved in three stages: without the torque balance (5.3), a
cheap kinematic filter; least squares on the torque-balance residual under the other
constraints, stopped once the residual stalls (zero residual: go on; a positive local
minimum: reject the sequence); the full NLP from that point, optionally through relaxed
CoP-distance bounds (:meth:`StagedSolve.solve_homotopy`). The NLP is a feasibility
problem (zero objective): the constraint violation decides.
"""

from __future__ import annotations

import time

import casadi as ca
import numpy as np

from .nlp_points import guess_footholds, walking_guess

IPOPT_OPTIONS = {
    "tol": 1e-6,
    "constr_viol_tol": 1e-9,
    "mu_strategy": "adaptive",
    # Solves that succeed take 50-400 iterations; failing ones run into the thousands.
    "max_iter": 600,
}
# Least-squares torque residual (sum of squared Bernstein coefficients, (m/s)^2 m^2 per unit
# mass) below which the full NLP is solved from the least-squares point. Feasible sequences
# go on down to ~1e-12 if not stopped; infeasible ones stall at 1e0-1e2.
TORQUE_RESIDUAL_MAX = 1e-6
RESIDUAL_MAX_ITER = 300  # the feasible scenario-2 sequence needs ~170 iterations
RESIDUAL_SEGMENT_ITER = 40  # iterations per segment of the segmented least-squares stage
RESIDUAL_STALL = 0.1  # a segment that lowers the residual by less than this has stalled
# One-run least squares: Ipopt is stopped from its iteration callback once the residual is
# below TORQUE_RESIDUAL_MAX or fell by less than RESIDUAL_WINDOW_DROP over the last
# RESIDUAL_WINDOW iterations (restarted segments lose the barrier state).
RESIDUAL_WINDOW = 15
RESIDUAL_WINDOW_DROP = 0.05
KINEMATIC_MAX_ITER = 150  # kinematic stages that succeed take 5-40 iterations
# Most sequences reaching the kinematic stage are (locally) infeasible: Ipopt's
# infeasibility mode detects that in about half the iterations.
KINEMATIC_OPTIONS: dict = {"expect_infeasible_problem": "yes"}
# Relaxed CoP distance bounds (m) tried when the full NLP fails after the kinematic stage.
# Empty by default: on scenarios 1 and 2 they rescue no sequence and double the time spent
# on sequences that fail.
HOMOTOPY: tuple = ()


def ipopt_options(verbose: bool, time_limit, objective, max_iter, options) -> dict:
    """CasADi ``nlpsol`` options of one stage (``IPOPT_OPTIONS`` plus the stage's own)."""
    opts = {
        "print_time": False,
        "ipopt.print_level": 5 if verbose else 0,
        "ipopt.sb": "yes",
    } | {f"ipopt.{k}": v for k, v in IPOPT_OPTIONS.items()}
    if time_limit is not None:
        opts["ipopt.max_cpu_time"] = float(np.ceil(time_limit))
    if objective == "torque_residual":
        opts["ipopt.max_iter"] = RESIDUAL_MAX_ITER
    if max_iter is not None:
        opts["ipopt.max_iter"] = int(max_iter)
    return opts | {f"ipopt.{k}": v for k, v in (options or {}).items()}


def run_ipopt(solver, x0, lbx, ubx, lbg, ubg, p=None) -> dict:
    """One call of a CasADi Ipopt solver: point, status, iterations, CPU s, violation."""
    t0 = time.process_time()
    kw = {} if p is None else {"p": p}
    res = solver(x0=x0, lbx=lbx, ubx=ubx, lbg=lbg, ubg=ubg, **kw)
    cpu = time.process_time() - t0
    xs = np.asarray(res["x"]).ravel()
    gv = np.asarray(res["g"]).ravel()
    viol = max(
        np.max(np.maximum(lbg - gv, gv - ubg), initial=0.0),
        np.max(np.maximum(lbx - xs, xs - ubx), initial=0.0),
    )
    st = solver.stats()
    return {
        "x": xs,
        "objective": float(res["f"]),
        "status": st["return_status"],
        "iterations": int(st.get("iter_count", -1)),
        "time_s": cpu,
        "max_violation": float(viol),
    }


class StagedSolve:
    """Solve and stage logic shared by the fixed-sequence NLPs.

    A subclass provides ``problem``, ``seq``, ``lbx``, ``ubx``, ``lbg``, ``ubg``, the row
    family names ``_gname``, ``add_torque_balance()``, ``minlp_values(x)``,
    ``_set_guess(x0, r, new, dts, com, fbar, cop)`` (writes a walking guess into its own
    variable layout) and ``_ipopt(objective, opts, lbg, ubg) -> (solver, lbg, ubg, p)``;
    ``kind`` names it in the search's report.
    """

    kind = "staged"

    def initial_guess(
        self,
        height: float = 0.95,
        dt0: float = 1.0,
        lateral: float = 0.15,
        footholds: np.ndarray | None = None,
    ) -> np.ndarray:
        """A walking-like start: CoM through the midpoints of the footholds (Catmull-Rom).

        Footholds: region centres shifted to the contact's side, or ``footholds`` (world,
        ``(P, J, 3)``, e.g. from :func:`footholds_global`) where given. Variables the guess
        does not set start at the value in their bounds nearest zero.
        """
        x0 = np.clip(np.zeros(len(self.lbx)), self.lbx, self.ubx)
        r, new = guess_footholds(self.problem.scenario, self.seq, lateral, footholds)
        self._set_guess(x0, r, new, *walking_guess(self.problem, self.seq, r, height, dt0))
        return np.clip(x0, self.lbx, self.ubx)

    def least_squares(self, x0, time_limit=None, verbose=False) -> dict:
        """The least-squares stage on the torque-balance residual (5.3), from ``x0``.

        The segmented form of :func:`least_squares_torque`; an NLP that can stop Ipopt from
        an iteration callback overrides it with a single run.
        """
        return least_squares_torque(self, x0, time_limit, verbose)

    def solve(
        self,
        x0=None,
        time_limit: float | None = None,
        verbose: bool = False,
        lbg=None,
        ubg=None,
        objective: str | None = None,
        max_iter: int | None = None,
        options: dict | None = None,
    ) -> dict:
        """One Ipopt solve; returns the point, status, iterations, CPU time and violation.

        Args:
            x0: start point (default :meth:`initial_guess`).
            time_limit: Ipopt CPU limit (s).
            lbg, ubg: constraint bounds (default the NLP's own; stages relax them).
            objective: ``None`` (feasibility) or ``"torque_residual"`` (least squares on
                the torque balance (5.3), :meth:`torque_residual`).
            max_iter: Ipopt iteration cap (default ``IPOPT_OPTIONS``).
            options: further Ipopt options (e.g. ``KINEMATIC_OPTIONS``).
        """
        opts = ipopt_options(verbose, time_limit, objective, max_iter, options)
        solver, lbg, ubg, p = self._ipopt(objective, opts, lbg, ubg)
        x0 = self.initial_guess() if x0 is None else x0
        return run_ipopt(solver, x0, self.lbx, self.ubx, lbg, ubg, p=p)

    def _bounds(self, torque: bool, d_p: float | None):
        lbg, ubg = self.lbg.copy(), self.ubg.copy()
        names = np.array(self._gname)
        if not torque:
            lbg[names == "torque"], ubg[names == "torque"] = -np.inf, np.inf
        if d_p is not None:
            ubg[(names == "cop") & np.isfinite(ubg)] = d_p**2
        return lbg, ubg

    def solve_homotopy(
        self,
        x0=None,
        time_limit: float | None = None,
        stages=HOMOTOPY,
        verbose: bool = False,
        kinematic_stage: bool = True,
    ) -> dict:
        """Solve the fixed-sequence NLP, through relaxed problems if needed (bounds only).

        Stage 0 drops the torque balance (footholds and kinematics; if that fails the
        sequence is given up). Then the full NLP from that point; if it fails, the torque
        balance with the CoP distance bound relaxed to each ``d_p`` of ``stages`` in turn,
        then the full NLP again. The returned point solves the unrelaxed NLP or has
        ``max_violation = inf``.
        """
        t0 = time.process_time()
        x = self.initial_guess() if x0 is None else x0
        run = []

        def stage(torque, d_p, x):
            left = None if time_limit is None else time_limit - (time.process_time() - t0)
            if left is not None and left <= 0.05:
                return None
            lbg, ubg = self._bounds(torque, d_p)
            # one Ipopt instance per NLP: the per-stage CPU limit is the whole budget
            res = self.solve(x, time_limit, verbose, lbg=lbg, ubg=ubg)
            run.append(f"{res['status']} ({res['iterations']} it)")
            return res

        out = None
        if kinematic_stage:
            first = stage(False, None, x)
        else:  # x0 already solves the NLP without the torque balance
            first = {"x": x, "max_violation": 0.0}
        if first is not None and first["max_violation"] <= 1e-6:
            out = stage(True, None, first["x"])
            if out is not None and out["max_violation"] > 1e-7 and stages:
                x, out = first["x"], None
                for d_p in stages:
                    res = stage(True, d_p, x)
                    if res is None or res["max_violation"] > 1e-6:
                        res = None  # infeasible even relaxed: give the sequence up
                        break
                    x = res["x"]
                else:
                    out = stage(True, None, x)
        if out is None or out["max_violation"] > 1e-7:
            out = (out or {"x": x, "status": "stopped", "iterations": 0}) | {
                "max_violation": np.inf
            }
        out["stages"] = run
        out["time_s"] = time.process_time() - t0
        return out


def residual_stalled(history: list, target: float, window: int, drop: float) -> bool:
    """Stopping rule of the least-squares stage on the residual ``history`` (one per iteration).

    Stop once the last residual is at most ``target`` (the sequence goes on), or when it is
    above it and fell by less than the fraction ``drop`` over the last ``window`` iterations
    (a positive local minimum of the residual: the sequence is rejected).
    """
    f = history[-1]
    if f <= target:
        return True
    return len(history) > window and f > (1.0 - drop) * history[-1 - window]


def residual_stall_callback(nx: int, ng: int, n_par: int):
    """A CasADi iteration callback that stops Ipopt by :func:`residual_stalled`.

    Args:
        nx, ng, n_par: numbers of variables, constraint rows and parameters of the NLP.
    """

    class ResidualStall(ca.Callback):
        def __init__(self):
            ca.Callback.__init__(self)
            self.history: list = []
            self.construct("residual_stall", {})

        def get_n_in(self):
            return ca.nlpsol_n_out()

        def get_n_out(self):
            return 1

        def get_name_in(self, i):
            return ca.nlpsol_out(i)

        def get_name_out(self, i):
            return "ret"

        def get_sparsity_in(self, i):
            n = ca.nlpsol_out(i)
            size = {"f": 1, "x": nx, "lam_x": nx, "g": ng, "lam_g": ng, "lam_p": n_par}
            return ca.Sparsity.dense(size[n]) if n in size else ca.Sparsity(0, 0)

        def eval(self, arg):
            self.history.append(float(arg[ca.nlpsol_out().index("f")]))
            stop = residual_stalled(
                self.history, TORQUE_RESIDUAL_MAX, RESIDUAL_WINDOW, RESIDUAL_WINDOW_DROP
            )
            return [1 if stop else 0]

    return ResidualStall()


def least_squares_torque(nlp: StagedSolve, x0, time_limit=None, verbose=False) -> dict:
    """Least squares on the torque-balance residual (5.3), stopped when it stagnates.

    Ipopt runs in segments of ``RESIDUAL_SEGMENT_ITER`` iterations from the previous
    segment's point, up to ``RESIDUAL_MAX_ITER`` in all. It stops early when the residual
    is below ``TORQUE_RESIDUAL_MAX`` (the sequence goes on to the full NLP) or when a segment
    lowered it by less than the fraction ``RESIDUAL_STALL`` while it is still above that
    threshold: the iterates sit at a positive local minimum of the residual, which is the
    rejection criterion of the stage, reached without the remaining iterations.
    """
    t0 = time.process_time()
    x, its, prev, out = x0, 0, np.inf, None
    while its < RESIDUAL_MAX_ITER:
        left = None if time_limit is None else time_limit - (time.process_time() - t0)
        if left is not None and left <= 0.05:
            break
        n = min(RESIDUAL_SEGMENT_ITER, RESIDUAL_MAX_ITER - its)
        # the same limit each segment, so that one compiled solver serves them all
        out = nlp.solve(x, time_limit, verbose, objective="torque_residual", max_iter=n)
        its += out["iterations"]
        x = out["x"]  # intermediate iterates may still violate constraints slightly
        obj = out["objective"]
        if obj <= TORQUE_RESIDUAL_MAX or out["status"] == "Solve_Succeeded":
            break
        if obj > (1.0 - RESIDUAL_STALL) * prev:
            break
        prev = obj
    out = out or {"x": x0, "objective": np.inf, "max_violation": np.inf, "status": "stopped"}
    return out | {"iterations": its, "time_s": time.process_time() - t0}


__all__ = [
    "HOMOTOPY",
    "IPOPT_OPTIONS",
    "KINEMATIC_MAX_ITER",
    "KINEMATIC_OPTIONS",
    "RESIDUAL_MAX_ITER",
    "RESIDUAL_SEGMENT_ITER",
    "RESIDUAL_STALL",
    "RESIDUAL_WINDOW",
    "RESIDUAL_WINDOW_DROP",
    "TORQUE_RESIDUAL_MAX",
    "StagedSolve",
    "ipopt_options",
    "least_squares_torque",
    "residual_stall_callback",
    "residual_stalled",
    "run_ipopt",
]
