"""Contact-sequence decomposition of the MINLP of 5.4: enumerate sequences, solve NLPs.

Strategy ``"sequence"`` of :func:`jaxloco.planners.plan`, a primal heuristic for the
MINLP built by :func:`jaxloco.planners.minlp.build`:

1. Enumerate the contact sequences (the binaries ``z``) that satisfy every constraint of
   5.4.5 on ``z`` alone (at most one region (5.8), the ℓ1 switching rule (5.9), no two
   consecutive swing pieces, no flight, initial and final contacts) and the implied
   step-length and reachability cuts of the tight formulation; drop those without
   footholds under the linear foothold rules (one LP per contact track, then one per
   sequence, :func:`foothold_margin`); order them (fewest swing pieces, then fewest
   re-steps in the same region, :func:`candidate_sequences`).
2. For each sequence, solve the continuous part of the MINLP with ``z`` fixed, written
   without the big-M disjunctions (only the assigned region's variables exist), with
   Ipopt in three stages: without the torque balance (5.3) from a walking-like guess (a
   cheap kinematic filter); least squares on the torque-balance residual under all other
   constraints, stopped once the residual stalls (zero residual = feasible; a positive
   one rejects the sequence); the full NLP from that point. The NLP is built once per
   problem with the sequence as parameters and bounds (:class:`ParametricSequenceNLP`,
   the default), or once per sequence (:class:`SequenceNLP`).
3. Map the NLP point back to every variable of the MINLP (the inactive regions' local
   variables are projected into their boxes), check it with SCIP's own feasibility check
   on the original model (``checkSol``) and return it.

Every plan therefore satisfies the unmodified MINLP (SCIP's tolerances) and then passes
:func:`jaxloco.planners.verify`; the decomposition only changes how a first feasible point
is searched for, not the problem. It is a heuristic: a sequence rejected by a local NLP
solve is not proven infeasible, so the search is not complete.
"""

from __future__ import annotations

import itertools
import logging
import time

import numpy as np

from jaxloco import bezier

log = logging.getLogger("jaxloco.planners")

SWING = -1
IPOPT_PER_SEQUENCE_S = 20.0  # CPU s of Ipopt per sequence before moving on
# Feasibility problem (zero objective): constraint violation is what matters.
IPOPT_OPTIONS = {
    "tol": 1e-6,
    "constr_viol_tol": 1e-9,
    "mu_strategy": "adaptive",
    # Successful solves take 50-400 iterations here; failing ones run into the thousands.
    "max_iter": 600,
}
# Least-squares torque residual (sum of squared Bernstein coefficients, (m/s)^2 m^2 per unit
# mass) below which the full NLP is solved from the least-squares point. Feasible sequences
# reach ~1e-12 here; infeasible ones stop at 1e0-1e2.
TORQUE_RESIDUAL_MAX = 1e-6
RESIDUAL_MAX_ITER = 300  # the feasible scenario-2 sequence needs ~170 iterations
RESIDUAL_SEGMENT_ITER = 40  # iterations per segment of the least-squares stage
RESIDUAL_STALL = 0.1  # a segment that lowers the residual by less than this has stalled
# Parametric NLP: one Ipopt run, stopped from its iteration callback once the residual is
# below TORQUE_RESIDUAL_MAX or fell by less than RESIDUAL_WINDOW_DROP over the last
# RESIDUAL_WINDOW iterations. On scenario 2 the infeasible sequences stop after 36-54
# iterations (80 with segments, whose restarts lose the barrier state); the feasible one
# falls by 50-90 % per 10 iterations until it is below the threshold.
RESIDUAL_WINDOW = 15
RESIDUAL_WINDOW_DROP = 0.05
KINEMATIC_MAX_ITER = 150  # kinematic stages that succeed take 5-40 iterations
# Most sequences reaching the kinematic stage are (locally) infeasible: Ipopt's
# infeasibility mode detects that in about half the iterations (scenario 2: 5.1 s against
# 7.3 s overall, same sequences accepted). A limited-memory Hessian was 17 % slower.
KINEMATIC_OPTIONS: dict = {"expect_infeasible_problem": "yes"}
# Relaxed CoP distance bounds (m) tried when the full NLP fails after the kinematic stage.
# Off by default: on scenario 2 it rescued no sequence that the direct solve missed and
# doubled the time spent on sequences that fail.
HOMOTOPY: tuple = ()


