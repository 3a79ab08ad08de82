"""Gymnasium front ends for the functional envs: one env, and a batched vector env.

:class:`GymEnv` is a ``gymnasium.Env`` around one functional :class:`~jaxloco.envs.Env`
(``reset``/``step`` jitted once). :class:`GymVectorEnv` is a ``gymnasium.vector.VectorEnv``
whose ``step`` advances **all** sub-envs in one jitted, vmapped call (no Python env per
copy); it auto-resets in Gymnasium 1.x's default ``AutoresetMode.NEXT_STEP`` mode:

* the step on which a sub-env terminates or truncates returns its last observation,
  reward and ``terminated``/``truncated``;
* the **next** ``step`` call resets that sub-env (its action is ignored) and returns the
  first observation of the new episode with ``reward = 0`` and both flags ``False``.

Seeding: ``reset(seed=s)`` makes a JAX key ``PRNGKey(s)``; every reset (explicit or
automatic) consumes one split of that key chain, so episodes are reproducible. In the
vector env, ``seed`` may be an int (sub-env ``i`` gets ``PRNGKey(s + i)``) or a list of
ints, so sub-env ``i`` reproduces ``GymEnv.reset(seed=seeds[i])`` step by step.

``reset(options={"reset_mask": m})`` (``m`` a boolean array, one entry per sub-env)
resets only the sub-envs where ``m`` is true; the others keep their state, step count and
pending autoreset, and their rows of the returned observation are their current ones.

Actions are validated on the host: wrong shapes and non-finite values raise
``ValueError``; finite values outside ``[-1, 1]`` are clipped by the functional env.
Time limits are applied here as truncation, after ``min(config.episode_length,
max_episode_steps)`` steps (``max_episode_steps``: what the registered spec or the caller
gives, as Gymnasium's ``TimeLimit`` would apply it).
"""

from __future__ import annotations

from typing import Any

import gymnasium
import jax
import jax.numpy as jnp
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from .base import Env, State

__all__ = ["GymEnv", "GymVectorEnv"]


def _build(env, overrides) -> Env:
    """An env instance from an instance, a class or a registered name (+ overrides)."""
    if isinstance(env, Env):
        if overrides:
            raise ValueError("config overrides need an env class or name, not an instance")
        return env
    if isinstance(env, str):
        from .registry import get_env_class

        env = get_env_class(env)
    if isinstance(env, type) and issubclass(env, Env):
        return env(**overrides)
    raise ValueError(f"env must be an Env, an Env subclass or a registered name; got {env!r}")


_COMPILED: dict = {}


def _compiled(env: Env, kind, build):
    """A jitted function shared by every front end over an equal env (same class and config),
    so that building a second ``GymEnv``/``GymVectorEnv`` does not compile again."""
    key = (type(env), env.config, kind)
    if key not in _COMPILED:
        _COMPILED[key] = jax.jit(build())
    return _COMPILED[key]


def _reset_chain(env: Env):
    def reset(key):
        key, sub = jax.random.split(key)
        return key, env.reset(sub)

    return reset


def _spaces(env: Env) -> tuple[spaces.Box, spaces.Box]:
    obs = spaces.Box(-np.inf, np.inf, (env.observation_size,), np.float32)
    act = spaces.Box(-1.0, 1.0, (env.action_size,), np.float32)
    return obs, act


