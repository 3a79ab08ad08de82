"""The exported controller tick: StableHLO artifact, IREE runtime, same numbers as the jit.

The reference is the jitted tick (``jax.jit`` of the controller's ``step`` on XLA's CPU
backend, LAPACK included) on the same states of a pushed standing run simulated by
MuJoCo C.
"""

from __future__ import annotations

import json
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

pytest.importorskip("iree.runtime")
pytest.importorskip("iree.compiler")

from jaxloco import robot as rb  # noqa: E402
from jaxloco.control import artifact as ex  # noqa: E402
from jaxloco.control import realtime as rt  # noqa: E402
from jaxloco.control.balance import StandingController  # noqa: E402

# The standing controller's QP stops once its residual is below tol = 1e-4 (relative), so
# float32 rounding differences (another Cholesky algorithm, another compiler's fusion)
# move its stopping point: XLA with LAPACK and XLA with the LAPACK-free factorisation differ
# by up to ~2e-3 relative in the commands of a pushed standing run, as the exported tick
# does. Quantities before the QP (kinematics, CoM) agree to float32 rounding.
REL_TOL = 5e-3
REL_TOL_KINEMATICS = 1e-5


@pytest.fixture(scope="module")
def standing():
    atlas = rb.load("atlas")
    ctl = StandingController(atlas)
    params = ctl.default_params()
    q = np.asarray(atlas.keyframes["stand"], np.float32)
    v = np.zeros(atlas.nv, np.float32)
    return atlas, ctl, params, (np.float32(0.0), q, v)


@pytest.fixture(scope="module")
def artifact(standing, tmp_path_factory):
    _, ctl, params, inputs = standing
    path = tmp_path_factory.mktemp("tick") / "standing"
    ex.export(ctl, params, inputs, path, with_info=True)
    return path


@pytest.fixture(scope="module")
def tick(artifact):
    return rt.RealtimeTick(artifact)


def _relative(a, b) -> float:
    return float(np.max(np.abs(a - b)) / max(np.max(np.abs(b)), 1e-6))


def _compare_run(standing, tick, duration):
    """Drive MuJoCo C with the jitted tick; the exported tick gets the same state and
    controller state every period. Returns the worst relative differences."""
    atlas, ctl, params, (t0, q0, v0) = standing
    jitted = jax.jit(ex.tick_function(ctl, params))
    cstate = [ctl.init(params, ex.observe(t0, q0, v0))]
    worst = {"command": 0.0, "state": 0.0}

    def control(t, q, v):
        tick.set_state(jax.tree_util.tree_leaves(cstate[0]))
        new, u = jitted(cstate[0], t, q, v)
        u = np.asarray(u)
        u_x, _ = tick(t, q, v)
        worst["command"] = max(worst["command"], _relative(u_x, u))
        s_x = np.concatenate([x.ravel() for x in tick.state])
        s_j = np.concatenate([np.ravel(x) for x in jax.tree_util.tree_leaves(new)])
        worst["state"] = max(worst["state"], _relative(s_x, s_j))
        cstate[0] = new
        return u

    run = rt.run_mujoco(atlas, control, duration, push_start=0.1, push_duration=0.1)
    return worst, run


@pytest.mark.slow  # compiles the tick with IREE (minutes on 2 cores)
def test_manifest_records_signature(artifact, standing):
    atlas = standing[0]
    m = ex.read_manifest(artifact)
    inputs = {s["name"]: s for s in m["inputs"] if s["role"] == "input"}
    assert list(inputs) == ["time", "qpos", "qvel"]
    assert inputs["qpos"]["shape"] == [atlas.nq] and inputs["qpos"]["dtype"] == "float32"
    assert inputs["time"]["shape"] == []
    command = [s for s in m["outputs"] if s["role"] == "command"]
    assert command == [
        {"name": "command", "role": "command", "shape": [atlas.nu], "dtype": "float32"}
    ]
    assert m["controller"].endswith("StandingController")
    assert m["jax"] == jax.__version__
    assert "custom_call" not in (artifact / m["files"]["stablehlo"]).read_text()


@pytest.mark.slow  # compiles the tick with IREE (minutes on 2 cores)
def test_lapack_free_tick_agrees_with_lapack_tick_to_the_same_bound(standing):
    """The bound above is the controller's own sensitivity: the same tick in XLA with and
    without LAPACK differs by as much as the exported one."""
    _, ctl, params, (t, q, v) = standing
    tick = ex.tick_function(ctl, params)
    cstate = ctl.init(params, ex.observe(t, q, v))
    v = v.copy()
    v[:3] = [0.3, -0.2, 0.0]
    (_, a), (_, b) = jax.jit(tick)(cstate, t, q, v), jax.jit(ex.lapack_free(tick))(cstate, t, q, v)
    assert _relative(np.asarray(b), np.asarray(a)) <= REL_TOL


@pytest.mark.slow  # compiles the tick with IREE (minutes on 2 cores)
def test_exported_equals_jitted_on_pushed_run(standing, tick):
    worst, run = _compare_run(standing, tick, duration=0.4)
    assert worst["command"] <= REL_TOL, worst
    assert worst["state"] <= REL_TOL, worst
    # The push moved the robot: the comparison covers non-trivial states.
    assert np.max(np.abs(run["qvel"][:, :3])) > 0.05


