"""Tests for jaxloco.planners: scenario 1 end to end, the verifier, bad scenarios."""

from __future__ import annotations

import copy
import json

import numpy as np
import pytest

pytest.importorskip("pyscipopt")

from jaxloco.planners import scenario as sc_mod  # noqa: E402

from jaxloco import cli  # noqa: E402
from jaxloco import planners as pl  # noqa: E402

_TIME_LIMIT = 60.0  # CPU seconds; scenario 1 solves in ~1 s


@pytest.fixture(scope="module")
def plan_file(tmp_path_factory):
    """Scenario 1, variable timing, through the CLI (one solve shared by the tests)."""
    out = tmp_path_factory.mktemp("plan") / "plan.json"
    rc = cli.main(["plan", "--scenario", "1", "--time-limit", str(_TIME_LIMIT), "--out", str(out)])
    assert rc == 0
    return out


@pytest.fixture(scope="module")
def plan_doc(plan_file):
    return json.loads(plan_file.read_text())


def test_scenario1_end_to_end(plan_doc):
    assert plan_doc["schema"] == "jaxloco.plan/1"
    assert set(plan_doc) >= {"gravity", "mass", "regions", "initial", "pieces", "solver"}
    assert set(plan_doc["solver"]) >= {
        "name",
        "version",
        "status",
        "time_s",
        "first_feasible_heuristic",
        "settings",
    }
    pieces = plan_doc["pieces"]
    assert len(pieces) == 4
    for p in pieces:
        assert 0.6 - 1e-6 <= p["duration"] <= 1.5 + 1e-6
        assert np.shape(p["com"]) == (4, 3)
        for c in p["contacts"].values():
            assert np.shape(c["force"]) == (2, 3) and np.shape(c["cop"]) == (4, 3)
    # Both feet start in E1 and end in E2 (index 1); the CoM moves toward E2.
    assert all(c["region"] == 0 for c in pieces[0]["contacts"].values())
    assert all(c["region"] == 1 for c in pieces[-1]["contacts"].values())
    assert pieces[-1]["com"][-1][0] > pieces[0]["com"][0][0] + 0.3
    report = pl.verify(plan_doc)
    assert report["ok"], pl.format_report(report)
    assert plan_doc["solver"]["settings"]["strategy"] == "sequence"  # the default


def test_plan_dynamics_against_finite_differences(plan_doc):
    """Independent of the verifier's algebra: c'' by central differences of c(t)."""
    from jaxloco import bezier

    dt = np.array([p["duration"] for p in plan_doc["pieces"]])
    com = bezier.PiecewiseBezier(dt, np.array([p["com"] for p in plan_doc["pieces"]]))
    g = np.array(plan_doc["gravity"])
    h = 1e-4
    for i, p in enumerate(plan_doc["pieces"]):
        t_mid = com.breakpoints()[i] + 0.5 * dt[i]
        cdd = (com.evaluate(t_mid + h) - 2 * com.evaluate(t_mid) + com.evaluate(t_mid - h)) / h**2
        f = sum(np.mean(c["force"], axis=0) for c in p["contacts"].values())  # s = 1/2
        np.testing.assert_allclose(cdd, g + f, atol=1e-3)


def _stance(doc):
    """(piece, contact) of a contact in a region with a non-trivial force."""
    for i, p in enumerate(doc["pieces"]):
        for n, c in p["contacts"].items():
            if c["region"] is not None and np.linalg.norm(c["force"]) > 1.0:
                return i, n
    raise AssertionError("no stance contact")


def _swing(doc):
    for i, p in enumerate(doc["pieces"]):
        for n, c in p["contacts"].items():
            if c["region"] is None:
                return i, n
    raise AssertionError("no swing contact")


