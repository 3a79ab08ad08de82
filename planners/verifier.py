"""The plan verifier: re-checks a ``jaxloco.plan/1`` document independently of the solver.

Every constraint family of the MINLP (thesis 5.2-5.4) is recomputed from the plan's
control points at dense time samples, with NumPy only (no solver, no scenario file), and
compared with an absolute tolerance. The region data the plan carries are checked too:
each region's vertices must lie on one plane, form a convex polygon counter-clockwise
about the region's unit normal.
"""

from __future__ import annotations

import numpy as np

from jaxloco import bezier

from .document import PLAN_SCHEMA

# Verification tolerances (absolute; SCIP's feasibility tolerance is 1e-6 per constraint).
TOLERANCES = {
    "durations": 1e-6,
    "initial_conditions": 1e-6,
    "final_conditions": 1e-5,
    "continuity": 1e-5,
    "dynamics": 1e-4,
    "torque_balance": 1e-4,
    "friction_cone": 1e-4,  # forces are per unit mass (m/s^2)
    "normal_force": 1e-4,
    "swing_force": 1e-4,
    "region_membership": 1e-5,
    "cop_on_region": 1e-5,
    "cop_distance": 1e-5,
    "com_to_contact_distance": 1e-5,
    "inter_contact_distance": 1e-5,
    "crossover": 1e-5,
    "contact_sequence": 0.0,
    "contact_position_fixed": 1e-5,
    "region_geometry": 1e-6,  # m off the plane or outside convexity; |normal| - 1
}
N_SAMPLES = 101  # dense samples per piece


class VerificationError(ValueError):
    """A plan violates a constraint beyond tolerance (a solver or formulation bug)."""

    def __init__(self, message: str, report: dict):
        super().__init__(message)
        self.report = report


class _Arrays:
    """The plan's numbers as arrays; raises ValueError on malformed documents."""

    def __init__(self, plan: dict):
        try:
            if plan.get("schema") != PLAN_SCHEMA:
                raise ValueError(f"schema must be {PLAN_SCHEMA!r}, got {plan.get('schema')!r}")
            self.g = np.asarray(plan["gravity"], float).reshape(3)
            self.regions = plan["regions"]
            self.verts = [np.asarray(r["vertices"], float).reshape(-1, 3) for r in self.regions]
            self.normals = [np.asarray(r["normal"], float).reshape(3) for r in self.regions]
            self.mu = [float(r["mu"]) for r in self.regions]
            pieces = plan["pieces"]
            if not pieces:
                raise ValueError("plan has no pieces")
            self.names = list(pieces[0]["contacts"])
            self.dt = np.array([float(p["duration"]) for p in pieces])
            self.c = np.array([np.asarray(p["com"], float).reshape(4, 3) for p in pieces])
            cs = [[p["contacts"][n] for n in self.names] for p in pieces]
            self.region = [[c["region"] for c in row] for row in cs]
            self.r = np.array(
                [[np.asarray(c["position"], float).reshape(3) for c in row] for row in cs]
            )
            self.f = np.array(
                [[np.asarray(c["force"], float).reshape(2, 3) for c in row] for row in cs]
            )
            self.p = np.array(
                [[np.asarray(c["cop"], float).reshape(4, 3) for c in row] for row in cs]
            )
            for row in self.region:
                for k in row:
                    if k is not None and not (type(k) is int and 0 <= k < len(self.regions)):
                        raise ValueError(f"contact region {k!r} is not a region index")
            ini = plan["initial"]
            self.c0 = np.asarray(ini["com"], float).reshape(3)
            self.cd0 = np.asarray(ini["com_velocity"], float).reshape(3)
            self.contacts0 = ini["contacts"]
            fin = plan["final"]
            self.cdT = np.asarray(fin["com_velocity"], float).reshape(3)
            self.cddT = np.asarray(fin["com_acceleration"], float).reshape(3)
            self.final_regions = fin["contacts"]
            self.limits = plan["limits"]
        except (KeyError, TypeError, AttributeError, IndexError) as e:
            raise ValueError(f"malformed plan: missing or wrong field ({e!r})") from None
        except ValueError as e:
            raise ValueError(f"malformed plan: {e}") from None
        for name, a in (
            ("durations", self.dt),
            ("com", self.c),
            ("force", self.f),
            ("cop", self.p),
            ("position", self.r),
            ("gravity", self.g),
            ("initial", np.concatenate([self.c0, self.cd0])),
            ("final", np.concatenate([self.cdT, self.cddT])),
            ("region vertices", np.concatenate(self.verts) if self.verts else np.zeros(0)),
            ("region normal", np.array(self.normals)),
            ("region mu", np.array(self.mu)),
        ):
            if not np.all(np.isfinite(a)):
                raise ValueError(f"malformed plan: non-finite {name}")
        if np.any(self.dt <= 0):
            raise ValueError("malformed plan: durations must be > 0")
        self.limits = _limits(self.limits)
        for k, v in enumerate(self.verts):
            if len(v) < 3:
                raise ValueError(f"malformed plan: regions[{k}] has fewer than 3 vertices")
            if np.linalg.norm(self.normals[k]) < 1e-9:
                raise ValueError(f"malformed plan: regions[{k}].normal is zero")
            if np.any(np.linalg.norm(np.roll(v, -1, axis=0) - v, axis=1) < 1e-12):
                raise ValueError(f"malformed plan: regions[{k}] repeats a vertex")


