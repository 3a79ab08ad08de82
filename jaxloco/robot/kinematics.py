"""Frame kinematics from :class:`~jaxloco.robot.forward.RobotData`: poses, 6 x nv Jacobians
and J̇v of named frames (MJCF sites), the CoM.

Jacobians map ``v`` (MuJoCo ``qvel``) to a frame's spatial velocity with the **linear part
first, angular part second** (Pinocchio's order): ``J @ v = [v_F; omega_F]``.

- ``reference="world"``: world-aligned frame at the frame origin (Pinocchio's
  ``LOCAL_WORLD_ALIGNED``): ``v_F = d/dt W_p_F`` and ``omega_F`` in world coordinates.
- ``reference="local"``: the body frame (Pinocchio's ``LOCAL``): both parts expressed in
  frame F coordinates, ``J_local = blockdiag(W_R_F^T, W_R_F^T) @ J_world``.

``frame_jacobian_dot_times_v`` is ``d/dt(J(q)) v`` for the same ``reference`` (the
``vdot = 0`` part of the frame acceleration, thesis (3.6)), exact from MJX's ``cdof_dot``
(no finite differences); ``jax.jvp`` of ``q -> J(q) v`` along ``qpos_dot(q, v)`` gives the
same (tested).

A ``frame`` argument is one site name (results ``(6, nv)`` / ``(6,)``) or a sequence of names
(results stacked on a leading axis, ``(k, 6, nv)`` / ``(k, 6)``).
"""

from __future__ import annotations

from collections.abc import Sequence

import jax
import jax.numpy as jnp
import numpy as np

from jaxloco.robot.forward import RobotData, dof_ancestor_mask
from jaxloco.robot.model import Robot

_REFERENCES = ("world", "local")


def _check_reference(reference: str) -> None:
    if reference not in _REFERENCES:
        raise ValueError(f"reference must be one of {_REFERENCES}; got {reference!r}")


def _site_ids(robot: Robot, frame: str | Sequence[str]) -> tuple[np.ndarray, bool]:
    single = isinstance(frame, str)
    names = (frame,) if single else tuple(frame)
    return np.array([robot.site_id(f) for f in names], dtype=int), single


def _unstack(x: jax.Array, single: bool) -> jax.Array:
    return x[0] if single else x


def _site_masks(robot: Robot, data: RobotData, sites: np.ndarray) -> jax.Array:
    """``(k, nv)`` masks of the dofs that move each site's body."""
    bodies = np.asarray(robot.mj_model.site_bodyid)[sites]
    return jnp.asarray(dof_ancestor_mask(robot)[bodies], data.cdof.dtype)


def _world_jacobians(robot: Robot, data: RobotData, sites: np.ndarray) -> jax.Array:
    """``(k, 6, nv)`` world-aligned Jacobians [linear; angular] of sites from ``cdof``."""
    mask = _site_masks(robot, data, sites)
    r = data.site_pos[sites] - data.com  # cdof is expressed about the CoM
    ang = data.cdof[None, :, :3] * mask[..., None]  # (k, nv, 3)
    lin = (data.cdof[None, :, 3:] + jnp.cross(data.cdof[None, :, :3], r[:, None, :])) * mask[
        ..., None
    ]
    return jnp.concatenate([jnp.swapaxes(lin, 1, 2), jnp.swapaxes(ang, 1, 2)], axis=1)


def _to_local(x: jax.Array, R: jax.Array) -> jax.Array:
    """Rotate the two 3-row blocks of ``x`` (``(k, 6, ...)``) into frame axes ``R`` (k, 3, 3)."""
    Rt = jnp.swapaxes(R, -1, -2)
    return jnp.concatenate([Rt @ x[:, :3], Rt @ x[:, 3:]], axis=1)


