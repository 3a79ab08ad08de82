"""Closed-loop tests of jaxloco.sim and the ``jaxloco stand`` command (float32, MJX JAX impl).

One closed loop (3 Atlas worlds, 60 ticks = 0.12 s, log every 10 ticks) is compiled per
module: the CLI run compiles it and the direct ``simulate`` call reuses the executable.
Compiling it takes 2-4 min on the shared 2-core CPU (mostly the MJX Atlas step under
``vmap``/``scan``), so those tests are marked slow, as is the check that the split step
(controller between MJX's stages) equals ``mjx.step``; input validation and the LIP bound
run in ``make test``."""

import argparse
import importlib.util
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from mujoco import mjx

from jaxloco import robot as rb
from jaxloco import sim
from jaxloco.control import stand
from jaxloco.control.balance import StandingController

_BATCH, _DURATION, _LOG = 3, 0.12, 10
_MAX_ITER = 8  # Newton steps (the CLI default)
_COM_TOL = 2e-3  # m, unpushed world over 0.12 s
_RESIDUAL_TOL = 0.05  # N: float32 QP momentum balance (|w_g| = 1.7e3 N)


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    out = tmp_path_factory.mktemp("stand")
    args = argparse.Namespace(
        batch=_BATCH,
        duration=_DURATION,
        push_force=400.0,
        push_duration=0.1,
        out=out,
        seed=3,
        solver="newton",
        formulation="condensed",
        max_iter=None,
        impl="jax",
        log_every=_LOG,
        no_render=True,
    )
    assert stand.run(args) == 0
    summary = json.loads((out / "summary.json").read_text())
    robot = rb.load("atlas")
    ctl = StandingController(robot)
    steps = summary["steps"]
    force, t0, dur = stand.make_pushes(_BATCH, 400.0, 0.1, 3)
    # Push every world from t = 0 so the short horizon sees the push.
    push = sim.Disturbances.pulse(jnp.asarray(force, jnp.float32), 0.0 * t0, dur)
    d0 = sim.initial_data(robot, _BATCH)
    res = sim.simulate(robot, ctl, d0, steps, push, log_every=_LOG)
    jax.block_until_ready(res)
    return dict(
        out=out,
        summary=summary,
        res=res,
        robot=robot,
        ctl=ctl,
        push=push,
        steps=steps,
        d0=d0,
        force=force,
    )


@pytest.mark.slow
def test_cli_outputs(run):
    s = run["summary"]
    for key in (
        "fall_rate",
        "max_com_error_m",
        "qp_nonconverged",
        "controlled_steps_per_s",
        "device",
    ):
        assert key in s
    assert s["fall_rate"] == 0.0
    assert s["qp_nonconverged"] == 0
    assert s["qp_max_iter"] == _MAX_ITER and s["solver"] == "newton"
    assert s["controlled_steps_per_s"] > 0
    assert s["steps"] == 60 and s["batch"] == _BATCH
    assert s["max_com_error_unpushed_m"] < _COM_TOL
    for f in s["plots"]:
        assert (run["out"] / f).stat().st_size > 0


@pytest.mark.slow
def test_simulate_log_and_summary(run):
    res, steps = run["res"], run["steps"]
    n_log = steps // _LOG
    assert res.log.com.shape == (_BATCH, n_log, 3)
    assert res.log.forces.shape == (_BATCH, n_log, 8, 3)
    np.testing.assert_allclose(
        np.asarray(res.log.time[0]), 0.002 * _LOG * np.arange(1, n_log + 1), rtol=1e-5
    )
    s = jax.tree_util.tree_map(np.asarray, res.summary)
    assert not s.fell.any()
    assert np.all(s.qp_nonconverged == 0)
    assert np.all(s.max_centroidal_residual < _RESIDUAL_TOL)
    assert np.all(s.max_cone_violation <= 1e-3)  # QP forces inside the linearised cones
    assert np.all(s.saturated_ticks == 0)
    # Total normal force close to the weight while standing.
    w = run["robot"].total_mass * 9.81
    fz = np.asarray(res.log.forces[..., 2].sum(-1))
    assert np.all(np.abs(fz - w) < 0.3 * w)


@pytest.mark.slow
def test_push_moves_com_along_push(run):
    res, force = run["res"], run["force"]
    com = np.asarray(res.log.com)
    disp = com[:, -1, :2] - com[:, 0, :2]
    assert np.linalg.norm(disp[0]) < _COM_TOL  # world 0 is not pushed
    for i in range(1, _BATCH):
        if np.linalg.norm(force[i]) > 50:
            assert disp[i] @ force[i, :2] > 0


@pytest.mark.slow
def test_cop_inside_support(run):
    res = run["res"]
    cop = np.asarray(res.log.cop)
    corners = stand._corner_positions(run["robot"])
    lo, hi = corners[:, :2].min(0) - 1e-4, corners[:, :2].max(0) + 1e-4
    assert np.all((cop[..., :2] >= lo) & (cop[..., :2] <= hi))