def _corrupt(name):
    def durations(d):
        d["pieces"][1]["duration"] = 0.5

    def initial(d):
        d["initial"]["com_velocity"][0] = 0.1

    def final(d):
        d["final"]["contacts"] = {n: 0 for n in d["final"]["contacts"]}

    def continuity(d):
        d["pieces"][2]["com"] = (np.array(d["pieces"][2]["com"]) + [0, 0, 0.01]).tolist()

    def dynamics(d):
        d["gravity"] = [0.0, 0.0, -9.7]

    def torque(d):
        i, n = _stance(d)
        cop = np.array(d["pieces"][i]["contacts"][n]["cop"])
        nrm = np.array(d["regions"][d["pieces"][i]["contacts"][n]["region"]]["normal"])
        tangent = np.cross(nrm, [0.0, 1.0, 0.0])
        d["pieces"][i]["contacts"][n]["cop"] = (cop + 1e-3 * tangent).tolist()

    def friction(d):
        for r in d["regions"]:
            r["mu"] = 1e-3

    def normal_force(d):
        d["limits"]["max_force"] = 1.0

    def swing_force(d):
        i, n = _swing(d)
        d["pieces"][i]["contacts"][n]["force"][0][2] = 0.5

    def region(d):
        i, n = _stance(d)
        d["pieces"][i]["contacts"][n]["position"][0] += 1.0

    def cop_plane(d):
        i, n = _stance(d)
        d["pieces"][i]["contacts"][n]["cop"][0][2] += 0.01

    def cop_distance(d):
        d["limits"]["max_cop_distance"] = 1e-4

    def com_distance(d):
        d["limits"]["min_com_to_contact_distance"] = 1.04

    def foot_distance(d):
        d["limits"]["min_inter_contact_distance"] = 2.0

    def crossover(d):
        d["limits"]["crossover"]["min"] = 1.0

    def sequence(d):
        i, n = _swing(d)
        for other, c in d["pieces"][i]["contacts"].items():
            if other != n:
                c["region"] = None  # flight phase

    def fixed(d):
        # Move a stance contact that stays in its region over two pieces.
        for i in range(1, len(d["pieces"])):
            for n, c in d["pieces"][i]["contacts"].items():
                prev = d["pieces"][i - 1]["contacts"][n]
                if c["region"] is not None and c["region"] == prev["region"]:
                    c["position"][0] += 1e-3
                    return
        raise AssertionError("no repeated stance")

    return {
        "durations": durations,
        "initial_conditions": initial,
        "final_conditions": final,
        "continuity": continuity,
        "dynamics": dynamics,
        "torque_balance": torque,
        "friction_cone": friction,
        "normal_force": normal_force,
        "swing_force": swing_force,
        "region_membership": region,
        "cop_on_region": cop_plane,
        "cop_distance": cop_distance,
        "com_to_contact_distance": com_distance,
        "inter_contact_distance": foot_distance,
        "crossover": crossover,
        "contact_sequence": sequence,
        "contact_position_fixed": fixed,
    }[name]


@pytest.mark.parametrize("constraint", sorted(pl.PLAN_TOLERANCES))
def test_verifier_rejects_corrupted_plan(plan_doc, constraint):
    bad = copy.deepcopy(plan_doc)
    _corrupt(constraint)(bad)
    report = pl.verify(bad)
    assert not report["ok"]
    assert not report["constraints"][constraint]["ok"], pl.format_report(report)


def test_verifier_rejects_malformed_plan(plan_doc):
    bad = copy.deepcopy(plan_doc)
    del bad["pieces"][0]["com"]
    with pytest.raises(ValueError, match="malformed"):
        pl.verify(bad)
    bad = copy.deepcopy(plan_doc)
    bad["pieces"][0]["com"][0][0] = float("nan")
    with pytest.raises(ValueError, match="non-finite"):
        pl.verify(bad)
    with pytest.raises(ValueError, match="schema"):
        pl.verify({"schema": "other"})


def test_cli_check_mode(plan_file, tmp_path, capsys):
    assert cli.main(["plan", "--check", str(plan_file)]) == 0
    bad = json.loads(plan_file.read_text())
    bad["gravity"] = [0, 0, -9.0]
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(bad))
    assert cli.main(["plan", "--check", str(path)]) == 1
    assert "dynamics" in capsys.readouterr().out


def _scenario_doc():
    return json.loads((sc_mod.SCENARIO_DIR / "scenario_1.json").read_text())


def _break(kind):
    def f(d):
        if kind == "missing_key":
            del d["initial"]
        elif kind == "schema":
            d["schema"] = "nope"
        elif kind == "unbounded_region":
            d["regions"][1]["A"] = [[1, 0], [0, 1], [1, 1]]
            d["regions"][1]["b"] = [0.2, 0.2, 0.3]
        elif kind == "contact_outside_region":
            d["contacts"][0]["position"] = [1.0, 1.0, 0.0]
        elif kind == "dt_order":
            d["parameters"]["min_dt"] = 2.0
        elif kind == "unknown_region":
            d["final"]["contacts"]["l_foot"] = "E9"
        elif kind == "non_finite":
            d["initial"]["com"] = [0.0, float("nan"), 1.0]
        return d

    return f


