"""The ``Robot`` pytree: an MJX model plus the static names and poses the controllers need.

Conventions (MuJoCo's, used by every function in ``jaxloco.robot``):

- ``q`` is MuJoCo ``qpos`` (nq = 37 for Atlas): pelvis world position (3), pelvis
  orientation as a unit quaternion ``(w, x, y, z)`` (4), then the 30 joint angles in model
  order (``robot.joint_names``).
- ``v`` is MuJoCo ``qvel`` (nv = 36): pelvis linear velocity **in the world frame** (the
  time derivative of the position), pelvis angular velocity **in the pelvis (body) frame**,
  then the 30 joint rates. ``vdot`` is ``qacc`` in the same coordinates.
- Generalised forces (``bias_forces``, ``inverse_dynamics``) are dual to ``v``: the first
  three are world-frame forces on the pelvis, the next three pelvis-frame torques.
"""

from __future__ import annotations

import copy
import functools

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from flax import struct
from mujoco import mjx

from jaxloco._paths import MODELS_DIR

# name -> model file, relative to MODELS_DIR
MODELS: dict[str, str] = {
    "atlas": "atlas/atlas.xml",
    "atlas_noarmcollision": "atlas/atlas_noarmcollision.xml",
    "atlas_feet": "atlas/atlas_feet.xml",
}

# Frames (MJCF sites) every Atlas variant defines; see docs/robot.md.
ATLAS_FRAMES: tuple[str, ...] = (
    "l_sole",
    "r_sole",
    "pelvis",
    "chest",
    "head",
    "l_hand",
    "r_hand",
    "l_toe_outer",
    "l_toe_inner",
    "l_heel_inner",
    "l_heel_outer",
    "r_toe_outer",
    "r_toe_inner",
    "r_heel_inner",
    "r_heel_outer",
)


class _Static:
    """Hashable-by-identity holder for host-side objects kept in a pytree's static part."""

    __slots__ = ("value",)

    def __init__(self, value):
        self.value = value

    def __hash__(self) -> int:
        return id(self.value)

    def __eq__(self, other) -> bool:
        return isinstance(other, _Static) and other.value is self.value


@struct.dataclass
class Robot:
    """A rigid-body robot: the traced ``mjx.Model`` and static names.

    Attributes:
      model: the ``mjx.Model`` (JAX implementation).
      keyframes: ``{name: qpos (nq,)}`` from the MJCF ``<keyframe>`` (``"stand"``, ...).
      name: model name (``"atlas"``).
      site_names: the frames usable in ``frame_*`` functions (MJCF sites).
      joint_names: the actuated joints in ``qpos[7:]``/``qvel[6:]`` order.
      mj: the compiled ``mujoco.MjModel`` (host side), as ``robot.mj_model``.
    """

    model: mjx.Model
    keyframes: dict[str, jax.Array]
    name: str = struct.field(pytree_node=False)
    site_names: tuple[str, ...] = struct.field(pytree_node=False)
    joint_names: tuple[str, ...] = struct.field(pytree_node=False)
    mj: _Static = struct.field(pytree_node=False)

    @property
    def mj_model(self) -> mujoco.MjModel:
        """The host-side ``mujoco.MjModel`` (for MuJoCo C simulation and tests)."""
        return self.mj.value

    @property
    def nq(self) -> int:
        return self.mj.value.nq

    @property
    def nv(self) -> int:
        return self.mj.value.nv

    @property
    def nu(self) -> int:
        return self.mj.value.nu

    @property
    def total_mass(self) -> float:
        """Total mass of the robot (kg)."""
        return float(self.mj.value.body_subtreemass[1])

    @property
    def qpos_range(self) -> np.ndarray:
        """Joint position limits of ``qpos[7:]``, shape (nq - 7, 2), rad."""
        return np.array(self.mj.value.jnt_range[1:])

    @property
    def effort_limit(self) -> np.ndarray:
        """Torque limits (the actuator ``ctrlrange`` upper bounds), shape (nu,), N m."""
        return np.array(self.mj.value.actuator_ctrlrange[:, 1])

    def site_id(self, name: str) -> int:
        """MuJoCo id of a site; ``ValueError`` for an unknown name."""
        if name not in self.site_names:
            raise ValueError(f"unknown frame {name!r}; known frames: {', '.join(self.site_names)}")
        return int(mujoco.mj_name2id(self.mj.value, mujoco.mjtObj.mjOBJ_SITE, name))


