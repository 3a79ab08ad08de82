"""The rollout engine: a plant stepped under a protocol controller, folded by a monitor.

Three bundles of pure functions, all written for ONE world:

* a :class:`Plant` (how the state evolves: a pure-JAX integrator of a reduced model, or
  ``mjx.step`` on an MJX model, see :func:`jaxloco.rollout.mjx_plant`);
* a controller of :mod:`jaxloco.protocol`: ``init(params, obs0) -> cstate`` and
  ``step(params, cstate, obs) -> (cstate, command, info)`` (a plain law ``(params, obs) ->
  command`` is lifted by :func:`jaxloco.protocol.stateless`);
* a :class:`Monitor` that folds every step's ``(obs, command, info, t, active)`` into
  per-world outcomes (``balanced``, time to converge, peak leg force, ...), so no trajectory
  is stored unless asked.

:func:`batched` is one ``lax.scan`` over the horizon ``vmap``-ped over worlds (no host work
per step); :func:`rollout` is its jitted entry point. Parameters are shared by all worlds
unless declared per world with ``param_axes`` (``jax.vmap``'s ``in_axes`` for ``params``).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
from jax import lax

from jaxloco.protocol import as_controller

# A world is active while its time is below duration * (1 - _HORIZON_RTOL): time sums in
# float32 land on the horizon only to rounding.
_HORIZON_RTOL = 1e-7


class Plant(NamedTuple):
    """A system the engine can roll out, as pure functions of one world.

    Attributes:
      init: ``(params, x0) -> state``: the plant state for an initial condition ``x0``.
      step: ``(params, state, command, feedback, duration) -> state``: advance one step.
        ``command`` is the controller's output for the observation at the step's start; a
        plant holds it over the step (zero-order hold, e.g. MJX). ``feedback(obs) ->
        command`` re-evaluates the controller (with its state frozen at the step's start) at
        another observation: a pure-JAX integrator may call it at its stages (continuous
        feedback, e.g. the Sundman RK4 of :mod:`jaxloco.vhip`). ``duration`` lets a step be
        truncated onto the horizon.
      observe: ``(params, state) -> obs``: the controller's input. It is evaluated at each
        step's start and end (a plant whose observation is expensive keeps it in its state).
      time: ``state -> t``: physical time [s].
      n_steps: ``duration -> int``: scan length that covers a horizon.
    """

    init: Callable
    step: Callable
    observe: Callable
    time: Callable
    n_steps: Callable


class Monitor(NamedTuple):
    """Per-world outcome accumulator.

    Attributes:
      init: ``(params, obs0) -> carry``.
      update: ``(params, carry, obs, command, info, t, active) -> (carry, ok)``: fold in the
        observation ``obs`` reached by a step at time ``t``, the ``command`` applied during it
        and the controller's ``info`` (``active``: the world was still running).
        ``ok=False`` stops the world (it fell); its state before the step is kept.
      stopped: ``(params, carry) -> bool``: the world no longer evolves.
      finalize: ``(params, carry, obs, t, duration) -> dict[str, Array]``: the outcomes.
    """

    init: Callable
    update: Callable
    stopped: Callable
    finalize: Callable


class Trajectory(NamedTuple):
    """Recorded states, shaped ``(B, K, ...)``: every ``decimation``-th step, after the step.

    The initial state is not repeated. Attributes: ``t`` (time), ``obs``, ``command`` (of the
    last step of the block) and ``info`` (the controller's, same step).
    """

    t: Any
    obs: Any
    command: Any
    info: Any


class RolloutResult(NamedTuple):
    """Outputs of :func:`rollout`.

    Attributes:
      outcomes: dict of per-world arrays, leading axis ``B`` (from ``Monitor.finalize``).
      trajectory: ``None`` or a :class:`Trajectory`.
    """

    outcomes: dict
    trajectory: Trajectory | None = None


def _tree_where(cond, new, old):
    return jax.tree.map(lambda a, b: jnp.where(cond, a, b), new, old)


class _Spec(NamedTuple):
    """Everything static about a rollout (hashable: a jit static argument)."""

    plant: Plant
    controller: Any
    monitor: Monitor
    duration: float
    n_steps: int
    trajectory: bool
    decimation: int
    unroll: int


def _rollout_one(spec: _Spec, params, x0):
    plant, ctrl, mon, duration = spec.plant, spec.controller, spec.monitor, spec.duration
    s = plant.init(params, x0)
    obs = plant.observe(params, s)
    carry = (s, ctrl.init(params, obs), mon.init(params, obs))
    horizon = duration * (1.0 - _HORIZON_RTOL)

    def step(carry, _):
        s, c, m = carry
        obs = plant.observe(params, s)
        active = (plant.time(s) < horizon) & ~jnp.asarray(mon.stopped(params, m), bool)
        c_new, command, info = ctrl.step(params, c, obs)

        def feedback(o):
            return ctrl.step(params, c, o)[1]

        s_new = plant.step(params, s, command, feedback, duration)
        obs_new = plant.observe(params, s_new)
        m, ok = mon.update(params, m, obs_new, command, info, plant.time(s_new), active)
        keep = active & jnp.asarray(ok, bool)
        s, c = _tree_where(keep, (s_new, c_new), (s, c))
        return (s, c, m), (command, info)

    if spec.trajectory:
        dec = spec.decimation

        def block(carry, _):
            carry, (command, info) = lax.scan(
                step, carry, None, length=dec, unroll=min(spec.unroll, dec)
            )
            last = jax.tree.map(lambda a: a[-1], (command, info))
            return carry, (plant.time(carry[0]), plant.observe(params, carry[0]), *last)

        n_blocks = -(-spec.n_steps // dec)
        carry, rec = lax.scan(block, carry, None, length=n_blocks)
        traj = Trajectory(*rec)
    else:

        def step_only(carry, x):
            return step(carry, x)[0], None

        carry, _ = lax.scan(step_only, carry, None, length=spec.n_steps, unroll=spec.unroll)
        traj = None
    s, _, m = carry
    return mon.finalize(params, m, plant.observe(params, s), plant.time(s), duration), traj


def _flat_axes(param_axes):
    """``param_axes`` as a hashable ``(leaves, treedef)`` (dicts are not hashable)."""
    leaves, treedef = jax.tree.flatten(param_axes, is_leaf=lambda a: a is None)
    for a in leaves:
        if a is not None and (isinstance(a, bool) or a != 0):
            raise ValueError(f"param_axes leaves must be 0 (per world) or None (shared); got {a!r}")
    return tuple(leaves), treedef


def check_param_axes(params, param_axes, n_worlds: int) -> None:
    """Raise ``ValueError`` unless every leaf declared per world has leading axis ``n_worlds``.

    Args:
      params: the parameter pytree.
      param_axes: a pytree prefix of ``params`` with leaves ``0`` (per world) or ``None``
        (shared), as ``jax.vmap``'s ``in_axes``; ``None`` alone: everything shared.
      n_worlds: the batch size ``B``.
    """
    _flat_axes(param_axes)
    try:
        full = jax.tree.broadcast(param_axes, params, is_leaf=lambda a: a is None)
    except ValueError as e:
        raise ValueError(f"param_axes must be a pytree prefix of params: {e}") from None
    paths = jax.tree_util.tree_flatten_with_path(params)[0]
    axes = jax.tree.leaves(full, is_leaf=lambda a: a is None)
    for (path, leaf), axis in zip(paths, axes, strict=True):
        if axis is None:
            continue
        shape = jnp.shape(leaf)
        if not shape or shape[0] != n_worlds:
            name = jax.tree_util.keystr(path) or "params"
            raise ValueError(
                f"{name} is declared per world (param_axes 0) but has shape {shape}; "
                f"expected a leading axis of {n_worlds} worlds"
            )


def batched(
    plant: Plant,
    controller,
    monitor: Monitor,
    duration: float,
    *,
    param_axes=None,
    n_steps: int | None = None,
    trajectory: bool = False,
    decimation: int = 1,
    unroll: int = 1,
) -> Callable:
    """The un-jitted batched rollout ``(params, x0) -> RolloutResult``.

    ``x0`` is a pytree whose leaves carry the world axis first (e.g. ``(B, n)``). Use this
    to compose extra per-world computations (classification) into one compiled program;
    :func:`rollout` is the jitted, validated entry point.

    Args:
      plant, controller, monitor, duration: as in :func:`rollout`.
      param_axes: which ``params`` leaves are per world (see :func:`rollout`).
      n_steps: scan length (default ``plant.n_steps(duration)``).
      trajectory: also return the states after every ``decimation``-th step.
      decimation: recording stride of the trajectory.
      unroll: scan unroll factor (speed only).
    """
    spec = _make_spec(plant, controller, monitor, duration, n_steps, trajectory, decimation, unroll)
    leaves, treedef = _flat_axes(param_axes)
    return functools.partial(_run, spec, leaves, treedef)


def _make_spec(plant, controller, monitor, duration, n_steps, trajectory, decimation, unroll):
    if not (duration > 0 and math.isfinite(duration)):
        raise ValueError(f"duration must be finite and > 0; got {duration}")
    steps = int(plant.n_steps(duration)) if n_steps is None else int(n_steps)
    if steps < 1:
        raise ValueError(f"n_steps must be >= 1; got {steps}")
    if int(decimation) < 1:
        raise ValueError(f"decimation must be >= 1; got {decimation}")
    ctrl = as_controller(controller)
    return _Spec(
        plant,
        ctrl,
        monitor,
        float(duration),
        steps,
        bool(trajectory),
        int(decimation),
        max(1, int(unroll)),
    )


def _run(spec: _Spec, axes_leaves, axes_treedef, params, x0):
    axes = jax.tree.unflatten(axes_treedef, axes_leaves)
    one = functools.partial(_rollout_one, spec)
    outcomes, traj = jax.vmap(one, in_axes=(axes, 0))(params, x0)
    return RolloutResult(outcomes, traj)


@functools.partial(jax.jit, static_argnums=(0, 1, 2))
def _rollout_jit(spec, axes_leaves, axes_treedef, params, x0):
    return _run(spec, axes_leaves, axes_treedef, params, x0)


def n_worlds(x0) -> int:
    """The world count ``B`` of an initial-condition pytree (``ValueError`` if inconsistent)."""
    leaves = jax.tree.leaves(x0)
    if not leaves:
        raise ValueError("x0 has no arrays")
    sizes = {jnp.shape(leaf)[0] if jnp.ndim(leaf) else None for leaf in leaves}
    if None in sizes or len(sizes) != 1:
        shapes = [tuple(jnp.shape(leaf)) for leaf in leaves]
        raise ValueError(
            f"x0 must have shape (B, ...) (one leading world axis on every leaf); got {shapes}"
        )
    return sizes.pop()


def rollout(
    plant: Plant,
    controller,
    monitor: Monitor,
    params,
    x0,
    duration: float,
    *,
    param_axes=None,
    **options,
) -> RolloutResult:
    """Roll out a batch of worlds under a protocol controller for a horizon.

    ``lax.scan`` over time, ``vmap`` over worlds, jitted. ``plant``, ``controller`` and
    ``monitor`` are static arguments (compared by equality): build them once (the factories
    of :mod:`jaxloco.sweeps` are cached) so repeated calls do not recompile. Each step the
    engine calls ``controller.step(params, cstate, obs)``, passes the command to
    ``plant.step`` and folds the new observation, the command and the controller's ``info``
    into the monitor. A world stops at the horizon or when the monitor says so.

    Args:
      plant: the system (:class:`Plant`), pure-JAX or MJX.
      controller: a :class:`jaxloco.protocol.Controller` (or anything with ``init``/``step``),
        or a law ``(params, obs) -> command``.
      monitor: the outcome accumulator (:class:`Monitor`).
      params: pytree of parameters, passed to plant, controller and monitor.
      x0: initial conditions, a pytree with leading axis ``B`` (e.g. states ``(B, n)``).
      duration: horizon [s].
      param_axes: ``jax.vmap``-style ``in_axes`` for ``params``: a pytree prefix of
        ``params`` with ``0`` where a leaf is per world (leading axis ``B``) and ``None``
        where it is shared; ``None`` (default): every leaf is shared, whatever its shape.
      **options: ``n_steps``, ``trajectory``, ``decimation``, ``unroll`` of :func:`batched`.

    Returns:
      a :class:`RolloutResult`.

    Raises:
      ValueError: ``x0`` without a common leading axis, a per-world leaf of another length,
        a non-finite or non-positive ``duration``.
    """
    x0 = jax.tree.map(jnp.asarray, x0)
    b = n_worlds(x0)
    check_param_axes(params, param_axes, b)
    run = batched(plant, controller, monitor, duration, param_axes=param_axes, **options)
    # The same program as ``batched``'s, jitted with its static part (spec, axes) as keys.
    return _rollout_jit(*run.args, params, x0)


__all__ = [
    "Monitor",
    "Plant",
    "RolloutResult",
    "Trajectory",
    "batched",
    "check_param_axes",
    "n_worlds",
    "rollout",
]