_LIMIT_KEYS = (
    "max_cop_distance",
    "min_com_to_contact_distance",
    "max_com_to_contact_distance",
    "min_inter_contact_distance",
    "max_force",
)


def _limits(lim) -> dict:
    """The plan's ``limits`` with every bound a finite number; raises ValueError otherwise."""
    if not isinstance(lim, dict):
        raise ValueError("malformed plan: limits must be an object")
    keys = _LIMIT_KEYS + (("min_dt", "max_dt") if lim.get("timing") == "variable" else ())
    out = dict(lim)
    for key in keys:
        v = lim.get(key)
        if isinstance(v, bool) or not isinstance(v, int | float) or not np.isfinite(v):
            raise ValueError(f"malformed plan: limits.{key} must be a finite number, got {v!r}")
        out[key] = float(v)
    xo = lim.get("crossover")
    if xo:
        try:
            axis = np.asarray(xo["axis"], float).reshape(3)
            lo = float(xo["min"])
            pair = list(xo["contacts"])
        except (KeyError, TypeError, ValueError) as e:
            raise ValueError(f"malformed plan: limits.crossover ({e!r})") from None
        if not (np.all(np.isfinite(axis)) and np.isfinite(lo)) or len(pair) != 2:
            raise ValueError("malformed plan: limits.crossover needs 2 contacts, finite numbers")
        out["crossover"] = {"contacts": pair, "axis": axis, "min": lo}
    return out


def _region_geometry_violation(verts: np.ndarray, normal: np.ndarray) -> float:
    """How far a region's data are from a planar convex polygon about its unit normal (m).

    The largest of: a vertex's distance from the plane through the first vertex with
    ``normal``; a vertex's distance outside an edge's inward half-plane, the inward side
    of edge ``a -> b`` being ``normal x (b - a)`` (counter-clockwise about the normal, as
    written by :func:`~jaxloco.planners.document.make_plan`; a reversed normal or a
    non-convex or self-intersecting outline puts vertices outside); ``| |normal| - 1 |``.
    """
    nrm = normal / np.linalg.norm(normal)
    worst = float(np.max(np.abs((verts - verts[0]) @ nrm)))
    for a, b in zip(verts, np.roll(verts, -1, axis=0), strict=True):
        inward = np.cross(nrm, b - a)
        size = np.linalg.norm(inward)
        if size < 1e-12:  # an edge along the normal: off the plane, counted above
            continue
        worst = max(worst, float(np.max(-((verts - a) @ (inward / size)))))
    return max(worst, abs(float(np.linalg.norm(normal)) - 1.0))