def _contact_tracks(n_p: int, k0, kf, n_e: int, step_ok, hops) -> list[tuple[int, ...]]:
    """All region/swing tracks of one contact over ``n_p`` pieces (5.4.5 on one contact)."""
    out = []

    def rec(track):
        i = len(track)
        if i == n_p:
            out.append(tuple(track))
            return
        prev = track[-1]
        opts = []
        if i == n_p - 1 and kf is not None:
            opts = [kf]
        else:
            opts = list(range(n_e)) + [SWING]
        for o in opts:
            if o == SWING:
                if prev == SWING:
                    continue  # no two consecutive swing pieces
            elif prev != SWING and prev != o:
                continue  # l1 rule: reassignment needs a swing piece
            elif prev == SWING:
                last = next((t for t in reversed(track) if t != SWING), None)
                if last is not None and not step_ok[last, o]:
                    continue  # step longer than delta_r_max
            if o != SWING and kf is not None and np.isfinite(hops[o, kf]):
                if (n_p - 1 - i) < 2 * hops[o, kf]:
                    continue  # cannot reach the final region any more
            elif o != SWING and kf is not None:
                continue
            rec(track + [o])

    rec([k0 if k0 is not None else SWING])
    return out


def candidate_sequences(
    scenario, max_sequences: int | None = None, lp_filter: bool = True, seed: int | None = None
) -> list[np.ndarray]:
    """Contact sequences ``(P, J)`` (region index or ``SWING``) that satisfy 5.4.5.

    Each contact's tracks obey (5.8), (5.9), no two consecutive swing pieces, the initial
    and final contacts, the step-length/reachability cuts, and have footholds on their own
    (an LP per track); pairs of tracks with a flight phase or with simultaneous regions
    further than ``2 max_com_to_contact_distance`` apart are dropped.

    Args:
        scenario: the planning problem.
        max_sequences: keep only the first ones of the order.
        lp_filter: also drop sequences whose footholds fail the joint LP (cross-over rule
            included, :func:`footholds_feasible`); :func:`solve_sequences` does that lazily.
        seed: ``None`` breaks ties of the order lexicographically; an integer breaks them
            in a random order drawn from ``numpy.random.default_rng(seed)`` (the analogue of
            SCIP's permutation seed, to measure how much the time depends on the tie order).

    Returns:
        The sequences, ordered by fewest swing pieces, then fewest re-steps in the same
        region, then the latest swing piece, then the tie-break.
    """
    from .minlp import region_inf_distances

    prm = scenario.parameters
    n_p, n_e = scenario.num_pieces, len(scenario.regions)
    dist = region_inf_distances(scenario)
    step_ok = dist <= prm["delta_r_max"] + 1e-6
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
    tracks = []
    for j, ct in enumerate(scenario.contacts):
        tr = _contact_tracks(n_p, ct.region, scenario.final_regions[j], n_e, step_ok, hops)
        # footholds must exist for each contact on its own (one small LP per track)
        tracks.append([t for t in tr if footholds_feasible(scenario, np.array(t)[:, None], [j])])
    far = dist > 2 * prm["max_com_to_contact_distance"] + 1e-6
    seqs = []
    for combo in itertools.product(*tracks):
        s = np.array(combo).T  # (P, J)
        if not prm["allow_flight"] and np.any(np.all(s == SWING, axis=1)):
            continue
        ok = True
        for i in range(n_p):
            ks = [k for k in s[i] if k != SWING]
            if any(far[a, b] for a in ks for b in ks):
                ok = False
                break
        if ok and (not lp_filter or footholds_feasible(scenario, s)):
            seqs.append(s)

    def key(s):
        n_swing = int(np.sum(s == SWING))
        # a swing to the region the contact already stands in is a wasted step
        resteps = 0
        for j in range(s.shape[1]):
            col = [k for k in s[:, j]]
            for i in range(1, len(col) - 1):
                if col[i] == SWING and col[i - 1] == col[i + 1]:
                    resteps += 1
        swing_pieces = [i for i in range(n_p) if np.any(s[i] == SWING)]
        last_swing = max(swing_pieces) if swing_pieces else 0
        return (n_swing, resteps, last_swing)

    if seed is None:
        seqs.sort(key=lambda s: (key(s), tuple(s.ravel())))
    else:
        tie = np.random.default_rng(seed).permutation(len(seqs))
        order = sorted(range(len(seqs)), key=lambda n: (key(seqs[n]), tie[n]))
        seqs = [seqs[n] for n in order]
    return seqs[:max_sequences] if max_sequences else seqs


