"""Joint-space dynamics from :class:`~jaxloco.robot.forward.RobotData`: ``crba``, ``nle``,
``rnea`` (Pinocchio's algorithm names).

Equations of motion (thesis (3.1)), in MuJoCo ``qpos``/``qvel`` coordinates::

    M(q) vdot + c(q, v) = S^T tau + sum_i J_i(q)^T w_i

with ``c`` the Coriolis, centrifugal and gravity terms (:func:`nle`), ``J_i`` the
world-aligned Jacobian of contact frame ``i`` ([linear; angular] rows) and
``w_i = [f_i; n_i]`` the contact wrench (force, then torque about the frame origin, both in
world coordinates). Joint damping and other passive forces are not part of ``c`` (as in
MuJoCo's ``qfrc_bias``); they are ``data.passive``. Generalised forces are dual to ``v``:
the first three are world-frame forces on the floating base, the next three base-frame
torques.
"""

from __future__ import annotations

from collections.abc import Mapping

import jax
import jax.numpy as jnp

from jaxloco.robot.forward import RobotData, _check_vector
from jaxloco.robot.kinematics import frame_jacobian
from jaxloco.robot.model import Robot


def crba(robot: Robot, data: RobotData) -> jax.Array:
    """Joint-space mass matrix ``M(q)`` by the composite-rigid-body algorithm (MJX ``crb``,
    run by :func:`~jaxloco.robot.forward`).

    Returns:
      M(q), shape (nv, nv), symmetric positive definite (includes ``dof_armature``).
      Thesis (3.1).
    """
    del robot
    return data.M


def nle(robot: Robot, data: RobotData) -> jax.Array:
    """Nonlinear effects ``c(q, v)``: Coriolis, centrifugal and gravity forces, the RNEA
    with ``vdot = 0`` (MuJoCo ``qfrc_bias``).

    Returns:
      c(q, v), shape (nv,). Thesis (3.1).
    """
    del robot
    return data.bias


def rnea(
    robot: Robot,
    data: RobotData,
    vdot: jax.Array,
    contact_wrenches: Mapping[str, jax.Array] | None = None,
) -> jax.Array:
    """Inverse dynamics: the generalised forces that produce ``vdot`` given contact wrenches.

    ``tau = M(q) vdot + c(q, v) - sum_i J_i(q)^T w_i``: the recursive Newton-Euler result
    (MuJoCo's ``mj_rne`` with accelerations, plus the joint armature times ``vdot``), formed
    from the terms :func:`~jaxloco.robot.forward` computed. The first six entries are the
    force/torque the floating base would need; they vanish iff the contact wrenches are
    consistent with the motion (thesis (3.3), section 3.3.4).

    Args:
      robot: the robot.
      data: the state's :class:`RobotData`.
      vdot: qacc, shape (nv,).
      contact_wrenches: ``{frame: w}`` with ``w = [force (3); torque about the frame origin
        (3)]`` in world coordinates, N and N m. ``None`` for no contact.

    Returns:
      tau, shape (nv,).
    """
    _check_vector(vdot, robot.nv, "vdot (qacc)")
    wrenches = dict(contact_wrenches or {})
    for frame, w in wrenches.items():
        robot.site_id(frame)
        _check_vector(w, 6, f"contact_wrenches[{frame!r}]")
    vdot = jnp.asarray(vdot, data.M.dtype)
    tau = data.M @ vdot + data.bias
    if wrenches:
        J = frame_jacobian(robot, data, tuple(wrenches))  # (k, 6, nv)
        W = jnp.stack([jnp.asarray(w, tau.dtype) for w in wrenches.values()])
        tau = tau - jnp.einsum("kin,ki->n", J, W)
    return tau
