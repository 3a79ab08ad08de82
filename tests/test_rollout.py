"""jaxloco.rollout: the engine (scan x vmap) under protocol controllers, declared per-world
parameters, chunking, double buffering, no recompiles, and the pure-JAX VHIP back end against
vhip.simulate."""

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxloco import rollout, vhip
from jaxloco import sweeps as models
from jaxloco.protocol import Controller, stateless
from jaxloco.rollout import engine

EXACT_RTOL = 1e-5  # float32 rollouts vs the closed-form discrete solution
VHIP_ATOL = 1e-5  # engine's Sundman RK4 vs vhip.simulate (same method, float32)
DT = 0.01


# A plant with a closed-form discrete solution: x_{k+1} = x_k + DT u_k with u = -lam x,
# so x_k = x0 (1 - lam DT)^k.
class P(NamedTuple):
    lam: jax.Array


def _init(params, x0):
    return x0, jnp.zeros((), x0.dtype)


def _step(params, s, u, feedback, duration):
    x, t = s
    return x + DT * u, t + DT


LINEAR = rollout.Plant(
    _init, _step, lambda p, s: s[0], lambda s: s[1], lambda d: int(round(d / DT))
)


def _controller(params, x):
    return -params.lam * x


def _mon_init(params, x):
    return (x[0], jnp.zeros((), x.dtype), jnp.zeros((), jnp.int32))


def _mon_update(params, m, x, u, info, t, active):
    lo, total_u, n = m
    u = u[0]
    ok = x[0] > -100.0  # "falls" below -100
    return (
        jnp.where(active, jnp.minimum(lo, x[0]), lo),
        total_u + jnp.where(active, u, 0.0),
        n + active,
    ), ok


MONITOR = rollout.Monitor(
    _mon_init,
    _mon_update,
    lambda p, m: jnp.zeros((), bool),
    lambda p, m, x, t, d: {"final": x[0], "min": m[0], "sum_u": m[1], "steps": m[2], "t": t},
)


def _exact(x0, lam, k):
    return x0 * (1.0 - lam * DT) ** k


def test_rollout_matches_closed_form_with_per_world_params():
    x0 = jnp.array([[1.0], [2.0], [-0.5]], jnp.float32)
    lam = jnp.array([1.0, 3.0, -2.0], jnp.float32)  # per world (leading axis B), declared
    r = rollout.rollout(
        LINEAR, _controller, MONITOR, P(lam), x0, 1.0, param_axes=P(0), trajectory=True
    )
    k = 100
    np.testing.assert_allclose(r.outcomes["final"], _exact(x0[:, 0], lam, k), rtol=EXACT_RTOL)
    np.testing.assert_array_equal(r.outcomes["steps"], [k, k, k])
    t, x, u = r.trajectory.t, r.trajectory.obs, r.trajectory.command
    assert x.shape == (3, k, 1) and t.shape == (3, k) and u.shape == (3, k, 1)
    ks = np.arange(1, k + 1)
    np.testing.assert_allclose(
        x[:, :, 0], _exact(x0[:, :1], lam[:, None], ks[None]), rtol=EXACT_RTOL
    )
    # the command of step k is the law at the state before it
    np.testing.assert_allclose(u[:, 1:, 0], -lam[:, None] * x[:, :-1, 0], rtol=EXACT_RTOL)
    np.testing.assert_allclose(t[:, -1], 1.0, rtol=EXACT_RTOL)
    # Shared (scalar) params broadcast to all worlds.
    r2 = rollout.rollout(LINEAR, _controller, MONITOR, P(jnp.float32(2.0)), x0, 0.5)
    np.testing.assert_allclose(r2.outcomes["final"], _exact(x0[:, 0], 2.0, 50), rtol=EXACT_RTOL)


