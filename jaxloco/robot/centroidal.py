"""Centroidal momentum from :class:`~jaxloco.robot.forward.RobotData`: ``ccrba`` (A(q)),
``h = A v`` and ``Ȧv`` (thesis 2.1, 3.3; Orin & Goswami 2008).

The centroidal momentum ``h = [p; k]`` stacks the robot's **linear momentum first**
(``p = m dc/dt``) and its **angular momentum about the CoM second**, both in world
coordinates (a frame at the CoM, aligned with the world; Pinocchio's ``ccrba`` convention).

Both come from the floating-base rows of joint-space quantities: the six base rows of
``M v`` are the robot's total momentum (linear in world axes, angular about the base origin
in base axes), and with ``vdot = 0`` the six base rows of ``c(q, v)`` are the net spatial
force on the robot (its momentum rate) plus its weight. Moving the angular part to the CoM
and to world axes gives A and Ȧv exactly.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from jaxloco.robot.forward import RobotData
from jaxloco.robot.model import Robot


def _base_to_centroidal(data: RobotData, rows: jax.Array) -> jax.Array:
    """Rows ``[world force (3); base-frame torque about the base origin (3)]`` (``(6, ...)``)
    -> ``[force; torque about the CoM in world axes]``."""
    f = rows[:3]
    ax, ay, az = data.com - data.root_pos
    zero = jnp.zeros_like(ax)
    arm_x = jnp.stack(
        [jnp.stack([zero, -az, ay]), jnp.stack([az, zero, -ax]), jnp.stack([-ay, ax, zero])]
    )
    n_com = data.root_R @ rows[3:6] - arm_x @ f
    return jnp.concatenate([f, n_com], axis=0)


def ccrba(robot: Robot, data: RobotData) -> jax.Array:
    """Centroidal momentum matrix ``A(q)`` with ``h = A(q) v`` (Pinocchio's ``ccrba``).

    From the six floating-base rows of the mass matrix (the composite rigid body of the whole
    robot), without its armature.

    Args:
      robot: the robot.
      data: the state's :class:`RobotData`.

    Returns:
      A(q), shape (6, nv): rows 0-2 linear momentum, rows 3-5 angular momentum about the CoM,
      world-aligned. Thesis (3.3).
    """
    arm = jnp.asarray(robot.mj_model.dof_armature[:6], data.M.dtype)
    base = data.M[:6] - jnp.zeros_like(data.M[:6]).at[:, :6].set(jnp.diag(arm))
    return _base_to_centroidal(data, base)


def centroidal_momentum(robot: Robot, data: RobotData) -> jax.Array:
    """Centroidal momentum ``h = A(q) v = [p; k]``, shape (6,), kg m/s and kg m²/s. (2.1)"""
    return ccrba(robot, data) @ data.qvel


def centroidal_momentum_bias(robot: Robot, data: RobotData) -> jax.Array:
    """``Ȧ(q, v) v``, so that ``dh/dt = A(q) vdot + Ȧ v`` (the ``vdot = 0`` part of
    Pinocchio's ``computeCentroidalMomentumTimeVariation``).

    Exact, from the floating-base rows of the RNEA bias ``c(q, v)``: with ``vdot = 0`` the
    net spatial force on the robot is ``dh/dt`` plus the weight, and the weight has no
    moment about the CoM. (Equivalently ``jax.jvp`` of ``q -> A(q) v`` along
    ``qpos_dot(q, v)``; tested.)

    Returns:
      Ȧv, shape (6,): [linear; angular about the CoM], world-aligned. Thesis (3.5), (2.1).
    """
    mass = robot.mj_model.body_subtreemass[1]
    rate = _base_to_centroidal(data, data.bias)
    gravity = jnp.asarray(robot.model.opt.gravity, rate.dtype)
    return rate.at[:3].add(mass * gravity)
