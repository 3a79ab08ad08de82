"""jaxloco.envs: Gymnasium and Brax environments over the reduced models and Atlas.

Functional core (Brax / MuJoCo Playground style, ``jit``/``vmap``-able)::

    from jaxloco import envs
    env = envs.VHIPBalance(u_max=80.0)          # locked defaults + overrides
    state = jax.jit(env.reset)(jax.random.PRNGKey(0))
    state = jax.jit(env.step)(state, jnp.zeros(env.action_size))

Gymnasium (registered on import)::

    gymnasium.make("jaxloco/VHIPBalance-v0")
    gymnasium.make_vec("jaxloco/VHIPBalance-v0", num_envs=1024)   # one jitted step

Brax training: :func:`jaxloco.envs.brax_env.to_brax`,
:func:`jaxloco.envs.brax_env.wrap_for_training` (domain randomisation through
``randomization_fn``) and ``with brax_env.training_compat(): ppo.train(...)`` (the
``jax.device_put_*`` functions brax needs, within the block only); importing
``jaxloco.envs.brax_env`` registers the envs with ``brax.envs``. Learned policies:
:func:`save_policy`, :func:`load_policy` (``policy(obs) -> action``), :func:`evaluate_policy`.
See ``docs/envs.md``.
"""

from __future__ import annotations

from .base import Env, State, VmapWrapper, apply_overrides
from .lip_step_recovery import LIPStepRecovery, LIPStepRecoveryConfig
from .registry import ENV_NAMES, get_env_class, gym_id, make, register_gymnasium
from .vhip_balance import VHIPBalance, VHIPBalanceConfig

_LAZY = {
    "AtlasBalance": ("jaxloco.envs.atlas_balance", "AtlasBalance"),
    "AtlasBalanceConfig": ("jaxloco.envs.atlas_balance", "AtlasBalanceConfig"),
    "GymEnv": ("jaxloco.envs.gym_env", "GymEnv"),
    "GymVectorEnv": ("jaxloco.envs.gym_env", "GymVectorEnv"),
    "Policy": ("jaxloco.envs.policy", "Policy"),
    "evaluate_policy": ("jaxloco.envs.policy", "evaluate_policy"),
    "load_policy": ("jaxloco.envs.policy", "load_policy"),
    "save_policy": ("jaxloco.envs.policy", "save_policy"),
}

__all__ = [
    "ENV_NAMES",
    "AtlasBalance",
    "AtlasBalanceConfig",
    "Env",
    "GymEnv",
    "GymVectorEnv",
    "LIPStepRecovery",
    "LIPStepRecoveryConfig",
    "Policy",
    "State",
    "VHIPBalance",
    "VHIPBalanceConfig",
    "VmapWrapper",
    "apply_overrides",
    "evaluate_policy",
    "get_env_class",
    "gym_id",
    "load_policy",
    "make",
    "register_gymnasium",
    "save_policy",
]


def __getattr__(name):
    # Atlas pulls in MJX, the Gymnasium layer gymnasium, policies brax and orbax: import
    # on first use.
    if name in _LAZY:
        import importlib

        module, attr = _LAZY[name]
        return getattr(importlib.import_module(module), attr)
    raise AttributeError(f"module 'jaxloco.envs' has no attribute {name!r}")


try:
    import gymnasium as _gymnasium  # noqa: F401
except ImportError:  # the GPU image has no gymnasium; the functional envs still work
    pass
else:
    register_gymnasium()
