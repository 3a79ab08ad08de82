"""VHIP rollouts on the rollout engine: the Sundman-rescaled RK4 plant, the orbital-energy
controllers as protocol controllers, the outcome monitor and :func:`simulate` (thesis ch. 4).

See :mod:`jaxloco.vhip` for the time rescaling.
"""

from __future__ import annotations

import functools
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxloco import integrators, rollout
from jaxloco.protocol import Controller, stateless
from jaxloco.vhip.model import (
    _CONTROLLERS,
    DEFAULT_TOLERANCE,
    BalanceTolerance,
    G,
    _leg,
    _safe_div,
    _split,
    _stack,
    _validate,
    closed_loop_control,
    dynamics,
    is_balanced,
)


def _time_scale(x, u, omega_f):
    """``ds/dtau``: 1 at the fixed point, ~ 1 / (|a| + sqrt|u|) far from it (Sundman transform)."""
    c_x, _, cd_x, _ = _split(x)
    a = _safe_div(cd_x, c_x)
    abs_a = jnp.sqrt(a * a + 1e-12)
    abs_u = jnp.sqrt(u * u + 1e-12)
    # Local rates: |a| (position), sqrt|u| (pendulum), |u| / |a| (d log cd_x / dt = u / a).
    rate = abs_a + jnp.sqrt(abs_u) + abs_u / (abs_a + omega_f)
    lam = rate / (2.5 * omega_f)  # = 1 at the fixed point
    return jnp.sqrt(2.0 / (1.0 + lam * lam))


def sundman_rk4_step(control_fn, x, t, h, duration, g, omega_f, u0=None):
    """One RK4 step in the rescaled time ``tau`` (see the module docstring) of size ``<= h``.

    The step is truncated so that the physical time ``t`` lands (to first order) on
    ``duration``; ``control_fn(x) -> u`` is evaluated at every RK4 stage (continuous
    feedback). Works for one world (``x`` of shape ``(4,)``) or a batch ``(..., 4)``.

    Args:
      control_fn: closed-loop input ``u(x)``, shaped ``x.shape[:-1]``.
      x: state ``(..., 4)``; t: physical time ``(...)``; h: fictitious-time step.
      duration: physical horizon [s]; g: gravity; omega_f: ``sqrt(g / z_f)``.
      u0: ``control_fn(x)`` if already known (the first stage then reuses it).

    Returns:
      ``(x_new, t_new, u)`` with ``u`` the input at the step's start.
    """

    def f(y, u=None):
        u = control_fn(y) if u is None else u
        s = _time_scale(y, u, omega_f)
        return s[..., None] * dynamics(y, u, g), s, u

    k1, s1, u1 = f(x, u0)
    h = jnp.minimum(h, jnp.maximum(duration - t, 0.0) / s1)
    hx = h[..., None]
    k2, s2, _ = f(x + 0.5 * hx * k1)
    k3, s3, _ = f(x + 0.5 * hx * k2)
    k4, s4, _ = f(x + hx * k3)
    x_new = x + hx / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    t_new = t + h / 6.0 * (s1 + 2.0 * s2 + 2.0 * s3 + s4)
    return x_new, t_new, u1


def held_input_step(x, u, dt, g=G, n_substeps: int = 1):
    """Advance (4.3) over ``dt`` with the leg force ``u`` held (zero-order hold).

    ``n_substeps`` fixed RK4 steps (:func:`jaxloco.integrators.rk4`): the plant of a
    controller that commands ``u`` once per control period (the VHIP environment's step).
    Works for one world ``x (4,)`` with scalar ``u`` or a batch ``(..., 4)`` with ``u (...)``.
    """
    return integrators.rk4(lambda y: dynamics(y, u, g), x, dt / n_substeps, n_substeps)


def _rescale_horizontal(x):
    """Scale ``(c_x, cd_x)`` by ``2^50`` once both are below ``1e8`` x the dtype's smallest
    normal number.

    The closed loop and the time scale depend on them only through ``a = cd_x / c_x``, which
    is lost when both underflow (after ~15-20 s at the fixed point in float32); a horizontal
    state below ``1e-30`` m is zero for every tolerance, so rescaling changes no outcome.
    """
    small = jnp.maximum(jnp.abs(x[..., 0]), jnp.abs(x[..., 2])) < 1e8 * jnp.finfo(x.dtype).tiny
    s = jnp.where(small, 2.0**50, 1.0).astype(x.dtype)
    one = jnp.ones_like(s)
    return x * _stack(s, one, s, one)


def default_max_steps(duration: float, dt: float) -> int:
    """Fictitious-time step budget of :func:`simulate`: the horizon at ``dt`` plus 40 %.

    Typical rollouts use about ``0.75 duration / dt`` steps (``s`` is ~1.4 on slow arcs);
    the budget covers the logarithmic extra cost of passes close to the foot.
    """
    return int(math.ceil(1.4 * duration / dt)) + 64


