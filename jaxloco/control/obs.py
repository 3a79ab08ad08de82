"""What an MJX robot world shows its controller: :class:`RobotObs`.

A controller of :mod:`jaxloco.protocol` running on a simulated (or real) robot observes

- ``time`` (s), ``qpos`` (nq,) and ``qvel`` (nv,): the measured state (perfect state
  estimation in simulation), and
- optionally ``data``: the :class:`jaxloco.robot.RobotData` at that state, when the plant has
  already run the position and velocity stages (the MJX closed loop of :mod:`jaxloco.sim`
  does, once per tick, for its own step), so the controller adds no kinematics pass.

With ``data=None`` (a real-time tick fed ``(qpos, qvel, t)``, the Warp simulator) the
controller runs :func:`jaxloco.robot.forward` itself; both paths give the same terms.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from jaxloco import robot as rb


class RobotObs(NamedTuple):
    """One world's observation (a pytree; ``data`` may be ``None``).

    Attributes:
      time: ``()`` s.
      qpos: ``(nq,)`` MuJoCo ``qpos``.
      qvel: ``(nv,)`` MuJoCo ``qvel``.
      data: :class:`jaxloco.robot.RobotData` at ``(qpos, qvel)``, or ``None``.
    """

    time: jax.Array
    qpos: jax.Array
    qvel: jax.Array
    data: rb.RobotData | None = None


def observe(time, qpos, qvel) -> RobotObs:
    """A :class:`RobotObs` from a measured state alone (``data=None``)."""
    return RobotObs(jnp.asarray(time), jnp.asarray(qpos), jnp.asarray(qvel))


def robot_data(robot: rb.Robot, obs: RobotObs) -> rb.RobotData:
    """``obs.data`` if the plant supplied it, else :func:`jaxloco.robot.forward` at the
    observed ``(qpos, qvel)``."""
    if obs.data is not None:
        return obs.data
    dt = robot.model.body_mass.dtype
    return rb.forward(robot, obs.qpos.astype(dt), obs.qvel.astype(dt))
