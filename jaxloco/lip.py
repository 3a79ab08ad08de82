"""Linear inverted pendulum (LIP), instantaneous capture point (ICP) and N-step capture regions.

Implements thesis section 2.5.1 ((2.14)-(2.16)), the ICP control law of section 3.4.3
((3.15)) and the N-step capturability analysis of the 3D LIP with a finite-sized foot,
a maximum step length and a minimum step time (Koolen et al. 2012, Part 1, thesis
reference [1]).

Conventions: points are horizontal ground-plane coordinates shaped ``(..., 2)`` (world
frame, metres); ``omega = sqrt(g / z0)`` is the LIP natural frequency in 1/s.

Broadcasting (one rule for every function here and in :mod:`jaxloco.vhip`): batch axes in
front, physical axes last. The points of a call broadcast against each other over their
batch axes ``shape[:-1]``, which gives the call's batch shape; every per-world parameter
(``omega``, ``t``, ``k``, ``n``, ``r_foot``, ...) must broadcast to that batch shape
without adding or enlarging an axis. A parameter ``(n,)`` or ``(n, 1)`` fits points
``(m, n, 2)``; ``(n, 1)`` against points ``(n, 2)`` raises ``ValueError``, as do points
whose batch shapes do not broadcast. Functions of parameters only (``natural_frequency``,
the radii) broadcast their parameters against each other. The checks use static shapes,
so they hold under ``jit``/``vmap``/``grad``; value checks (finite, positive) run on
concrete inputs only.

Capturability model (derived in ``docs/lip.md``):

* the foot is a **disc** of radius ``r_foot`` centred at the foot point (the "ankle");
  the CoP may be anywhere in it;
* a step moves the foot point by at most ``l_max`` (distance between successive foot
  points) and happens instantaneously, no earlier than ``dt_step`` after the previous
  step; for the first step ``dt_step`` is counted from the current time (the worst case
  of the paper: the robot has just landed);
* a state is N-step capturable iff ``|xi - foot| <= d_N`` with
  ``d_0 = r_foot`` and ``d_N = (d_{N-1} + l_max - r_foot) * b + r_foot``, ``b = exp(-omega
  dt_step)``, i.e. ``d_N = r_foot + l_max * sum_{i=1..N} b**i``. In the paper's normalised
  units (lengths over ``z0``, time over ``1/omega``) this is the same recursion with
  ``b = exp(-dt_step')``.
"""

from __future__ import annotations

import functools
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from jaxloco import rollout
from jaxloco._checks import (
    batch_shape,
    check_param,
    check_trailing,
    is_concrete,
)
from jaxloco.protocol import stateless

__all__ = [
    "CaptureRegion",
    "StepCommand",
    "StepObs",
    "StepParams",
    "SteppingPlan",
    "SteppingResult",
    "capture_point",
    "capture_point_dynamics",
    "capture_region",
    "capture_region_radii",
    "capture_region_radius",
    "dynamics",
    "greedy_stepping_law",
    "icp_control",
    "icp_evolution",
    "in_capture_region",
    "is_n_step_capturable",
    "monitor",
    "natural_frequency",
    "plan_stepping_law",
    "plant",
    "simulate_stepping",
]

_EPS = 1e-12  # below this, a distance or omega*dt_step counts as zero (guards divisions)


# ----------------------------------------------------------------------------- helpers
def _points(**points) -> tuple:
    """Check ``(..., 2)`` points; returns them followed by their broadcast batch shape."""
    arrays = [check_trailing(v, 2, k) for k, v in points.items()]
    return (*arrays, batch_shape(*((k, v, 1) for k, v in zip(points, arrays, strict=True))))


def _col(x) -> jax.Array:
    """Append a unit axis so a per-world scalar broadcasts against ``(..., 2)`` points."""
    return jnp.expand_dims(jnp.asarray(x), -1)


