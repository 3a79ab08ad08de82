"""A short Brax PPO run on AtlasBalance (MJX): reward curve and training steps/s.

Usage::

    .venv/bin/python experiments/train_atlas_ppo.py --out experiments/results/train_atlas.json

On CPU the defaults are tiny (a smoke-sized run: MJX Atlas compiles for minutes and steps
slowly); on GPU they are a short real run (2048 envs, up to 4 M env steps) bounded by
``--budget-s`` (default 170 s including compilation): training stops after the evaluation at
which the next evaluation interval would no longer fit. The JSON is rewritten after every
evaluation (the reward curve, env steps/s with and without compilation, Brax's own
training steps/s); the PNG at the end.
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import json
import platform
import time
from pathlib import Path

import jax
import numpy as np
from jaxloco.envs import AtlasBalance, brax_env


class _BudgetReached(Exception):
    """Raised from the progress callback to end training within ``--budget-s``."""


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--out", default="experiments/results/train_atlas.json")
    p.add_argument("--timesteps", type=int, default=None)
    p.add_argument("--num-envs", type=int, default=None)
    p.add_argument("--episode-length", type=int, default=None)
    p.add_argument("--num-evals", type=int, default=None)
    p.add_argument("--budget-s", type=float, default=None, help="wall-clock budget [s]")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    gpu = jax.default_backend() == "gpu"
    num_envs = args.num_envs or (2048 if gpu else 8)
    timesteps = args.timesteps or (4_000_000 if gpu else 4 * num_envs * 10 * 2)
    episode_length = args.episode_length or (200 if gpu else 50)
    num_evals = args.num_evals or (11 if gpu else 3)
    budget_s = args.budget_s or (170.0 if gpu else 1e9)
    if min(num_envs, timesteps, episode_length, num_evals) < 1 or budget_s <= 0:
        raise ValueError("--timesteps, --num-envs, --episode-length, --num-evals, --budget-s > 0")

    from brax.training.agents.ppo import networks as ppo_networks
    from brax.training.agents.ppo import train as ppo

    env = AtlasBalance(episode_length=episode_length)
    batch_size = num_envs // 8 if gpu else num_envs
    kwargs = dict(
        num_timesteps=timesteps,
        num_envs=num_envs,
        batch_size=batch_size,
        num_minibatches=8 if gpu else 2,
        unroll_length=20 if gpu else 10,
        num_updates_per_batch=4 if gpu else 2,
        learning_rate=3e-4,
        entropy_cost=1e-3,
        discounting=0.97,
        normalize_observations=True,
        num_evals=num_evals,
        num_eval_envs=256 if gpu else num_envs,
        seed=args.seed,
    )
    hidden = (128, 128, 128) if gpu else (64, 64)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    doc = {
        "experiment": "train_atlas_ppo",
        "backend": jax.default_backend(),
        "device": str(jax.devices()[0].device_kind),
        "host": platform.node(),
        "jax": jax.__version__,
        "env_config": dataclasses.asdict(env.config),
        "ppo": {**kwargs, "hidden_layer_sizes": list(hidden)},
        "budget_s": budget_s,
        "stopped_by_budget": False,
        "learning_curve": [],
    }
    curve = doc["learning_curve"]
    t0 = time.perf_counter()

    def summarize():
        wall = time.perf_counter() - t0
        steps = curve[-1]["env_steps"] if curve else 0
        doc["wall_s_including_compile"] = wall
        doc["env_steps"] = steps
        doc["env_steps_per_s_including_compile"] = steps / wall
        # Throughput after the first training interval (which includes its compilation).
        doc["env_steps_per_s_after_first_eval"] = (
            (curve[-1]["env_steps"] - curve[1]["env_steps"])
            / (curve[-1]["wall_s"] - curve[1]["wall_s"])
            if len(curve) >= 3
            else None
        )
        doc["physics_steps_per_s_after_first_eval"] = (
            doc["env_steps_per_s_after_first_eval"] * round(env.dt / env.config.physics_timestep)
            if doc["env_steps_per_s_after_first_eval"]
            else None
        )
        tmp = out.with_suffix(".json.tmp")
        tmp.write_text(json.dumps(doc, indent=2))
        tmp.replace(out)

    def progress(step, metrics):
        curve.append(
            {
                "env_steps": int(step),
                "wall_s": time.perf_counter() - t0,
                "eval_episode_reward": float(metrics.get("eval/episode_reward", np.nan)),
                "eval_episode_length": float(metrics.get("eval/avg_episode_length", np.nan)),
                "brax_training_sps": float(metrics.get("training/sps", np.nan)),
            }
        )
        summarize()
        print(
            f"steps {step:>9d}  t {curve[-1]['wall_s']:7.1f}s  "
            f"eval reward {curve[-1]['eval_episode_reward']:8.2f}  "
            f"length {curve[-1]['eval_episode_length']:6.1f}",
            flush=True,
        )
        # The first interval includes the compilation: it does not predict the next one.
        # Step 0 (before any training) is never a stop.
        wall = curve[-1]["wall_s"]
        interval = wall - curve[-2]["wall_s"] if len(curve) >= 3 else 0.0
        if len(curve) >= 2 and wall + interval > budget_s:
            raise _BudgetReached

    factory = functools.partial(
        ppo_networks.make_ppo_networks,
        policy_hidden_layer_sizes=hidden,
        value_hidden_layer_sizes=hidden,
    )
    try:
        ppo.train(
            brax_env.to_brax(env),
            episode_length=env.episode_length,
            wrap_env_fn=brax_env.wrap_for_training,
            network_factory=factory,
            progress_fn=progress,
            **kwargs,
        )
    except _BudgetReached:
        doc["stopped_by_budget"] = True
    summarize()
    _plot(out.with_suffix(".png"), doc)
    keys = ("wall_s_including_compile", "env_steps", "env_steps_per_s_after_first_eval")
    print(json.dumps({k: doc[k] for k in keys}, indent=2))
    return 0


def _plot(path, doc):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    c = doc["learning_curve"]
    ax.plot([r["env_steps"] for r in c], [r["eval_episode_reward"] for r in c], "o-")
    ax.set_xlabel("environment steps")
    ax.set_ylabel("eval episode reward")
    sps = doc.get("env_steps_per_s_after_first_eval")
    rate = f", {sps:.3g} env steps/s" if sps else ""
    ax.set_title(f"PPO on AtlasBalance ({doc['backend']}, {doc['device']}{rate})", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


if __name__ == "__main__":
    raise SystemExit(main())