def _in_polygon_violation(verts: np.ndarray, normal: np.ndarray, x: np.ndarray) -> float:
    """Distance-like violation of ``x`` (..., 3) from the planar convex polygon."""
    off_plane = np.abs((x - verts[0]) @ normal)
    centre = verts.mean(axis=0)
    worst = np.zeros(x.shape[:-1])
    for a, b in zip(verts, np.roll(verts, -1, axis=0), strict=True):
        edge = b - a
        inward = np.cross(normal, edge)
        inward /= np.linalg.norm(inward)
        if (centre - a) @ inward < 0:
            inward = -inward
        worst = np.maximum(worst, -((x - a) @ inward))
    return np.maximum(off_plane, worst)


def verify(plan: dict, samples: int = N_SAMPLES) -> dict:
    """Re-check a plan independently of the solver, at dense time samples.

    Checks (thesis 5.2): durations; initial/final conditions (5.2.7); C0/C1 continuity of the
    CoM (5.4.3); dynamics (5.2) and zero angular-momentum rate (5.3); friction cones, normal
    force bound and zero force in swing (5.2.3); region membership of contact points, CoPs on
    the region plane and within ``d_p`` of the reference point (5.1); approximate kinematics
    (5.2.6); contact-sequence rules (5.2.5); the regions' own data (planar convex polygons,
    counter-clockwise about unit normals, :func:`_region_geometry_violation`).

    Args:
        plan: a ``jaxloco.plan/1`` document.
        samples: dense samples per piece.

    Returns:
        ``{"ok", "worst": {"constraint", "violation", "tolerance"}, "constraints": {name:
        {"violation", "tolerance", "ok"}}}``; a violation is how far beyond the constraint
        the plan is (0 when satisfied).

    Raises:
        ValueError: if the plan document is malformed.
    """
    a = _Arrays(plan)
    try:
        viol = _violations(a, samples)
    except (KeyError, TypeError, IndexError, ValueError) as e:
        raise ValueError(f"malformed plan: missing or wrong field ({e!r})") from None
    report = {
        name: {"violation": v, "tolerance": TOLERANCES[name], "ok": bool(v <= TOLERANCES[name])}
        for name, v in viol.items()
    }

    def ratio(n: str) -> float:
        v, t = report[n]["violation"], report[n]["tolerance"]
        return v / t if t > 0 else (np.inf if v > 0 else 0.0)

    worst = max(report, key=ratio)
    return {
        "ok": all(r["ok"] for r in report.values()),
        "worst": {"constraint": worst} | report[worst],
        "constraints": report,
    }