def footholds_feasible(scenario, seq: np.ndarray, contacts=None) -> bool:
    """Whether :func:`foothold_margin` is nonnegative (an LP feasibility check)."""
    return foothold_margin(scenario, seq, contacts=contacts) >= 0.0


def _foothold_columns(scenario, seq: np.ndarray, contacts, extra: int = 0):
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


def foothold_margin(scenario, seq: np.ndarray, cap: float = 0.1, contacts=None) -> float:
    """Largest slack ``t <= cap`` with which footholds satisfy the linear foothold rules.

    One LP over the footholds of ``seq``: every foothold in its region's polygon, each
    step within ``delta_r_max - t`` per coordinate of the previous foothold (5.4.7 /
    problem.jl Δr), and the cross-over rule with margin ``t`` at every piece after the
    first. ``t < 0`` (returned as ``-inf``) means no footholds exist: the sequence is
    infeasible for the MINLP. ``contacts`` names the contact of each column of
    ``seq`` (default: all, in order); the cross-over rule needs both of its contacts.
    """
    from scipy.optimize import linprog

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


def footholds_global(scenario, seq: np.ndarray, target=None, time_limit: float = 2.0):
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
            walking-like guess of :meth:`SequenceNLP.initial_guess`; ``None``: any point.
        time_limit: SCIP's limit (s).

    Returns:
        ``(feasible, r)``: ``feasible`` is False only when SCIP proved infeasibility (a time
        limit counts as feasible); ``r`` the footholds ``(P, J, 3)`` found (or ``None``).
    """
    import pyscipopt as scip

    from .minlp import _bounds_box

    prm = scenario.parameters
    n_p, n_c = seq.shape
    ref, cols, _, _ = _foothold_columns(scenario, seq, list(range(n_c)))
    if cols == 0:
        return True, None
    r_lo, r_hi = _bounds_box(scenario)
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
            v = _vertices_local(rg)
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


def _obj(a: np.ndarray) -> np.ndarray:
    """Object array of Python floats: SX arithmetic with NumPy scalars converts each one."""
    return np.array(np.asarray(a, float).tolist(), dtype=object)


_VERTS: dict = {}


def _vertices_local(rg) -> np.ndarray:
    """``rg.vertices_local``, cached (the polygon is recomputed on every access)."""
    key = (rg.A.tobytes(), rg.b.tobytes())
    if key not in _VERTS:
        _VERTS[key] = rg.vertices_local
    return _VERTS[key]


def _guess_footholds(sc, seq: np.ndarray, lateral: float = 0.15, footholds=None):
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
            vl = _vertices_local(rg)
            if footholds is not None:
                loc = rg.to_local(footholds[i, j])[:2]
            else:
                loc = np.clip(rg.to_local(target)[:2], vl.min(0) + 0.01, vl.max(0) - 0.01)
            new[i, j] = loc
            r[i, j] = rg.to_world(loc)
    return r, new


def _walking_guess(problem, seq: np.ndarray, r: np.ndarray, height: float, dt0: float):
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


def _ipopt_options(verbose: bool, time_limit, objective, max_iter, options) -> dict:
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


def _run_ipopt(solver, x0, lbx, ubx, lbg, ubg, p=None) -> dict:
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


def _minlp_values(problem, seq, dt, cv, rv, pv, fv) -> dict:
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


class _StagedSolve:
    """Solve and stage logic shared by the fixed-sequence NLPs (needs ``_ipopt``,
    ``initial_guess``, ``lbx``, ``ubx``, ``lbg``, ``ubg`` and the row names ``_gname``)."""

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
        opts = _ipopt_options(verbose, time_limit, objective, max_iter, options)
        solver, lbg, ubg, p = self._ipopt(objective, opts, lbg, ubg)
        x0 = self.initial_guess() if x0 is None else x0
        return _run_ipopt(solver, x0, self.lbx, self.ubx, lbg, ubg, p=p)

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


class SequenceNLP(_StagedSolve):
    """The continuous part of the MINLP for one fixed contact sequence (CasADi + Ipopt).

    Variables: durations, CoM control points, one foothold per stance segment (local
    coordinates of its region), CoP control points and forces (local frames) of stance
    contacts. Constraints: those of :func:`jaxloco.planners.minlp.build` with ``z`` fixed.
    """

    def __init__(self, problem, seq: np.ndarray, torque_balance: bool = True):
        import casadi as ca

        self.problem, self.seq = problem, np.asarray(seq)
        sc = problem.scenario
        prm = sc.parameters
        n_p, n_c = self.seq.shape
        self._x, self._lbx, self._ubx, self._g, self._lbg, self._ubg = [], [], [], [], [], []
        self._ca = ca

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
        from .minlp import _bounds_box

        r_lo, r_hi = _bounds_box(sc)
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
                    v = _vertices_local(rg)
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
                v = _vertices_local(rg)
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
            c1 = bezier.derivative(c[i])
            c2 = bezier.derivative(c1)
            ftot = sum(f[i, j] for j in range(n_c))
            for l in range(2):
                for a in range(3):
                    bound("dyn", c2[l, a] - (float(g[a]) + ftot[l, a]) * dtsq[i], 0.0, 0.0)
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
        ca = self._ca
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
    def _eval(self, arr, xs):
        """Numeric value of an object array of SX expressions / floats at ``xs``."""
        ca = self._ca
        flat = [e for e in np.asarray(arr, dtype=object).ravel()]
        fn = ca.Function(
            "e",
            [self.x],
            [ca.vertcat(*[ca.SX(e) if not isinstance(e, ca.SX) else e for e in flat])],
        )
        return np.asarray(fn(xs)).reshape(np.asarray(arr, dtype=object).shape)

    def initial_guess(
        self,
        height: float = 0.95,
        dt0: float = 1.0,
        lateral: float = 0.15,
        footholds: np.ndarray | None = None,
    ) -> np.ndarray:
        """A walking-like start: CoM through the midpoints of the footholds (Catmull-Rom).

        Footholds: region centres shifted to the contact's side, or ``footholds`` (world,
        ``(P, J, 3)``, e.g. from :func:`footholds_global`) where given.
        """
        n_p, n_c = self.seq.shape
        x0 = np.clip(np.zeros(len(self._x)), self.lbx, self.ubx)

        def setv(sym, val):
            if isinstance(sym, self._ca.SX) and sym.is_symbolic():
                x0[self._index[sym.name()]] = val

        r, new = _guess_footholds(self.problem.scenario, self.seq, lateral, footholds)
        for i, j in np.ndindex(n_p, n_c):
            if new[i, j] is not None:
                for a in range(2):
                    setv(self.u[i, j, a], new[i, j][a])
        dts, com, fbar, cop = _walking_guess(self.problem, self.seq, r, height, dt0)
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
        return np.clip(x0, self.lbx, self.ubx)

    def _ipopt(self, objective: str | None, opts: dict, lbg, ubg):
        ca = self._ca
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
        ev = [self._eval(a, xs) for a in (self.dt, self.c, self.r, self.p, self.f)]
        return _minlp_values(self.problem, self.seq, ev[0].astype(float), *ev[1:])


def _residual_stalled(history: list, target: float, window: int, drop: float) -> bool:
    """Stopping rule of the least-squares stage on the residual ``history`` (one per iteration).

    Stop once the last residual is at most ``target`` (the sequence goes on), or when it is
    above it and fell by less than the fraction ``drop`` over the last ``window`` iterations
    (a positive local minimum of the residual: the sequence is rejected).
    """
    f = history[-1]
    if f <= target:
        return True
    return len(history) > window and f > (1.0 - drop) * history[-1 - window]


def _ResidualStall(nx: int, ng: int, n_par: int):
    """A CasADi iteration callback that stops Ipopt by :func:`_residual_stalled`."""
    import casadi as ca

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
            stop = _residual_stalled(
                self.history, TORQUE_RESIDUAL_MAX, RESIDUAL_WINDOW, RESIDUAL_WINDOW_DROP
            )
            return [1 if stop else 0]

    return ResidualStall()


class ParametricSequenceNLP:
    """The fixed-sequence NLP of :class:`SequenceNLP` for every sequence of a problem, built once.

    Same constraints and three stages as :class:`SequenceNLP`, but the contact sequence is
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

    Each solve is therefore the NLP that :class:`SequenceNLP` builds for that sequence, up
    to those rows (a test checks the constraint values at the same point), while the
    expression graph and the three ``nlpsol`` instances are built once per problem instead
    of once per sequence.

    Use :meth:`bind` to get the NLP of one sequence (the :class:`SequenceNLP` interface).
    Sequences that :meth:`supports` rejects (a contact without a region at the start or
    in the last piece) need :class:`SequenceNLP`.
    """

    def __init__(self, problem):
        import casadi as ca

        self._ca = ca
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
            c1 = bezier.derivative(c[i])
            c2 = bezier.derivative(c1)
            ftot = sum(f[i, j] for j in range(n_c))
            for l in range(2):
                for a in range(3):
                    row("dyn", c2[l, a] - (float(g[a]) + ftot[l, a]) * dtsq[i], i)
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

    def bind(self, seq: np.ndarray, torque_balance: bool = False) -> _BoundSequence:
        """The NLP of one contact sequence (parameters and bounds only; nothing is built)."""
        return _BoundSequence(self, np.asarray(seq), torque_balance)

    def solver(self, objective: str | None, torque: bool, opts: dict):
        """The cached ``nlpsol`` for a stage (built on first use).

        The least-squares stage (``objective="torque_residual"``) gets the stopping rule of
        :meth:`_BoundSequence.least_squares` as Ipopt's iteration callback.
        """
        key = (objective, torque, tuple(sorted(opts.items())))
        if key not in self._solvers:
            ca = self._ca
            f = ca.sumsqr(self.tau) if objective == "torque_residual" else 0
            gexpr = ca.vertcat(self.g_kin, self.tau) if torque else self.g_kin
            if objective == "torque_residual":
                if self._stall is None:
                    self._stall = _ResidualStall(self.x.numel(), gexpr.numel(), self._n_p)
                opts = opts | {"iteration_callback": self._stall}
            self._solvers[key] = ca.nlpsol(
                "pseq", "ipopt", {"x": self.x, "p": self.p_sym, "f": f, "g": gexpr}, opts
            )
        return self._solvers[key]


class _BoundSequence(_StagedSolve):
    """One sequence's NLP in a :class:`ParametricSequenceNLP` (see :class:`SequenceNLP`)."""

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
                vl = _vertices_local(rg)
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

    def initial_guess(
        self,
        height: float = 0.95,
        dt0: float = 1.0,
        lateral: float = 0.15,
        footholds: np.ndarray | None = None,
    ) -> np.ndarray:
        """The walking-like start of :meth:`SequenceNLP.initial_guess`."""
        par = self.parent
        n_p, n_c = par.shape
        x0 = np.clip(np.zeros(len(self.lbx)), self.lbx, self.ubx)
        r, new = _guess_footholds(self.problem.scenario, self.seq, lateral, footholds)
        for i, j in np.ndindex(n_p, n_c):
            rg = self.problem.scenario.regions[self.region[i, j]]
            x0[par._i_u[i, j]] = rg.to_local(r[i, j])[:2]
        dts, com, fbar, cop = _walking_guess(self.problem, self.seq, r, height, dt0)
        ok = par._i_c >= 0
        x0[par._i_c[ok]] = com[ok]
        if par._i_dt is not None:
            x0[par._i_dt] = dts
        for i, j in np.ndindex(n_p, n_c):
            if self.seq[i, j] != SWING:
                x0[par._i_f[i, j]] = fbar[i, j]
                x0[par._i_q[i, j]] = np.broadcast_to(cop[i, j], (4, 2))
        return np.clip(x0, self.lbx, self.ubx)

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
            ca = par._ca
            par._g_fn = ca.Function("g", [par.x, par.p_sym], [ca.vertcat(par.g_kin, par.tau)])
        g = np.asarray(par._g_fn(xs, self.p)).ravel()
        return g if self.torque else g[: len(self._lbg_kin)]

    def least_squares(self, x0, time_limit=None, verbose=False) -> dict:
        """The least-squares stage on the torque-balance residual (5.3), in one Ipopt run.

        Same role and threshold as :func:`least_squares_torque`, but Ipopt is stopped from
        its iteration callback (:func:`_residual_stalled`) instead of in restarted segments.
        """
        opts = _ipopt_options(verbose, time_limit, "torque_residual", RESIDUAL_MAX_ITER, None)
        solver = self.parent.solver("torque_residual", False, opts)
        self.parent._stall.history = []
        return _run_ipopt(solver, x0, self.lbx, self.ubx, self._lbg_kin, self._ubg_kin, p=self.p)

    def values(self, xs: np.ndarray) -> tuple:
        """World-frame ``(dt, c, r, p, f)`` at ``xs`` (swing CoPs at the foothold)."""
        n_p, n_c = self.parent.shape
        dt, c, r, p, f = (np.asarray(a).ravel() for a in self.parent._values(xs, self.p))
        r, p = r.reshape(n_p, n_c, 3), p.reshape(n_p, n_c, 4, 3)
        p[self.seq == SWING] = r[self.seq == SWING][:, None, :]
        return dt, c.reshape(n_p, 4, 3), r, p, f.reshape(n_p, n_c, 2, 3)

    def minlp_values(self, xs: np.ndarray) -> dict:
        """Values of every variable of the MINLP (``problem.model``) at the NLP point."""
        return _minlp_values(self.problem, self.seq, *self.values(xs))


