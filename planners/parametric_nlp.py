"""The fixed-sequence NLP for every contact sequence of a problem, built once (CasADi + Ipopt).

The NLP of :class:`~jaxloco.planners.sequence_nlp.SequenceNLP` (the MINLP of 5.4 with
``z`` fixed) with the contact sequence as data: region frames, polygon rows and friction
coefficients are CasADi parameters, and the sequence's structure is carried by bounds
only, so that the expression graph and the Ipopt instances are built once per problem.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from jaxloco import bezier

from .nlp_points import minlp_values, piece_dynamics
from .nlp_stages import (
    RESIDUAL_MAX_ITER,
    StagedSolve,
    ipopt_options,
    residual_stall_callback,
    run_ipopt,
)
from .regions import SWING, local_vertices


class ParametricSequenceNLP:
    """The fixed-sequence NLP of ``SequenceNLP`` for every sequence of a problem, built once.

    Same constraints and three stages as ``SequenceNLP``, but the contact sequence is
    data: for every piece and contact, the region's frame ``(R_k, t_k)``, polygon rows
    ``A_k`` and friction coefficient ``mu_k`` are CasADi parameters, and the sequence's
    structure is carried by bounds only. Every piece and contact has a foothold ``u`` (local
    coordinates), CoP control points ``q`` and force control points ``f̄``:

    - a stance segment keeps its foothold by rows ``u[i] - u[i-1] = 0`` (the polygon's
      bounds are on the segment's first copy only; repeated active bounds are degenerate);
    - swing forces and CoPs are fixed at zero, which Ipopt removes
      (``fixed_variable_treatment = make_parameter``);
    - rows of an absent constraint (e.g. the step limit inside a stance segment) get
      infinite bounds;
    - rows implied by the others are left out: the polygon when every region is an
      axis-aligned box in its frame, the world boxes on ``r`` and ``p``.

    Each solve is therefore the NLP that ``SequenceNLP`` builds for that sequence, up
    to those rows (a test checks the constraint values at the same point), while the
    expression graph and the three ``nlpsol`` instances are built once per problem instead
    of once per sequence.

    Use :meth:`bind` to get the NLP of one sequence (the ``SequenceNLP`` interface).
    Sequences that :meth:`supports` rejects (a contact without a region at the start or
    in the last piece) need ``SequenceNLP``.
    """

    def __init__(self, problem):
        self.problem = problem
        sc = problem.scenario
        prm = sc.parameters
        n_p, n_c = sc.num_pieces, len(sc.contacts)
        n_h = max(len(rg.b) for rg in sc.regions)
        # local polygons that are their own bounding boxes (rows A of +-unit vectors)
        boxes = all(np.all(np.sum(np.abs(rg.A) > 1e-12, axis=1) == 1) for rg in sc.regions)
        self.shape, self.n_h = (n_p, n_c), n_h
        xs, lbx, ubx = [], [], []

        def var(shape, lb=0.0, ub=0.0):
            lb = np.broadcast_to(np.asarray(lb, float), shape)
            ub = np.broadcast_to(np.asarray(ub, float), shape)
            idx = np.zeros(shape, dtype=int)
            sym = np.empty(shape, dtype=object)
            for n in np.ndindex(*shape):
                idx[n] = len(xs)
                sym[n] = ca.SX.sym(f"x{len(xs)}")
                xs.append(sym[n])
                lbx.append(float(lb[n]))
                ubx.append(float(ub[n]))
            return sym, idx

        n_par = 9 + 3 + 2 * n_h + 1  # R, t, A, mu per (piece, contact)
        self._n_par = n_par
        par = ca.SX.sym("p", n_p * n_c * n_par)
        self.p_sym = par

        def prm_of(i, j):
            o = (i * n_c + j) * n_par
            rot = np.array([[par[o + 3 * a + b] for b in range(3)] for a in range(3)], object)
            tr = np.array([par[o + 9 + a] for a in range(3)], dtype=object)
            a_ = np.array(
                [[par[o + 12 + 2 * h + b] for b in range(2)] for h in range(n_h)], dtype=object
            )
            return rot, tr, a_, par[o + 12 + 2 * n_h]

        vb = np.vectorize(lambda v: v.getLbOriginal(), otypes=[float])
        ub_ = np.vectorize(lambda v: v.getUbOriginal(), otypes=[float])
        g = sc.gravity
        if problem.timing == "variable":
            lo, hi = problem.dt[0].getLbOriginal(), problem.dt[0].getUbOriginal()
            dt, self._i_dt = var((n_p,), lo, hi)
        else:
            dt, self._i_dt = np.array([float(x) for x in problem.dt], dtype=object), None
        dtsq = dt * dt
        c, i_c = var((n_p, 4, 3), vb(problem.c), ub_(problem.c))
        i_c = i_c.copy()
        # C0: the first control point is the previous piece's last (and c(0) is data)
        for a in range(3):
            c[0, 0, a] = float(sc.com0[a])
        i_c[0, 0] = -1
        for i in range(1, n_p):
            c[i, 0], i_c[i, 0] = c[i - 1, 3], i_c[i - 1, 3]
        self._i_c = i_c
        u, self._i_u = var((n_p, n_c, 2))
        q, self._i_q = var((n_p, n_c, 4, 2))
        fbar, self._i_f = var((n_p, n_c, 2, 3))
        rows, g_rows = [], []  # (name, i, j, h) per row

        def row(name, expr, i=-1, j=-1, h=-1):
            rows.append((name, i, j, h))
            g_rows.append(expr)

        ueff = np.empty((n_p, n_c, 2), dtype=object)
        r = np.empty((n_p, n_c, 3), dtype=object)
        p = np.empty((n_p, n_c, 4, 3), dtype=object)
        f = np.empty((n_p, n_c, 2, 3), dtype=object)
        for i in range(n_p):
            for j in range(n_c):
                rot, tr, a_, mu = prm_of(i, j)
                ueff[i, j] = u[i, j]
                if i > 0:  # a stance segment keeps its foothold (bounds [0, 0] there)
                    for a in range(2):
                        row("same", u[i, j, a] - u[i - 1, j, a], i, j, a)
                r[i, j] = rot[:, :2] @ ueff[i, j] + tr
                # Rows implied by the others are left out: the polygon where every region is
                # an axis-aligned box in its frame (u's bounds are that box); the world box
                # on r (r is in a region); the box on p (within d_p of r, in the box).
                for h in range(n_h if not boxes else 0):
                    row("poly", a_[h] @ u[i, j], i, j, h)
                if i > 0:
                    for a in range(3):
                        row("dr", r[i, j, a] - r[i - 1, j, a], i, j, a)
                p[i, j] = q[i, j] @ rot[:, :2].T + tr
                f[i, j] = fbar[i, j] @ rot.T
                for l in range(4):
                    dq = q[i, j, l] - ueff[i, j]
                    row("cop", dq[0] * dq[0] + dq[1] * dq[1], i, j, l)
                for l in range(2):
                    fx, fy, fz = fbar[i, j, l]
                    row("friction", fx * fx + fy * fy - mu * mu * fz * fz, i, j, l)
        tau = []
        for i in range(n_p):
            c1, c2, ftot, dyn = piece_dynamics(c[i], [f[i, j] for j in range(n_c)], g, dtsq[i])
            for e in dyn:
                row("dyn", e, i)
            t_i = -bezier.cross(c[i], ftot)
            for j in range(n_c):
                t_i = t_i + bezier.cross(p[i, j], f[i, j])
            tau.extend(t_i.ravel())
            if i == 0:
                for a in range(3):
                    row("v0", c1[0, a] - float(sc.comd0[a]) * dt[0], i)
            if i == n_p - 1:
                for a in range(3):
                    row("vf", c1[-1, a] - float(sc.final_com_velocity[a]) * dt[i], i)
                    row("af", c2[-1, a] - float(sc.final_com_acceleration[a]) * dtsq[i], i)
            if i > 0:
                c1p = bezier.derivative(c[i - 1])
                for a in range(3):
                    row("C1", c1p[-1, a] * dt[i] - c1[0, a] * dt[i - 1], i)
            for j in range(n_c):
                for l in range(4):
                    d = c[i, l] - r[i, j]
                    row("com", sum(x * x for x in d), i, j, l)
            if i > 0:
                for j1 in range(n_c):
                    for j2 in range(j1 + 1, n_c):
                        d = r[i, j1] - r[i, j2]
                        row("feet", sum(x * x for x in d), i, j1, j2)
                if sc.crossover is not None:
                    ja, jb = sc.crossover["contacts"]
                    e = sc.crossover["axis"]
                    row("cross", sum(e[a] * (r[i, ja][a] - r[i, jb][a]) for a in range(3)), i)
        self.x = ca.vertcat(*xs)
        self.lbx0, self.ubx0 = np.array(lbx), np.array(ubx)
        self.g_kin = ca.vertcat(*[ca.SX(e) if isinstance(e, float | int) else e for e in g_rows])
        self.tau = ca.vertcat(*tau)
        self.rows = rows
        names = np.array([nm for nm, *_ in rows])
        self._row_name = names
        self._row_ijh = np.array([idx for _, *idx in rows], dtype=int).reshape(-1, 3)
        lbg, ubg = np.full(len(rows), -np.inf), np.full(len(rows), np.inf)
        eq = np.isin(names, ["dyn", "v0", "vf", "af", "C1"])
        lbg[eq], ubg[eq] = 0.0, 0.0
        com = names == "com"
        lbg[com] = prm["min_com_to_contact_distance"] ** 2
        ubg[com] = prm["max_com_to_contact_distance"] ** 2
        lbg[names == "feet"] = prm["min_inter_contact_distance"] ** 2
        if sc.crossover is not None:
            lbg[names == "cross"] = sc.crossover["min"]
        self._lbg0, self._ubg0 = lbg, ubg
        self._values = ca.Function(
            "values",
            [self.x, par],
            [ca.vertcat(*[ca.SX(e) if isinstance(e, float | int) else e for e in a.ravel()])
             for a in (dt, c, r, p, f)],
        )  # fmt: skip
        self._solvers: dict = {}
        self._g_fn = None
        self._stall = None
        self._n_p = par.numel()

    def supports(self, seq: np.ndarray) -> bool:
        """Whether every piece of every contact has a region (stance or landing)."""
        seq = np.asarray(seq)
        for j, ct in enumerate(self.problem.scenario.contacts):
            if ct.region is None and seq[0, j] == SWING:
                return False
            if seq[-1, j] == SWING:
                return False
        return True

    def bind(self, seq: np.ndarray, torque_balance: bool = False) -> BoundSequenceNLP:
        """The NLP of one contact sequence (parameters and bounds only; nothing is built)."""
        return BoundSequenceNLP(self, np.asarray(seq), torque_balance)

    def solver(self, objective: str | None, torque: bool, opts: dict):
        """The cached ``nlpsol`` for a stage (built on first use).

        The least-squares stage (``objective="torque_residual"``) gets the stopping rule of
        :meth:`BoundSequenceNLP.least_squares` as Ipopt's iteration callback.
        """
        key = (objective, torque, tuple(sorted(opts.items())))
        if key not in self._solvers:
            f = ca.sumsqr(self.tau) if objective == "torque_residual" else 0
            gexpr = ca.vertcat(self.g_kin, self.tau) if torque else self.g_kin
            if objective == "torque_residual":
                if self._stall is None:
                    self._stall = residual_stall_callback(self.x.numel(), gexpr.numel(), self._n_p)
                opts = opts | {"iteration_callback": self._stall}
            self._solvers[key] = ca.nlpsol(
                "pseq", "ipopt", {"x": self.x, "p": self.p_sym, "f": f, "g": gexpr}, opts
            )
        return self._solvers[key]


class BoundSequenceNLP(StagedSolve):
    """One sequence's NLP in a :class:`ParametricSequenceNLP` (the ``SequenceNLP`` interface)."""

    kind = "parametric"

    def __init__(self, parent: ParametricSequenceNLP, seq: np.ndarray, torque_balance: bool):
        self.parent, self.problem, self.seq = parent, parent.problem, seq
        sc = parent.problem.scenario
        prm = sc.parameters
        n_p, n_c = parent.shape
        if not parent.supports(seq):
            raise ValueError("sequence has a contact without a region; use SequenceNLP")
        d_p, f_max = prm["max_cop_distance"], prm["max_force"]
        lbx, ubx = parent.lbx0.copy(), parent.ubx0.copy()
        pv = np.zeros((n_p, n_c, parent._n_par))
        region = np.zeros((n_p, n_c), dtype=int)
        new = np.zeros((n_p, n_c), dtype=bool)  # a foothold variable starts here
        stance = seq != SWING
        for i in range(n_p):
            for j, ct in enumerate(sc.contacts):
                k = seq[i, j] if stance[i, j] else seq[i + 1, j]
                region[i, j] = k
                rg = sc.regions[k]
                n_hk = len(rg.b)
                a_pad = np.zeros((parent.n_h, 2))
                a_pad[:n_hk] = rg.A
                pv[i, j] = np.concatenate(
                    [rg.rotation.ravel(), rg.translation, a_pad.ravel(), [rg.mu]]
                )
                vl = local_vertices(rg)
                iu = parent._i_u[i, j]
                if i == 0 and ct.region is not None:
                    lbx[iu] = ubx[iu] = rg.to_local(ct.position)[:2]
                elif i == 0 or not stance[i, j]:
                    new[i, j] = True
                    lbx[iu], ubx[iu] = vl.min(0), vl.max(0)
                else:  # inherited ("same" rows): bounds only on the first copy, or
                    # an active bound would be repeated on every copy (degenerate)
                    lbx[iu], ubx[iu] = -np.inf, np.inf
                if stance[i, j]:
                    iq = parent._i_q[i, j]
                    lbx[iq] = np.broadcast_to(vl.min(0) - d_p, iq.shape)
                    ubx[iq] = np.broadcast_to(vl.max(0) + d_p, iq.shape)
                    i_f = parent._i_f[i, j]
                    lbx[i_f] = np.broadcast_to([-rg.mu * f_max, -rg.mu * f_max, 0.0], i_f.shape)
                    ubx[i_f] = np.broadcast_to([rg.mu * f_max, rg.mu * f_max, f_max], i_f.shape)
        self.region, self.new = region, new
        lbg, ubg = parent._lbg0.copy(), parent._ubg0.copy()
        names, ijh = parent._row_name, parent._row_ijh
        for n, (nm, (i, j, h)) in enumerate(zip(names, ijh, strict=True)):
            if nm == "poly" and new[i, j] and h < len(sc.regions[region[i, j]].b):
                ubg[n] = sc.regions[region[i, j]].b[h]
            elif nm == "dr" and not stance[i, j]:
                lbg[n], ubg[n] = -prm["delta_r_max"], prm["delta_r_max"]
            elif nm == "same" and stance[i, j]:
                lbg[n], ubg[n] = 0.0, 0.0
            elif stance[i, j] and nm == "cop":
                ubg[n] = d_p**2
            elif stance[i, j] and nm == "friction":
                ubg[n] = 0.0
        self.p = pv.ravel()
        self.lbx, self.ubx = lbx, ubx
        self._lbg_kin, self._ubg_kin = lbg, ubg
        self.torque = False
        if torque_balance:
            self.add_torque_balance()
        else:
            self._set_rows()

    def _set_rows(self) -> None:
        n_tau = self.parent.tau.numel() if self.torque else 0
        self.lbg = np.concatenate([self._lbg_kin, np.zeros(n_tau)])
        self.ubg = np.concatenate([self._ubg_kin, np.zeros(n_tau)])
        self._gname = list(self.parent._row_name) + ["torque"] * n_tau

    def add_torque_balance(self) -> None:
        """Solve with the torque-balance rows (5.3) from now on."""
        self.torque = True
        self._set_rows()

    def _set_guess(self, x0, r, new, dts, com, fbar, cop) -> None:
        par = self.parent
        n_p, n_c = par.shape
        for i, j in np.ndindex(n_p, n_c):
            rg = self.problem.scenario.regions[self.region[i, j]]
            x0[par._i_u[i, j]] = rg.to_local(r[i, j])[:2]
        ok = par._i_c >= 0
        x0[par._i_c[ok]] = com[ok]
        if par._i_dt is not None:
            x0[par._i_dt] = dts
        for i, j in np.ndindex(n_p, n_c):
            if self.seq[i, j] != SWING:
                x0[par._i_f[i, j]] = fbar[i, j]
                x0[par._i_q[i, j]] = np.broadcast_to(cop[i, j], (4, 2))

    def _ipopt(self, objective: str | None, opts: dict, lbg, ubg):
        torque = self.torque and objective != "torque_residual"
        solver = self.parent.solver(objective, torque, opts)
        if torque:
            lbg = self.lbg if lbg is None else lbg
            ubg = self.ubg if ubg is None else ubg
        else:  # the NLP without the torque rows (kinematic and least-squares stages)
            n = len(self._lbg_kin)
            lbg = self._lbg_kin if lbg is None else lbg[:n]
            ubg = self._ubg_kin if ubg is None else ubg[:n]
        return solver, lbg, ubg, self.p

    def from_values(self, dt, c, r, p, f) -> np.ndarray:
        """The NLP point of world-frame values ``(dt, c, r, p, f)`` (inverse of :meth:`values`).

        Footholds, CoPs and forces are expressed in each piece's region frame; swing CoPs and
        forces and fixed variables take their bounds' values.
        """
        par, sc = self.parent, self.problem.scenario
        n_p, n_c = par.shape
        x = np.clip(np.zeros(len(self.lbx)), self.lbx, self.ubx)
        if par._i_dt is not None:
            x[par._i_dt] = dt
        ok = par._i_c >= 0
        x[par._i_c[ok]] = np.asarray(c)[ok]
        for i, j in np.ndindex(n_p, n_c):
            rg = sc.regions[self.region[i, j]]
            x[par._i_u[i, j]] = rg.to_local(r[i, j])[:2]
            if self.seq[i, j] != SWING:
                x[par._i_q[i, j]] = rg.to_local(p[i, j])[:, :2]
                x[par._i_f[i, j]] = np.asarray(f[i, j]) @ rg.rotation
        return np.where(self.lbx == self.ubx, self.lbx, x)

    def constraint_values(self, xs: np.ndarray) -> np.ndarray:
        """Row values ``g(x)`` of the current NLP (torque rows last when included)."""
        par = self.parent
        if par._g_fn is None:
            par._g_fn = ca.Function("g", [par.x, par.p_sym], [ca.vertcat(par.g_kin, par.tau)])
        g = np.asarray(par._g_fn(xs, self.p)).ravel()
        return g if self.torque else g[: len(self._lbg_kin)]

    def least_squares(self, x0, time_limit=None, verbose=False) -> dict:
        """The least-squares stage on the torque-balance residual (5.3), in one Ipopt run.

        Same role and threshold as
        :func:`~jaxloco.planners.nlp_stages.least_squares_torque`, but Ipopt is stopped
        from its iteration callback (:func:`~jaxloco.planners.nlp_stages.residual_stalled`)
        instead of in restarted segments.
        """
        opts = ipopt_options(verbose, time_limit, "torque_residual", RESIDUAL_MAX_ITER, None)
        solver = self.parent.solver("torque_residual", False, opts)
        self.parent._stall.history = []
        return run_ipopt(solver, x0, self.lbx, self.ubx, self._lbg_kin, self._ubg_kin, p=self.p)

    def values(self, xs: np.ndarray) -> tuple:
        """World-frame ``(dt, c, r, p, f)`` at ``xs`` (swing CoPs at the foothold)."""
        n_p, n_c = self.parent.shape
        dt, c, r, p, f = (np.asarray(a).ravel() for a in self.parent._values(xs, self.p))
        r, p = r.reshape(n_p, n_c, 3), p.reshape(n_p, n_c, 4, 3)
        p[self.seq == SWING] = r[self.seq == SWING][:, None, :]
        return dt, c.reshape(n_p, 4, 3), r, p, f.reshape(n_p, n_c, 2, 3)

    def minlp_values(self, xs: np.ndarray) -> dict:
        """Values of every variable of the MINLP (``problem.model``) at the NLP point."""
        return minlp_values(self.problem, self.seq, *self.values(xs))


__all__ = ["BoundSequenceNLP", "ParametricSequenceNLP"]