def test_a_shared_vector_of_length_b_is_not_batched():
    """A gain vector over the state coordinates, shared by B = n worlds, stays a vector."""
    x0 = jnp.array([[1.0, 2.0, 3.0], [-1.0, 0.5, 2.0], [4.0, -2.0, 1.0]], jnp.float32)
    lam = jnp.array([1.0, 2.0, 5.0], jnp.float32)  # one gain per coordinate, every world
    r = rollout.rollout(LINEAR, _controller, FINAL, P(lam), x0, 0.5)
    np.testing.assert_allclose(r.outcomes["x"], _exact(x0, lam[None, :], 50), rtol=EXACT_RTOL)
    # declared per world instead, world i uses the scalar gain lam[i] on every coordinate
    r = rollout.rollout(LINEAR, _controller, FINAL, P(lam), x0, 0.5, param_axes=P(0))
    np.testing.assert_allclose(r.outcomes["x"], _exact(x0, lam[:, None], 50), rtol=EXACT_RTOL)


FINAL = rollout.Monitor(
    lambda p, x: (),
    lambda p, m, x, u, info, t, active: (m, jnp.ones((), bool)),
    lambda p, m: jnp.zeros((), bool),
    lambda p, m, x, t, d: {"x": x, "t": t},
)


def test_rollout_stops_a_world_that_falls():
    x0 = jnp.array([[1.0], [1.0]], jnp.float32)
    lam = jnp.array([1.0, -100.0], jnp.float32)  # second world diverges: x_k = 2^k
    r = rollout.rollout(LINEAR, _controller, MONITOR, P(lam), -x0, 1.0, param_axes=P(0))
    # world 1: -2^k passes -100 at k = 7; the state before that step (k = 6) is kept.
    assert float(r.outcomes["final"][1]) == pytest.approx(-(2.0**6))
    assert int(r.outcomes["steps"][1]) == 100  # the monitor still saw each step as active


# A stateful protocol controller: an integrator of x whose state and info the engine carries.
def _int_init(params, obs):
    return jnp.zeros_like(obs)


def _int_step(params, z, obs):
    z = z + DT * obs
    return z, -params.lam * obs - z, {"z": z, "n": jnp.ones((), jnp.int32)}


INTEGRAL = Controller(_int_init, _int_step)

INFO = rollout.Monitor(
    lambda p, x: (jnp.zeros((), x.dtype), jnp.zeros((), jnp.int32)),
    lambda p, m, x, u, info, t, active: (
        (jnp.where(active, info["z"][0], m[0]), m[1] + jnp.where(active, info["n"], 0)),
        x[0] > -100.0,
    ),
    lambda p, m: jnp.zeros((), bool),
    lambda p, m, x, t, d: {"x": x[0], "z": m[0], "n": m[1]},
)


def test_stateful_controller_state_and_info_reach_the_monitor():
    """PI law u = -lam x - z, z_{k+1} = z_k + DT x_k: numpy recursion as the reference."""
    x0 = jnp.array([[1.0], [-2.0]], jnp.float32)
    lam = 2.0
    r = rollout.rollout(LINEAR, INTEGRAL, INFO, P(jnp.float32(lam)), x0, 0.3, trajectory=True)
    x, z = np.asarray(x0[:, 0], np.float64), np.zeros(2)
    zs = []
    for _ in range(30):
        z = z + DT * x
        x = x + DT * (-lam * x - z)
        zs.append(z)
    np.testing.assert_allclose(r.outcomes["x"], x, rtol=1e-5)
    np.testing.assert_allclose(r.outcomes["z"], zs[-1], rtol=1e-5)
    np.testing.assert_array_equal(r.outcomes["n"], [30, 30])
    np.testing.assert_allclose(r.trajectory.info["z"][:, :, 0], np.array(zs).T, rtol=1e-5)


# Midpoint RK2 that re-evaluates the law at its second stage through ``feedback``.
def _rk2_step(params, s, u, feedback, duration):
    x, t = s
    mid = x + 0.5 * DT * u
    return x + DT * feedback(mid), t + DT


RK2 = rollout.Plant(_init, _rk2_step, lambda p, s: s[0], lambda s: s[1], LINEAR.n_steps)


def test_plant_feedback_re_evaluates_the_law_inside_the_step():
    """x' = -lam x by midpoint RK2: x_k = x0 (1 - h lam + (h lam)^2 / 2)^k."""
    x0 = jnp.array([[1.0], [0.5]], jnp.float32)
    lam = 4.0
    r = rollout.rollout(RK2, _controller, FINAL, P(jnp.float32(lam)), x0, 1.0)
    h = DT * lam
    np.testing.assert_allclose(r.outcomes["x"][:, 0], x0[:, 0] * (1 - h + h * h / 2) ** 100,
                               rtol=EXACT_RTOL)  # fmt: skip


