"""LIP closed forms: dynamics (2.14), the ICP (2.15)-(2.16), the ICP law (3.15) and the
N-step capture regions of Koolen et al. 2012.

See :mod:`jaxloco.lip` for the conventions, the broadcasting rule and the capturability model.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxloco._checks import batch_shape, check_param, check_trailing, is_concrete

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
