"""AtlasBalance: keep Atlas standing under random pushes, in MJX.

The robot (:func:`jaxloco.robot.load`, default ``"atlas_noarmcollision"``) starts from the
``stand`` keyframe with small joint noise; once per episode a horizontal force is applied to
the pelvis for ``push_duration`` seconds at a random time. The policy acts every ``dt``
seconds (``dt / timestep`` MJX steps): with ``control="pd"`` (default) the action sets joint
position targets ``q_stand + action_scale * a`` tracked by a joint PD law evaluated every
physics step (torques clipped to the actuator limits); with ``control="torque"`` it sets the
torques ``a * effort_limit`` directly. Each physics step is a step of the MJX plant of the
rollout engine (:func:`jaxloco.rollout.mjx_plant`, one physics step per plant step, the
command written by :meth:`AtlasBalance.apply_action`).
"""

from __future__ import annotations

import copy
import dataclasses
import math
import os
from typing import ClassVar

from ._gl import select_offscreen_gl

select_offscreen_gl()  # before anything imports mujoco: it fixes its GL back end then

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import mujoco  # noqa: E402
import numpy as np  # noqa: E402
from mujoco import mjx  # noqa: E402

from jaxloco import robot as rb  # noqa: E402
from jaxloco.control.render import stand_view  # noqa: E402
from jaxloco.rollout import mjx_plant  # noqa: E402

from .base import Env, State  # noqa: E402

__all__ = ["AtlasBalance", "AtlasBalanceConfig"]

_CONTROL_MODES = ("pd", "torque")


@dataclasses.dataclass(frozen=True)
class AtlasBalanceConfig:
    """Locked defaults of :class:`AtlasBalance` (override by keyword).

    Attributes:
      robot: model name for :func:`jaxloco.robot.load`.
      keyframe: initial pose and PD reference.
      control: ``"pd"`` (joint position targets) or ``"torque"``.
      dt: control period [s]; a multiple of ``physics_timestep``.
      physics_timestep: MJX timestep [s] replacing the model's 0.002 s: with the PD law at
        0.002 s (explicit Euler) the stance bounces off its point contacts, at 0.001 s the
        zero action stands ~1.5 s before slowly tipping over (MuJoCo C, no push).
      episode_length: time limit in control periods.
      action_scale: PD target offset per unit action [rad].
      pd_saturation_angle: ``kp = effort_limit / pd_saturation_angle`` [rad].
      kd_ratio: ``kd = kd_ratio * kp`` [s].
      qpos_noise: uniform joint-angle noise at reset [rad].
      qvel_noise: uniform joint-rate noise at reset [rad/s].
      push_force_range: push magnitude range [N] (horizontal, random direction).
      push_time_range: push start time range [s].
      push_duration: push duration [s].
      min_pelvis_height: terminate when the pelvis is lower [m].
      max_tilt: terminate when the pelvis z axis tilts more than this from vertical [rad].
      alive_bonus, pose_weight, velocity_weight, torque_weight: reward
        ``alive - w_p |q - q_stand|^2 - w_v |v_pelvis|^2 - w_t |tau / effort|^2 / n``.
    """

    robot: str = "atlas_noarmcollision"
    keyframe: str = "stand"
    control: str = "pd"
    dt: float = 0.02
    physics_timestep: float = 0.001
    episode_length: int = 250
    action_scale: float = 0.3
    pd_saturation_angle: float = 0.5
    kd_ratio: float = 0.05
    qpos_noise: float = 0.02
    qvel_noise: float = 0.05
    push_force_range: tuple[float, float] = (200.0, 600.0)
    push_time_range: tuple[float, float] = (0.5, 2.5)
    push_duration: float = 0.1
    min_pelvis_height: float = 0.6
    max_tilt: float = 0.6
    alive_bonus: float = 1.0
    pose_weight: float = 0.1
    velocity_weight: float = 0.1
    torque_weight: float = 0.1


def _data(params, d):
    del params
    return d


def _data_reset(params, d, x0):
    del params, x0
    return d