@pytest.mark.parametrize(
    "kind",
    [
        "missing_key",
        "schema",
        "unbounded_region",
        "contact_outside_region",
        "dt_order",
        "unknown_region",
        "non_finite",
    ],
)
def test_malformed_scenario_fails_cleanly(tmp_path, capsys, kind):
    path = tmp_path / "scenario.json"
    path.write_text(json.dumps(_break(kind)(_scenario_doc())))
    out = tmp_path / "plan.json"
    rc = cli.main(["plan", "--scenario", str(path), "--out", str(out)])
    assert rc == 2
    assert "error" in capsys.readouterr().err
    assert not out.exists()
    with pytest.raises(pl.ScenarioError):
        pl.load_scenario(path)


def test_unreadable_scenario_file(tmp_path, capsys):
    path = tmp_path / "scenario.json"
    path.write_text("{not json")
    out = tmp_path / "plan.json"
    assert cli.main(["plan", "--scenario", str(path), "--out", str(out)]) == 2
    assert "cannot read" in capsys.readouterr().err
    assert not out.exists()
    assert cli.main(["plan", "--scenario", str(tmp_path / "missing.json"), "--out", str(out)]) == 2


def test_cli_direct_strategy_scenario1(tmp_path, capsys):
    """SCIP on the MINLP (the thesis's method, no longer the default) still gives a plan."""
    out = tmp_path / "plan.json"
    args = ["plan", "--scenario", "1", "--strategy", "direct", "--time-limit", "60"]
    assert cli.main([*args, "--out", str(out)]) == 0
    doc = json.loads(out.read_text())
    assert doc["solver"]["settings"]["strategy"] == "direct"
    assert doc["solver"]["name"] == "SCIP" and doc["solver"]["heuristics_found"]
    assert pl.verify(doc)["ok"]


def test_infeasible_scenario_fails_cleanly(tmp_path, capsys):
    """The CoM starts 1.3 m above the feet: the 1.05 m kinematic limit cannot hold."""
    d = _scenario_doc()
    d["initial"]["com"][2] = 1.3
    path = tmp_path / "infeasible.json"
    path.write_text(json.dumps(d))
    out = tmp_path / "plan.json"
    rc = cli.main(["plan", "--scenario", str(path), "--time-limit", "30", "--out", str(out)])
    assert rc == 1
    assert "no feasible plan" in capsys.readouterr().err
    assert not out.exists()


def test_builtin_scenarios_load_with_dx():
    s1 = pl.load_scenario("1")
    s1b = pl.load_scenario("1", dx_mm=2.0)
    np.testing.assert_allclose(
        s1b.regions[1].translation - s1.regions[1].translation, [0.002, 0, 0], atol=1e-15
    )
    s2 = pl.load_scenario("2")
    assert [r.name for r in s2.regions] == ["E1", "E2", "E3", "E4"] and s2.num_pieces == 10
    # The region normal is the third column of RotXYZ (reference: (-0.19867, -0.09784, 0.97517)).
    np.testing.assert_allclose(s2.regions[1].normal, [-0.198669, -0.097843, 0.975170], atol=1e-6)


@pytest.mark.slow
def test_scenario1_fixed_timing_mccormick_warm_start():
    """Fixed timing keeps the given durations; the relaxation warm start returns a verified
    plan of the unmodified MINLP."""
    s1 = pl.load_scenario("1")
    doc = pl.plan(s1, "fixed", strategy="mccormick", time_limit=_TIME_LIMIT)
    np.testing.assert_allclose([p["duration"] for p in doc["pieces"]], s1.fixed_durations)
    assert pl.verify(doc)["ok"]
    assert doc["solver"]["settings"]["timing"] == "fixed"
    assert doc["solver"]["warm_start"]["rounds"]
    assert doc["solver"]["first_feasible_heuristic"].startswith("mccormick+")


def test_fixed_timing_needs_durations():
    with pytest.raises(ValueError, match="durations"):
        pl.plan("2", "fixed", time_limit=1.0)


def test_cli_fails_loudly_when_verification_fails(tmp_path, capsys, monkeypatch):
    """A plan that fails verify (simulated: the verifier is made to reject) is not written."""
    from jaxloco.planners import api

    def reject(doc):
        report = pl.verify(doc)
        report["ok"] = False
        report["worst"] = {"constraint": "dynamics", "violation": 1.0, "tolerance": 1e-4}
        return report

    monkeypatch.setattr(api, "verify", reject)
    out = tmp_path / "plan.json"
    rc = cli.main(["plan", "--scenario", "1", "--time-limit", str(_TIME_LIMIT), "--out", str(out)])
    assert rc == 3
    assert "VERIFICATION FAILED" in capsys.readouterr().err
    assert not out.exists()