def _norm(v: jax.Array) -> jax.Array:
    """Euclidean norm over the last axis with a finite gradient at 0 (double-where)."""
    sq = jnp.sum(v * v, axis=-1)
    pos = sq > _EPS * _EPS
    return jnp.where(pos, jnp.sqrt(jnp.where(pos, sq, 1.0)), 0.0)


def _unit(v: jax.Array) -> jax.Array:
    """``v / |v|``, and ``(1, 0)`` where ``v = 0`` (any direction is optimal there)."""
    n = _norm(v)
    pos = n > _EPS
    safe = jnp.where(pos, n, 1.0)[..., None]
    e_x = jnp.zeros_like(v).at[..., 0].set(1.0)
    return jnp.where(pos[..., None], v / safe, e_x)


def _clip_disc(v: jax.Array, radius: jax.Array) -> jax.Array:
    """Project ``v`` (..., 2) onto the disc of the given radius about the origin."""
    n = _norm(v)
    scale = jnp.where(n > radius, radius / jnp.where(n > _EPS, n, 1.0), 1.0)
    return v * scale[..., None]


def _geometric_sum(n, tau) -> jax.Array:
    """``sum_{i=1..n} exp(-tau i)`` for real ``n >= 0``, ``tau >= 0``, smooth at ``tau = 0``."""
    n = jnp.asarray(n)
    tau = jnp.asarray(tau)
    pos = tau > 1e-6
    t = jnp.where(pos, tau, 1.0)
    closed = jnp.exp(-t) * jnp.expm1(-n * t) / jnp.expm1(-t)
    # second-order series about tau = 0 keeps the gradient exact enough there
    series = n - tau * n * (n + 1) / 2
    return jnp.where(pos, closed, series)


# ----------------------------------------------------------------------------- the LIP
def natural_frequency(z, g=9.81) -> jax.Array:
    """LIP natural frequency ``omega0 = sqrt(g / z)`` in 1/s.

    Args:
      z: ``(...)`` CoM height above the ground plane ``z0`` (m), > 0.
      g: ``(...)`` gravitational acceleration magnitude ``g_z`` (m/s^2), > 0.

    Implements the frequency of (2.14)/(2.16).
    """
    batch = batch_shape(("z", z, 0), ("g", g, 0))
    z = check_param(z, "z", batch, "positive")
    g = check_param(g, "g", batch, "positive")
    return jnp.sqrt(g / z)


def dynamics(c, cd, p, omega) -> tuple[jax.Array, jax.Array]:
    """LIP state derivative ``(c_dot, c_ddot)`` with ``c_ddot = omega^2 (c - p)``.

    Args:
      c: ``(..., 2)`` horizontal CoM position ``c_xy`` (m, world frame).
      cd: ``(..., 2)`` horizontal CoM velocity (m/s).
      p: ``(..., 2)`` centre of pressure ``p_xy`` (m).
      omega: ``(...)`` natural frequency ``sqrt(g / z0)`` (1/s), > 0.

    Returns:
      ``(cd, cdd)``, both ``(..., 2)``: the derivative of the state ``(c, cd)``.

    Implements (2.14).
    """
    c, cd, p, batch = _points(c=c, cd=cd, p=p)
    omega = check_param(omega, "omega", batch, "positive")
    cdd = _col(omega) ** 2 * (c - p)
    return jnp.broadcast_to(cd, batch + (2,)), jnp.broadcast_to(cdd, batch + (2,))


def capture_point(c, cd, omega) -> jax.Array:
    """Instantaneous capture point ``xi = c_xy + c_dot_xy / omega``.

    Args:
      c: ``(..., 2)`` horizontal CoM position (m).
      cd: ``(..., 2)`` horizontal CoM velocity (m/s).
      omega: ``(...)`` natural frequency (1/s), > 0.

    Returns:
      ``(..., 2)`` ICP (m). Implements (2.15), horizontal components (the thesis's
      ``P c_dot`` in the first term is a typo for ``P c``).
    """
    c, cd, batch = _points(c=c, cd=cd)
    omega = check_param(omega, "omega", batch, "positive")
    return c + cd / _col(omega)


