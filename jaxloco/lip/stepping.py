"""Brute-force LIP stepping on the rollout engine: the stance-and-touchdown plant, the greedy
and plan-following stepping laws, the capture monitor and :func:`simulate_stepping`.

The simulation counterpart of :func:`jaxloco.lip.is_n_step_capturable` (Koolen et al. 2012).
"""

from __future__ import annotations

import functools
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp

from jaxloco import integrators, rollout
from jaxloco._checks import check_param, check_trailing
from jaxloco.lip.capture import _check_region_params, _clip_disc, _norm, _points, _unit
from jaxloco.protocol import stateless


class SteppingPlan(NamedTuple):
    """An open-loop stepping plan for :func:`simulate_stepping` (per world).

    Attributes:
      cop: ``(..., n_steps + 1, 2)`` CoP offset from the stance foot point during stance
        ``k`` (m), projected onto the foot disc.
      step: ``(..., n_steps, 2)`` displacement of the foot point at the end of stance ``k``
        (m), projected onto the disc of radius ``l_max``.
      t_stance: ``(..., n_steps)`` duration of stance ``k`` (s), raised to ``dt_step``.
    """

    cop: jax.Array
    step: jax.Array
    t_stance: jax.Array


class SteppingResult(NamedTuple):
    """Outcome of :func:`simulate_stepping` (leading axes = the batch shape).

    Attributes:
      captured: ``(...)`` bool, the ICP lay inside the stance foot disc (within ``tol``)
        after at most ``n_steps`` steps, so the CoP can be put on it and the CoM comes to
        rest.
      n_steps_taken: ``(...)`` int32, steps taken before capture (``n_steps`` if never).
      c, cd: ``(..., 2)`` final CoM position and velocity (m, m/s); stepping stops at
        capture, and the final state is the one at the capturing touchdown.
      foot: ``(..., 2)`` final stance foot point (m).
      xi: ``(..., 2)`` final ICP (m).
    """

    captured: jax.Array
    n_steps_taken: jax.Array
    c: jax.Array
    cd: jax.Array
    foot: jax.Array
    xi: jax.Array


def _rk4_constant_cop(c, cd, p, omega, t, n_substeps: int):
    """Fixed-step RK4 of (2.14) over ``t`` with a constant CoP (no closed form used)."""
    h = t / n_substeps
    w2 = omega * omega

    def f(x):
        return x[1], w2 * (x[0] - p)

    c, cd = integrators.rk4(f, (c, cd), h, n_substeps)
    return c, cd


class StepParams(NamedTuple):
    """Parameters of one LIP stepping world (:func:`plant`, the stepping laws, :func:`monitor`).

    Attributes: ``r_foot``, ``l_max``, ``dt_step``, ``omega``, ``tol`` as in
    :func:`simulate_stepping`, and ``plan``: a :class:`SteppingPlan` of this world, or
    ``None`` for the greedy law.
    """

    r_foot: jax.Array
    l_max: jax.Array
    dt_step: jax.Array
    omega: jax.Array
    tol: jax.Array
    plan: SteppingPlan | None = None


class StepObs(NamedTuple):
    """What the stepping laws see: CoM position and velocity, stance foot point ``(2,)`` and
    the index ``k`` of the current stance."""

    c: jax.Array
    cd: jax.Array
    foot: jax.Array
    k: jax.Array


class StepCommand(NamedTuple):
    """A stepping law's output at an observation: the CoP ``cop`` ``(2,)`` to hold from now,
    the stance time ``t_stance`` from now, and the foot displacement ``step`` ``(2,)`` to
    take if the stance ends now (the plant uses it at touchdown)."""

    cop: jax.Array
    step: jax.Array
    t_stance: jax.Array


def greedy_stepping_law(params: StepParams, obs: StepObs) -> StepCommand:
    """The capture strategy attaining the radii ``d_N``: CoP at the foot-disc point nearest
    the ICP (it minimises ``|xi(t) - foot|`` for all ``t``) for ``dt_step``, then a step of
    ``min(l_max, |xi - foot|)`` straight toward the ICP (Koolen et al. 2012)."""
    v = obs.c + obs.cd / params.omega - obs.foot
    dist, e = _norm(v), _unit(v)
    return StepCommand(
        cop=obs.foot + e * jnp.minimum(params.r_foot, dist),
        step=e * jnp.minimum(params.l_max, dist),
        t_stance=params.dt_step,
    )