def from_mj_model(mj_model: mujoco.MjModel, name: str | None = None) -> Robot:
    """Wrap a compiled ``mujoco.MjModel`` (one free-floating tree, hinge joints) as a Robot.

    Arrays are created in the current default precision (float64 under
    ``jax.enable_x64(True)``).
    """
    if mj_model.njnt == 0 or mj_model.jnt_type[0] != mujoco.mjtJoint.mjJNT_FREE:
        raise ValueError("the model's first joint must be a free joint (floating base)")
    model = mjx.put_model(mj_model, impl="jax")
    keys = {}
    for k in range(mj_model.nkey):
        keys[mj_model.key(k).name] = jnp.asarray(mj_model.key_qpos[k])
    sites = tuple(mj_model.site(i).name for i in range(mj_model.nsite))
    joints = tuple(mj_model.joint(i).name for i in range(1, mj_model.njnt))
    return Robot(
        model=model,
        keyframes=keys,
        name=name or mj_model.names.split(b"\0", 1)[0].decode(),
        site_names=sites,
        joint_names=joints,
        mj=_Static(mj_model),
    )


@functools.lru_cache(maxsize=8)
def _load_cached(name: str, x64: bool) -> Robot:
    del x64  # part of the cache key: arrays take the precision active at load time
    mj_model = mujoco.MjModel.from_xml_path(str(MODELS_DIR / MODELS[name]))
    return from_mj_model(mj_model, name=name)


def load(name: str = "atlas") -> Robot:
    """Load a robot model shipped with jaxloco.

    Args:
      name: ``"atlas"`` (sole corners + every link's capsule collide with the floor),
        ``"atlas_noarmcollision"`` (arms and hands do not collide) or ``"atlas_feet"``
        (only the 8 sole corners collide; fastest in MJX). All have the same dynamics: 30
        actuated joints, a floating pelvis, the sites in ``ATLAS_FRAMES`` and the keyframes
        ``"stand"`` and ``"nominal"``.

    Returns:
      The ``Robot``; its arrays are float64 if loaded inside ``enable_x64``, else float32.
      The nominal standing pose is ``robot.keyframes["stand"]``.
    """
    if name not in MODELS:
        raise ValueError(f"unknown robot {name!r}; available: {', '.join(MODELS)}")
    return _load_cached(name, bool(jax.config.jax_enable_x64))


# Boolean options that switch a MuJoCo disable flag (True: the feature is on).
_FLAG_OPTIONS = {
    "eulerdamp": mujoco.mjtDisableBit.mjDSBL_EULERDAMP,
    "limit": mujoco.mjtDisableBit.mjDSBL_LIMIT,
    "actuation": mujoco.mjtDisableBit.mjDSBL_ACTUATION,
}


def mj_model_with_options(mj_model: mujoco.MjModel, **options) -> mujoco.MjModel:
    """A copy of ``mj_model`` with ``mjOption`` fields changed (``iterations=1``,
    ``solver=...``) and features switched on or off (``eulerdamp``, ``limit``,
    ``actuation``: bool). Unknown option names raise ValueError."""
    mj = copy.deepcopy(mj_model)
    for key, value in options.items():
        if key in _FLAG_OPTIONS:
            bit = int(_FLAG_OPTIONS[key])
            mj.opt.disableflags = (mj.opt.disableflags & ~bit) | (0 if value else bit)
        elif key.startswith("_") or not hasattr(mj.opt, key):
            raise ValueError(f"unknown MuJoCo option {key!r}")
        else:
            setattr(mj.opt, key, value)
    return mj


def with_options(robot: Robot, **options) -> Robot:
    """The robot with some of MuJoCo's simulation options changed (see
    :func:`mj_model_with_options`; e.g. ``iterations=1, ls_iterations=4`` for a cheaper
    constraint solve in MJX); the dynamics, names and keyframes are unchanged."""
    return from_mj_model(mj_model_with_options(robot.mj_model, **options), name=robot.name)


def make_data(robot: Robot, q: jax.Array, v: jax.Array | None = None) -> mjx.Data:
    """An ``mjx.Data`` with ``qpos = q`` (and ``qvel = v``), for ``mjx.step`` and friends."""
    d = mjx.make_data(robot.model)
    d = d.replace(qpos=jnp.asarray(q, d.qpos.dtype))
    if v is not None:
        d = d.replace(qvel=jnp.asarray(v, d.qvel.dtype))
    return d