def _check_action(action, shape: tuple[int, ...]) -> np.ndarray:
    try:
        a = np.asarray(action, dtype=np.float32)
    except (TypeError, ValueError) as e:
        raise ValueError(f"action must be a numeric array of shape {shape}: {e}") from None
    if a.shape != shape:
        raise ValueError(f"action must have shape {shape}; got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"action must be finite; got {a!r}")
    return a


def _info_tree(state: State) -> dict[str, Any]:
    """Episode labels and step metrics (device arrays; ``rng`` and non-arrays dropped)."""
    info = dict(state.metrics)
    for k, v in state.info.items():
        if k != "rng" and hasattr(v, "shape"):
            info[k] = v
    return info


def _to_host(tree):
    """``tree`` as NumPy. On the CPU ``np.asarray`` is a zero-copy view; on an accelerator
    ``jax.device_get`` starts every leaf's copy before waiting on any, where one
    ``np.asarray`` per leaf would wait on each in turn."""
    leaves = jax.tree.leaves(tree)
    if leaves and all(d.platform == "cpu" for d in leaves[0].devices()):
        return jax.tree.map(np.asarray, tree)
    return jax.tree.map(np.asarray, jax.device_get(tree))


def _seed_key(seed: int) -> jax.Array:
    return jax.random.PRNGKey(int(seed) % (2**32))


_seed_keys_jit = jax.jit(jax.vmap(jax.random.PRNGKey))


def _seed_keys(seeds) -> jax.Array:
    """``_seed_key`` of every seed, as one batched call: stacking per-seed keys makes one
    concatenation with an operand per seed, whose compilation grows faster than linearly
    (142 s for 16384 seeds on the CPU)."""
    return _seed_keys_jit(np.asarray([int(s) % (2**32) for s in seeds], dtype=np.uint32))


def _time_limit(env: Env, max_episode_steps) -> int:
    """``min(env.episode_length, max_episode_steps)``; ``ValueError`` below 1."""
    if max_episode_steps is None:
        return env.episode_length
    if int(max_episode_steps) != max_episode_steps or max_episode_steps < 1:
        raise ValueError(f"max_episode_steps must be an integer >= 1; got {max_episode_steps!r}")
    return min(env.episode_length, int(max_episode_steps))


def _reset_mask(options: dict | None, num_envs: int) -> np.ndarray | None:
    """The checked ``options["reset_mask"]`` (Gymnasium's contract), or ``None``."""
    if not options or "reset_mask" not in options:
        return None
    mask = options["reset_mask"]
    if not isinstance(mask, np.ndarray) or mask.dtype != np.bool_:
        raise ValueError(f"options['reset_mask'] must be a NumPy bool array; got {mask!r}")
    if mask.shape != (num_envs,):
        raise ValueError(f"options['reset_mask'] must have shape ({num_envs},); got {mask.shape}")
    if not mask.any():
        raise ValueError("options['reset_mask'] must reset at least one sub-env")
    return mask


def _render_metadata(env, render_mode) -> dict:
    """Gymnasium ``metadata`` for ``env``; raises ``ValueError`` for an unknown render mode."""
    if render_mode is not None and render_mode not in env.render_modes:
        raise ValueError(
            f"render_mode must be one of {env.render_modes} or None; got {render_mode!r}"
        )
    return {"render_modes": list(env.render_modes), "render_fps": int(round(1.0 / env.dt))}


class GymEnv(gymnasium.Env):
    """``gymnasium.Env`` over one functional env.

    Args:
      env: a functional :class:`~jaxloco.envs.Env`, its class or registered name (built
        with ``**overrides``).
      render_mode: ``None`` or ``"rgb_array"`` (MuJoCo-backed envs only).
      max_episode_steps: truncate after ``min(episode_length, max_episode_steps)`` steps.
      **overrides: config overrides when ``env`` is a class or name.
    """

    # Read by ``gymnasium.make`` before an instance exists: the modes any jaxloco env may
    # have (``rgb_array_list`` then gets Gymnasium's RenderCollection wrapper). Each
    # instance narrows it to its env's own modes and rejects the others.
    metadata = {"render_modes": ["rgb_array"], "render_fps": 50}

    def __init__(
        self,
        env: Env | type[Env] | str,
        render_mode: str | None = None,
        max_episode_steps: int | None = None,
        **overrides,
    ):
        self.env = _build(env, overrides)
        self.time_limit = _time_limit(self.env, max_episode_steps)
        self.metadata = _render_metadata(self.env, render_mode)
        self.render_mode = render_mode
        self.observation_space, self.action_space = _spaces(self.env)
        self._reset_fn = _compiled(self.env, "reset", lambda: _reset_chain(self.env))
        self._step_fn = _compiled(self.env, "step", lambda: self.env.step)
        self._key: jax.Array | None = None
        self._state: State | None = None
        self._steps = 0
        self._needs_reset = True

    @property
    def state(self) -> State | None:
        """The current functional state (a pytree of device arrays)."""
        return self._state

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if seed is not None:
            self._key = _seed_key(seed)
        elif self._key is None:
            self._key = _seed_key(self.np_random.integers(2**31))
        self._key, self._state = self._reset_fn(self._key)
        self._steps = 0
        self._needs_reset = False
        obs, info = _to_host((self._state.obs, _info_tree(self._state)))
        return obs.astype(np.float32), info

    def step(self, action):
        if self._needs_reset:
            raise ValueError("the episode has ended (or not started): call reset() first")
        a = _check_action(action, self.action_space.shape)
        self._state = self._step_fn(self._state, a)
        self._steps += 1
        st = self._state
        obs, reward, done, info = _to_host((st.obs, st.reward, st.done, _info_tree(st)))
        terminated = bool(done > 0)
        truncated = (not terminated) and self._steps >= self.time_limit
        self._needs_reset = terminated or truncated
        return obs.astype(np.float32), float(reward), terminated, truncated, info

    def render(self):
        if self.render_mode is None:
            gymnasium.logger.warn("render() called without a render_mode; returning None")
            return None
        if self._state is None:
            raise ValueError("call reset() before render()")
        return self.env.render(self._state)

    def close(self):
        close = getattr(self.env, "close", None)
        if close is not None:
            close()


class GymVectorEnv(VectorEnv):
    """Batched ``gymnasium.vector.VectorEnv``: all sub-envs step in one jitted call.

    Autoreset mode: ``AutoresetMode.NEXT_STEP`` (see the module docstring).

    Args:
      env: a functional env, its class or registered name (built with ``**overrides``).
      num_envs: number of sub-envs (the batch size).
      render_mode: ``None`` or ``"rgb_array"`` (renders sub-env 0).
      max_episode_steps: truncate after ``min(episode_length, max_episode_steps)`` steps
        (``gymnasium.make_vec`` passes the registered spec's value).
      **overrides: config overrides when ``env`` is a class or name.
    """

    def __init__(
        self,
        env: Env | type[Env] | str,
        num_envs: int,
        render_mode: str | None = None,
        max_episode_steps: int | None = None,
        **overrides,
    ):
        if int(num_envs) != num_envs or num_envs < 1:
            raise ValueError(f"num_envs must be an integer >= 1; got {num_envs!r}")
        self.env = _build(env, overrides)
        self.time_limit = _time_limit(self.env, max_episode_steps)
        self.num_envs = int(num_envs)
        self.metadata = {
            "autoreset_mode": AutoresetMode.NEXT_STEP,
            **_render_metadata(self.env, render_mode),
        }
        self.render_mode = render_mode
        self.single_observation_space, self.single_action_space = _spaces(self.env)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self._reset_fn = _compiled(
            self.env, "vector_reset", lambda: jax.vmap(_reset_chain(self.env))
        )
        self._step_fn = _compiled(
            self.env, ("vector_step", self.time_limit), lambda: self._step_batch
        )
        self._masked_reset_fn = _compiled(
            self.env, "vector_masked_reset", lambda: self._masked_reset
        )
        self._carry = None  # (keys, state, steps, needs_reset)

    def _step_batch(self, carry, actions):
        """One jitted step of every sub-env, with NEXT_STEP autoreset."""
        keys, state, steps, needs_reset = carry
        stepped = jax.vmap(self.env.step)(state, actions)
        new_keys, fresh = jax.vmap(_reset_chain(self.env))(keys)

        def pick(a, b):
            mask = needs_reset.reshape(needs_reset.shape + (1,) * (a.ndim - 1))
            return jnp.where(mask, a, b)

        state = jax.tree.map(pick, fresh, stepped)
        keys = pick(new_keys, keys)
        steps = jnp.where(needs_reset, 0, steps + 1)
        terminated = (state.done > 0) & ~needs_reset
        truncated = (steps >= self.time_limit) & ~terminated & ~needs_reset
        reward = jnp.where(needs_reset, 0.0, state.reward)
        carry = (keys, state, steps, terminated | truncated)
        return carry, (state.obs, reward, terminated, truncated)

    def _masked_reset(self, carry, keys, mask):
        """Reset the sub-envs where ``mask``; the others keep their carry."""
        old_keys, old_state, steps, needs_reset = carry
        new_keys, fresh = jax.vmap(_reset_chain(self.env))(keys)

        def pick(a, b):
            m = mask.reshape(mask.shape + (1,) * (a.ndim - 1))
            return jnp.where(m, a, b)

        state = jax.tree.map(pick, fresh, old_state)
        carry = (
            pick(new_keys, old_keys),
            state,
            jnp.where(mask, 0, steps),
            needs_reset & ~mask,
        )
        return carry, state

    @property
    def state(self) -> State | None:
        """The batched functional state."""
        return None if self._carry is None else self._carry[1]

    def reset(self, *, seed: int | list[int] | None = None, options: dict | None = None):
        """Reset every sub-env, or those of ``options["reset_mask"]``.

        ``seed``: ``None`` (continue each sub-env's key chain), an int (sub-env ``i`` gets
        ``seed + i``) or one int per sub-env; with a mask, only the masked sub-envs use it.
        """
        mask = _reset_mask(options, self.num_envs)
        if mask is not None and not mask.all() and self._carry is None:
            raise ValueError("options['reset_mask'] needs a previous reset of every sub-env")
        if seed is None:
            if self._carry is None:
                base = np.random.SeedSequence().generate_state(1)[0]
                keys = _seed_keys(int(base) + i for i in range(self.num_envs))
            else:
                keys = self._carry[0]
        else:
            if isinstance(seed, int | np.integer):
                seeds = [int(seed) + i for i in range(self.num_envs)]
            else:
                seeds = [int(s) for s in seed]
                if len(seeds) != self.num_envs:
                    raise ValueError(
                        f"seed must be an int or {self.num_envs} ints; got {len(seeds)} seeds"
                    )
            keys = _seed_keys(seeds)
        if mask is not None and not mask.all():
            self._carry, state = self._masked_reset_fn(self._carry, keys, mask)
            obs, info = _to_host((state.obs, _info_tree(state)))
            return obs.astype(np.float32), self._with_masks(info, mask)
        keys, state = self._reset_fn(keys)
        steps = jnp.zeros((self.num_envs,), jnp.int32)
        needs_reset = jnp.zeros((self.num_envs,), bool)
        self._carry = (keys, state, steps, needs_reset)
        obs, info = _to_host((state.obs, _info_tree(state)))
        return obs.astype(np.float32), self._with_masks(info)

    def step_on_device(self, actions):
        """:meth:`step` without the copy to the host: ``(obs, reward, terminated, truncated,
        info)`` as device arrays (``info`` without Gymnasium's ``_key`` masks)."""
        if self._carry is None:
            raise ValueError("call reset() before step()")
        a = _check_action(actions, self.action_space.shape)
        self._carry, out = self._step_fn(self._carry, a)
        return (*out, _info_tree(self._carry[1]))

    def step(self, actions):
        obs, reward, terminated, truncated, info = _to_host(self.step_on_device(actions))
        return (
            obs.astype(np.float32),
            reward.astype(np.float64),
            terminated.astype(bool),
            truncated.astype(bool),
            self._with_masks(info),
        )

    def _with_masks(self, info: dict[str, Any], mask: np.ndarray | None = None) -> dict[str, Any]:
        """Gymnasium's ``_key`` masks: which sub-envs' ``info[key]`` rows are new."""
        mask = np.ones((self.num_envs,), dtype=bool) if mask is None else mask.copy()
        for k in list(info):
            info["_" + k] = mask
        return info

    def render(self):
        if self.render_mode is None or self._carry is None:
            return None
        first = jax.tree.map(lambda x: x[0], self._carry[1])
        return self.env.render(first)

    def close_extras(self, **kwargs):
        close = getattr(self.env, "close", None)
        if close is not None:
            close()