def plan_stepping_law(params: StepParams, obs: StepObs) -> StepCommand:
    """Follow ``params.plan`` (open loop): stance ``k`` holds ``foot + cop[k]`` (projected on
    the foot disc) for ``max(t_stance[k], dt_step)``, then steps ``step[k]`` (projected on
    the disc of radius ``l_max``)."""
    k = obs.k.astype(jnp.int32)
    plan = params.plan

    def take(a):
        return jnp.take(a, k, axis=0, mode="clip")

    return StepCommand(
        cop=obs.foot + _clip_disc(take(plan.cop), params.r_foot),
        step=_clip_disc(take(plan.step), params.l_max),
        t_stance=jnp.maximum(take(plan.t_stance), params.dt_step),
    )


@functools.cache
def plant(n_substeps: int = 32) -> rollout.Plant:
    """The LIP stepping plant of :func:`simulate_stepping` (one world, rollout engine).

    One engine step is one stance and its touchdown: (2.14) integrated by fixed-step RK4
    (``n_substeps`` steps) under the commanded constant CoP for the commanded stance time,
    then the foot point moves by the ``step`` of the law re-evaluated at touchdown (the
    engine's ``feedback``). The plant's clock counts stances.
    """
    if int(n_substeps) != n_substeps or n_substeps < 1:
        raise ValueError(f"n_substeps must be an integer >= 1; got {n_substeps!r}")

    def step(params, s, command, feedback, duration):
        c, cd = _rk4_constant_cop(
            s.c, s.cd, command.cop, params.omega, command.t_stance, int(n_substeps)
        )
        touchdown = feedback(StepObs(c, cd, s.foot, s.k))
        return StepObs(c, cd, s.foot + touchdown.step, s.k + 1)

    return rollout.Plant(
        init=lambda params, x0: StepObs(*x0, jnp.zeros((), x0[0].dtype)),
        step=step,
        observe=lambda params, s: s,
        time=lambda s: s.k,
        n_steps=int,
    )


def _captured(params, obs):
    return _norm(obs.c + obs.cd / params.omega - obs.foot) <= params.r_foot + params.tol


@functools.cache
def monitor() -> rollout.Monitor:
    """Stepping outcomes: a world is captured once its ICP lies within ``r_foot + tol`` of the
    stance foot point (at the start or after a touchdown); it then stops stepping."""

    def update(params, m, obs, command, info, t, active):
        done, n = m
        done = done | (active & _captured(params, obs))
        return (done, n + active.astype(jnp.int32)), jnp.ones((), bool)

    def finalize(params, m, obs, t, duration):
        xi = obs.c + obs.cd / params.omega
        return SteppingResult(m[0], m[1], obs.c, obs.cd, obs.foot, xi)._asdict()

    return rollout.Monitor(
        init=lambda params, obs: (_captured(params, obs), jnp.zeros((), jnp.int32)),
        update=update,
        stopped=lambda params, m: m[0],
        finalize=finalize,
    )


@functools.partial(jax.jit, static_argnames=("n_steps", "n_substeps"))
def _simulate(x0, params, *, n_steps, n_substeps):
    law = greedy_stepping_law if params.plan is None else plan_stepping_law
    run = rollout.batched(
        plant(n_substeps), stateless(law), monitor(), float(n_steps), param_axes=0, n_steps=n_steps
    )
    return SteppingResult(**run(params, x0).outcomes)


