"""The functional environment interface shared by every jaxloco env.

An environment is a pair of pure functions over a :class:`State` pytree, in the style of
Brax and MuJoCo Playground::

    state = env.reset(rng)            # rng: a PRNG key
    state = env.step(state, action)   # action: (action_size,) in [-1, 1]

Both are written for one world and are ``jit``/``vmap``-able; batching happens at the
edge (:class:`VmapWrapper`, the Gymnasium vector env, or Brax's training wrappers).
``step`` never resets: a terminal state has ``done = 1`` and stays where it is; the
wrappers decide how to reset (see ``docs/envs.md``).

Conventions:

* actions are normalised to ``[-1, 1]`` per component (what Brax PPO's tanh-Gaussian
  policy emits); each env maps them affinely to physical units and clips out-of-range
  values. A non-finite action terminates the episode with ``metrics["invalid_action"] = 1``
  (status code under ``jit``); the Gymnasium layer raises ``ValueError`` before that.
* ``info`` holds the per-episode data that must survive a step (the PRNG key, labels such
  as "capturable"); its keys and shapes are fixed at ``reset`` so states stack and scan.
* configs are frozen dataclasses: ``Env.default_config()`` is the locked default and
  ``Env(config=None, **overrides)`` replaces named fields (unknown names raise).
* domain randomisation: the fields an env lists in ``randomizable`` may be replaced by
  (traced, per-world) arrays with :meth:`Env.with_params`; the Brax training wrapper
  (:func:`jaxloco.envs.brax_env.wrap_for_training`) vmaps over them.
"""

from __future__ import annotations

import abc
import copy
import dataclasses
from typing import Any, ClassVar

import jax
import jax.numpy as jnp
from flax import struct

__all__ = ["Env", "State", "VmapWrapper", "apply_overrides"]


@struct.dataclass
class State:
    """Environment state (field names as in ``brax.envs.base.State``).

    Attributes:
        pipeline_state: the physical state (an array, a NamedTuple or ``mjx.Data``).
        obs: observation, shape ``(observation_size,)``.
        reward: scalar reward of the last transition.
        done: ``1.0`` once the episode terminated (fall, invalid action), else ``0.0``.
        metrics: scalars logged per step (Brax sums them over episodes).
        info: per-episode data with shapes fixed at reset (includes ``"rng"``).
    """

    pipeline_state: Any
    obs: jax.Array
    reward: jax.Array
    done: jax.Array
    metrics: dict[str, jax.Array] = struct.field(default_factory=dict)
    info: dict[str, Any] = struct.field(default_factory=dict)


def apply_overrides(config, overrides: dict[str, Any]):
    """Return ``dataclasses.replace(config, **overrides)``, rejecting unknown field names.

    Raises:
        ValueError: if a key of ``overrides`` is not a field of ``config``.
    """
    names = {f.name for f in dataclasses.fields(config)}
    unknown = sorted(set(overrides) - names)
    if unknown:
        raise ValueError(
            f"unknown {type(config).__name__} field(s) {unknown}; valid fields: {sorted(names)}"
        )
    return dataclasses.replace(config, **overrides)


