"""All rigid-body terms one controller tick needs, read from one MJX forward pass.

``jaxloco.robot`` exposes each quantity as its own pure function (each one re-running the
kinematics, and the bias terms by forward-mode differentiation). Inside the controller
that multiplies the traced graph (and the compile time), so this module reads everything
from the ``mjx.Data`` that MJX's own position and velocity stages (``mjx.fwd_position``,
``mjx.fwd_velocity``, or the subset :func:`prepare` runs) leave behind: ``site_xpos``,
``site_xmat``, ``cdof``, ``cdof_dot``, ``cvel``, the composite inertias ``crb`` and
``cinert``, the mass matrix ``M`` (with armature), ``qfrc_bias`` and ``qfrc_passive``.
Inside the closed loop (:mod:`jaxloco.sim`) those stages are the simulator's own, so the
controller adds no kinematics pass at all. From them it forms

- world-aligned site Jacobians ``(angular; linear)`` and their bias ``Jdot v``
  (classical acceleration of the site origin at ``vdot = 0``),
- the centroidal momentum matrix ``A`` and ``Adot v`` about the CoM,
- and, after the QP, inverse dynamics (3.3.4) ``M vdot + c - f_passive - sum J^T f``.

Spatial vectors follow MJX's ``c``-frame convention: ``(angular, linear)`` at the
whole-robot CoM ``O`` (``subtree_com`` of the root body), world axes. The biases use
``cacc0_b = sum_{j in anc(b)} cdof_dot_j v_j`` (body spatial acceleration at ``vdot = 0``,
no gravity); a body-fixed point ``p`` then has classical acceleration
``a0_O + alpha0 x (p - O) + omega x v_p``, and the momentum rate about the (instantaneously
coincident) fixed point ``O`` is ``sum_b I_b cacc0_b + cvel_b x* I_b cvel_b``, which equals
the centroidal momentum rate because ``dc/dt x l = 0``. The tests check all of these
against MuJoCo C.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from mujoco import mjx
from mujoco.mjx._src import math as mjx_math


class Terms(NamedTuple):
    """Per-tick rigid-body terms (world axes, ``(angular; linear)`` rows).

    Attributes:
      com: ``(3,)`` CoM.
      site_pos: ``(n_site, 3)``; site_R: ``(n_site, 3, 3)``.
      J: ``(k, 6, nv)`` world-aligned Jacobians of the requested sites.
      Jdot_v: ``(k, 6)`` their biases.
      A: ``(6, nv)`` centroidal momentum matrix; Adot_v: ``(6,)``.
      M: ``(nv, nv)`` mass matrix (with armature); bias: ``(nv,)`` ``c(q, v)``
        (MuJoCo ``qfrc_bias``); passive: ``(nv,)`` ``qfrc_passive`` (joint damping).
      qvel: ``(nv,)``.
    """

    com: jax.Array
    site_pos: jax.Array
    site_R: jax.Array
    J: jax.Array
    Jdot_v: jax.Array
    A: jax.Array
    Adot_v: jax.Array
    M: jax.Array
    bias: jax.Array
    passive: jax.Array
    qvel: jax.Array


def ancestor_mask(mj_model) -> np.ndarray:
    """``(nbody, nv)`` static mask: dof ``j`` moves body ``b``."""
    mask = np.zeros((mj_model.nbody, mj_model.nv))
    for b in range(1, mj_model.nbody):
        a = b
        while a > 0:
            mask[b, mj_model.dof_bodyid == a] = 1.0
            a = int(mj_model.body_parentid[a])
    return mask


def prepare(m: mjx.Model, q, v) -> mjx.Data:
    """The subset of MJX's position/velocity stages :func:`from_data` reads, at ``(q, v)``:
    ``kinematics, com_pos, crb, com_vel, passive, rne`` (no collision, no constraints)."""
    d = mjx.make_data(m).replace(qpos=q, qvel=v)
    d = mjx.kinematics(m, d)
    d = mjx.com_pos(m, d)
    d = mjx.crb(m, d)
    d = mjx.com_vel(m, d)
    d = mjx.passive(m, d)
    return mjx.rne(m, d)


def from_data(m: mjx.Model, mj_model, d: mjx.Data, sites, mask=None) -> Terms:
    """Read the tick's terms from ``d`` (after :func:`prepare`, or ``mjx.fwd_position`` and
    ``mjx.fwd_velocity``, or ``mjx.forward``), at its ``qpos``/``qvel``.

    Args:
      m: the ``mjx.Model`` (JAX implementation).
      mj_model: the matching ``mujoco.MjModel`` (static topology).
      d: the data.
      sites: static sequence of site ids whose Jacobians are needed.
      mask: optional precomputed :func:`ancestor_mask`.
    """
    mask = ancestor_mask(mj_model) if mask is None else mask
    v = d.qvel
    O = d.subtree_com[1]
    cdof, cdof_dot, cvel = d.cdof, d.cdof_dot, d.cvel
    maskj = jnp.asarray(mask, cdof.dtype)
    cacc0 = maskj @ (cdof_dot * v[:, None])  # (nbody, 6)

    sites = np.asarray(sites, dtype=int)
    bodies = np.asarray(mj_model.site_bodyid)[sites]
    p = d.site_xpos[sites]
    r = p - O
    mb = maskj[bodies]  # (k, nv)
    ang = cdof[None, :, :3] * mb[..., None]
    lin = (cdof[None, :, 3:] + jnp.cross(cdof[None, :, :3], r[:, None, :])) * mb[..., None]
    J = jnp.concatenate([jnp.swapaxes(ang, 1, 2), jnp.swapaxes(lin, 1, 2)], axis=1)
    a0, w = cacc0[bodies], cvel[bodies]
    omega = w[:, :3]
    v_p = w[:, 3:] + jnp.cross(omega, r)
    a_p = a0[:, 3:] + jnp.cross(a0[:, :3], r) + jnp.cross(omega, v_p)
    Jdot_v = jnp.concatenate([a0[:, :3], a_p], axis=1)

    crb = d._impl.crb
    cinert = d._impl.cinert
    A = jax.vmap(mjx_math.inert_mul)(crb[np.asarray(mj_model.dof_bodyid)], cdof).T
    hdot = jax.vmap(
        lambda i, a, c: (
            mjx_math.inert_mul(i, a) + mjx_math.motion_cross_force(c, mjx_math.inert_mul(i, c))
        )
    )(cinert, cacc0, cvel)
    Adot_v = jnp.sum(hdot[1:], axis=0)
    return Terms(
        com=O,
        site_pos=d.site_xpos,
        site_R=d.site_xmat.reshape(-1, 3, 3),
        J=J,
        Jdot_v=Jdot_v,
        A=A,
        Adot_v=Adot_v,
        M=mjx.full_m(m, d),
        bias=d.qfrc_bias,
        passive=d.qfrc_passive,
        qvel=v,
    )


def compute(m: mjx.Model, mj_model, q, v, sites, mask=None) -> Terms:
    """:func:`from_data` after :func:`prepare` at ``(q, v)`` (self-contained)."""
    return from_data(m, mj_model, prepare(m, q, v), sites, mask)


def inverse_dynamics(terms: Terms, vdot, point_jac_lin, forces):
    """Generalised forces ``M vdot + c - f_passive - sum_i Jp_i^T f_i`` (3.3.4).

    MuJoCo's passive joint damping is compensated and ``M`` includes the armature, so
    applying the actuated part as torques (and the forces as external forces) reproduces
    ``vdot`` in MuJoCo.

    Args:
      terms: this tick's :class:`Terms`.
      vdot: ``(nv,)`` desired accelerations.
      point_jac_lin: ``(k, 3, nv)`` linear Jacobians of the contact points.
      forces: ``(k, 3)`` contact forces on the robot, world frame.

    Returns:
      ``(nv,)``; the first six entries are the (ideally zero) floating-base residual.
    """
    tau = terms.M @ vdot + terms.bias - terms.passive
    return tau - jnp.einsum("kin,ki->n", point_jac_lin, forces)