@pytest.mark.slow
def test_exported_equals_jitted_over_10s_pushed_run(standing, tick):
    worst, run = _compare_run(standing, tick, duration=10.0)
    assert worst["command"] <= REL_TOL, worst
    assert worst["state"] <= REL_TOL, worst
    assert np.all(np.isfinite(run["qpos"]))


@pytest.mark.slow  # compiles the tick with IREE (minutes on 2 cores)
def test_info_outputs_match_jitted(standing, tick):
    _, ctl, params, (t, q, v) = standing
    v = v.copy()
    v[:3] = [0.2, -0.1, 0.0]
    tick.reset()
    _, info = tick(t, q, v)
    cstate = ctl.init(params, ex.observe(t, q, v))
    _, _, ref = jax.jit(ex.tick_function(ctl, params, with_info=True))(cstate, t, q, v)
    assert _relative(info["info.com"], np.asarray(ref.com)) <= REL_TOL_KINEMATICS
    assert _relative(info["info.icp"], np.asarray(ref.icp)) <= REL_TOL_KINEMATICS
    assert _relative(info["info.forces"], np.asarray(ref.forces)) <= REL_TOL
    assert int(info["info.qp.iterations"]) == int(ref.qp.iterations)


@pytest.mark.slow  # compiles the tick with IREE (minutes on 2 cores)
def test_state_is_carried_and_reset(standing, tick):
    _, ctl, params, (t, q, v) = standing
    tick.reset()
    s0 = [x.copy() for x in tick.state]
    tick(t, q, v)
    s1 = tick.state
    assert any(not np.array_equal(a, b) for a, b in zip(s0, s1, strict=True))
    tick.reset()
    assert all(np.array_equal(a, b) for a, b in zip(s0, tick.state, strict=True))


@pytest.mark.slow  # compiles the tick with IREE (minutes on 2 cores)
def test_round_trip_in_new_process(artifact, standing, tick):
    _, _, _, (t, q, v) = standing
    tick.reset()
    here = np.array(tick(t, q, v)[0])
    code = (
        "import sys, json, numpy as np\n"
        "from jaxloco.control.realtime import RealtimeTick\n"
        "tick = RealtimeTick(sys.argv[1])\n"
        "d = json.loads(sys.argv[2])\n"
        "u, _ = tick(np.float32(d['t']), np.asarray(d['q'], np.float32),"
        " np.asarray(d['v'], np.float32))\n"
        "print(json.dumps(u.tolist()))\n"
    )
    doc = json.dumps({"t": float(t), "q": q.tolist(), "v": v.tolist()})
    out = subprocess.run(
        [sys.executable, "-c", code, str(artifact), doc],
        capture_output=True,
        text=True,
        timeout=900,
        check=True,
    )
    there = np.asarray(json.loads(out.stdout.strip().splitlines()[-1]), np.float32)
    np.testing.assert_array_equal(there, here)


def test_bad_artifact_path(tmp_path):
    with pytest.raises(ValueError, match="not a tick artifact"):
        rt.RealtimeTick(tmp_path / "missing")
    (tmp_path / "bad").mkdir()
    (tmp_path / "bad" / "manifest.json").write_text('{"format": "other"}')
    with pytest.raises(ValueError, match="format"):
        rt.RealtimeTick(tmp_path / "bad")


@pytest.mark.slow  # compiles the tick with IREE (minutes on 2 cores)
def test_mismatched_inputs(standing, tick):
    _, _, _, (t, q, v) = standing
    with pytest.raises(ValueError, match=r"qpos: expected shape \(37,\) dtype float32"):
        tick(t, q[:-1], v)
    with pytest.raises(ValueError, match="dtype float32"):
        tick(t, q.astype(np.float64), v)
    with pytest.raises(ValueError, match="expected 3 inputs"):
        tick(q, v)
    with pytest.raises(ValueError, match="expected 1 state arrays"):
        tick.set_state([])


def test_lapack_free_matches_lapack():
    rng = np.random.default_rng(0)
    a = rng.normal(size=(2, 6, 6)).astype(np.float32)
    spd = a @ np.swapaxes(a, -1, -2) + 6 * np.eye(6, dtype=np.float32)
    b = rng.normal(size=(2, 6, 3)).astype(np.float32)

    def f(m, b):
        L = jnp.linalg.cholesky(m)
        x = jax.scipy.linalg.solve_triangular(L, b, lower=True)
        y = jax.scipy.linalg.solve_triangular(L, b, lower=True, trans=1)
        z = jax.lax.linalg.triangular_solve(L, jnp.swapaxes(b, -1, -2), left_side=False, lower=True)
        return L, x, y, z

    for got, want in zip(jax.jit(ex.lapack_free(f))(spd, b), f(spd, b), strict=True):
        np.testing.assert_allclose(np.asarray(got), np.asarray(want), rtol=2e-5, atol=2e-5)
    L = np.linalg.cholesky(spd.astype(np.float64))
    np.testing.assert_allclose(np.asarray(jax.jit(ex.lapack_free(f))(spd, b)[0]), L, atol=1e-5)


def test_export_rejects_bad_inputs(standing, tmp_path):
    _, ctl, params, (t, q, v) = standing
    with pytest.raises(ValueError, match="non-finite"):
        ex.export(ctl, params, (t, np.full_like(q, np.nan), v), tmp_path / "x")
    with pytest.raises(ValueError, match="mapping"):
        ex.export(ctl, params, 3.0, tmp_path / "y")