def frame_pose(robot: Robot, data: RobotData, frame: str | Sequence[str]):
    """World pose of a frame (MJCF site).

    Args:
      robot: the robot.
      data: :func:`~jaxloco.robot.forward` at the state.
      frame: site name (e.g. ``"l_sole"``) or names.

    Returns:
      ``(W_p_F, W_R_F)``: position (3,) in m and rotation matrix (3, 3) whose columns are the
      frame axes in world coordinates (stacked ``(k, 3)``, ``(k, 3, 3)`` for several frames).
    """
    sites, single = _site_ids(robot, frame)
    return _unstack(data.site_pos[sites], single), _unstack(data.site_R[sites], single)


def frame_jacobian(
    robot: Robot, data: RobotData, frame: str | Sequence[str], reference: str = "world"
) -> jax.Array:
    """Geometric Jacobian of a frame, ``[v_F; omega_F] = J(q) v``.

    Args:
      robot: the robot.
      data: the state's :class:`RobotData`.
      frame: site name or names.
      reference: ``"world"`` (world-aligned, at the frame origin) or ``"local"`` (frame axes).

    Returns:
      J, shape (6, nv) (``(k, 6, nv)`` for several frames): rows 0-2 linear, rows 3-5
      angular velocity. Thesis (3.6).
    """
    _check_reference(reference)
    sites, single = _site_ids(robot, frame)
    J = _world_jacobians(robot, data, sites)
    if reference == "local":
        J = _to_local(J, data.site_R[sites])
    return _unstack(J, single)


def frame_velocity(
    robot: Robot, data: RobotData, frame: str | Sequence[str], reference: str = "world"
) -> jax.Array:
    """Spatial velocity ``J(q) v`` of a frame, shape (6,) [linear; angular]."""
    return frame_jacobian(robot, data, frame, reference) @ data.qvel


def frame_jacobian_dot_times_v(
    robot: Robot, data: RobotData, frame: str | Sequence[str], reference: str = "world"
) -> jax.Array:
    """``J̇(q, v) v``: the velocity-product part of the frame acceleration.

    The frame acceleration is ``d/dt (J v) = J vdot + J̇ v``; for ``reference="world"`` the
    linear part is the classical acceleration of the frame origin (Pinocchio
    ``getFrameClassicalAcceleration(..., LOCAL_WORLD_ALIGNED)``), for ``"local"`` the body
    spatial acceleration (``getFrameAcceleration(..., LOCAL)``). Exact: the acceleration of
    the frame's body at ``vdot = 0`` from ``cdof_dot``, the recursion of MuJoCo's ``mj_rne``.

    Args:
      robot: the robot.
      data: the state's :class:`RobotData`.
      frame: site name or names.
      reference: ``"world"`` or ``"local"``.

    Returns:
      J̇v, shape (6,) (``(k, 6)``): [linear; angular]. Thesis (3.6) (the ``J̇ v`` term of task
      accelerations).
    """
    _check_reference(reference)
    sites, single = _site_ids(robot, frame)
    mask = _site_masks(robot, data, sites)  # (k, nv)
    r = data.site_pos[sites] - data.com
    mv = mask * data.qvel
    # body spatial velocity / vdot = 0 acceleration, [angular; linear at the CoM]
    vel = mv @ data.cdof  # (k, 6)
    acc = mv @ data.cdof_dot
    omega, v_p = vel[:, :3], vel[:, 3:] + jnp.cross(vel[:, :3], r)
    a_p = acc[:, 3:] + jnp.cross(acc[:, :3], r) + jnp.cross(omega, v_p)
    Jdv = jnp.concatenate([a_p, acc[:, :3]], axis=1)
    if reference == "local":
        # d/dt (R^T x) = R^T (dx/dt - omega x x): only the linear part changes
        Jdv = Jdv.at[:, :3].add(-jnp.cross(omega, v_p))
        Jdv = _to_local(Jdv[..., None], data.site_R[sites])[..., 0]
    return _unstack(Jdv, single)


def center_of_mass(robot: Robot, data: RobotData) -> jax.Array:
    """Position of the robot's centre of mass in the world frame, shape (3,), m. Thesis (2.1)."""
    del robot
    return data.com