def capture_point_dynamics(xi, p, omega) -> jax.Array:
    """ICP velocity ``xi_dot = omega (xi - p)``.

    Args:
      xi: ``(..., 2)`` ICP (m).
      p: ``(..., 2)`` CoP (m).
      omega: ``(...)`` natural frequency (1/s), > 0.

    Implements (2.16).
    """
    xi, p, batch = _points(xi=xi, p=p)
    omega = check_param(omega, "omega", batch, "positive")
    return _col(omega) * (xi - p)


def icp_evolution(xi0, p, omega, t) -> jax.Array:
    """ICP at time ``t`` under a constant CoP: ``xi(t) = p + (xi0 - p) exp(omega t)``.

    Args:
      xi0: ``(..., 2)`` initial ICP (m).
      p: ``(..., 2)`` constant CoP (m).
      omega: ``(...)`` natural frequency (1/s), > 0.
      t: ``(...)`` elapsed time (s).

    The closed-form solution of (2.16).
    """
    xi0, p, batch = _points(xi0=xi0, p=p)
    omega = check_param(omega, "omega", batch, "positive")
    t = check_param(t, "t", batch)
    return p + (xi0 - p) * jnp.exp(_col(omega) * _col(t))


def icp_control(xi, xi_r, xid_r, omega, k=3.0) -> jax.Array:
    """Desired CoP of the ICP tracking law ``p_d = xi - xid_r / omega + k (xi - xi_r)``.

    With ``p = p_d`` in (2.16) the tracking error obeys ``e_dot = -k omega e``
    (``e = xi - xi_r``), so ``k`` is dimensionless; the thesis uses ``k = 3``. Points shaped
    ``(2,)`` with scalar ``omega`` and ``k`` (one world, e.g. inside a jitted controller)
    are the simplest case of the broadcasting rule.

    Args:
      xi: ``(..., 2)`` measured ICP (m).
      xi_r: ``(..., 2)`` reference ICP (m).
      xid_r: ``(..., 2)`` reference ICP velocity (m/s).
      omega: ``(...)`` natural frequency (1/s), > 0.
      k: ``(...)`` proportional gain ``k_xi`` (dimensionless), > 0.

    Returns:
      ``(..., 2)`` desired CoP ``p_d`` (m), unclipped. Implements (3.15).
    """
    xi, xi_r, xid_r, batch = _points(xi=xi, xi_r=xi_r, xid_r=xid_r)
    omega = check_param(omega, "omega", batch, "positive")
    k = check_param(k, "k", batch, "positive")
    return xi - xid_r / _col(omega) + _col(k) * (xi - xi_r)


# ------------------------------------------------------------------ capture regions
def _check_region_params(batch, r_foot, l_max, dt_step, omega):
    return (
        check_param(r_foot, "r_foot", batch, "nonnegative"),
        check_param(l_max, "l_max", batch, "nonnegative"),
        check_param(dt_step, "dt_step", batch, "nonnegative"),
        check_param(omega, "omega", batch, "positive"),
    )


def _params_batch(**params) -> tuple[int, ...]:
    return batch_shape(*((k, v, 0) for k, v in params.items()))