def _violations(a: _Arrays, samples: int) -> dict[str, float]:
    """Each constraint family's largest violation (0 when satisfied) in the plan ``a``."""
    lim = a.limits
    n_p, n_c = len(a.dt), len(a.names)
    viol: dict[str, float] = {k: 0.0 for k in TOLERANCES}

    def bump(name: str, v) -> None:
        v = float(np.max(v)) if np.size(v) else 0.0
        viol[name] = max(viol[name], v)

    if lim.get("timing") == "variable":
        bump("durations", np.maximum(lim["min_dt"] - a.dt, a.dt - lim["max_dt"]))
    for verts, normal in zip(a.verts, a.normals, strict=True):
        bump("region_geometry", _region_geometry_violation(verts, normal))

    com = bezier.PiecewiseBezier(a.dt, a.c)
    s = np.linspace(0.0, 1.0, samples)
    c_s = bezier.evaluate(a.c[:, None], s[None, :])  # (P, S, 3)
    cd_cp = bezier.derivative(a.c) / a.dt[:, None, None]
    cdd_cp = bezier.derivative(a.c, 2) / a.dt[:, None, None] ** 2
    cdd_s = bezier.evaluate(cdd_cp[:, None], s[None, :])
    f_s = bezier.evaluate(a.f[:, :, None], s[None, None, :])  # (P, J, S, 3)
    p_s = bezier.evaluate(a.p[:, :, None], s[None, None, :])

    # Initial and final conditions.
    bump("initial_conditions", np.abs(a.c[0, 0] - a.c0))
    bump("initial_conditions", np.abs(cd_cp[0, 0] - a.cd0))
    bump("final_conditions", np.abs(cd_cp[-1, -1] - a.cdT))
    bump("final_conditions", np.abs(cdd_cp[-1, -1] - a.cddT))
    for j, n in enumerate(a.names):
        ini = a.contacts0[n]
        if ini["region"] != a.region[0][j]:
            bump("initial_conditions", np.inf)
        bump("initial_conditions", np.abs(a.r[0, j] - np.asarray(ini["position"], float)))
        if a.final_regions[n] != a.region[-1][j]:
            bump("final_conditions", np.inf)

    # Continuity (C1 in absolute time).
    if n_p > 1:
        bump("continuity", np.abs(com.continuity_errors(order=1)))

    # Dynamics and torque balance at dense samples.
    bump("dynamics", np.abs(cdd_s - (a.g + f_s.sum(axis=1))))
    torque = np.sum(np.cross(p_s - c_s[:, None], f_s), axis=1)
    bump("torque_balance", np.abs(torque))

    for i in range(n_p):
        for j in range(n_c):
            k = a.region[i][j]
            f_ij, p_ij, r_ij = f_s[i, j], p_s[i, j], a.r[i, j]
            if k is None:
                bump("swing_force", np.abs(f_ij))
                continue
            nrm = a.normals[k] / np.linalg.norm(a.normals[k])
            fn = f_ij @ nrm
            ft = np.linalg.norm(f_ij - fn[:, None] * nrm, axis=-1)
            bump("friction_cone", ft - a.mu[k] * fn)
            bump("normal_force", np.maximum(-fn, fn - lim["max_force"]))
            bump("region_membership", _in_polygon_violation(a.verts[k], nrm, r_ij[None]))
            bump("cop_on_region", np.abs((p_ij - a.verts[k][0]) @ nrm))
        d = np.linalg.norm(p_s[i] - a.r[i][:, None], axis=-1)
        bump("cop_distance", d - lim["max_cop_distance"])

        # Approximate kinematics: max distance along the curve (implied by the control-point
        # hull); the nonconvex minimum distance is imposed on control points (5.4.7).
        dist_s = np.linalg.norm(c_s[i][None] - a.r[i][:, None], axis=-1)
        dist_cp = np.linalg.norm(a.c[i][None] - a.r[i][:, None], axis=-1)
        bump("com_to_contact_distance", dist_s - lim["max_com_to_contact_distance"])
        bump("com_to_contact_distance", lim["min_com_to_contact_distance"] - dist_cp)
        if i > 0:
            for j1 in range(n_c):
                for j2 in range(j1 + 1, n_c):
                    dr = np.linalg.norm(a.r[i, j1] - a.r[i, j2])
                    bump("inter_contact_distance", lim["min_inter_contact_distance"] - dr)
            xo = lim.get("crossover")
            if xo:
                ja, jb = (a.names.index(n) for n in xo["contacts"])
                bump("crossover", xo["min"] - np.dot(xo["axis"], a.r[i, ja] - a.r[i, jb]))

    # Contact sequence: no direct region switch, no two swing pieces in a row, no flight;
    # a reference point stays put while its contact stays assigned.
    for i in range(n_p):
        if not lim.get("allow_flight", False) and all(k is None for k in a.region[i]):
            bump("contact_sequence", 1.0)
        if i == 0:
            continue
        for j in range(n_c):
            k0, k1 = a.region[i - 1][j], a.region[i][j]
            if k0 is not None and k1 is not None and k0 != k1:
                bump("contact_sequence", 1.0)
            if k0 is None and k1 is None:
                bump("contact_sequence", 1.0)
            if k0 is not None and k1 is not None:
                bump("contact_position_fixed", np.abs(a.r[i, j] - a.r[i - 1, j]))
    return viol


def format_report(report: dict) -> str:
    """A short human-readable table of a :func:`verify` report."""
    lines = [f"{'constraint':<26} {'violation':>11} {'tolerance':>10}  ok"]
    for name, r in report["constraints"].items():
        lines.append(f"{name:<26} {r['violation']:>11.3e} {r['tolerance']:>10.1e}  {r['ok']}")
    w = report["worst"]
    lines.append(f"worst: {w['constraint']} = {w['violation']:.3e} (tol {w['tolerance']:.1e})")
    return "\n".join(lines)


__all__ = ["N_SAMPLES", "TOLERANCES", "VerificationError", "format_report", "verify"]
