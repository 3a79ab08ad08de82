"""Rigid-body quantities of a floating-base robot (Atlas) on MJX, as pure JAX functions.

One forward pass per state, then Pinocchio-named algorithms on its result::

    from jaxloco import robot as rb
    atlas = rb.load("atlas")            # Robot pytree; "atlas_noarmcollision", "atlas_feet"
    q = atlas.keyframes["stand"]        # qpos (37,): [p_W (3), quat wxyz (4), 30 joints]
    v = jnp.zeros(atlas.nv)             # qvel (36,): [v_W (3), omega_body (3), 30 rates]
    data = rb.forward(atlas, q, v)      # RobotData: kinematics, M, c(q, v), ... once

    rb.crba(atlas, data)                                        # (36, 36) M(q)
    rb.nle(atlas, data)                                         # (36,)  c(q, v)
    rb.center_of_mass(atlas, data)                              # (3,)
    rb.frame_pose(atlas, data, "l_sole")                        # (W_p_F (3,), W_R_F (3, 3))
    rb.frame_jacobian(atlas, data, "l_sole", reference="world") # (6, 36) [linear; angular]
    rb.frame_jacobian_dot_times_v(atlas, data, "l_sole")        # (6,)
    rb.ccrba(atlas, data)                                       # (6, 36) [linear; angular@CoM]
    rb.centroidal_momentum_bias(atlas, data)                    # (6,)  Ȧv
    rb.rnea(atlas, data, vdot, {"l_sole": w_l, "r_sole": w_r})  # (36,)

Frames (MJCF sites): ``l_sole``, ``r_sole`` (sole centre, z up), ``pelvis``, ``chest``,
``head``, ``l_hand``, ``r_hand`` (palms), and the sole corners ``{l,r}_{toe,heel}_{outer,inner}``.
``reference="world"`` = world-aligned axes at the frame origin (Pinocchio
``LOCAL_WORLD_ALIGNED``), ``"local"`` = frame axes (``LOCAL``). Spatial vectors are
[linear; angular]; wrenches ``[force; torque about the frame origin]`` in world coordinates.

``forward`` takes one configuration (``vmap`` for batches) and is ``jit``/``vmap``/``grad``
safe; :func:`from_mjx_data` reads the same :class:`RobotData` from a simulator's
``mjx.Data`` (no second kinematics pass). Load the robot inside ``jax.enable_x64(True)``
for float64. Conventions are MuJoCo's (see ``jaxloco.robot.model``); the model, frames and
keyframes are described in docs/robot.md.
"""

from jaxloco.robot.centroidal import ccrba, centroidal_momentum, centroidal_momentum_bias
from jaxloco.robot.dynamics import crba, nle, rnea
from jaxloco.robot.forward import (
    RobotData,
    dof_ancestor_mask,
    forward,
    from_mjx_data,
    qpos_dot,
)
from jaxloco.robot.kinematics import (
    center_of_mass,
    frame_jacobian,
    frame_jacobian_dot_times_v,
    frame_pose,
    frame_velocity,
)
from jaxloco.robot.model import (
    ATLAS_FRAMES,
    MODELS,
    Robot,
    from_mj_model,
    load,
    make_data,
    mj_model_with_options,
    with_options,
)

__all__ = [
    "ATLAS_FRAMES",
    "MODELS",
    "Robot",
    "RobotData",
    "ccrba",
    "center_of_mass",
    "centroidal_momentum",
    "centroidal_momentum_bias",
    "crba",
    "dof_ancestor_mask",
    "forward",
    "frame_jacobian",
    "frame_jacobian_dot_times_v",
    "frame_pose",
    "frame_velocity",
    "from_mj_model",
    "from_mjx_data",
    "load",
    "make_data",
    "mj_model_with_options",
    "nle",
    "qpos_dot",
    "rnea",
    "with_options",
]