class Params(NamedTuple):
    """Parameters of one VHIP world for :func:`plant`, :func:`controller` and :func:`monitor`.

    Attributes:
      z_f: desired final CoM height [m].
      g: gravity magnitude [m/s^2].
      max_leg_force: leg-force limit in units of ``m g`` that saturates ``u``; ``None``: none
        (traced when an array, so one program serves every limit).
      max_leg_length: kinematic limit on ``|c|`` [m]; exceeding it is a fall; ``None``: none.
    """

    z_f: jax.Array | float
    g: jax.Array | float = G
    max_leg_force: jax.Array | float | None = None
    max_leg_length: jax.Array | float | None = None


@functools.cache
def plant(dt: float = 0.01) -> rollout.Plant:
    """The pure-JAX VHIP plant of :func:`simulate` on the rollout engine (one world).

    State ``(x, t)``; observation ``x``; each step is one :func:`sundman_rk4_step` of
    fictitious size ``dt`` that re-evaluates the controller at every RK4 stage and is
    truncated onto the horizon. ``(c_x, cd_x)`` are kept out of float underflow (a pure
    rescaling that changes no input, see :func:`simulate`).
    """
    if not (dt > 0 and math.isfinite(dt)):
        raise ValueError(f"dt must be finite and > 0; got {dt}")

    def step(params, s, command, feedback, duration):
        omega_f = jnp.sqrt(params.g / params.z_f)
        x, t, _ = sundman_rk4_step(feedback, *s, dt, duration, params.g, omega_f, command)
        return _rescale_horizontal(x), t

    return rollout.Plant(
        init=lambda params, x0: (x0, jnp.zeros((), x0.dtype)),
        step=step,
        observe=lambda params, s: s[0],
        time=lambda s: s[1],
        n_steps=lambda duration: default_max_steps(duration, dt),
    )


def _law(name, params, x):
    return closed_loop_control(x, params.z_f, params.g, name, params.max_leg_force)


@functools.cache
def controller(name: str = "clipped") -> Controller:
    """``"clipped"`` (4.22) or ``"orbital_energy"`` (4.20) as a protocol controller.

    A memoryless law of :class:`Params` and the state ``x`` (saturated by
    ``params.max_leg_force``), lifted by :func:`jaxloco.protocol.stateless`.
    """
    if name not in _CONTROLLERS:
        raise ValueError(f"controller must be one of {_CONTROLLERS}; got {name!r}")
    return stateless(functools.partial(_law, name))


class _Carry(NamedTuple):
    fell: jax.Array
    min_u: jax.Array
    min_c_z: jax.Array
    max_c_z: jax.Array
    peak_leg_force: jax.Array
    max_leg_length: jax.Array
    leg: jax.Array  # |c| of the state kept after the last step
    steps: jax.Array


@functools.cache
def monitor(tolerance: BalanceTolerance = DEFAULT_TOLERANCE) -> rollout.Monitor:
    """The outcome monitor of :func:`simulate` (the fields of :class:`SimulationResult`).

    A world falls at ``c_z <= 0``, ``|c_x| > 100 z_f``, a non-finite state or ``|c| >
    params.max_leg_length``; it pulled if ``min u < -tolerance.pull g / z_f``; it balanced
    if it reached the horizon without either and :func:`is_balanced` holds at the end;
    otherwise it is undecided.
    """

    def bad_state(params, x):
        bad = ~jnp.all(jnp.isfinite(x)) | (x[1] <= 0.0)
        if params.max_leg_length is not None:
            bad |= _leg(x) > params.max_leg_length
        return bad

    def init(params, x):
        inf = jnp.asarray(jnp.inf, x.dtype)
        leg = _leg(x)
        steps = jnp.zeros((), jnp.int32)
        return _Carry(bad_state(params, x), inf, x[1], x[1], -inf, leg, leg, steps)

    def update(params, m, x, u, info, t, active):
        bad = bad_state(params, x) | (jnp.abs(x[0]) > 100.0 * params.z_f)
        keep = active & ~bad
        leg = jnp.where(keep, _leg(x), m.leg)
        m = _Carry(
            fell=m.fell | (active & bad),
            min_u=jnp.where(active, jnp.minimum(m.min_u, u), m.min_u),
            min_c_z=jnp.where(active, jnp.minimum(m.min_c_z, x[1]), m.min_c_z),
            max_c_z=jnp.where(keep, jnp.maximum(m.max_c_z, x[1]), m.max_c_z),
            peak_leg_force=jnp.where(
                active, jnp.maximum(m.peak_leg_force, u * leg / params.g), m.peak_leg_force
            ),
            max_leg_length=jnp.where(keep, jnp.maximum(m.max_leg_length, leg), m.max_leg_length),
            leg=leg,
            steps=m.steps + active.astype(jnp.int32),
        )
        return m, ~bad

    def finalize(params, m, x, t, duration):
        finished = (t >= duration * (1.0 - 1e-6)) & ~m.fell
        pulled = m.min_u < -tolerance.pull * params.g / params.z_f
        balanced = finished & ~pulled & is_balanced(x, params.z_f, tolerance)
        return {
            "balanced": balanced,
            "final_state": x,
            "finished": finished,
            "fell": m.fell,
            "pulled": pulled,
            "undecided": ~(balanced | m.fell | pulled),
            "time": t,
            "min_u": m.min_u,
            "min_c_z": m.min_c_z,
            "max_c_z": m.max_c_z,
            "peak_leg_force": m.peak_leg_force,
            "max_leg_length": m.max_leg_length,
            "steps": m.steps,
        }

    return rollout.Monitor(init, update, lambda params, m: m.fell, finalize)


