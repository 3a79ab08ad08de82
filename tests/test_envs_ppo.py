"""Tests of the training-side helpers of experiments/train_vhip_ppo.py and the budgets of
experiments/bench_envs.py (the PPO run itself is an experiment, not a test)."""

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
    return train.PolicyEnv(VHIPBalance(), train.TrainingTask(), train=True)


def test_a_feature_resolves_the_final_approach(penv):
    # On the final approach |c_x| is millimetres and a = cd_x / c_x (da/dt = u - a^2) is what
    # the policy stabilises: the feature must not be smoothed away there (it was at 5 mm).
    omega = np.sqrt(9.81)
    for c_x in (3e-2, 1e-3, 3e-4):
        x = jnp.array([c_x, 1.0, -omega * c_x, 0.0], jnp.float32)
        a = float(jax.jit(penv.features)(x)[5]) * 5.0
        np.testing.assert_allclose(a, -omega, rtol=_A_RTOL)


def test_features_are_mirror_symmetric(penv):
    sample = jax.jit(jax.vmap(VHIPBalance().sample_initial_state))
    xs = sample(jax.random.split(jax.random.PRNGKey(0), 64))
    mirror = xs * jnp.array([-1.0, 1.0, -1.0, 1.0])
    features = jax.jit(jax.vmap(penv.features))
    f, fm = features(xs), features(mirror)
    assert f.shape == (64, penv.observation_size)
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