def _strong(tree):
    """Drop weak types so that reset and step outputs have identical avals (no recompiles)."""
    return jax.tree.map(lambda x: x.astype(x.dtype) if isinstance(x, jax.Array) else x, tree)


class AtlasBalance(Env):
    """Atlas push recovery in MJX (thesis ch. 3 setting, learned instead of the QP).

    Observation ``(100,)``: joint angles minus the keyframe (30), joint rates / 10 (30),
    gravity direction in the pelvis frame (3), pelvis angular velocity in the pelvis frame
    (3), pelvis linear velocity in the pelvis frame (3), pelvis height (1), previous action
    (30). Action ``(30,)`` in ``[-1, 1]``. Termination: pelvis below ``min_pelvis_height``,
    tilt beyond ``max_tilt``, a non-finite state or action. ``pipeline_state`` is the
    ``mjx.Data``. ``info``: ``rng``, ``push_time``, ``push_force (3,)``, ``last_action``.
    ``metrics``: ``pelvis_height``, ``tilt``, ``pushed``, ``invalid_action``.
    """

    Config = AtlasBalanceConfig
    render_modes = ("rgb_array",)
    #: The PD law's gains may vary per world (domain randomisation, ``with_params``).
    randomizable: ClassVar[tuple[str, ...]] = ("action_scale", "pd_saturation_angle", "kd_ratio")

    def __init__(self, config=None, **overrides):
        super().__init__(config, **overrides)
        c = self.config
        base = rb.load(c.robot)
        mj = copy.deepcopy(base.mj_model)
        mj.opt.timestep = c.physics_timestep
        self.robot = rb.from_mj_model(mj, name=base.name)
        self._timestep = float(mj.opt.timestep)
        self._n_frames = int(round(c.dt / self._timestep))
        if self._n_frames < 1 or abs(self._n_frames * self._timestep - c.dt) > 1e-9:
            raise ValueError(f"dt must be a multiple of the model timestep {self._timestep}")
        if c.keyframe not in self.robot.keyframes:
            raise ValueError(
                f"unknown keyframe {c.keyframe!r}; available: {sorted(self.robot.keyframes)}"
            )
        self._q0 = jnp.asarray(self.robot.keyframes[c.keyframe])
        self._effort = jnp.asarray(self.robot.effort_limit, self._q0.dtype)
        self._kp = self._effort / c.pd_saturation_angle
        self._kd = c.kd_ratio * self._kp
        self._pelvis = int(mj.body("pelvis").id)
        self._nu = int(mj.nu)
        self._renderer = None
        self._plant = mjx_plant(
            mj,
            substeps=1,
            apply_action=self.apply_action,
            observe=_data,
            reset=_data_reset,
            model_for=self._model_for,
        )

    def _validate_config(self) -> None:
        super()._validate_config()
        c = self.config
        if c.control not in _CONTROL_MODES:
            raise ValueError(f"control must be one of {_CONTROL_MODES}; got {c.control!r}")
        for name in ("dt", "physics_timestep", "action_scale", "pd_saturation_angle", "max_tilt"):
            if not float(getattr(c, name)) > 0:
                raise ValueError(f"{name} must be > 0; got {getattr(c, name)!r}")
        for name in ("push_force_range", "push_time_range"):
            lo, hi = getattr(c, name)
            if not 0 <= lo <= hi:
                raise ValueError(f"{name} must satisfy 0 <= low <= high; got {(lo, hi)}")

    @property
    def backend(self) -> str:
        return "mjx"

    @property
    def observation_size(self) -> int:
        return 100

    @property
    def action_size(self) -> int:
        return self._nu

    # ---------------------------------------------------------------- helpers
    @staticmethod
    def _rotation(quat: jax.Array) -> jax.Array:
        """Rotation matrix ``W_R_B (3, 3)`` of a unit quaternion ``(w, x, y, z)``."""
        w, x, y, z = quat
        return jnp.array(
            [
                [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
            ]
        )

    def _obs(self, d: mjx.Data, last_action: jax.Array) -> jax.Array:
        W_R_B = self._rotation(d.qpos[3:7])
        gravity_B = W_R_B.T @ jnp.array([0.0, 0.0, -1.0], d.qpos.dtype)
        return jnp.concatenate(
            [
                d.qpos[7:] - self._q0[7:],
                0.1 * d.qvel[6:],
                gravity_B,
                d.qvel[3:6],
                W_R_B.T @ d.qvel[0:3],
                d.qpos[2:3],
                last_action,
            ]
        )

    def _tilt(self, d: mjx.Data) -> jax.Array:
        W_R_B = self._rotation(d.qpos[3:7])
        return jnp.arccos(jnp.clip(W_R_B[2, 2], -1.0, 1.0))

    def _gains(self) -> tuple:
        """``(action_scale, kp, kd)`` of the PD law from the (possibly traced) config."""
        c = self.config
        kp = self._effort / c.pd_saturation_angle
        return c.action_scale, kp, c.kd_ratio * kp

    def _torque(self, d: mjx.Data, action: jax.Array, gains=None) -> jax.Array:
        if self.config.control == "torque":
            return action * self._effort
        scale, kp, kd = self._gains() if gains is None else gains
        q_target = self._q0[7:] + scale * action
        tau = kp * (q_target - d.qpos[7:]) - kd * d.qvel[6:]
        return jnp.clip(tau, -self._effort, self._effort)

    def _model_for(self, params, model):
        del params, model
        return self.robot.model  # the env's own MJX model (impl "jax")

    def _pushing(self, d: mjx.Data, push_time: jax.Array) -> jax.Array:
        return (d.time >= push_time) & (d.time < push_time + self.config.push_duration)

    def apply_action(self, push, d: mjx.Data, action: jax.Array) -> mjx.Data:
        """Write one physics step's command into ``d``: the PD torques (or torques) of
        ``action`` and, while the push lasts, its force on the pelvis.

        Args:
          push: ``(push_time [s], push_force (3,) [N], gains)`` of the episode, ``gains`` the
            PD law's ``(action_scale, kp, kd)``.
          d: the MJX data at the physics step's start.
          action: the normalised action ``(nu,)``.
        """
        t_push, f_push, gains = push
        force = jnp.where(self._pushing(d, t_push), f_push, 0.0)
        xfrc = jnp.zeros_like(d.xfrc_applied).at[self._pelvis, :3].set(force)
        return d.replace(ctrl=self._torque(d, action, gains), xfrc_applied=xfrc)

    # ---------------------------------------------------------------- API
    def reset(self, rng: jax.Array) -> State:
        """The keyframe with joint noise; push time, direction and magnitude are sampled."""
        c = self.config
        rng, k_q, k_v, k_t, k_a, k_f = jax.random.split(rng, 6)
        n_j = self._q0.shape[0] - 7
        q = self._q0.at[7:].add(
            jax.random.uniform(k_q, (n_j,), minval=-c.qpos_noise, maxval=c.qpos_noise)
        )
        v = (
            jnp.zeros(self.robot.nv, q.dtype)
            .at[6:]
            .set(jax.random.uniform(k_v, (n_j,), minval=-c.qvel_noise, maxval=c.qvel_noise))
        )
        d = mjx.forward(self.robot.model, rb.make_data(self.robot, q, v))
        angle = jax.random.uniform(k_a, (), minval=0.0, maxval=2 * math.pi)
        magnitude = jax.random.uniform(
            k_f, (), minval=c.push_force_range[0], maxval=c.push_force_range[1]
        )
        push_force = magnitude * jnp.stack([jnp.cos(angle), jnp.sin(angle), 0.0 * angle])
        push_time = jax.random.uniform(
            k_t, (), minval=c.push_time_range[0], maxval=c.push_time_range[1]
        )
        last_action = jnp.zeros(self._nu, q.dtype)
        zero = jnp.zeros((), q.dtype)
        metrics = {
            "pelvis_height": d.qpos[2],
            "tilt": self._tilt(d),
            "pushed": zero,
            "invalid_action": zero,
        }
        info = {
            "rng": rng,
            "push_time": push_time,
            "push_force": push_force,
            "last_action": last_action,
        }
        return _strong(State(d, self._obs(d, last_action), zero, zero, metrics, info))

    def step(self, state: State, action: jax.Array) -> State:
        """``dt / timestep`` MJX steps with the PD law (or torques) and the push applied."""
        c = self.config
        action, bad = self._sanitize_action(action, self._nu)
        d0 = state.pipeline_state
        t_push, f_push = state.info["push_time"], state.info["push_force"]

        count = jnp.zeros((), jnp.int32)
        # The plant's command writer belongs to the env it was built for: this env's (possibly
        # randomised) gains reach it as plant parameters.
        plant_params = (t_push, f_push, self._gains())

        def physics(d, _):
            pushing = self._pushing(d, t_push)
            d, _ = self._plant.step(plant_params, (d, count), action, None, None)
            return d, pushing

        d, pushing = jax.lax.scan(physics, d0, None, length=self._n_frames)
        finite = jnp.all(jnp.isfinite(d.qpos)) & jnp.all(jnp.isfinite(d.qvel))
        tilt = self._tilt(d)
        fell = (d.qpos[2] < c.min_pelvis_height) | (tilt > c.max_tilt)
        done = fell | bad | ~finite
        keep_old = ~finite | bad | (state.done > 0)
        d = jax.tree.map(lambda new, old: jnp.where(keep_old, old, new), d, d0)

        tau = self._torque(d, action)
        pose = jnp.sum((d.qpos[7:] - self._q0[7:]) ** 2)
        vel = jnp.sum(d.qvel[0:3] ** 2)
        effort = jnp.mean((tau / self._effort) ** 2)
        reward = (
            c.alive_bonus
            - c.pose_weight * pose
            - c.velocity_weight * vel
            - c.torque_weight * effort
        )
        reward = jnp.where(state.done > 0, 0.0, jnp.where(done, 0.0, reward))
        done = (state.done > 0) | done
        dtype = d.qpos.dtype
        metrics = dict(state.metrics) | {
            "pelvis_height": d.qpos[2],
            "tilt": tilt,
            "pushed": jnp.any(pushing).astype(dtype),
            "invalid_action": bad.astype(dtype),
        }
        info = dict(state.info) | {"last_action": action.astype(dtype)}
        return _strong(
            state.replace(
                pipeline_state=d,
                obs=self._obs(d, action.astype(dtype)),
                reward=reward.astype(dtype),
                done=done.astype(dtype),
                metrics=metrics,
                info=info,
            )
        )

    def render(self, state: State, width: int = 320, height: int = 240) -> np.ndarray:
        """An RGB image ``(height, width, 3)`` uint8 of one (unbatched) state, seen as the
        ``stand`` GIF sees the robot (:func:`jaxloco.control.render.stand_view`).

        Needs an offscreen OpenGL context: ``MUJOCO_GL=egl`` or ``osmesa``, chosen on import
        when unset on a headless machine (:mod:`jaxloco.envs._gl`).

        Raises:
          RuntimeError: if MuJoCo cannot open a GL context (says what to set).
        """
        mj = self.robot.mj_model
        if self._renderer is None or (self._renderer.width, self._renderer.height) != (
            width,
            height,
        ):
            self.close()
            try:
                self._renderer = mujoco.Renderer(mj, height, width)
            except (mujoco.FatalError, AttributeError, NameError) as e:
                raise RuntimeError(
                    "MuJoCo could not open an offscreen OpenGL context (MUJOCO_GL="
                    f"{os.environ.get('MUJOCO_GL', '')!r}): {e}. Set MUJOCO_GL=egl or "
                    "MUJOCO_GL=osmesa before mujoco is imported."
                ) from e
        data = mjx.get_data(mj, jax.device_get(state.pipeline_state))
        # mjx.Data has no light or camera poses: without this the scene's lights sit at
        # the origin and the frame is dark.
        mujoco.mj_forward(mj, data)
        camera, option = stand_view(data.qpos)
        self._renderer.update_scene(data, camera=camera, scene_option=option)
        return np.asarray(self._renderer.render(), dtype=np.uint8)

    def close(self) -> None:
        """Free the renderer (if any)."""
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
