"""Rigid-body quantities of a floating-base robot (Atlas) on MJX, as pure JAX functions.

API summary::

    from jaxloco import robot as rb
    atlas = rb.load("atlas")            # Robot pytree; "atlas_noarmcollision", "atlas_feet"
    q = atlas.keyframes["stand"]        # qpos (37,): [p_W (3), quat wxyz (4), 30 joints]
    v = jnp.zeros(atlas.nv)             # qvel (36,): [v_W (3), omega_body (3), 30 rates]

    rb.mass_matrix(atlas, q)                                  # (36, 36)
    rb.bias_forces(atlas, q, v)                               # (36,)  c(q, v)
    rb.center_of_mass(atlas, q)                               # (3,)
    rb.frame_pose(atlas, q, "l_sole")                         # (W_p_F (3,), W_R_F (3, 3))
    rb.frame_jacobian(atlas, q, "l_sole", reference="world")  # (6, 36) [linear; angular]
    rb.frame_jacobian_dot_times_v(atlas, q, v, "l_sole")      # (6,)
    rb.centroidal_momentum_matrix(atlas, q)                   # (6, 36) [linear; angular@CoM]
    rb.centroidal_momentum_bias(atlas, q, v)                  # (6,)  Ȧv
    rb.inverse_dynamics(atlas, q, v, vdot, {"l_sole": w_l, "r_sole": w_r})  # (36,)

Frames (MJCF sites): ``l_sole``, ``r_sole`` (sole centre, z up), ``pelvis``, ``chest``,
``head``, ``l_hand``, ``r_hand`` (palms), and the sole corners ``{l,r}_{toe,heel}_{outer,inner}``.
``reference="world"`` = world-aligned axes at the frame origin, ``"local"`` = frame axes.
Wrenches are ``[force; torque about the frame origin]`` in world coordinates.

All functions take one configuration (``vmap`` for batches) and are ``jit``/``vmap``/``grad``
safe; within one trace they share a single MJX kinematics pass. Load the robot inside
``jax.enable_x64(True)`` for float64. Conventions are MuJoCo's (see ``jaxloco.robot.model``);
the model, frames and keyframes are described in docs/robot.md.
"""

from jaxloco.robot.centroidal import (
    centroidal_momentum,
    centroidal_momentum_bias,
    centroidal_momentum_matrix,
)
from jaxloco.robot.dynamics import bias_forces, inverse_dynamics, mass_matrix
from jaxloco.robot.kinematics import (
    center_of_mass,
    frame_jacobian,
    frame_jacobian_dot_times_v,
    frame_pose,
    frame_velocity,
    qpos_dot,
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
    "bias_forces",
    "center_of_mass",
    "centroidal_momentum",
    "centroidal_momentum_bias",
    "centroidal_momentum_matrix",
    "frame_jacobian",
    "frame_jacobian_dot_times_v",
    "frame_pose",
    "frame_velocity",
    "from_mj_model",
    "inverse_dynamics",
    "load",
    "make_data",
    "mass_matrix",
    "mj_model_with_options",
    "qpos_dot",
    "with_options",
]