def test_rollout_does_not_recompile():
    x0 = jnp.ones((4, 1), jnp.float32)
    rollout.rollout(LINEAR, _controller, MONITOR, P(jnp.float32(1.0)), x0, 0.3)
    n = engine._rollout_jit._cache_size()
    rollout.rollout(LINEAR, _controller, MONITOR, P(jnp.float32(2.0)), 2 * x0, 0.3)
    rollout.rollout(LINEAR, stateless(_controller), MONITOR, P(jnp.float32(3.0)), x0, 0.3)
    assert engine._rollout_jit._cache_size() == n


def test_rollout_rejects_bad_input():
    with pytest.raises(ValueError, match="x0 must have shape"):
        rollout.rollout(LINEAR, _controller, MONITOR, P(1.0), jnp.float32(1.0), 1.0)
    with pytest.raises(ValueError, match="x0 must have shape"):
        rollout.rollout(LINEAR, _controller, MONITOR, P(1.0), (jnp.ones((3, 1)), jnp.ones(2)), 1.0)
    with pytest.raises(ValueError, match="duration"):
        rollout.rollout(LINEAR, _controller, MONITOR, P(1.0), jnp.ones((3, 1)), -1.0)
    with pytest.raises(ValueError, match=r"declared per world .* shape \(2,\)"):
        rollout.rollout(LINEAR, _controller, MONITOR, P(jnp.ones(2)), jnp.ones((3, 1)), 1.0,
                        param_axes=P(0))  # fmt: skip
    with pytest.raises(ValueError, match="param_axes leaves"):
        rollout.rollout(LINEAR, _controller, MONITOR, P(jnp.ones(3)), jnp.ones((3, 1)), 1.0,
                        param_axes=P(1))  # fmt: skip
    with pytest.raises(TypeError, match="a controller needs"):
        rollout.rollout(LINEAR, 3, MONITOR, P(1.0), jnp.ones((3, 1)), 1.0)


def _chunk_fn(params, x0):
    out = rollout.batched(LINEAR, _controller, MONITOR, 0.2)(params, x0).outcomes
    return {"final": out["final"], "x0": x0[:, 0]}


def test_run_chunked_is_double_buffered_and_matches_one_batch(monkeypatch):
    params = P(jnp.float32(1.5))
    prog = rollout.compile_chunked(_chunk_fn, params, 1, chunk_size=64)
    assert prog.chunk_size == 64 and prog.bytes_per_chunk > 0

    def sample(start, count):
        return (jnp.arange(start, start + count, dtype=jnp.float32) / 100.0)[:, None]

    events = []
    real_call = prog.compiled

    class Spy:
        def __call__(self, *a):
            events.append(("dispatch", int(np.asarray(a[1])[0, 0] * 100 + 0.5)))
            return real_call(*a)

    prog = prog._replace(compiled=Spy())
    got = {}

    def on_chunk(k, start, out):
        events.append(("pull", start))
        got[k] = out

    stats = rollout.run_chunked(prog, params, sample, 150, on_chunk, progress=False)
    assert stats.n_chunks == 3 and stats.rollouts == 150
    # chunk k+1 is dispatched before chunk k is pulled
    assert events == [
        ("dispatch", 0), ("dispatch", 64), ("pull", 0), ("dispatch", 128), ("pull", 64),
        ("pull", 128),
    ]  # fmt: skip
    final = np.concatenate([got[k]["final"] for k in range(3)])
    assert final.shape == (150,)  # the padded tail was trimmed
    np.testing.assert_allclose(final, _exact(np.arange(150) / 100.0, 1.5, 20), rtol=EXACT_RTOL)
    # resumption: skipped chunks are not recomputed
    got.clear()
    events.clear()
    stats = rollout.run_chunked(prog, params, sample, 150, on_chunk, skip={0, 2}, progress=False)
    assert sorted(got) == [1] and stats.n_computed == 1


