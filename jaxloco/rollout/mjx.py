"""MJX plants: ``mjx.step`` of a MuJoCo model as a :class:`~jaxloco.rollout.Plant`."""

from __future__ import annotations

from collections.abc import Callable

import jax.numpy as jnp

from jaxloco.rollout.engine import Plant


def _same_model(params, mx):
    del params
    return mx


def mjx_plant(
    mj_model,
    *,
    substeps: int = 1,
    apply_action: Callable,
    observe: Callable,
    reset: Callable,
    model_for: Callable | None = None,
) -> Plant:
    """A :class:`Plant` that advances an MJX model with ``mjx.step`` (one world).

    The controller runs once per control step and its command is held for ``substeps``
    physics steps (zero-order hold; the plant does not call ``feedback``). The control period
    is ``substeps * opt.timestep``.

    Args:
      mj_model: a ``mujoco.MjModel``.
      substeps: physics steps per control step.
      apply_action: ``(params, data, command) -> data`` (writes ``ctrl``, ``mocap_pos``, ...).
      observe: ``(params, data) -> obs``.
      reset: ``(params, data, x0) -> data`` (writes ``qpos``/``qvel`` from ``x0``).
      model_for: ``(params, mjx_model) -> mjx_model`` for per-world model parameters (e.g.
        ``opt.gravity``); default: the model as is.

    Returns:
      the plant; its state is ``(mjx.Data, step_count)`` and its time ``count * period``.
    """
    # mujoco.mjx is an optional heavy import (and prints notices when warp is absent): load
    # it only when an MJX plant is built.
    from mujoco import mjx

    if int(substeps) < 1:
        raise ValueError(f"substeps must be >= 1; got {substeps}")
    substeps = int(substeps)
    m = mjx.put_model(mj_model)
    d0 = mjx.make_data(mj_model)
    period = float(mj_model.opt.timestep) * substeps
    model_for = model_for or _same_model

    def init(params, x0):
        return reset(params, d0, x0), jnp.zeros((), jnp.int32)

    def step(params, s, command, feedback, duration):
        del feedback, duration
        d, k = s
        mw = model_for(params, m)
        d = apply_action(params, d, command)
        for _ in range(substeps):
            d = mjx.step(mw, d)
        return d, k + 1

    def obs(params, s):
        return observe(params, s[0])

    def t(s):
        return s[1].astype(jnp.result_type(float)) * period

    def n_steps(duration):
        return int(round(duration / period))

    return Plant(init, step, obs, t, n_steps)


__all__ = ["mjx_plant"]
