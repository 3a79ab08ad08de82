"""Tests of the contact-sequence search: enumeration, foothold LPs, the fixed-sequence NLPs."""

from __future__ import annotations

import copy
import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

pytest.importorskip("pyscipopt")
pytest.importorskip("casadi")

from jaxloco.planners import nlp_stages as stages  # noqa: E402
from jaxloco.planners import regions  # noqa: E402
from jaxloco.planners import scenario as sc_mod  # noqa: E402

from jaxloco import planners as pl  # noqa: E402

_TIME_LIMIT = 60.0  # CPU s; scenario 1 takes well under 1 s
_VIOLATION = 1e-7  # accepted NLP constraint violation (as in solve_sequences)
SWING = pl.SWING


def _rules_ok(s: np.ndarray, k0, kf, n_e: int) -> bool:
    """The contact rules of 5.4.5 written out directly on a (P, J) sequence."""
    n_p, n_c = s.shape
    if any(s[0, j] != k0[j] for j in range(n_c)) or any(s[-1, j] != kf[j] for j in range(n_c)):
        return False
    for i in range(n_p):
        if np.all(s[i] == SWING):
            return False  # flight phase
    for j in range(n_c):
        for i in range(1, n_p):
            a, b = s[i - 1, j], s[i, j]
            if a == SWING and b == SWING:
                return False  # two swing pieces in a row
            # l1 norm of the indicator difference <= 1
            za, zb = np.zeros(n_e), np.zeros(n_e)
            if a != SWING:
                za[a] = 1
            if b != SWING:
                zb[b] = 1
            if np.abs(za - zb).sum() > 1:
                return False
    return True


def test_candidate_sequences_scenario1_match_brute_force():
    """Scenario 1's candidates are exactly the sequences that pass the rules (3^8 checked)."""
    s1 = pl.load_scenario("1")
    n_p, n_c, n_e = s1.num_pieces, len(s1.contacts), len(s1.regions)
    k0 = [c.region for c in s1.contacts]
    brute = set()
    for flat in itertools.product([SWING, *range(n_e)], repeat=n_p * n_c):
        s = np.array(flat).reshape(n_p, n_c)
        if _rules_ok(s, k0, list(s1.final_regions), n_e):
            brute.add(s.tobytes())
    got = {s.tobytes() for s in pl.candidate_sequences(s1)}
    assert got == brute and len(got) == 2


def test_candidate_sequences_scenario2_obey_rules_and_steps():
    s2 = pl.load_scenario("2")
    seqs = pl.candidate_sequences(s2, max_sequences=200, lp_filter=False)
    assert seqs
    dist = regions.region_inf_distances(s2)
    k0 = [c.region for c in s2.contacts]
    for s in seqs:
        assert _rules_ok(s, k0, list(s2.final_regions), len(s2.regions))
        for j in range(s.shape[1]):
            track = [k for k in s[:, j] if k != SWING]
            for a, b in zip(track, track[1:], strict=False):
                assert dist[a, b] <= s2.parameters["delta_r_max"] + 1e-6


def test_foothold_lp_rejects_too_long_step():
    """E1 -> E2 -> E4 without a re-step: the right foot reaches x <= 0.723 on E2, and E4
    starts at x = 1.5, more than delta_r_max = 0.7 away."""
    s2 = pl.load_scenario("2")
    sw = SWING
    direct = np.array([[0, 0], [sw, 0], [1, sw], [sw, 1], [3, sw], [3, 3], [3, 3], [3, 3],
                       [3, 3], [3, 3]])  # fmt: skip
    assert not pl.footholds_feasible(s2, direct)
    s1 = pl.load_scenario("1")
    assert pl.footholds_feasible(s1, np.array([[0, 0], [sw, 0], [1, sw], [1, 1]]))
    # Without Δr the long step is fine: the LP is what rejects it.
    d = copy.deepcopy(s2.raw)
    d["parameters"]["delta_r_max"] = 2.0
    assert pl.footholds_feasible(sc_mod.parse_scenario(d), direct)


@pytest.fixture(scope="module")
def seq_solved():
    """Scenario 1, variable timing, one sequence search shared by the tests below."""
    s1 = pl.load_scenario("1")
    prob = pl.build(s1, "variable")
    sol = pl.solve_problem(prob, time_limit=_TIME_LIMIT, strategy="sequence")
    return prob, sol


def test_scenario1_sequence_strategy_verified(seq_solved):
    prob, sol = seq_solved
    doc = pl.make_plan(prob, sol)
    report = pl.verify(doc)
    assert report["ok"], pl.format_report(report)
    s = doc["solver"]
    assert s["first_feasible_heuristic"] == "sequence+ipopt"
    assert s["settings"]["strategy"] == "sequence"
    assert s["checked_by"].startswith("SCIP checkSol")
    rounds = s["sequence_search"]["rounds"]
    assert rounds[-1]["scip_check"] and rounds[-1]["max_violation"] <= _VIOLATION
    assert all(0.6 - 1e-6 <= p["duration"] <= 1.5 + 1e-6 for p in doc["pieces"])


