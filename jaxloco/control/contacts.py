"""Contact model of the momentum-based controller (thesis 3.3.2).

Each unilateral contact is a point ``r_i`` with a normal ``n_i`` (fixed in the
contacting body). Its force is a non-negative combination of ``m`` unit extreme rays of
the friction cone (3.11), ``f_i = sum_j rho_ij beta_ij``, ``0 <= rho_ij <= rho_max_ij``;
an inactive contact keeps its variables and gets ``rho_max = 0``, so a contact switch
changes data, never shapes. The grasp map (3.14) turns the multipliers into a wrench
about a reference point (the CoM for the centroidal dynamics).

Wrenches are ordered ``(torque, force)`` as in the thesis (2.3): angular part first.

Atlas's feet use the four heel/toe corners of the sole (the thesis setup); the corner
coordinates below are in the sole frame, which sits at foot frame +(0.0426, 0, -0.07645)
(``AtlasRobot.add_sole_frames!`` of tkoolen/AtlasRobot.jl, tk/develop).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from jaxloco._checks import check_positive, check_trailing

MU = 0.8
"""Friction coefficient used throughout the thesis (3.3.2)."""

N_RAYS = 4
"""Extreme rays per contact point (3.3.2)."""

N_POINTS_PER_FOOT = 4

CORNER_SITES = (
    "l_heel_outer",
    "l_heel_inner",
    "l_toe_outer",
    "l_toe_inner",
    "r_heel_outer",
    "r_heel_inner",
    "r_toe_outer",
    "r_toe_inner",
)
"""Contact points of Atlas: the four sole corners of each foot (MJCF sites; thesis 3.4)."""

# Sole-frame corners (x, y, z) of Atlas's left sole: heel/toe x = -/+0.1302,
# outer y = +0.066, inner y = -0.0626. The right sole mirrors y.
_LEFT_SOLE_CORNERS = np.array(
    [
        [-0.1302, 0.066, 0.0],
        [-0.1302, -0.0626, 0.0],
        [0.1302, 0.066, 0.0],
        [0.1302, -0.0626, 0.0],
    ]
)


def sole_corners(side: str) -> np.ndarray:
    """The four contact points of an Atlas sole in its sole frame.

    Args:
      side: ``"left"`` or ``"right"``.

    Returns:
      ``(4, 3)`` array, metres, sole frame (heel-outer, heel-inner, toe-outer, toe-inner).
    """
    if side == "left":
        return _LEFT_SOLE_CORNERS.copy()
    if side == "right":
        return _LEFT_SOLE_CORNERS * np.array([1.0, -1.0, 1.0])
    raise ValueError(f"side must be 'left' or 'right'; got {side!r}")


def skew(x: jax.Array) -> jax.Array:
    """Skew-symmetric matrix ``x^`` with ``x^ y = x cross y``; ``(..., 3) -> (..., 3, 3)``."""
    x0, x1, x2 = x[..., 0], x[..., 1], x[..., 2]
    z = jnp.zeros_like(x0)
    return jnp.stack(
        [
            jnp.stack([z, -x2, x1], -1),
            jnp.stack([x2, z, -x0], -1),
            jnp.stack([-x1, x0, z], -1),
        ],
        -2,
    )


def _tangent_frame(n: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Two unit tangents ``t1, t2`` with ``(t1, t2, n)`` right-handed; ``n`` unit ``(..., 3)``.

    For ``n = e_z`` this returns ``(e_x, e_y)``.
    """
    # Project e_x (or e_y when n is near e_x) off n; continuous around n = e_z.
    ex = jnp.broadcast_to(jnp.array([1.0, 0.0, 0.0], n.dtype), n.shape)
    ey = jnp.broadcast_to(jnp.array([0.0, 1.0, 0.0], n.dtype), n.shape)
    near_x = jnp.abs(n[..., :1]) > 0.9
    a = jnp.where(near_x, ey, ex)
    t1 = a - jnp.sum(a * n, -1, keepdims=True) * n
    t1 = t1 / jnp.linalg.norm(t1, axis=-1, keepdims=True)
    t2 = jnp.cross(n, t1)
    return t1, t2


def friction_cone_basis(normal, mu=MU, n_rays: int = N_RAYS) -> jax.Array:
    """Unit extreme rays of the linearised friction cone (3.11).

    ``beta_j = (n + mu (cos th_j t1 + sin th_j t2)) / sqrt(1 + mu^2)``, ``th_j = 2 pi j / m``:
    the rays lie on the Coulomb cone (3.10), so their non-negative span is an inner
    (conservative) approximation of it.

    Args:
      normal: ``(..., 3)`` contact normal (normalised here), world frame.
      mu: friction coefficient, scalar or ``(...)``.
      n_rays: number of rays ``m`` (static).

    Returns:
      ``(..., n_rays, 3)`` unit basis vectors.
    """
    n = check_trailing(normal, 3, "normal")
    mu = check_positive(jnp.asarray(mu, n.dtype), "mu")
    if n_rays < 3:
        raise ValueError(f"n_rays must be >= 3; got {n_rays}")
    n = n / jnp.linalg.norm(n, axis=-1, keepdims=True)
    t1, t2 = _tangent_frame(n)
    th = 2.0 * np.pi * np.arange(n_rays) / n_rays
    c, s = jnp.asarray(np.cos(th), n.dtype), jnp.asarray(np.sin(th), n.dtype)
    mu = mu[..., None, None]
    rays = n[..., None, :] + mu * (c[:, None] * t1[..., None, :] + s[:, None] * t2[..., None, :])
    return rays / jnp.sqrt(1.0 + mu**2)


