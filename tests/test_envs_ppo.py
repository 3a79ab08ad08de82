"""Tests of VHIPBalance's feature observation, the training-side helpers of
experiments/train_vhip_ppo.py, the budgets of experiments/bench_envs.py, and a small
end-to-end PPO run: train, save, load, evaluate (slow)."""

from __future__ import annotations

import importlib.util
import json
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jaxloco.envs import VHIPBalance

from jaxloco import vhip
from jaxloco._paths import REPO_ROOT

_A_RTOL = 2e-3  # the a = cd_x / c_x feature down to c_x = 0.3 mm (float32, smoothing)
_FEATURE_ATOL = 1e-6
_SHAPING_ATOL = 1e-3  # float32 sums of ~50 shaping terms of size ~1
_MAP_ATOL = 1e-4  # the C1 action map's end points and slopes [1/s^2]


def _load(name):
    if name in sys.modules:
        return sys.modules[name]
    spec = importlib.util.spec_from_file_location(name, REPO_ROOT / "experiments" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module  # dataclasses look their module up there
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def train():
    return _load("train_vhip_ppo")


@pytest.fixture(scope="module")
def penv(train):
    return train.PolicyEnv(VHIPBalance(observation="features"), train.TrainingTask(), train=True)


@pytest.fixture(scope="module")
def fenv():
    return VHIPBalance(observation="features")


def test_features_are_the_observation(fenv):
    state = jax.jit(fenv.reset)(jax.random.PRNGKey(0))
    assert state.obs.shape == (fenv.observation_size,) == (13,)
    np.testing.assert_allclose(state.obs, fenv.features(state.pipeline_state), atol=_FEATURE_ATOL)
    out = jax.jit(fenv.step)(state, jnp.zeros(1))
    np.testing.assert_allclose(out.obs, fenv.features(out.pipeline_state), atol=_FEATURE_ATOL)
    with pytest.raises(ValueError, match="observation"):
        VHIPBalance(observation="pixels")


def test_a_feature_resolves_the_final_approach(fenv):
    # On the final approach |c_x| is millimetres and a = cd_x / c_x (da/dt = u - a^2) is what
    # the policy stabilises: the feature must not be smoothed away there (it was at 5 mm).
    omega = np.sqrt(9.81)
    for c_x in (3e-2, 1e-3, 3e-4):
        x = jnp.array([c_x, 1.0, -omega * c_x, 0.0], jnp.float32)
        a = float(jax.jit(fenv.features)(x)[5]) * 5.0
        np.testing.assert_allclose(a, -omega, rtol=_A_RTOL)


def test_features_are_mirror_symmetric(fenv):
    sample = jax.jit(jax.vmap(VHIPBalance().sample_initial_state))
    xs = sample(jax.random.split(jax.random.PRNGKey(0), 64))
    mirror = xs * jnp.array([-1.0, 1.0, -1.0, 1.0])
    features = jax.jit(jax.vmap(fenv.features))
    f, fm = features(xs), features(mirror)
    assert f.shape == (64, fenv.observation_size)
    np.testing.assert_allclose(f, fm, atol=_FEATURE_ATOL)
    assert np.isfinite(np.asarray(f)).all()


def test_training_resets_start_capturable_or_near_goal(penv, train):
    s = jax.jit(jax.vmap(penv.reset))(jax.random.split(jax.random.PRNGKey(1), 512))
    x = np.asarray(s.pipeline_state)
    cap = np.asarray(s.info["capturable"]) > 0
    near = np.abs(x[:, 0]) <= penv.task.near_goal_abs_c_x
    assert (cap | near).all()
    assert 0.15 < near.mean() < 0.6  # 30 % near-goal starts + the sampler's small |c_x0|
    assert s.obs.shape == (512, penv.observation_size)


def test_roa_termination_only_in_training(train):
    env = VHIPBalance()
    task = train.TrainingTask()
    # Moving away from the foot: outside (4.5), so no u >= 0 can balance it (Lemma 1).
    x0 = jnp.array([0.1, 1.0, 0.2, 0.0])
    assert not bool(vhip.in_region_of_attraction(x0, 1.0, 9.81, clipped=True))
    a = jnp.zeros(1)
    s_train = train.PolicyEnv(env, task, train=True)
    s_eval = train.PolicyEnv(env, task, train=False)
    done_train = jax.jit(lambda x: s_train.step(s_train.reset_to(x), a).done)(x0)
    done_eval = jax.jit(lambda x: s_eval.step(s_eval.reset_to(x), a).done)(x0)
    assert float(done_train) == 1.0 and float(done_eval) == 0.0


def test_bench_envs_budget_skips_and_writes_json(tmp_path):
    bench = _load("bench_envs")
    out = tmp_path / "bench.json"
    assert bench.main(["--out", str(out), "--envs", "VHIPBalance", "--budget-s", "1e-3"]) == 0
    doc = json.loads(out.read_text())
    assert doc["complete"] is False and doc["results"]["VHIPBalance"]["functional"] == []
    assert any("functional batch 1 " in s for s in doc["skipped"])
    with pytest.raises(ValueError, match="unknown env"):
        bench.main(["--out", str(out), "--envs", "NoSuchEnv"])


def test_bench_gym_overhead_splits_a_step(tmp_path):
    bench = _load("bench_gym_overhead")
    out = tmp_path / "overhead.json"
    argv = ["--out", str(out), "--envs", "LIPStepRecovery", "--batches", "2", "--steps", "5"]
    assert bench.main(argv) == 0
    (row,) = json.loads(out.read_text())["results"]["LIPStepRecovery"]
    assert row["batch"] == 2 and row["n_leaves"] > 4
    for key in ("jit_call_us", "transfer_per_leaf_us", "transfer_batched_us", "step_us"):
        assert np.isfinite(row[key]) and row[key] > 0
    with pytest.raises(ValueError, match="must be >= 1"):
        bench.main(["--out", str(out), "--steps", "0"])


def test_relative_icp_feature_is_scale_free(fenv):
    # xi / c_x = 1 + a / omega: the same +-10 % ratio error must be visible at 3 cm and at
    # 0.3 mm (the absolute ICP offset vanishes there; the earlier policies lost the goal).
    omega = np.sqrt(9.81)
    features = jax.jit(fenv.features)
    scale = fenv.config.feature_relative_icp_scale
    for c_x in (3e-2, 1e-3, 3e-4):
        for ratio in (0.9, 1.0, 1.1):
            x = jnp.array([c_x, 1.0, -omega * c_x * ratio, 0.0], jnp.float32)
            got = float(features(x)[-1])
            np.testing.assert_allclose(got, np.tanh((1.0 - ratio) / scale), atol=2e-2)


def test_potential_shaping_telescopes(train):
    # Potential-based shaping (Ng et al. 1999): the discounted sum of the shaping terms along
    # any trajectory is gamma^T Phi(x_T) - Phi(x_0), with Phi = 0 after termination.
    env = VHIPBalance()
    task = train.TrainingTask()
    shaped = train.PolicyEnv(env, task, train=False)
    plain = train.PolicyEnv(env, train.TrainingTask(potential_weight=0.0), train=False)
    gamma = task.potential_discount
    x0 = jnp.array([0.2, 1.0, -0.55, 0.0])
    actions = jax.random.uniform(jax.random.PRNGKey(3), (60, 1), minval=-0.3, maxval=0.3)

    def run(penv):
        def body(s, a):
            s = penv.step(s, a)
            return s, (s.reward, s.done, s.pipeline_state)

        return jax.lax.scan(body, penv.reset_to(x0), actions)[1]

    r_shaped, done, xs = jax.jit(lambda: run(shaped))()
    r_plain, done_plain, _ = jax.jit(lambda: run(plain))()
    np.testing.assert_array_equal(done, done_plain)
    done = np.asarray(done)
    t_end = int(np.argmax(done)) + 1 if done.any() else len(done)
    disc = gamma ** np.arange(len(done))
    total = float(np.sum(disc * (np.asarray(r_shaped) - np.asarray(r_plain))))
    phi = jax.jit(shaped.potential)
    phi_end = 0.0 if done.any() else float(phi(xs[-1]))
    expected = gamma**t_end * phi_end - float(phi(x0))
    np.testing.assert_allclose(total, expected, atol=_SHAPING_ATOL)
    # Phi ~ -w log e for e << sigma: one e-fold closer earns w.
    w = task.potential_weight
    near, nearer = jnp.array([1e-2, 1.0, 0.0, 0.0]), jnp.array([1e-2 / np.e, 1.0, 0.0, 0.0])
    np.testing.assert_allclose(float(phi(nearer) - phi(near)), w, rtol=1e-2)


def test_c1_action_map(train):
    env = VHIPBalance()
    penv = train.PolicyEnv(env, train.TrainingTask(action_map="c1"), train=False)
    x = jnp.array([0.1, 1.0, -0.3, 0.0])
    u_of = jax.jit(lambda a: env.action_to_u(penv.env_action(x, jnp.array([a]))))
    u_eq, u_max = env.u_equilibrium, env.config.u_max
    for a, u in ((-1.0, 0.0), (0.0, u_eq), (1.0, u_max)):
        np.testing.assert_allclose(float(u_of(a)), u, atol=_MAP_ATOL)
    h = 1e-3
    left, right = (u_eq - float(u_of(-h))) / h, (float(u_of(h)) - u_eq) / h
    np.testing.assert_allclose(left, u_eq, rtol=1e-2)  # C1: the same slope on both sides
    np.testing.assert_allclose(right, u_eq, rtol=1e-2)
    us = np.asarray(jax.vmap(u_of)(jnp.linspace(-1.0, 1.0, 201)))
    assert (np.diff(us) >= -_MAP_ATOL).all() and us.min() >= 0.0
    with pytest.raises(ValueError, match="action_map"):
        train.PolicyEnv(env, train.TrainingTask(action_map="exp"), False).env_action(
            x, jnp.zeros(1)
        )


def test_near_goal_starts_cover_millimetre_scales(penv):
    s = jax.jit(jax.vmap(penv._sample_near_goal))(jax.random.split(jax.random.PRNGKey(2), 2048))
    c_x = np.abs(np.asarray(s[:, 0]))
    assert (c_x < 1e-3).mean() > 0.1 and (c_x > 1e-2).mean() > 0.15  # ~0.2-0.3 expected
    c_x_max = penv.task.near_goal_abs_c_x * penv.task.near_goal_scale_range[1]
    assert (c_x <= c_x_max * (1 + _FEATURE_ATOL)).all()
    # Scaled about the fixed point: the LIP velocity ratio stays near [0.8, 1.2] (only
    # sqrt(g / c_z) changes with the scaled height).
    x = np.asarray(s)
    ratio = -x[:, 2] / (x[:, 0] * np.sqrt(9.81 / x[:, 1]))
    assert (np.abs(x[:, 1] - 1.0) <= 0.05 * np.e + 1e-6).all()
    assert ratio.min() > 0.7 and ratio.max() < 1.3


# ----------------------------------------------------------------------- saved policies

_NETWORK = {
    "policy_hidden_layer_sizes": [8, 8],
    "value_hidden_layer_sizes": [8, 8],
    "distribution_type": "tanh_normal",
    "noise_std_type": "log",
    "init_noise_std": 0.25,
}


@pytest.fixture(scope="module")
def brax_params(fenv):
    """Brax PPO parameters of a small network (normaliser with non-trivial statistics)."""
    from brax.training.acme import running_statistics, specs
    from brax.training.agents.ppo import networks as ppo_networks

    nets = ppo_networks.make_ppo_networks(
        fenv.observation_size,
        fenv.action_size,
        preprocess_observations_fn=running_statistics.normalize,
        policy_hidden_layer_sizes=(8, 8),
        value_hidden_layer_sizes=(8, 8),
        noise_std_type="log",
        init_noise_std=0.25,
    )
    norm = running_statistics.init_state(specs.Array((fenv.observation_size,), jnp.float32))
    obs = jax.random.normal(jax.random.PRNGKey(0), (64, fenv.observation_size)) * 3.0 + 1.0
    norm = running_statistics.update(norm, obs)
    params = (norm, nets.policy_network.init(jax.random.PRNGKey(1)), None)
    inference = ppo_networks.make_inference_fn(nets)(params, deterministic=True)
    return params, inference


def test_saved_policy_loads_as_obs_to_action(tmp_path, fenv, brax_params):
    from jaxloco.envs import evaluate_policy, load_policy, save_policy

    from jaxloco.protocol import stateless

    params, inference = brax_params
    path = save_policy(tmp_path / "policy", params, fenv, _NETWORK)
    assert not list(path.rglob("*.pkl"))
    policy = load_policy(path)
    obs = jax.random.normal(jax.random.PRNGKey(2), (16, fenv.observation_size))
    expected = inference(obs, jax.random.PRNGKey(3))[0]
    np.testing.assert_allclose(policy(obs), expected, atol=1e-6)
    np.testing.assert_allclose(jax.jit(policy)(obs[0]), expected[0], atol=1e-6)
    assert policy.make_env().config == fenv.config
    # The protocol: a learned policy is a memoryless controller.
    for controller, p in (
        (stateless(lambda params, o: policy(o)), None),
        (policy.controller(), policy.params),
    ):
        cstate = controller.init(p, obs[0])
        step = jax.jit(lambda p, c, o, ctrl=controller: ctrl.step(p, c, o))
        cstate, command, info = step(p, cstate, obs[0])
        assert cstate == () and info == {}
        np.testing.assert_allclose(command, expected[0], atol=1e-6)
    result = evaluate_policy(path, n_episodes=8)
    assert result["n_episodes"] == 8 and 1 <= result["mean_length"] <= fenv.episode_length
    assert np.isfinite(result["mean_return"]) and "final_balanced" in result
    with pytest.raises(ValueError, match="policy folder"):
        load_policy(tmp_path)
    with pytest.raises(ValueError, match="registered"):
        save_policy(tmp_path / "other", params, object(), _NETWORK)


@pytest.mark.slow
def test_train_save_load_evaluate_end_to_end(tmp_path, train, capsys):
    out = tmp_path / "run" / "cpu.json"
    argv = [
        "--out",
        str(out),
        "--seeds",
        "0",
        "--timesteps",
        "4000",
        "--num-envs",
        "16",
        "--batch-size",
        "16",
        "--num-minibatches",
        "4",
        "--unroll-length",
        "10",
        "--num-evals",
        "2",
        "--n-test",
        "64",
        "--n-val",
        "32",
        "--grid",
        "4",
        "--hidden",
        "16,16",
    ]
    assert train.main(argv) == 0
    text = out.read_text()
    assert "NaN" not in text and "Infinity" not in text
    doc = json.loads(text)
    policy_dir = out.parent / "cpu_policies" / "seed0"
    assert doc["policies"] == str(out.parent / "cpu_policies")
    assert (policy_dir / "policy.json").is_file()
    capsys.readouterr()
    assert train.main(["--evaluate", str(policy_dir), "--n-test", "64"]) == 0
    got = json.loads(capsys.readouterr().out)
    # The saved best-validation policy scores what the training run scored it on the test set.
    ref = doc["seeds"][0]["test"]["ppo_best_val"]
    for key in ("success_strict_capturable", "success_loose_capturable", "mean_return_all"):
        np.testing.assert_allclose(got["policy"][key], ref[key], rtol=1e-4, atol=1e-4)
    assert got["clipped_controller"] == doc["clipped_controller"]


@pytest.mark.slow
def test_committed_policy_reproduces_its_recorded_test_result(train):
    """The committed CPU policy of seed 0, loaded on the env's own feature observation,
    scores on the test set exactly what its training run recorded."""
    results = REPO_ROOT / "experiments" / "results" / "train_vhip_ppo"
    doc = json.loads((results / "cpu.json").read_text())
    got = train.evaluate_saved(str(results / "cpu_policies" / "seed0"), doc["test_set"]["n_states"])
    ref = doc["seeds"][0]["test"]["ppo_best_val"]
    for key in ("success_strict_capturable", "success_loose_capturable"):
        assert got["policy"][key] == pytest.approx(ref[key], abs=1e-9)
    assert got["clipped_controller"]["success_strict_capturable"] == pytest.approx(
        doc["clipped_controller"]["success_strict_capturable"], abs=1e-9
    )