@pytest.mark.slow
def test_split_step_equals_mjx_step(run):
    """stages_before_control + stages_after_control == mjx.step, with torques and a push."""
    robot = run["robot"]
    m = robot.model
    d = jax.tree_util.tree_map(lambda x: x[1], run["res"].data)  # a pushed, moving world
    rng = np.random.default_rng(0)
    ctrl = jnp.asarray(rng.uniform(-20, 20, robot.nu), d.ctrl.dtype)
    xfrc = d.xfrc_applied.at[1, :3].set(jnp.array([50.0, -30.0, 0.0], d.xfrc_applied.dtype))
    d = d.replace(ctrl=ctrl, xfrc_applied=xfrc)

    @jax.jit
    def both(d):
        split = sim.stages_after_control(m, sim.stages_before_control(m, d))
        return split, mjx.step(m, d)

    a, b = both(d)
    for name in ("qpos", "qvel", "qacc", "time"):
        np.testing.assert_allclose(
            np.asarray(getattr(a, name)), np.asarray(getattr(b, name)), atol=1e-5, err_msg=name
        )


@pytest.mark.slow
def test_simulator_is_reused(run):
    fn = sim.make_simulator(run["robot"], run["ctl"], run["steps"], log_every=_LOG)
    assert len(fn._compiled) == 1  # the CLI's AOT executable served simulate()
    assert (
        sim.make_simulator(
            run["robot"],
            StandingController(run["robot"]),
            run["steps"],
            log_every=_LOG,
        )
        is fn
    )


def test_lip_max_impulse_closed_form():
    m, w, d = 175.0, 3.0, 0.1
    assert stand.lip_max_impulse(d, w, m, 0.0) == pytest.approx(m * w * d)
    # Finite duration: simulate the ICP error ODE with the bound force, ends at the edge.
    D = 0.2
    imp = float(stand.lip_max_impulse(d, w, m, D))
    F = imp / D
    t = np.linspace(0, D, 20001)
    e = -d * np.exp(w * t) + F / (m * w**2) * (np.exp(w * t) - 1)
    assert e[-1] == pytest.approx(0.0, abs=1e-9)
    assert stand.edge_distance(np.zeros(2), np.array([1.0, 0]), -np.ones(2), 2 * np.ones(2)) == 2.0


def test_bad_inputs():
    robot = rb.load("atlas")
    ctl = StandingController(robot, max_iter=_MAX_ITER)
    d = mjx.make_data(robot.model)
    d0 = jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (2, *x.shape)), d)
    with pytest.raises(ValueError):
        sim.simulate(robot, ctl, d0, 60, log_every=7)
    with pytest.raises(ValueError):
        sim.simulate(robot, ctl, d, 60)
    with pytest.raises(ValueError):
        sim.simulate(robot, ctl, d0, 60, sim.Disturbances.pulse(jnp.ones((3, 3)), 0.0, 0.1))
    with pytest.raises(ValueError):
        sim.Disturbances.pulse(jnp.ones((2, 2)), 0.0, 0.1)
    with pytest.raises(ValueError):
        sim.Disturbances.pulse(jnp.ones((2, 3)), 0.0, -0.1)
    np.testing.assert_allclose(
        sim.Disturbances.pulse(jnp.ones((2, 3)), 0.0, 0.5).impulse(), np.sqrt(3) * 0.5, rtol=1e-6
    )
    if importlib.util.find_spec("warp") is None:
        with pytest.raises(ValueError, match="warp-lang"):
            sim.sim_model(robot, "warp")
    with pytest.raises(ValueError):
        sim.sim_model(robot, "cuda")
    with pytest.raises(ValueError):
        StandingController(robot, solver="gurobi")
    with pytest.raises(ValueError):
        sim.make_simulator(robot, StandingController(robot), 10, impl="warp")  # reuse_data
    with pytest.raises(ValueError, match="does not match impl"):  # JAX data, Warp simulation
        sim.simulate(robot, StandingController(robot, reuse_data=False), d0, 10, impl="warp")
    bad = dict(
        batch=1,
        duration=1.0,
        push_force=1.0,
        push_duration=0.1,
        out=None,
        seed=0,
        solver="newton",
        formulation="condensed",
        max_iter=10,
        impl="jax",
        log_every=10,
        no_render=True,
    )
    for key, value in (("batch", 0), ("duration", 0.0), ("push_force", -1.0), ("log_every", 0)):
        with pytest.raises(ValueError):
            stand.run(argparse.Namespace(**dict(bad, **{key: value})))


def test_cli_keeps_mjx_notices_off_stdout(capsys):
    """MJX prints "Failed to import warp: ..." to stdout on import when warp-lang is missing;
    the commands print JSON there, so the CLI drops those lines and keeps the rest."""
    import subprocess
    import sys

    from jaxloco import cli

    with cli._without_mjx_notices():
        print("Failed to import warp: No module named 'warp'")
        print("Failed to import mujoco_warp: No module named 'warp'")
        print('{"kept": 1}')
    assert capsys.readouterr().out == '{"kept": 1}\n'
    out = subprocess.run(
        [sys.executable, "-m", "jaxloco.cli", "stand", "--help"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.startswith("usage: jaxloco stand"), out.stdout[:300]
