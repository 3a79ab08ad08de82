"""The fixed-sequence NLP built for one contact sequence (CasADi + Ipopt; thesis 5.4, ``z`` fixed).

The continuous part of the MINLP for a given contact sequence, written without the big-M
disjunctions: only the assigned region's variables exist. Variables: durations, CoM
control points, one foothold per stance segment (local coordinates of its region), CoP
control points and forces (local frames) of stance contacts. It handles every sequence,
including contacts without a region in the first or the last piece, which the parametric
NLP (:mod:`.parametric_nlp`) does not.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from jaxloco import bezier

from .nlp_points import minlp_values, piece_dynamics
from .nlp_stages import StagedSolve
from .regions import SWING, bounds_box, local_vertices


def _obj(a: np.ndarray) -> np.ndarray:
    """Object array of Python floats: SX arithmetic with NumPy scalars converts each one."""
    return np.array(np.asarray(a, float).tolist(), dtype=object)


class SequenceNLP(StagedSolve):
    """The continuous part of the MINLP for one fixed contact sequence (CasADi + Ipopt).

    Variables: durations, CoM control points, one foothold per stance segment (local
    coordinates of its region), CoP control points and forces (local frames) of stance
    contacts. Constraints: those of :func:`jaxloco.planners.problem.build` with ``z`` fixed.
    """

    kind = "per-sequence"

    def __init__(self, problem, seq: np.ndarray, torque_balance: bool = True):
        self.problem, self.seq = problem, np.asarray(seq)
        sc = problem.scenario
        prm = sc.parameters
        n_p, n_c = self.seq.shape
        self._x, self._lbx, self._ubx, self._g, self._lbg, self._ubg = [], [], [], [], [], []

        def var(shape, lb, ub):
            lb = np.broadcast_to(np.asarray(lb, float), shape)
            ub = np.broadcast_to(np.asarray(ub, float), shape)
            out = np.empty(shape, dtype=object)
            for idx in np.ndindex(*shape):
                s = ca.SX.sym(f"x{len(self._x)}")
                self._x.append(s)
                self._lbx.append(float(lb[idx]))
                self._ubx.append(float(ub[idx]))
                out[idx] = s
            return out

        self._gname = []
        self._torque_terms = []  # per piece: (c, ftot, [(p_j, f_j)]) for (5.3)
        self._tau_cache: dict = {}

        def bound(name, expr, lo, hi):
            self._gname.append(name)
            self._g.append(expr)
            self._lbg.append(lo)
            self._ubg.append(hi)

        vb = np.vectorize(lambda v: v.getLbOriginal(), otypes=[float])
        ub_ = np.vectorize(lambda v: v.getUbOriginal(), otypes=[float])
        g = sc.gravity
        d_p = prm["max_cop_distance"]
        f_max = prm["max_force"]
        if problem.timing == "variable":
            lo, hi = problem.dt[0].getLbOriginal(), problem.dt[0].getUbOriginal()
            dt = var((n_p,), lo, hi)
            dtsq = dt * dt
        else:
            dt = np.array([float(x) for x in problem.dt], dtype=object)
            dtsq = dt * dt
        c = var((n_p, 4, 3), vb(problem.c), ub_(problem.c))
        for a in range(3):
            c[0, 0, a] = float(sc.com0[a])
        for i in range(1, n_p):
            c[i, 0] = c[i - 1, 3]
        r = np.empty((n_p, n_c, 3), dtype=object)
        u = np.empty((n_p, n_c, 2), dtype=object)
        q = np.empty((n_p, n_c, 4, 2), dtype=object)
        fbar = np.empty((n_p, n_c, 2, 3), dtype=object)
        f = np.empty((n_p, n_c, 2, 3), dtype=object)
        p = np.empty((n_p, n_c, 4, 3), dtype=object)
        r_lo, r_hi = bounds_box(sc)
        p_lo, p_hi = vb(problem.p[0, 0, 0]), ub_(problem.p[0, 0, 0])
        for j, ct in enumerate(sc.contacts):
            for i in range(n_p):
                k = self.seq[i, j]
                land = k if k != SWING else (self.seq[i + 1, j] if i + 1 < n_p else SWING)
                if i == 0 and ct.region is not None:
                    r[i, j] = ct.position.astype(object)
                    u[i, j] = sc.regions[ct.region].to_local(ct.position)[:2].astype(object)
                elif i > 0 and k != SWING:
                    r[i, j], u[i, j] = r[i - 1, j], u[i - 1, j]
                elif land != SWING:
                    rg = sc.regions[land]
                    v = local_vertices(rg)
                    u[i, j] = var((2,), v.min(0), v.max(0))
                    for h in range(len(rg.b)):
                        bound("poly", _obj(rg.A[h]) @ u[i, j], -np.inf, float(rg.b[h]))
                    r[i, j] = _obj(rg.rotation[:, :2]) @ u[i, j] + _obj(rg.translation)
                    for a in range(3):
                        bound("rbox", r[i, j][a], r_lo[a], r_hi[a])
                else:
                    r[i, j] = var((3,), r_lo, r_hi)
                if i > 0 and k == SWING:
                    for a in range(3):
                        dr = r[i, j][a] - r[i - 1, j][a]
                        bound("dr", dr, -prm["delta_r_max"], prm["delta_r_max"])
                if k == SWING:
                    f[i, j] = np.zeros((2, 3), dtype=object)
                    p[i, j] = np.array([r[i, j]] * 4, dtype=object)
                    continue
                rg = sc.regions[k]
                v = local_vertices(rg)
                q[i, j] = var((4, 2), v.min(0) - d_p, v.max(0) + d_p)
                p[i, j] = q[i, j] @ _obj(rg.rotation[:, :2].T) + _obj(rg.translation)
                for l in range(4):
                    dq = q[i, j, l] - u[i, j]
                    bound("cop", dq[0] * dq[0] + dq[1] * dq[1], -np.inf, d_p**2)
                    for a in range(3):
                        bound("pbox", p[i, j, l, a], p_lo[a], p_hi[a])
                fbar[i, j] = var(
                    (2, 3),
                    [-rg.mu * f_max, -rg.mu * f_max, 0],
                    [rg.mu * f_max, rg.mu * f_max, f_max],
                )
                f[i, j] = fbar[i, j] @ _obj(rg.rotation.T)
                for l in range(2):
                    fx, fy, fz = fbar[i, j, l]
                    bound("friction", fx * fx + fy * fy - rg.mu**2 * fz * fz, -np.inf, 0.0)
        for i in range(n_p):
            c1, c2, ftot, dyn = piece_dynamics(c[i], [f[i, j] for j in range(n_c)], g, dtsq[i])
            for e in dyn:
                bound("dyn", e, 0.0, 0.0)
            self._torque_terms.append(
                (c[i], ftot, [(p[i, j], f[i, j]) for j in range(n_c) if self.seq[i, j] != SWING])
            )
            if torque_balance:
                tau = self._tau(i)
            for l in range(tau.shape[0] if torque_balance else 0):
                for a in range(3):
                    bound("torque", tau[l, a], 0.0, 0.0)
            if i == 0:
                for a in range(3):
                    bound("v0", c1[0, a] - float(sc.comd0[a]) * dt[0], 0.0, 0.0)
            if i == n_p - 1:
                for a in range(3):
                    bound("vf", c1[-1, a] - float(sc.final_com_velocity[a]) * dt[i], 0.0, 0.0)
                    bound("af", c2[-1, a] - float(sc.final_com_acceleration[a]) * dtsq[i], 0, 0)
            if i > 0:
                c1p = bezier.derivative(c[i - 1])
                for a in range(3):
                    bound("C1", c1p[-1, a] * dt[i] - c1[0, a] * dt[i - 1], 0.0, 0.0)
            for j in range(n_c):
                for l in range(4):
                    d = c[i, l] - r[i, j]
                    bound(
                        "com",
                        sum(x * x for x in d),
                        prm["min_com_to_contact_distance"] ** 2,
                        prm["max_com_to_contact_distance"] ** 2,
                    )
            if i > 0:
                for j1 in range(n_c):
                    for j2 in range(j1 + 1, n_c):
                        d = r[i, j1] - r[i, j2]
                        bound(
                            "feet",
                            sum(x * x for x in d),
                            prm["min_inter_contact_distance"] ** 2,
                            np.inf,
                        )
                if sc.crossover is not None:
                    ja, jb = sc.crossover["contacts"]
                    e = sc.crossover["axis"]
                    bound(
                        "cross",
                        sum(e[a] * (r[i, ja][a] - r[i, jb][a]) for a in range(3)),
                        sc.crossover["min"],
                        np.inf,
                    )
        self.dt, self.c, self.r, self.u, self.q, self.p, self.f, self.fbar = (
            dt,
            c,
            r,
            u,
            q,
            p,
            f,
            fbar,
        )
        self.x = ca.vertcat(*self._x)
        self.lbx, self.ubx = np.array(self._lbx), np.array(self._ubx)
        self._index = {self._x[n].name(): n for n in range(len(self._x))}
        self._finish()

    def _finish(self) -> None:
        self.gexpr = ca.vertcat(
            *[ca.SX(gi) if isinstance(gi, float | int) else gi for gi in self._g]
        )
        self.lbg, self.ubg = np.array(self._lbg, float), np.array(self._ubg, float)
        self._solvers: dict = {}

    def _tau(self, i: int):
        """Bernstein coefficients of sum_j p_j x f_j - c x f_tot on piece i, (5.3)."""
        if i not in self._tau_cache:
            c, ftot, pf = self._torque_terms[i]
            tau = -bezier.cross(c, ftot)
            for p, f in pf:
                tau = tau + bezier.cross(p, f)
            self._tau_cache[i] = tau
        return self._tau_cache[i]

    def add_torque_balance(self) -> None:
        """Add the torque-balance rows (5.3) to an NLP built with ``torque_balance=False``."""
        if "torque" in self._gname:
            return
        for i in range(len(self._torque_terms)):
            for x in self._tau(i).ravel():
                self._gname.append("torque")
                self._g.append(x)
                self._lbg.append(0.0)
                self._ubg.append(0.0)
        self._finish()

    def torque_residual(self):
        """Sum of squared torque-balance coefficients over all pieces (an SX expression)."""
        return sum(
            float(0) + x * x for i in range(len(self._torque_terms)) for x in self._tau(i).ravel()
        )

    # -- helpers ---------------------------------------------------------------------
    def evaluate(self, arr, xs):
        """Numeric value of an object array of SX expressions / floats at ``xs``."""
        flat = [e for e in np.asarray(arr, dtype=object).ravel()]
        fn = ca.Function(
            "e",
            [self.x],
            [ca.vertcat(*[ca.SX(e) if not isinstance(e, ca.SX) else e for e in flat])],
        )
        return np.asarray(fn(xs)).reshape(np.asarray(arr, dtype=object).shape)

    def _set_guess(self, x0, r, new, dts, com, fbar, cop) -> None:
        n_p, n_c = self.seq.shape

        def setv(sym, val):
            if isinstance(sym, ca.SX) and sym.is_symbolic():
                x0[self._index[sym.name()]] = val

        for i, j in np.ndindex(n_p, n_c):
            if new[i, j] is not None:
                for a in range(2):
                    setv(self.u[i, j, a], new[i, j][a])
        for idx in np.ndindex(*com.shape):
            setv(self.c[idx], com[idx])
        for i in range(n_p):
            if self.problem.timing == "variable":
                setv(self.dt[i], dts[i])
            for j in range(n_c):
                if self.seq[i, j] != SWING:
                    for idx in np.ndindex(2, 3):
                        setv(self.fbar[i, j][idx], fbar[i, j][idx])
                    for idx in np.ndindex(4, 2):
                        setv(self.q[i, j][idx], cop[i, j, idx[1]])

    def _ipopt(self, objective: str | None, opts: dict, lbg, ubg):
        key = (objective, tuple(sorted(opts.items())))
        if key not in self._solvers:
            f = self.torque_residual() if objective == "torque_residual" else 0
            self._solvers[key] = ca.nlpsol(
                "seq", "ipopt", {"x": self.x, "f": f, "g": self.gexpr}, opts
            )
        lbg = self.lbg if lbg is None else lbg
        ubg = self.ubg if ubg is None else ubg
        return self._solvers[key], lbg, ubg, None

    def minlp_values(self, xs: np.ndarray) -> dict:
        """Values of every variable of the MINLP (``problem.model``) at the NLP point."""
        ev = [self.evaluate(a, xs) for a in (self.dt, self.c, self.r, self.p, self.f)]
        return minlp_values(self.problem, self.seq, ev[0].astype(float), *ev[1:])


__all__ = ["SequenceNLP"]