def capture_region_radius(n, r_foot, l_max, dt_step, omega) -> jax.Array:
    """N-step capturability margin ``d_N`` for a (possibly traced) step count ``n``.

    ``d_N = r_foot + l_max * sum_{i=1..N} exp(-omega dt_step i)``, the solution of
    ``d_0 = r_foot``, ``d_N = (d_{N-1} + l_max - r_foot) b + r_foot``, ``b = exp(-omega
    dt_step)`` (Koolen et al. 2012, 3D-LIPM with finite-sized foot).

    Args:
      n: ``(...)`` number of steps ``N >= 0`` (int or float; ``inf`` is not accepted,
        use a large N for the viable-capture basin ``d_inf = r + l b / (1 - b)``).
      r_foot: ``(...)`` foot (CoP disc) radius (m), >= 0.
      l_max: ``(...)`` maximum step length between foot points (m), >= 0.
      dt_step: ``(...)`` minimum step time (s), >= 0.
      omega: ``(...)`` natural frequency (1/s), > 0.

    Returns:
      ``(...)`` radius ``d_N`` (m) about the stance foot point within which the ICP must
      lie for the state to be N-step capturable.
    """
    batch = _params_batch(n=n, r_foot=r_foot, l_max=l_max, dt_step=dt_step, omega=omega)
    n = check_param(n, "n", batch, "nonnegative")
    r_foot, l_max, dt_step, omega = _check_region_params(batch, r_foot, l_max, dt_step, omega)
    return r_foot + l_max * _geometric_sum(n, omega * dt_step)


def capture_region_radii(n_max: int, r_foot, l_max, dt_step, omega) -> jax.Array:
    """Capturability margins ``d_N`` for ``N = 0 .. n_max``.

    Args:
      n_max: static number of steps, >= 0.
      r_foot, l_max, dt_step, omega: ``(...)`` as in :func:`capture_region_radius`.

    Returns:
      ``(..., n_max + 1)`` radii ``d_0 = r_foot < d_1 < ... < d_{n_max}`` (m).
    """
    if int(n_max) != n_max or n_max < 0:
        raise ValueError(f"n_max must be an integer >= 0; got {n_max!r}")
    batch = _params_batch(r_foot=r_foot, l_max=l_max, dt_step=dt_step, omega=omega)
    r_foot, l_max, dt_step, omega = _check_region_params(batch, r_foot, l_max, dt_step, omega)
    n = jnp.arange(int(n_max) + 1)
    return _col(r_foot) + _col(l_max) * _geometric_sum(n, _col(omega * dt_step))


def is_n_step_capturable(c, cd, foot, n, r_foot, l_max, dt_step, omega) -> jax.Array:
    """Whether the LIP state is capturable in ``n`` or fewer steps: ``|xi - foot| <= d_n``.

    Args:
      c: ``(..., 2)`` horizontal CoM position (m).
      cd: ``(..., 2)`` horizontal CoM velocity (m/s).
      foot: ``(..., 2)`` stance foot point (centre of the CoP disc) (m).
      n: ``(...)`` step count ``N >= 0``.
      r_foot, l_max, dt_step, omega: ``(...)`` as in :func:`capture_region_radius`.

    Returns:
      ``(...)`` bool. Closed form of Koolen et al. 2012 (N-step capturability of the
      3D-LIPM with finite-sized foot, minimum step time, maximum step length); the
      brute-force counterpart is :func:`simulate_stepping`.
    """
    c, cd, foot, batch = _points(c=c, cd=cd, foot=foot)
    n = check_param(n, "n", batch, "nonnegative")
    r_foot, l_max, dt_step, omega = _check_region_params(batch, r_foot, l_max, dt_step, omega)
    xi = c + cd / _col(omega)
    return _norm(xi - foot) <= r_foot + l_max * _geometric_sum(n, omega * dt_step)


class CaptureRegion(NamedTuple):
    """N-step capture region: the footholds ``q`` with ``|q - center| <= radius`` and
    ``|q - reach_center| <= reach_radius`` (the intersection of two discs; empty when
    the discs do not intersect). All points ``(..., 2)``, radii ``(...)``, metres."""

    center: jax.Array
    radius: jax.Array
    reach_center: jax.Array
    reach_radius: jax.Array