def grasp_map(r, c, basis) -> jax.Array:
    """Grasp map ``Q_i`` of one contact point (3.14): wrench about ``c`` per unit multiplier.

    ``Q_i = [[ (r_i - c)^ beta_i1 ... ], [ beta_i1 ... ]]``, so ``w_i = Q_i rho_i`` (3.13).

    Args:
      r: ``(..., 3)`` contact point position, world frame.
      c: ``(..., 3)`` reference point (the CoM for the centroidal frame), world frame.
      basis: ``(..., m, 3)`` friction-cone rays.

    Returns:
      ``(..., 6, m)``, rows ``(torque, force)``.
    """
    arm = jnp.asarray(r) - jnp.asarray(c)
    forces = jnp.swapaxes(basis, -1, -2)  # (..., 3, m)
    torques = skew(arm) @ forces
    return jnp.concatenate([torques, forces], axis=-2)


def stacked_grasp_map(points, c, basis) -> jax.Array:
    """Grasp maps of ``k`` contact points side by side: ``(k, 3), (3,), (k, m, 3) -> (6, k m)``.

    Multiplied by the stacked multipliers ``rho`` (``(k m,)``, point-major) it gives the
    total contact wrench about ``c``, ``sum_i Q_i rho_i`` (3.13).
    """
    q = grasp_map(points, c[None, :], basis)  # (k, 6, m)
    return jnp.transpose(q, (1, 0, 2)).reshape(6, -1)


def contact_forces(basis, rho) -> jax.Array:
    """Contact forces from multipliers (3.11): ``(k, m, 3), (k, m) -> (k, 3)``, world frame."""
    return jnp.einsum("...kmj,...km->...kj", basis, rho)


def total_wrench(points, forces, about) -> jax.Array:
    """Total wrench ``(torque, force)`` of point forces about ``about`` (2.8):
    ``(k, 3), (k, 3), (3,) -> (6,)``."""
    torque = jnp.sum(jnp.cross(points - about, forces), axis=-2)
    return jnp.concatenate([torque, jnp.sum(forces, axis=-2)], axis=-1)


def center_of_pressure(points, forces, eps: float = 1e-6) -> jax.Array:
    """Centre of pressure on flat ground: the normal-force-weighted mean of the contact
    points, ``(k, 3), (k, 3) -> (3,)``. Returns the plain mean when unloaded."""
    fz = forces[..., 2]
    total = jnp.sum(fz, axis=-1, keepdims=True)
    safe = jnp.where(total > eps, total, 1.0)
    weighted = jnp.sum(fz[..., None] * points, axis=-2) / safe
    return jnp.where(total > eps, weighted, jnp.mean(points, axis=-2))


def rho_max(active, max_normal_force, mu=MU, n_rays: int = N_RAYS) -> jax.Array:
    """Upper bounds on the multipliers: ``rho <= rho_max`` caps each point's normal force
    at ``max_normal_force`` when active, and is 0 for an inactive point (3.3.2).

    Args:
      active: ``(k,)`` bool or 0/1, contact activity.
      max_normal_force: scalar or ``(k,)``, newtons.
      mu: friction coefficient.
      n_rays: rays per point.

    Returns:
      ``(k, n_rays)``.
    """
    active = jnp.asarray(active)
    per_ray = jnp.asarray(max_normal_force) * jnp.sqrt(1.0 + jnp.asarray(mu) ** 2) / n_rays
    per_point = jnp.where(active.astype(bool), per_ray, 0.0)
    return jnp.broadcast_to(per_point[..., None], (*active.shape, n_rays))


class ContactPoints(NamedTuple):
    """Contact points of a robot, fixed in sites (e.g. the soles).

    Attributes:
      site: ``(k,)`` int numpy array, the site each point is fixed in (static).
      local: ``(k, 3)`` numpy array, position in that site's frame (static).
      normal_local: ``(k, 3)`` numpy array, contact normal in that site's frame (static).
    """

    site: np.ndarray
    local: np.ndarray
    normal_local: np.ndarray

    @property
    def n_points(self) -> int:
        return int(self.site.shape[0])


def world_points(contacts: ContactPoints, site_xpos, site_xmat) -> tuple[jax.Array, jax.Array]:
    """World positions and normals of the contact points.

    Args:
      contacts: the contact points.
      site_xpos: ``(n_site, 3)`` site positions (MuJoCo ``data.site_xpos``).
      site_xmat: ``(n_site, 3, 3)`` site rotations (``data.site_xmat`` reshaped).

    Returns:
      ``(k, 3)`` positions and ``(k, 3)`` unit normals, world frame.
    """
    pos = site_xpos[contacts.site]
    rot = site_xmat[contacts.site]
    r = pos + jnp.einsum("kij,kj->ki", rot, jnp.asarray(contacts.local, pos.dtype))
    n = jnp.einsum("kij,kj->ki", rot, jnp.asarray(contacts.normal_local, pos.dtype))
    return r, n


def corner_positions(robot, q=None) -> np.ndarray:
    """World positions of the contact points (:data:`CORNER_SITES`) at ``q`` (default: the
    ``stand`` keyframe), computed on the host by MuJoCo C.

    Args:
      robot: a :class:`jaxloco.robot.Robot` with the corner sites.
      q: qpos, shape (nq,).

    Returns:
      ``(8, 3)`` array, metres, world frame.
    """
    mj = robot.mj_model
    d = mujoco.MjData(mj)
    d.qpos[:] = np.asarray(robot.keyframes["stand"] if q is None else q, float)
    mujoco.mj_kinematics(mj, d)
    return np.array([d.site_xpos[robot.site_id(s)] for s in CORNER_SITES])
