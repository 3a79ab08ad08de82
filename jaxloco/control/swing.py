"""Swing-foot trajectories of the walking controller (thesis 3.4.2).

The reference point on the sole moves along a path in the phase ``s in [0, 1]``:

* horizontally a cubic with zero end slopes, ``xy(s) = xy_0 + (xy_f - xy_0)(3 s^2 - 2 s^3)``;
* vertically the quadratic through ``(0, 0)``, ``(1/2, max(0, dz_f) + apex)`` and
  ``(1, dz_f)`` (``dz_f = z_f - z_0``), so the foot clears the ground by ``apex`` at mid
  swing;

and the phase is a quintic of normalised time ``tau = (t - t_0) / T`` with
``s(0) = 0``, ``s'(0) = s''(0) = 0``, ``s(1) = 1``, ``s''(1) = 0`` and the end rate
``ds/dt(t_f) = zd_f / (dz/ds)(1)`` that makes the foot touch down with vertical velocity
``zd_f`` (-0.1 m/s). The orientation goes from the lift-off to the touchdown orientation
by slerp, with the standard quintic ``10 tau^3 - 15 tau^4 + 6 tau^5`` as interpolant (zero
end rates). The pelvis orientation reference of 3.4.2 uses the same interpolation
(:func:`orientation_reference`).

Everything is pure and jittable; positions, velocities and accelerations are world-frame
(the walking controller turns them into body-frame spatial accelerations).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from jaxloco._checks import check_finite, check_positive

APEX_HEIGHT = 0.10
"""Mid-swing clearance above ``max(0, dz_f)`` (m)."""
TOUCHDOWN_VELOCITY = -0.10
"""Vertical sole velocity at touchdown (m/s)."""

_EPS = 1e-12


class SwingTrajectory(NamedTuple):
    """One swing of a sole reference point, a pytree (see the module docstring).

    Attributes:
      t0: ``()`` lift-off time (s). duration: ``()`` swing duration ``T`` (s).
      p0, pf: ``(3,)`` lift-off and touchdown positions (m, world).
      q0, qf: ``(4,)`` lift-off and touchdown orientations (unit quaternions ``wxyz``).
      apex: ``()`` mid-swing clearance (m). touchdown_velocity: ``()`` ``zd_f`` (m/s).
    """

    t0: jax.Array
    duration: jax.Array
    p0: jax.Array
    pf: jax.Array
    q0: jax.Array
    qf: jax.Array
    apex: jax.Array
    touchdown_velocity: jax.Array


class SwingReference(NamedTuple):
    """Reference of a frame at one time, world frame.

    Attributes:
      position, velocity, acceleration: ``(3,)`` (m, m/s, m/s^2).
      quaternion: ``(4,)`` orientation ``wxyz``.
      angular_velocity, angular_acceleration: ``(3,)`` world-frame (rad/s, rad/s^2).
    """

    position: jax.Array
    velocity: jax.Array
    acceleration: jax.Array
    quaternion: jax.Array
    angular_velocity: jax.Array
    angular_acceleration: jax.Array


def swing_trajectory(
    t0, duration, p0, q0, pf, qf, apex=APEX_HEIGHT, touchdown_velocity=TOUCHDOWN_VELOCITY
) -> SwingTrajectory:
    """Build a :class:`SwingTrajectory` (3.4.2); the arguments as its attributes.

    Raises:
      ValueError: non-finite data, ``duration <= 0`` or ``apex <= 0`` (when concrete),
        wrong shapes.
    """
    t0 = check_finite(t0, "t0")
    duration = check_positive(duration, "duration")
    apex = check_positive(apex, "apex")
    touchdown_velocity = check_finite(touchdown_velocity, "touchdown_velocity")
    arrays = []
    for name, x, n in (("p0", p0, 3), ("pf", pf, 3), ("q0", q0, 4), ("qf", qf, 4)):
        x = check_finite(x, name)
        if x.shape != (n,):
            raise ValueError(f"{name} must have shape ({n},); got {tuple(x.shape)}")
        arrays.append(x)
    p0, pf, q0, qf = arrays
    dt = jnp.result_type(p0, pf, q0, qf, t0, duration, jnp.float32)
    cast = lambda x: jnp.asarray(x, dt)  # noqa: E731
    unit = lambda q: q / jnp.linalg.norm(q)  # noqa: E731
    return SwingTrajectory(
        cast(t0),
        cast(duration),
        cast(p0),
        cast(pf),
        unit(cast(q0)),
        unit(cast(qf)),
        cast(apex),
        cast(touchdown_velocity),
    )


def phase_quintic(tau, end_rate=0.0):
    """Quintic ``s(tau)`` with ``s(0) = s'(0) = s''(0) = 0``, ``s(1) = 1``, ``s'(1) = v``,
    ``s''(1) = 0``: ``s = (10 - 4v) tau^3 + (7v - 15) tau^4 + (6 - 3v) tau^5``.

    Args:
      tau: ``(...)`` normalised time in ``[0, 1]``.
      end_rate: ``(...)`` ``v = ds/dtau`` at ``tau = 1`` (0 gives the standard quintic).

    Returns:
      ``(s, ds/dtau, d2s/dtau2)``.
    """
    v = jnp.asarray(end_rate)
    c3, c4, c5 = 10.0 - 4.0 * v, 7.0 * v - 15.0, 6.0 - 3.0 * v
    t2 = tau * tau
    s = t2 * tau * (c3 + tau * (c4 + tau * c5))
    sd = t2 * (3.0 * c3 + tau * (4.0 * c4 + tau * 5.0 * c5))
    sdd = tau * (6.0 * c3 + tau * (12.0 * c4 + tau * 20.0 * c5))
    return s, sd, sdd


def _vertical(dz_f, apex):
    """Coefficients ``(a, b)`` of ``z(s) = a s^2 + b s`` through (0, 0), (1/2, h), (1, dz_f)."""
    h = jnp.maximum(0.0, dz_f) + apex
    return 2.0 * dz_f - 4.0 * h, 4.0 * h - dz_f


def _quat_mul(a, b):
    aw, av = a[..., 0], a[..., 1:]
    bw, bv = b[..., 0], b[..., 1:]
    w = aw * bw - jnp.sum(av * bv, -1)
    v = aw[..., None] * bv + bw[..., None] * av + jnp.cross(av, bv)
    return jnp.concatenate([w[..., None], v], -1)


def _quat_rotate(q, x):
    w, u = q[0], q[1:]
    return x + 2.0 * jnp.cross(u, jnp.cross(u, x) + w * x)


def slerp(q0, qf, sigma):
    """Spherical linear interpolation along the shorter arc, with its rotation vector.

    Args:
      q0, qf: ``(4,)`` unit quaternions ``wxyz``.
      sigma: ``()`` interpolation parameter in ``[0, 1]``.

    Returns:
      ``(q, r)``: ``q = q0 exp(sigma log(q0^-1 qf))`` and ``r`` the world-frame rotation
      vector of ``q0^-1 qf`` (axis times angle), so ``omega = r dsigma/dt``.
    """
    conj = q0 * jnp.array([1.0, -1.0, -1.0, -1.0], q0.dtype)
    rel = _quat_mul(conj, qf)
    rel = jnp.where(rel[0] < 0, -rel, rel)
    sin_half_sq = jnp.sum(rel[1:] ** 2)
    small = sin_half_sq < _EPS
    sin_half = jnp.sqrt(jnp.where(small, 1.0, sin_half_sq))
    angle = 2.0 * jnp.arctan2(sin_half, rel[0])
    axis = jnp.where(small, jnp.zeros(3, q0.dtype), rel[1:] / sin_half)
    # Near the identity the rotation vector is 2 * vec(rel) to first order.
    rotvec_body = jnp.where(small, 2.0 * rel[1:], axis * angle)
    half = 0.5 * sigma * angle
    step = jnp.concatenate([jnp.cos(half)[None], jnp.sin(half) * axis])
    step = jnp.where(small, jnp.array([1.0, 0.0, 0.0, 0.0], q0.dtype), step)
    q = _quat_mul(q0, step)
    return q / jnp.linalg.norm(q), _quat_rotate(q0, rotvec_body)


def orientation_reference(q0, qf, t0, duration, t):
    """Slerp from ``q0`` to ``qf`` over ``[t0, t0 + duration]`` with the standard quintic
    interpolant (3.4.2, swing feet and pelvis); held at the ends outside.

    Returns:
      ``(q, omega, omegadot)``: ``(4,)`` orientation and ``(3,)`` world-frame angular
      velocity and acceleration.
    """
    tau = jnp.clip((t - t0) / duration, 0.0, 1.0)
    inside = (t > t0) & (t < t0 + duration)
    sig, sig_d, sig_dd = phase_quintic(tau)
    q, r = slerp(q0, qf, sig)
    omega = jnp.where(inside, r * sig_d / duration, 0.0)
    omegadot = jnp.where(inside, r * sig_dd / duration**2, 0.0)
    return q, omega, omegadot


def evaluate(traj: SwingTrajectory, t) -> SwingReference:
    """The swing reference at time ``t`` (3.4.2).

    Before lift-off the reference rests at ``p0``; after touchdown it holds the touchdown
    pose with the touchdown velocity (``tau`` clamped to 1), which keeps a late foot
    moving towards the ground until the contact schedule switches it to support.

    Args:
      traj: a :class:`SwingTrajectory`.
      t: ``()`` time (s).
    """
    T = traj.duration
    dz_f = traj.pf[2] - traj.p0[2]
    a, b = _vertical(dz_f, traj.apex)
    dz_ds_end = 2.0 * a + b  # < 0 for apex > 0
    v_end = T * traj.touchdown_velocity / dz_ds_end
    tau = jnp.clip((t - traj.t0) / T, 0.0, 1.0)
    s, s_tau, s_tautau = phase_quintic(tau, v_end)
    s_t = jnp.where(t > traj.t0, s_tau / T, 0.0)
    s_tt = jnp.where((t > traj.t0) & (t < traj.t0 + T), s_tautau / T**2, 0.0)
    h, h_s, h_ss = 3.0 * s**2 - 2.0 * s**3, 6.0 * s * (1.0 - s), 6.0 - 12.0 * s
    z, z_s, z_ss = a * s**2 + b * s, 2.0 * a * s + b, 2.0 * a
    dxy = traj.pf[:2] - traj.p0[:2]
    pos = jnp.concatenate([traj.p0[:2] + dxy * h, (traj.p0[2] + z)[None]])
    vel = jnp.concatenate([dxy * h_s * s_t, (z_s * s_t)[None]])
    acc = jnp.concatenate([dxy * (h_ss * s_t**2 + h_s * s_tt), (z_ss * s_t**2 + z_s * s_tt)[None]])
    q, w, wd = orientation_reference(traj.q0, traj.qf, traj.t0, T, t)
    return SwingReference(pos, vel, acc, q, w, wd)


__all__ = [
    "APEX_HEIGHT",
    "TOUCHDOWN_VELOCITY",
    "SwingReference",
    "SwingTrajectory",
    "evaluate",
    "orientation_reference",
    "phase_quintic",
    "slerp",
    "swing_trajectory",
]