def capture_region(xi, foot, n, r_foot, l_max, dt_step, omega, t_step=None) -> CaptureRegion:
    """N-step capture region for the next step, taken at the minimum step time (or ``t_step``).

    During the swing the CoP stays in the stance disc, so the ICP at ``dt_step`` can be
    anywhere in the disc of radius ``(B - 1) r_foot`` about ``foot + B (xi - foot)``,
    ``B = exp(omega dt_step)``. Stepping to ``q`` leaves an ``(n-1)``-step capturable
    state iff ``q`` is within ``d_{n-1}`` of one of those ICPs and within ``l_max`` of the
    foot: the intersection of the disc ``(foot + B (xi - foot), (B - 1) r_foot +
    d_{n-1})`` with the reachable disc ``(foot, l_max)`` (Koolen et al. 2012).

    Args:
      xi: ``(..., 2)`` current ICP (m).
      foot: ``(..., 2)`` stance foot point (m).
      n: ``(...)`` step count ``N >= 1`` (the region of footholds for the first of N steps).
      r_foot, l_max, dt_step, omega: ``(...)`` as in :func:`capture_region_radius`.
      t_step: optional ``(...)`` time of the next step (s), ``>= dt_step``; default
        ``dt_step``. The region for free step timing is the union over ``t_step``.

    Returns:
      A :class:`CaptureRegion`. With the default ``t_step`` this is the region of thesis
      Fig. 2-7; stepping later can add footholds beyond the predicted ICP (a state that
      is capturable at all is always capturable by stepping at ``dt_step``).
    """
    xi, foot, batch = _points(xi=xi, foot=foot)
    n = check_param(n, "n", batch)
    if is_concrete(n) and not bool(np.all(np.asarray(n) >= 1)):
        raise ValueError(f"n must be >= 1 for a capture region; got {np.asarray(n)!r}")
    r_foot, l_max, dt_step, omega = _check_region_params(batch, r_foot, l_max, dt_step, omega)
    t_step = dt_step if t_step is None else check_param(t_step, "t_step", batch)
    if is_concrete(t_step) and not bool(np.all(np.asarray(t_step) >= np.asarray(dt_step))):
        raise ValueError(f"t_step must be >= dt_step; got {np.asarray(t_step)!r}")
    big_b = jnp.exp(omega * t_step)
    d_prev = r_foot + l_max * _geometric_sum(n - 1, omega * dt_step)
    return CaptureRegion(
        center=jnp.broadcast_to(foot + _col(big_b) * (xi - foot), batch + (2,)),
        radius=jnp.broadcast_to((big_b - 1.0) * r_foot + d_prev, batch),
        reach_center=jnp.broadcast_to(foot, batch + (2,)),
        reach_radius=jnp.broadcast_to(l_max, batch),
    )


def in_capture_region(q, region: CaptureRegion) -> jax.Array:
    """Whether foothold(s) ``q`` ``(..., 2)`` lie in ``region``; returns ``(...)`` bool."""
    q, center, reach_center, batch = _points(
        q=q, center=region.center, reach_center=region.reach_center
    )
    radius = check_param(region.radius, "region.radius", batch, "nonnegative")
    reach_radius = check_param(region.reach_radius, "region.reach_radius", batch, "nonnegative")
    return (_norm(q - center) <= radius) & (_norm(q - reach_center) <= reach_radius)


# ------------------------------------------------------------- brute-force stepping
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

    def body(x, _):
        k1 = f(x)
        k2 = f((x[0] + 0.5 * h * k1[0], x[1] + 0.5 * h * k1[1]))
        k3 = f((x[0] + 0.5 * h * k2[0], x[1] + 0.5 * h * k2[1]))
        k4 = f((x[0] + h * k3[0], x[1] + h * k3[1]))
        x = (
            x[0] + h / 6 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0]),
            x[1] + h / 6 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1]),
        )
        return x, None

    (c, cd), _ = lax.scan(body, (c, cd), None, length=n_substeps)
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