def test_compile_chunked_measures_memory(monkeypatch):
    """Auto chunk size: halves until the compiled program's measured memory fits the budget."""
    params = P(jnp.float32(1.0))
    monkeypatch.setattr(rollout.chunks, "CPU_MAX_CHUNK_PER_DEVICE", 1 << 12)
    big = rollout.compile_chunked(_chunk_fn, params, 1, cache_key="big")
    assert big.chunk_size == 1 << 12
    # a known total is split into equal chunks (no mostly-padded last chunk)
    eq = rollout.compile_chunked(_chunk_fn, params, 1, max_chunk_size=10_000, cache_key="eq")
    assert eq.chunk_size == 3334  # 10000 = 3 chunks of <= 4096
    budget = big.bytes_per_chunk // 5
    monkeypatch.setenv("JAXLOCO_CPU_MEMORY_BUDGET", str(2 * budget))  # half goes per chunk
    small = rollout.compile_chunked(_chunk_fn, params, 1, cache_key="small")
    assert small.chunk_size < big.chunk_size
    assert small.bytes_per_chunk <= budget
    # cached: same key, same program
    assert rollout.compile_chunked(_chunk_fn, params, 1, cache_key="small") is small


@pytest.fixture(scope="module")
def jax_vhip():
    """Engine rollouts of the pure-JAX VHIP plant for both controllers (one compile)."""
    rng = np.random.default_rng(0)
    n = 64
    c_x = rng.uniform(-0.5, -0.1, n)
    x0 = np.column_stack(
        [c_x, rng.uniform(0.8, 1.2, n), -rng.uniform(0.3, 3.0, n) * 3.13 * c_x,
         rng.uniform(-0.3, 0.3, n)]
    ).astype(np.float32)  # fmt: skip
    out = {}
    for controller in ("clipped", "orbital_energy"):
        params = models.vhip_params(clipped=controller == "clipped")
        out[controller] = rollout.rollout(
            models.vhip_jax_plant(), models.vhip_switch_controller, models.vhip_monitor(),
            params, jnp.asarray(x0), 3.0,
        )  # fmt: skip
    return x0, out


@pytest.mark.parametrize("controller", ["clipped", "orbital_energy"])
def test_jax_backend_reproduces_vhip_simulate(controller, jax_vhip):
    x0, out = jax_vhip
    r = out[controller].outcomes
    ref = vhip.simulate(x0, 1.0, controller=controller)
    np.testing.assert_array_equal(r["balanced"], ref.balanced)
    assert 0 < int(np.sum(ref.balanced)) < len(x0)
    np.testing.assert_array_equal(r["fell"], ref.fell)
    np.testing.assert_array_equal(r["steps"], ref.steps)
    b = np.asarray(ref.balanced)
    for key in ("min_u", "min_c_z", "max_c_z", "max_leg_length"):
        np.testing.assert_allclose(r[key][b], getattr(ref, key)[b], rtol=1e-4, atol=VHIP_ATOL)
    ttc = np.asarray(r["time_to_converge"])
    assert np.all(np.isinf(ttc[~b])) and np.all((ttc[b] >= 0) & (ttc[b] < 3.0))


def test_jax_backend_time_to_converge_is_when_it_enters_the_tolerance_box():
    x0 = jnp.array([[-0.3, 1.0, 1.0, 0.0]], jnp.float32)
    p = models.vhip_params()
    plant, mon = models.vhip_jax_plant(), models.vhip_monitor()
    r = rollout.rollout(plant, models.vhip_switch_controller, mon, p, x0, 3.0, trajectory=True)
    t, x = (np.asarray(a)[0] for a in (r.trajectory.t, r.trajectory.obs))
    inside = np.asarray(vhip.is_balanced(x, 1.0))
    last_out = t[np.nonzero(~inside)[0][-1]]
    assert float(r.outcomes["time_to_converge"][0]) == pytest.approx(last_out)
    assert inside[-1]


def test_mesh_and_sharding_helpers():
    mesh = rollout.local_mesh()
    assert mesh.size == len(jax.local_devices()) and mesh.axis_names == ("world",)
    assert rollout.device_description(mesh).startswith(jax.default_backend())
    x = jax.device_put(jnp.zeros((4 * mesh.size, 3)), rollout.batch_sharding(mesh))
    assert x.sharding.is_equivalent_to(rollout.batch_sharding(mesh), 2)