def check_in_scip(problem, values: dict) -> bool:
    """SCIP's own feasibility check of a full assignment on the original MINLP."""
    m = problem.model
    sol = m.createSol()
    for v in m.getVars():
        m.setSolVal(sol, v, values[v.name])
    return bool(m.checkSol(sol, printreason=False, completely=True, original=True))


def least_squares_torque(nlp: SequenceNLP, x0, time_limit=None, verbose=False) -> dict:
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


def solve_sequences(
    problem,
    time_limit: float | None = None,
    verbose: bool = False,
    parametric: bool = True,
    seed: int | None = None,
):
    """Try contact sequences in order until one gives a feasible point of the MINLP.

    Each sequence: the fixed-sequence NLP without the torque balance first (a fast
    kinematic filter), then with it, through the CoP-distance homotopy of
    :meth:`SequenceNLP.solve_homotopy`; a point is accepted only if SCIP's check of the
    original MINLP passes.

    Args:
        problem: the built MINLP (:func:`jaxloco.planners.minlp.build`).
        time_limit: CPU s for the whole search.
        verbose: show Ipopt's log.
        parametric: solve every sequence with one :class:`ParametricSequenceNLP` built
            for the problem (default); ``False`` builds a :class:`SequenceNLP` per sequence.
        seed: tie order of the candidates (:func:`candidate_sequences`).

    Returns:
        ``(values, info)``: every MINLP variable's value, and ``rounds`` (one entry per
        sequence tried), ``time_s`` (CPU s, enumeration included), ``heuristic``.

    Raises:
        PlanningError: no sequence worked within the limit.
    """
    from .minlp import PlanningError

    t_start = time.process_time()
    seqs = candidate_sequences(problem.scenario, lp_filter=False, seed=seed)
    rounds = []
    n_lp = 0
    par = None
    for seq in seqs:
        left = None if time_limit is None else time_limit - (time.process_time() - t_start)
        if left is not None and left <= 0.1:
            break
        if not footholds_feasible(problem.scenario, seq):
            n_lp += 1
            continue
        lim = IPOPT_PER_SEQUENCE_S if left is None else min(left, IPOPT_PER_SEQUENCE_S)
        # Kinematic filter first: the NLP without the torque balance.
        if parametric and par is None:
            par = ParametricSequenceNLP(problem)
        if par is not None and par.supports(seq):
            kin = par.bind(seq)
        else:
            kin = SequenceNLP(problem, seq, torque_balance=False)
        res = kin.solve(
            kin.initial_guess(),
            lim,
            verbose,
            max_iter=KINEMATIC_MAX_ITER,
            options=KINEMATIC_OPTIONS,
        )
        rnd = {
            "sequence": seq.tolist(),
            "stages": [f"{res['status']} ({res['iterations']} it)"],
            "ipopt_time_s": res["time_s"],
        }
        rounds.append(rnd)
        if res["max_violation"] > 1e-6:
            rnd["max_violation"] = res["max_violation"]
            log.info("sequence %s: %s", seq.T.tolist(), rnd["stages"])
            continue
        # Least-squares torque balance under the other constraints: zero residual means
        # the sequence is feasible; a clearly positive one rejects it (elastic stage).
        if isinstance(kin, _BoundSequence):
            lsq = kin.least_squares(res["x"], lim, verbose)
        else:
            lsq = least_squares_torque(kin, res["x"], lim, verbose)
        rnd["stages"].append(f"{lsq['status']} ({lsq['iterations']} it)")
        rnd["ipopt_time_s"] += lsq["time_s"]
        rnd["torque_residual"] = lsq["objective"]
        # A stop on a small residual may leave an iterate slightly outside the other
        # constraints: the full NLP from it restores them (or the sequence fails there).
        if not lsq["objective"] <= TORQUE_RESIDUAL_MAX:
            rnd["max_violation"] = np.inf
            log.info("sequence %s: %s", seq.T.tolist(), rnd["stages"])
            continue
        nlp = kin
        nlp.add_torque_balance()
        res = nlp.solve_homotopy(lsq["x"], lim, verbose=verbose, kinematic_stage=False)
        rnd |= {
            "stages": rnd["stages"] + res["stages"],
            "ipopt_time_s": rnd["ipopt_time_s"] + res["time_s"],
            "max_violation": res["max_violation"],
        }
        log.info("sequence %s: %s", seq.T.tolist(), rnd["stages"])
        if res["max_violation"] <= 1e-7:
            values = nlp.minlp_values(res["x"])
            rnd["scip_check"] = check_in_scip(problem, values)
            if rnd["scip_check"]:
                info = {
                    "rounds": rounds,
                    "heuristic": "sequence+ipopt",
                    "n_candidates": len(seqs),
                    "n_rejected_by_lp": n_lp,
                    "ipopt_options": dict(IPOPT_OPTIONS)
                    | {"kinematic_stage": dict(KINEMATIC_OPTIONS)},
                    "nlp": "parametric" if isinstance(nlp, _BoundSequence) else "per-sequence",
                    "seed": seed,
                }
                return values, info | {"time_s": time.process_time() - t_start}
    raise PlanningError(
        f"sequence search: no feasible plan after {len(rounds)} NLPs "
        f"({n_lp} sequences rejected by the foothold LP) of {len(seqs)} sequences"
    )
