"""Registry of the jaxloco envs: names -> classes, and the Gymnasium registration.

``make("VHIPBalance", **overrides)`` builds a functional env; importing ``jaxloco.envs``
registers ``jaxloco/<Name>-v0`` with Gymnasium (when it is installed) so that
``gymnasium.make("jaxloco/VHIPBalance-v0")`` gives a :class:`~jaxloco.envs.GymEnv` and
``gymnasium.make_vec("jaxloco/VHIPBalance-v0", num_envs=n)`` a batched
:class:`~jaxloco.envs.GymVectorEnv` (one jitted step for all sub-envs). Classes are
imported on first use, so Atlas (MJX) costs nothing until it is asked for.
"""

from __future__ import annotations

import importlib

from .base import Env

__all__ = ["ENV_NAMES", "get_env_class", "gym_id", "make", "register_gymnasium"]

_ENVS: dict[str, str] = {
    "VHIPBalance": "jaxloco.envs.vhip_balance:VHIPBalance",
    "LIPStepRecovery": "jaxloco.envs.lip_step_recovery:LIPStepRecovery",
    "AtlasBalance": "jaxloco.envs.atlas_balance:AtlasBalance",
}
# The default configs' episode_length (a test checks them), so that registering the
# Gymnasium specs imports no env module (Atlas would import MJX).
_EPISODE_LENGTH: dict[str, int] = {"VHIPBalance": 150, "LIPStepRecovery": 10, "AtlasBalance": 250}
ENV_NAMES: tuple[str, ...] = tuple(_ENVS)
_GYM_VERSION = "v0"


def gym_id(name: str) -> str:
    """The Gymnasium id of env ``name``: ``"jaxloco/<name>-v0"``."""
    return f"jaxloco/{name}-{_GYM_VERSION}"


def get_env_class(name: str) -> type[Env]:
    """The functional env class registered as ``name``.

    Raises:
      ValueError: for an unknown name.
    """
    if name not in _ENVS:
        raise ValueError(f"unknown env {name!r}; registered envs: {list(ENV_NAMES)}")
    module, attr = _ENVS[name].split(":")
    return getattr(importlib.import_module(module), attr)


def make(name: str, config=None, **overrides) -> Env:
    """Build the functional env ``name`` from its default config with ``overrides``."""
    return get_env_class(name)(config, **overrides)


def register_gymnasium() -> list[str]:
    """Register every env with Gymnasium (idempotent); returns the ids registered.

    Single envs use :class:`~jaxloco.envs.GymEnv`, ``make_vec`` uses
    :class:`~jaxloco.envs.GymVectorEnv` (``vector_entry_point``). Each spec's
    ``max_episode_steps`` is the default config's ``episode_length``: ``gymnasium.make``
    adds its ``TimeLimit`` and ``make_vec`` passes it to the vector env, and both truncate
    at ``min(episode_length, max_episode_steps)``, so a longer ``episode_length`` override
    also needs ``max_episode_steps`` (``gymnasium.make(id, episode_length=500,
    max_episode_steps=500)``).
    """
    import gymnasium

    ids = []
    for name in ENV_NAMES:
        env_id = gym_id(name)
        if env_id not in gymnasium.registry:
            gymnasium.register(
                id=env_id,
                entry_point="jaxloco.envs.gym_env:GymEnv",
                vector_entry_point="jaxloco.envs.gym_env:GymVectorEnv",
                max_episode_steps=_EPISODE_LENGTH[name],
                kwargs={"env": name},
            )
        ids.append(env_id)
    return ids