def test_sequence_values_are_a_complete_minlp_point(seq_solved):
    """The NLP point maps to a complete assignment of the MINLP that SCIP accepts; a
    perturbed copy (one CoM control point moved 5 cm) is rejected by SCIP."""
    prob, sol = seq_solved
    seq = np.where(sol["z"].sum(axis=2) > 0, sol["z"].argmax(axis=2), SWING)
    nlp = pl.SequenceNLP(prob, seq)
    res = nlp.solve_homotopy(time_limit=_TIME_LIMIT)
    assert res["max_violation"] <= _VIOLATION
    vals = nlp.minlp_values(res["x"])
    assert set(vals) == {v.name for v in prob.model.getVars()}
    assert pl.check_in_scip(prob, vals)
    bad = dict(vals)
    bad[prob.c[1, 2, 0].name] += 0.05
    assert not pl.check_in_scip(prob, bad)
    # The least-squares objective is the squared torque-balance residual: ~0 at the
    # feasible point, positive at the walking guess (which ignores (5.3)).
    import casadi as ca

    resid = ca.Function("r", [nlp.x], [nlp.torque_residual()])
    assert float(resid(res["x"])) < 1e-10
    assert float(resid(nlp.initial_guess())) > 1e-3


def test_scenario1_fixed_timing_sequence_keeps_durations():
    s1 = pl.load_scenario("1")
    doc = pl.plan(s1, "fixed", strategy="sequence", time_limit=_TIME_LIMIT)
    np.testing.assert_allclose([p["duration"] for p in doc["pieces"]], s1.fixed_durations)
    assert pl.verify(doc)["ok"]


def test_sequence_strategy_infeasible_scenario_raises():
    """CoM 1.3 m above the feet: no sequence can satisfy the 1.05 m limit."""
    d = copy.deepcopy(pl.load_scenario("1").raw)
    d["initial"]["com"][2] = 1.3
    with pytest.raises(pl.PlanningError, match="no feasible plan"):
        pl.plan(sc_mod.parse_scenario(d), "variable", strategy="sequence", time_limit=20)


def test_footholds_global_proves_min_distance_infeasibility():
    """SCIP's foothold check includes the nonconvex |r_a - r_b| >= d_min that the LP omits."""
    s1 = pl.load_scenario("1")
    sw = SWING
    seq = np.array([[0, 0], [sw, 0], [1, sw], [1, 1]])
    ok, r = pl.footholds_global(s1, seq)
    assert ok and r is not None
    prm = s1.parameters
    for i in range(1, seq.shape[0]):
        assert np.linalg.norm(r[i, 0] - r[i, 1]) >= prm["min_inter_contact_distance"] - 1e-6
        for j in range(2):
            if seq[i, j] == sw:
                assert np.max(np.abs(r[i, j] - r[i - 1, j])) <= prm["delta_r_max"] + 1e-6
    d = copy.deepcopy(s1.raw)
    d["parameters"]["min_inter_contact_distance"] = 3.0  # wider than any region pair
    far = sc_mod.parse_scenario(d)
    assert pl.footholds_feasible(far, seq)  # the LP does not see the distance
    assert pl.footholds_global(far, seq) == (False, None)


class _ScriptedNLP:
    """Stand-in for SequenceNLP.solve returning a scripted residual per segment."""

    def __init__(self, objectives, final_status="Maximum_Iterations_Exceeded"):
        self.objectives, self.final_status, self.calls = list(objectives), final_status, 0

    def solve(self, x, time_limit, verbose, objective=None, max_iter=None):
        assert objective == "torque_residual" and max_iter <= stages.RESIDUAL_SEGMENT_ITER
        obj = self.objectives[self.calls]
        self.calls += 1
        last = self.calls == len(self.objectives)
        status = self.final_status if last else "Maximum_Iterations_Exceeded"
        return {"x": x, "objective": obj, "iterations": max_iter, "status": status,
                "max_violation": 0.0}  # fmt: skip