class SimulationResult(NamedTuple):
    """Outcome of :func:`simulate`; fields shaped ``x0.shape[:-1]`` unless noted.

    Every world is exactly one of: ``balanced``; failed (``fell`` or ``pulled``, possibly
    both); ``undecided``.

    Attributes:
      balanced: reached the horizon, never fell or pulled, end state within tolerance.
      final_state: ``(..., 4)`` state at the horizon (or where the rollout stopped).
      finished: the horizon was reached within the step budget (False: stalled or fell).
      fell: ``c_z <= 0``, ``|c_x| > 100 z_f``, a non-finite state, or ``|c| >
        max_leg_length`` occurred.
      pulled: the controller pulled on the ground (``min_u < -tolerance.pull g / z_f``).
      undecided: neither balanced nor failed: no fall, no pull, but the end state is not
        (yet) within tolerance or the step budget ran out. A longer horizon decides it.
      time: physical time reached [s].
      min_u: minimum of ``u`` seen (negative: the controller pulled on the ground).
      min_c_z: minimum CoM height [m].
      max_c_z: maximum CoM height [m].
      peak_leg_force: maximum of ``u |c| / g``, the leg force in units of ``m g``.
      max_leg_length: maximum ``|c|`` [m].
      steps: fictitious-time steps taken.
      trajectory: ``None``, or ``(t, x, u)`` every ``decimation`` steps from ``t = 0``,
        shaped ``(..., K)``, ``(..., K, 4)``, ``(..., K)`` when ``trajectory=True``.
    """

    balanced: jax.Array
    final_state: jax.Array
    finished: jax.Array
    fell: jax.Array
    pulled: jax.Array
    undecided: jax.Array
    time: jax.Array
    min_u: jax.Array
    min_c_z: jax.Array
    max_c_z: jax.Array
    peak_leg_force: jax.Array
    max_leg_length: jax.Array
    steps: jax.Array
    trajectory: tuple | None = None