class Env(abc.ABC):
    """Base class of the functional jaxloco environments.

    Subclasses set ``Config`` (a frozen dataclass whose defaults are the locked default
    configuration) and implement :meth:`reset`, :meth:`step`, :attr:`observation_size` and
    :attr:`action_size`. ``config.episode_length`` (steps) is the time limit the wrappers
    apply as truncation; ``dt`` is the control period in seconds.
    """

    Config: ClassVar[type]
    #: Rendering modes supported by :meth:`render` (the Gymnasium layer reads this).
    render_modes: ClassVar[tuple[str, ...]] = ()
    #: Config fields that :meth:`with_params` may replace by (traced) arrays.
    randomizable: ClassVar[tuple[str, ...]] = ()

    def __init__(self, config=None, **overrides):
        config = self.default_config() if config is None else config
        if not isinstance(config, self.Config):
            raise ValueError(
                f"config must be a {self.Config.__name__}; got {type(config).__name__}"
            )
        self.config = apply_overrides(config, overrides)
        self._validate_config()

    @classmethod
    def default_config(cls):
        """The locked default configuration (a frozen dataclass)."""
        return cls.Config()

    def with_params(self, **values) -> Env:
        """This env with the :attr:`randomizable` config fields ``values`` replaced.

        The values may be traced (inside ``jit``/``vmap``): this is how one env is stepped
        with per-world parameters. They are not validated (a traced value cannot be); the
        caller keeps them in the range the config's validation would accept.

        Raises:
          ValueError: for a field that is not in :attr:`randomizable`.
        """
        bad = sorted(set(values) - set(self.randomizable))
        if bad:
            raise ValueError(
                f"{type(self).__name__} cannot randomise {bad}; randomizable fields: "
                f"{list(self.randomizable)}"
            )
        env = copy.copy(self)
        env.config = dataclasses.replace(self.config, **values)
        return env

    def _validate_config(self) -> None:
        """Raise ``ValueError`` for inconsistent configurations (override in subclasses)."""
        if int(self.config.episode_length) < 1:
            raise ValueError(f"episode_length must be >= 1; got {self.config.episode_length!r}")

    @abc.abstractmethod
    def reset(self, rng: jax.Array) -> State:
        """Sample an initial state. ``rng``: a PRNG key (shape ``(2,)`` raw key)."""

    @abc.abstractmethod
    def step(self, state: State, action: jax.Array) -> State:
        """Advance one control period with ``action`` of shape ``(action_size,)``."""

    @property
    @abc.abstractmethod
    def observation_size(self) -> int:
        """Length of the observation vector."""

    @property
    @abc.abstractmethod
    def action_size(self) -> int:
        """Length of the (normalised, ``[-1, 1]``) action vector."""

    @property
    def dt(self) -> float:
        """Control period in seconds."""
        return float(self.config.dt)

    @property
    def episode_length(self) -> int:
        """Time limit in steps (applied by the wrappers as truncation)."""
        return int(self.config.episode_length)

    @property
    def backend(self) -> str:
        """Physics back end (``"jax"`` for the reduced models, ``"mjx"`` for Atlas)."""
        return "jax"

    @property
    def unwrapped(self) -> Env:
        return self

    def render(self, state: State, width: int = 320, height: int = 240):
        """Return an ``(height, width, 3)`` uint8 image of ``state`` (MuJoCo-backed envs)."""
        raise NotImplementedError(f"{type(self).__name__} does not render")

    # Helpers for subclasses -------------------------------------------------------------

    @staticmethod
    def _sanitize_action(action: jax.Array, size: int) -> tuple[jax.Array, jax.Array]:
        """Clip ``action`` to ``[-1, 1]``; return it (zeros if non-finite) and the bad flag."""
        action = jnp.asarray(action)
        if action.shape != (size,):
            raise ValueError(f"action must have shape ({size},); got {tuple(action.shape)}")
        bad = ~jnp.all(jnp.isfinite(action))
        action = jnp.where(bad, 0.0, jnp.clip(action, -1.0, 1.0))
        return action, bad

    @staticmethod
    def _hold_if_done(state: State, new: Any, old: Any) -> Any:
        """``new``, or ``old`` in a world whose ``state`` is already done (it does not move)."""
        was_done = state.done > 0
        return jax.tree.map(lambda a, b: jnp.where(was_done, b, a), new, old)

    @staticmethod
    def _latch_done(state: State, reward: jax.Array, done: jax.Array):
        """``(reward, done)`` of a transition: a world already done earns 0 and stays done."""
        was_done = state.done > 0
        return jnp.where(was_done, 0.0, reward), was_done | done

    @staticmethod
    def _next_state(
        state: State,
        pipeline_state: Any,
        obs: jax.Array,
        reward: jax.Array,
        done: jax.Array,
        fell: jax.Array,
        metrics: dict[str, jax.Array],
        dtype,
    ) -> State:
        """``state`` advanced to ``pipeline_state``, with ``metrics`` merged into its own.

        ``metrics["fell"]`` keeps the value of the step that ended the episode. The keys
        wrappers add to ``state.metrics`` (Brax's EvalWrapper stores "reward" there) stay.
        """
        fell = jnp.where(state.done > 0, state.metrics["fell"], fell.astype(dtype))
        return state.replace(
            pipeline_state=pipeline_state,
            obs=obs,
            reward=reward.astype(dtype),
            done=done.astype(dtype),
            metrics=dict(state.metrics) | metrics | {"fell": fell},
        )


class VmapWrapper:
    """Batch an :class:`Env` over a leading axis: ``reset`` takes ``(batch, 2)`` keys (or one
    key and ``batch_size``), ``step`` takes batched states and ``(batch, action_size)``."""

    def __init__(self, env: Env, batch_size: int | None = None):
        self.env = env
        self.batch_size = batch_size

    def reset(self, rng: jax.Array) -> State:
        if self.batch_size is not None:
            rng = jax.random.split(rng, self.batch_size)
        return jax.vmap(self.env.reset)(rng)

    def step(self, state: State, action: jax.Array) -> State:
        return jax.vmap(self.env.step)(state, action)

    def __getattr__(self, name):
        return getattr(self.env, name)
