"""Atlas monitors: per-world summaries and a decimated log, from the plant's observation
and the controller's declared ``info`` (see :mod:`jaxloco.sim`)."""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from jaxloco import rollout
from jaxloco.control.obs import RobotObs

FALL_PELVIS_Z = 0.55
"""A world has fallen once its pelvis is below this height (m); standing it is ~0.85 m."""


class SimLog(NamedTuple):
    """Decimated log, each field ``(B, n_log, ...)`` (recorded after each block of ticks).

    Attributes:
      time: s; com: ``(3,)``; icp: ``(2,)``; cop: ``(3,)`` (QP forces); cop_des: ``(2,)``;
      forces: ``(8, 3)`` QP contact forces; tau: ``(nu,)``; qp_status, qp_iterations;
      pelvis_z; qpos: ``(nq,)`` (for rendering).
    """

    time: jax.Array
    com: jax.Array
    icp: jax.Array
    cop: jax.Array
    cop_des: jax.Array
    forces: jax.Array
    tau: jax.Array
    qp_status: jax.Array
    qp_iterations: jax.Array
    pelvis_z: jax.Array
    qpos: jax.Array


class SimSummary(NamedTuple):
    """Per-world summaries accumulated over every tick, each ``(B,)``.

    Attributes:
      fell: pelvis went below :data:`FALL_PELVIS_Z`.
      max_com_error: max ``|c - c_ref|`` over the run (m).
      qp_nonconverged: ticks whose QP did not converge.
      qp_max_iterations: max QP iterations in one tick.
      max_centroidal_residual: max ``|A vdot + Adot v - w_g - Q rho|`` (N, N m).
      saturated_ticks: ticks with a torque clipped at its effort limit.
      max_cone_violation: max over ticks/points of ``|f_t| - mu f_n`` of the QP forces (N).
      min_normal_force: min over ticks of the total normal force (N).
    """

    fell: jax.Array
    max_com_error: jax.Array
    qp_nonconverged: jax.Array
    qp_max_iterations: jax.Array
    max_centroidal_residual: jax.Array
    saturated_ticks: jax.Array
    max_cone_violation: jax.Array
    min_normal_force: jax.Array


def _summary_init(dt) -> SimSummary:
    return SimSummary(
        fell=jnp.bool_(False),
        max_com_error=jnp.zeros((), dt),
        qp_nonconverged=jnp.int32(0),
        qp_max_iterations=jnp.int32(0),
        max_centroidal_residual=jnp.zeros((), dt),
        saturated_ticks=jnp.int32(0),
        max_cone_violation=jnp.asarray(-jnp.inf, dt),
        min_normal_force=jnp.asarray(jnp.inf, dt),
    )


def _summary_update(s: SimSummary, obs: RobotObs, info) -> SimSummary:
    err = jnp.linalg.norm(info.com - info.com_ref)
    return SimSummary(
        fell=s.fell | (obs.qpos[2] < FALL_PELVIS_Z),
        max_com_error=jnp.maximum(s.max_com_error, err),
        qp_nonconverged=s.qp_nonconverged + (~info.qp.converged).astype(jnp.int32),
        qp_max_iterations=jnp.maximum(s.qp_max_iterations, info.qp.iterations),
        max_centroidal_residual=jnp.maximum(s.max_centroidal_residual, info.qp.centroidal_residual),
        saturated_ticks=s.saturated_ticks + info.saturated.astype(jnp.int32),
        max_cone_violation=jnp.maximum(s.max_cone_violation, info.cone_violation),
        min_normal_force=jnp.minimum(s.min_normal_force, jnp.sum(info.forces[:, 2])),
    )


def _log_entry(obs: RobotObs, info) -> SimLog:
    return SimLog(
        time=obs.time,
        com=info.com,
        icp=info.icp,
        cop=info.cop,
        cop_des=info.cop_des,
        forces=info.forces,
        tau=info.tau,
        qp_status=info.qp.status,
        qp_iterations=info.qp.iterations,
        pelvis_z=obs.qpos[2],
        qpos=obs.qpos,
    )


def atlas_monitor(controller, steps: int, log_every: int = 0) -> rollout.Monitor:
    """The :class:`SimSummary` (and, with ``log_every``, :class:`SimLog`) monitor.

    Args:
      controller: the controller (its ``info`` structure sizes the log buffers; it is
        evaluated abstractly, never run).
      steps: ticks of the run.
      log_every: record a log entry after every this many ticks (0: none).

    Returns:
      A :class:`jaxloco.rollout.Monitor` whose outcomes are ``{"summary": SimSummary,
      "log": SimLog}`` (``"log"`` only with ``log_every``).
    """
    n_log = steps // log_every if log_every else 0

    def init(params, obs0):
        dt = obs0.qvel.dtype
        carry = {"summary": _summary_init(dt)}
        if n_log:
            cstate = controller.init(params, obs0)
            info = jax.eval_shape(lambda: controller.step(params, cstate, obs0)[2])
            entry = jax.eval_shape(lambda: _log_entry(obs0, info))
            carry["log"] = jax.tree.map(lambda x: jnp.zeros((n_log, *x.shape), x.dtype), entry)
            carry["tick"] = jnp.zeros((), jnp.int32)
        return carry

    def update(params, carry, obs, command, info, t, active):
        del params, command, t
        summ = _summary_update(carry["summary"], obs, info)
        out = {
            "summary": jax.tree.map(lambda a, b: jnp.where(active, a, b), summ, carry["summary"])
        }
        if n_log:
            k = carry["tick"]
            slot = jnp.minimum(k // log_every, n_log - 1)
            entry = _log_entry(obs, info)
            out["log"] = jax.tree.map(lambda buf, x: buf.at[slot].set(x), carry["log"], entry)
            out["tick"] = k + 1
        return out, jnp.bool_(True)

    def stopped(params, carry):
        del params, carry
        return jnp.bool_(False)

    def finalize(params, carry, obs, t, duration):
        del params, obs, t, duration
        return {k: v for k, v in carry.items() if k != "tick"}

    return rollout.Monitor(init, update, stopped, finalize)