def simulate_stepping(
    c,
    cd,
    foot,
    n_steps: int,
    r_foot,
    l_max,
    dt_step,
    omega,
    *,
    plan: SteppingPlan | None = None,
    n_substeps: int = 32,
    tol=0.0,
) -> SteppingResult:
    """Brute-force batched simulation of LIP stepping (pure JAX, ``lax.scan`` per world).

    Each stance integrates the CoM dynamics (2.14) with fixed-step RK4 (``n_substeps``
    steps per stance) under a constant CoP, then moves the foot point instantaneously. By
    default (``plan=None``) the greedy capture strategy is used: CoP held at the point of
    the foot disc nearest the ICP (it best opposes the ICP divergence) for exactly
    ``dt_step``, then a step of length ``min(l_max, |xi - foot|)`` straight toward the ICP.
    With a :class:`SteppingPlan` the CoP, steps and stance times are given instead (for
    searching over strategies). A world is *captured* once, at the start or after a
    touchdown, its ICP lies within ``r_foot + tol`` of the stance foot point; it then
    stops stepping. This is the simulation counterpart of :func:`is_n_step_capturable`.

    Args:
      c: ``(..., 2)`` initial horizontal CoM position (m).
      cd: ``(..., 2)`` initial horizontal CoM velocity (m/s).
      foot: ``(..., 2)`` initial stance foot point (m).
      n_steps: static maximum number of steps N >= 0.
      r_foot, l_max, dt_step: ``(...)`` foot radius, maximum step length (m) and minimum
        step time (s), all >= 0.
      omega: ``(...)`` natural frequency (1/s), > 0.
      plan: optional open-loop :class:`SteppingPlan`, per world: its leading axes
        broadcast to the batch shape (the module's broadcasting rule).
      n_substeps: static RK4 steps per stance.
      tol: ``(...)`` capture tolerance on the ICP-to-foot distance (m), >= 0.

    Returns:
      :class:`SteppingResult` with leading axes the batch shape of ``c``, ``cd``, ``foot``.
    """
    if int(n_steps) != n_steps or n_steps < 0:
        raise ValueError(f"n_steps must be an integer >= 0; got {n_steps!r}")
    if int(n_substeps) != n_substeps or n_substeps < 1:
        raise ValueError(f"n_substeps must be an integer >= 1; got {n_substeps!r}")
    c, cd, foot, batch = _points(c=c, cd=cd, foot=foot)
    r_foot, l_max, dt_step, omega = _check_region_params(batch, r_foot, l_max, dt_step, omega)
    tol = check_param(tol, "tol", batch, "nonnegative")
    n_steps, n_substeps = int(n_steps), int(n_substeps)
    scalars = (r_foot, l_max, dt_step, omega, tol)
    if plan is not None:
        cop = check_trailing(plan.cop, 2, "plan.cop")
        step = check_trailing(plan.step, 2, "plan.step")
        t_stance = jnp.asarray(plan.t_stance)
        if cop.ndim < 2 or cop.shape[-2] != n_steps + 1:
            raise ValueError(f"plan.cop must have shape (..., {n_steps + 1}, 2); got {cop.shape}")
        if step.ndim < 2 or step.shape[-2] != n_steps:
            raise ValueError(f"plan.step must have shape (..., {n_steps}, 2); got {step.shape}")
        if t_stance.ndim < 1 or t_stance.shape[-1] != n_steps:
            raise ValueError(
                f"plan.t_stance must have shape (..., {n_steps}); got {t_stance.shape}"
            )
        check_param(cop, "plan.cop", batch, core=2)
        check_param(step, "plan.step", batch, core=2)
        check_param(t_stance, "plan.t_stance", batch, "nonnegative", core=1)

    dtype = jnp.result_type(c, cd, foot, *scalars, float)
    n_world = math.prod(batch)

    def flat(x, tail=()):
        x = jnp.broadcast_to(jnp.asarray(x, dtype), batch + tail)
        return x.reshape((n_world,) + tail)

    x0 = (flat(c, (2,)), flat(cd, (2,)), flat(foot, (2,)))
    flat_plan = None
    if plan is not None:
        flat_plan = SteppingPlan(
            flat(cop, (n_steps + 1, 2)), flat(step, (n_steps, 2)), flat(t_stance, (n_steps,))
        )
    params = StepParams(*(flat(s) for s in scalars), flat_plan)
    if n_steps == 0:  # nothing to roll out: the capture test at the start
        xi = x0[0] + x0[1] / params.omega[:, None]
        done = _norm(xi - x0[2]) <= params.r_foot + params.tol
        out = SteppingResult(done, jnp.zeros(done.shape, jnp.int32), *x0, xi)
    else:
        out = _simulate(x0, params, n_steps=n_steps, n_substeps=n_substeps)
    return SteppingResult(*(x.reshape(batch + x.shape[1:]) for x in out))
