"""One forward pass per state: :class:`RobotData` holds every rigid-body term a tick needs.

``forward(robot, q, v)`` runs MJX's position and velocity stages once (``kinematics``,
``com_pos``, ``crb``, ``com_vel``, ``passive``, ``rne``; no collision, no constraints) and
keeps what the algorithms of :mod:`jaxloco.robot` read: site poses, the CoM, the motion
axes ``cdof`` and their rates ``cdof_dot``, the mass matrix, the bias and passive forces.
:func:`from_mjx_data` reads the same from an ``mjx.Data`` whose position and velocity stages
have already run (after ``mjx.fwd_position`` + ``mjx.fwd_velocity`` or ``mjx.forward``), so
a simulator and a controller share one kinematics pass.

Every function of the data (``crba``, ``ccrba``, ``rnea``, ``frame_jacobian``, ...) is
cheap linear algebra on these arrays; compute the data once per state and call as many of
them as needed.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct
from mujoco import mjx

from jaxloco._checks import check_finite
from jaxloco.robot.model import Robot


@struct.dataclass
class RobotData:
    """Rigid-body terms of one robot state ``(q, v)`` (world axes throughout).

    Attributes:
      qpos: ``(nq,)`` MuJoCo ``qpos``.
      qvel: ``(nv,)`` MuJoCo ``qvel``.
      com: ``(3,)`` ``W_p_G``, the whole-robot centre of mass.
      root_pos: ``(3,)`` ``W_p_B``, origin of the floating-base body (the pelvis).
      root_R: ``(3, 3)`` ``W_R_B``, its orientation (columns: body axes in world).
      site_pos: ``(n_site, 3)`` ``W_p_F`` of every site (frame).
      site_R: ``(n_site, 3, 3)`` ``W_R_F`` of every site.
      cdof: ``(nv, 6)`` motion axis of each dof as a spatial vector **[angular; linear]**
        about ``com`` in world axes (MJX's ``cdof``).
      cdof_dot: ``(nv, 6)`` its time derivative (MJX's ``cdof_dot``), same convention.
      M: ``(nv, nv)`` joint-space mass matrix (composite-rigid-body algorithm, armature
        included).
      bias: ``(nv,)`` ``c(q, v)``: Coriolis, centrifugal and gravity forces (``qfrc_bias``).
      passive: ``(nv,)`` passive forces (joint damping; ``qfrc_passive``).
    """

    qpos: jax.Array
    qvel: jax.Array
    com: jax.Array
    root_pos: jax.Array
    root_R: jax.Array
    site_pos: jax.Array
    site_R: jax.Array
    cdof: jax.Array
    cdof_dot: jax.Array
    M: jax.Array
    bias: jax.Array
    passive: jax.Array


def from_mjx_data(robot: Robot, d: mjx.Data) -> RobotData:
    """The :class:`RobotData` of an ``mjx.Data`` after MJX's position and velocity stages.

    Args:
      robot: the robot whose model produced ``d``.
      d: one world's ``mjx.Data`` after ``mjx.fwd_position`` and ``mjx.fwd_velocity`` (or
        ``mjx.forward``, or :func:`forward`'s stages) at its ``qpos``/``qvel``.

    Returns:
      The data; nothing is recomputed.
    """
    root = int(robot.mj_model.body_rootid[1])
    return RobotData(
        qpos=d.qpos,
        qvel=d.qvel,
        com=d.subtree_com[root],
        root_pos=d.xpos[root],
        root_R=d.xmat[root].reshape(3, 3),
        site_pos=d.site_xpos,
        site_R=d.site_xmat.reshape(-1, 3, 3),
        cdof=d.cdof,
        cdof_dot=d.cdof_dot,
        M=mjx.full_m(robot.model, d),
        bias=d.qfrc_bias,
        passive=d.qfrc_passive,
    )


def _stages(robot: Robot, q: jax.Array, v: jax.Array) -> mjx.Data:
    m = robot.model
    d = mjx.make_data(m)
    d = d.replace(qpos=jnp.asarray(q, d.qpos.dtype), qvel=jnp.asarray(v, d.qvel.dtype))
    d = mjx.kinematics(m, d)
    d = mjx.com_pos(m, d)
    d = mjx.crb(m, d)
    d = mjx.com_vel(m, d)
    d = mjx.passive(m, d)
    return mjx.rne(m, d)


@jax.jit
def _forward(robot: Robot, q: jax.Array, v: jax.Array) -> RobotData:
    return from_mjx_data(robot, _stages(robot, q, v))


def _check_vector(x, n: int, name: str) -> None:
    """``ValueError`` unless ``x`` has shape ``(n,)`` (and, when concrete, finite entries)."""
    shape = jnp.shape(x)
    if shape != (n,):
        raise ValueError(f"{name} must have shape ({n},); got {shape} (use jax.vmap for batches)")
    check_finite(x, name)


def forward(robot: Robot, q: jax.Array, v: jax.Array | None = None) -> RobotData:
    """Kinematics, composite inertias and RNEA bias of one state, computed once.

    Args:
      robot: the robot.
      q: qpos, shape (nq,).
      v: qvel, shape (nv,); zeros if omitted (then ``bias`` is the gravity term alone).

    Returns:
      The :class:`RobotData` at ``(q, v)``. ``jit``/``vmap``/``grad`` safe (``vmap`` for
      batches). Thesis (3.1): ``M`` and ``c`` of the equations of motion.
    """
    _check_vector(q, robot.nq, "q (qpos)")
    if v is None:
        v = jnp.zeros(robot.nv, robot.model.body_mass.dtype)
    _check_vector(v, robot.nv, "v (qvel)")
    return _forward(robot, q, v)


def _quat_mul(a: jax.Array, b: jax.Array) -> jax.Array:
    """Hamilton product of quaternions ``(w, x, y, z)``; ``(..., 4)``."""
    aw, av = a[..., :1], a[..., 1:]
    bw, bv = b[..., :1], b[..., 1:]
    w = aw * bw - jnp.sum(av * bv, axis=-1, keepdims=True)
    xyz = aw * bv + bw * av + jnp.cross(av, bv)
    return jnp.concatenate([w, xyz], axis=-1)


def qpos_dot(q: jax.Array, v: jax.Array) -> jax.Array:
    """Time derivative of ``qpos`` given ``qvel`` (free-floating base + hinges).

    ``dp/dt = v[:3]`` (world), ``dquat/dt = quat * (0, omega_body) / 2``, hinge rates as is.

    Args:
      q: qpos, shape (..., nq).
      v: qvel, shape (..., nq - 1).

    Returns:
      dq/dt, shape (..., nq).
    """
    omega = jnp.concatenate([jnp.zeros_like(v[..., 3:4]), v[..., 3:6]], axis=-1)
    quat_dot = 0.5 * _quat_mul(q[..., 3:7], omega)
    return jnp.concatenate([v[..., :3], quat_dot, v[..., 6:]], axis=-1)


def dof_ancestor_mask(robot: Robot) -> np.ndarray:
    """Static ``(nbody, nv)`` 0/1 mask: dof ``j`` moves body ``b`` (``j`` is on the path from
    the world to ``b``)."""
    mj = robot.mj_model
    mask = np.zeros((mj.nbody, mj.nv))
    for b in range(1, mj.nbody):
        a = b
        while a > 0:
            mask[b, mj.dof_bodyid == a] = 1.0
            a = int(mj.body_parentid[a])
    return mask