def simulate(
    x0,
    z_f,
    g=G,
    controller: str = "clipped",
    dt: float = 0.01,
    duration: float = 3.0,
    *,
    max_steps: int | None = None,
    trajectory: bool = False,
    decimation: int = 5,
    tolerance: BalanceTolerance = DEFAULT_TOLERANCE,
    max_leg_force=None,
    max_leg_length=None,
    unroll: int = 1,
) -> SimulationResult:
    """Batched closed-loop rollouts of the VHIP under an orbital-energy controller.

    Integrates (4.3) with ``u`` from (4.20) or (4.22) by RK4 in a rescaled time ``tau``
    (``dt/dtau = s(x)``, see the module docstring) with fixed step ``dt`` in ``tau``, so that
    physical steps shrink automatically where the closed loop is stiff. Each world stops at
    the horizon ``duration``, when it falls, or when the step budget ``max_steps`` runs out
    (``finished=False``, never counted as balanced). ``balanced`` is defined in
    :func:`is_balanced`; a world that neither balanced nor fell nor pulled is ``undecided``
    (typically one still on its way down a high cubic: a longer horizon decides it). With
    ``max_leg_force`` (units of ``m g``) the input is saturated; with ``max_leg_length``
    [m], exceeding it counts as a fall (kinematic limit). The rollout is the engine of
    :mod:`jaxloco.rollout` on :func:`plant`, :func:`controller` and :func:`monitor`.

    Args:
      x0: initial states ``(..., 4)``.
      z_f: desired final height [m], > 0, per world: broadcasts to ``x0.shape[:-1]``.
      g: gravity magnitude [m/s^2], > 0, per world like ``z_f``.
      controller: ``"clipped"`` or ``"orbital_energy"``.
      dt: fictitious-time step (equals the physical step at the fixed point) [s], finite,
        ``0 < dt <= duration``.
      duration: horizon [s], finite and > 0.
      max_steps: step budget (integer >= 1); default :func:`default_max_steps`.
      trajectory: also return a decimated trajectory (every ``decimation`` steps).
      tolerance: end-state tolerances (finite, >= 0).
      max_leg_force: leg-force limit in units of ``m g``, a number > 0; ``None`` or ``inf``:
        no limit.
      max_leg_length: limit on ``|c|`` [m], a number > 0; ``None`` or ``inf``: no limit.
      unroll: scan unroll factor (speed only; on the CPU 1 is fastest, larger factors
        let XLA duplicate work across the unrolled steps).

    Returns:
      a :class:`SimulationResult`.

    Raises:
      ValueError: bad shapes (see the module's broadcasting rule), non-finite states,
        ``z_f``/``g`` <= 0, or an option that is non-finite, out of range or not a number.
    """
    ctrl = controller
    if ctrl not in _CONTROLLERS:
        raise ValueError(f"controller must be one of {_CONTROLLERS}; got {ctrl!r}")
    x0, z_f, g = _validate(x0, z_f=z_f, g=g)
    duration = _option(duration, "duration")
    dt = _option(dt, "dt")
    if dt > duration:
        raise ValueError(f"dt must be <= duration; got dt={dt}, duration={duration}")
    max_steps = default_max_steps(duration, dt) if max_steps is None else max_steps
    counts = {"max_steps": max_steps, "decimation": decimation, "unroll": unroll}
    max_steps, decimation, unroll = (_count(v, k) for k, v in counts.items())
    tol = BalanceTolerance(
        *(_option(v, f"tolerance.{k}", 0.0) for k, v in tolerance._asdict().items())
    )
    dtype = x0.dtype if jnp.issubdtype(x0.dtype, jnp.floating) else jnp.float32
    batch = x0.shape[:-1]
    n = math.prod(batch)

    def per_world(v):  # shared scalars stay shared (param_axes None)
        v = jnp.asarray(v, dtype)
        return (v, None) if v.ndim == 0 else (jnp.broadcast_to(v, batch).reshape(n), 0)

    limits = [_limit(max_leg_force, "max_leg_force"), _limit(max_leg_length, "max_leg_length")]
    (z_f, z_ax), (g, g_ax) = per_world(z_f), per_world(g)
    limits = [None if v is None else jnp.asarray(v, dtype) for v in limits]
    params, axes = Params(z_f, g, *limits), Params(z_ax, g_ax, None, None)
    static = (ctrl, dt, duration, max_steps, bool(trajectory), decimation, tol, unroll, axes)
    out = _simulate(x0.astype(dtype).reshape(n, 4), params, *static)
    return jax.tree.map(lambda a: a.reshape(batch + a.shape[1:]), out)


@functools.partial(jax.jit, static_argnums=tuple(range(2, 11)))
def _simulate(x0, params, ctrl, dt, duration, n_steps, trajectory, decimation, tol, unroll, axes):
    run = rollout.batched(
        plant(dt),
        controller(ctrl),
        monitor(tol),
        duration,
        param_axes=axes,
        n_steps=n_steps,
        trajectory=trajectory,
        decimation=decimation,
        unroll=unroll,
    )
    res = run(params, x0)
    traj = None
    if trajectory:
        t = jnp.concatenate([jnp.zeros_like(res.trajectory.t[:, :1]), res.trajectory.t], 1)
        xs = jnp.concatenate([x0[:, None], res.trajectory.obs], 1)
        z_f, g = (
            v if a is None else v[:, None] for v, a in ((params.z_f, axes.z_f), (params.g, axes.g))
        )
        traj = (t, xs, closed_loop_control(xs, z_f, g, ctrl, params.max_leg_force))
    return SimulationResult(**res.outcomes, trajectory=traj)


def _option(v, name: str, low: float | None = None) -> float:
    """A finite real scalar option, > 0 (or >= ``low`` when given)."""
    if np.ndim(v) != 0 or isinstance(v, jax.core.Tracer):
        raise ValueError(f"{name} must be a real number; got {v!r}")
    v = float(v)
    if not (math.isfinite(v) and (v > 0 if low is None else v >= low)):
        raise ValueError(
            f"{name} must be finite and {'> 0' if low is None else f'>= {low}'}; got {v}"
        )
    return v


def _count(v, name: str) -> int:
    if isinstance(v, bool) or int(v) != v or v < 1:
        raise ValueError(f"{name} must be an integer >= 1; got {v!r}")
    return int(v)


def _limit(v, name: str) -> float | None:
    """An optional limit: ``None`` or ``inf`` (none), else finite and > 0."""
    if v is None or (np.ndim(v) == 0 and float(v) == math.inf):
        return None
    return _option(v, name)