@pytest.mark.parametrize(
    ("objectives", "calls"),
    [
        ([100.0, 95.0, 1.0], 2),  # stalls at a positive residual: rejected after 2 segments
        ([100.0, 50.0, 1e-3, 1e-9, 1.0], 4),  # converges: stops once below the threshold
        ([100.0] + [100.0 * 0.5**k for k in range(1, 20)], None),  # iteration cap
    ],
)
def test_least_squares_torque_stopping_rule(objectives, calls):
    nlp = _ScriptedNLP(objectives)
    out = stages.least_squares_torque(nlp, np.zeros(3))
    n_max = -(-stages.RESIDUAL_MAX_ITER // stages.RESIDUAL_SEGMENT_ITER)
    expect = calls if calls is not None else n_max
    assert nlp.calls == expect
    assert out["objective"] == objectives[expect - 1]
    assert out["iterations"] <= stages.RESIDUAL_MAX_ITER


# -- the parametric NLP (one build per problem) ------------------------------------------
_SAME_POINT_ATOL = 1e-9  # per-family violation difference at the same physical point


@pytest.fixture(scope="module")
def scenario2_parametric():
    s2 = pl.load_scenario("2")
    prob = pl.build(s2, "variable")
    seqs = pl.candidate_sequences(s2, lp_filter=False)  # the search's own (lazy LP) list
    return prob, pl.ParametricSequenceNLP(prob), seqs


def _family_violations(names, g, lbg, ubg) -> dict:
    v = np.maximum(np.maximum(lbg - g, g - ubg), 0.0)
    names = np.asarray(names)
    return {nm: float(v[names == nm].max()) for nm in set(names.tolist())}


@settings(max_examples=6, deadline=None)
@given(idx=st.integers(0, 59), noise=st.integers(0, 2**16), scale=st.sampled_from([0.0, 0.05]))
def test_parametric_nlp_matches_per_sequence_nlp(scenario2_parametric, idx, noise, scale):
    """At the same physical point (the walking guess, optionally perturbed), the parametric
    NLP bound to a sequence and the NLP built for that sequence alone violate every shared
    constraint family by the same amount; the rows the parametric NLP leaves out (polygon,
    world boxes on r and p) are implied by the others it keeps."""
    import casadi as ca

    prob, par, seqs = scenario2_parametric
    seq = seqs[idx]
    old = pl.SequenceNLP(prob, seq)
    rng = np.random.default_rng(noise)
    x_old = old.initial_guess()
    x_old = np.clip(x_old + scale * rng.standard_normal(x_old.shape), old.lbx, old.ubx)
    vals = [old.evaluate(a, x_old) for a in (old.dt, old.c, old.r, old.p, old.f)]
    new = par.bind(seq, torque_balance=True)
    x_new = new.from_values(*vals)
    assert np.all(x_new >= new.lbx - 1e-12) and np.all(x_new <= new.ubx + 1e-12)
    g_old = np.asarray(ca.Function("g", [old.x], [old.gexpr])(x_old)).ravel()
    v_old = _family_violations(old._gname, g_old, old.lbg, old.ubg)
    v_new = _family_violations(new._gname, new.constraint_values(x_new), new.lbg, new.ubg)
    assert v_new.pop("same") == 0.0  # a stance segment keeps one foothold
    assert set(v_old) - set(v_new) <= {"poly", "rbox", "pbox"}
    for fam, v in v_new.items():
        assert v == pytest.approx(v_old[fam], abs=_SAME_POINT_ATOL), fam
    # and back: the parametric point maps to the same world-frame values (swing CoPs are
    # not variables in either NLP: both put them at the foothold)
    for a, b in zip(new.values(x_new), vals, strict=True):
        np.testing.assert_allclose(a, np.asarray(b, float).reshape(a.shape), atol=1e-12)


def test_parametric_nlp_scenario1_point_passes_scip(seq_solved):
    """The search (parametric by default) returned a point SCIP accepts; solving that
    sequence again through a fresh parametric NLP also gives one."""
    prob, sol = seq_solved
    assert sol["solver"]["sequence_search"]["nlp"] == "parametric"
    seq = np.where(sol["z"].sum(axis=2) > 0, sol["z"].argmax(axis=2), SWING)
    nlp = pl.ParametricSequenceNLP(prob).bind(seq)
    kin = nlp.solve(max_iter=stages.KINEMATIC_MAX_ITER, options=stages.KINEMATIC_OPTIONS)
    assert kin["max_violation"] <= 1e-6
    lsq = nlp.least_squares(kin["x"], _TIME_LIMIT)  # one run, stopped by the callback
    assert lsq["objective"] <= stages.TORQUE_RESIDUAL_MAX
    assert lsq["status"] in ("User_Requested_Stop", "Solve_Succeeded")
    nlp.add_torque_balance()
    res = nlp.solve_homotopy(lsq["x"], _TIME_LIMIT, kinematic_stage=False)
    assert res["max_violation"] <= _VIOLATION
    assert pl.check_in_scip(prob, nlp.minlp_values(res["x"]))


def test_candidate_order_seed_permutes_ties_only(scenario2_parametric):
    prob, _, base = scenario2_parametric
    got = pl.candidate_sequences(prob.scenario, lp_filter=False, seed=1)
    assert sorted(s.tobytes() for s in got) == sorted(s.tobytes() for s in base)
    n_swing = [int(np.sum(s == SWING)) for s in got]
    assert n_swing == sorted(n_swing)  # the priority order is kept
    assert [s.tobytes() for s in got] != [s.tobytes() for s in base]  # ties reordered


@pytest.mark.parametrize(
    ("history", "stop"),
    [
        ([100.0, 50.0, 1e-7], True),  # below the threshold: go on to the full NLP
        ([100.0] * 5, False),  # too short a history to call it a stall
        ([100.0] + [99.0] * stages.RESIDUAL_WINDOW, True),  # < 5 % over the window: reject
        ([100.0 * 0.9**k for k in range(stages.RESIDUAL_WINDOW + 1)], False),  # still falling
    ],
)
def test_residual_stall_rule(history, stop):
    assert (
        stages.residual_stalled(
            history, stages.TORQUE_RESIDUAL_MAX, stages.RESIDUAL_WINDOW, stages.RESIDUAL_WINDOW_DROP
        )
        is stop
    )
