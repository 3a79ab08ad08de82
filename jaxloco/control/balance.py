"""Standing balance with the momentum-based controller (thesis 3.3, 3.4.2, 3.4.3).

Per tick, from the measured ``qpos``/``qvel`` (perfect state estimation):

1. Desired linear momentum rate: the ICP law (3.15) ``p_d = xi - xi_dot_r / omega +
   k_xi (xi - xi_r)`` with ``k_xi = 3``, the desired CoP projected onto the support
   rectangle of the active contacts (as ``ICPController`` in QPWalkingControl.jl), mapped
   to a horizontal force by (3.16) ``l_dot_xy = m g / z (c - p_d)``; vertically a
   critically damped PD on the CoM height (``kp = 10``). Centroidal angular momentum is
   damped to zero, ``k_dot = -kd_k k``.
2. Soft tasks of Table 3.1: linear momentum rate (w = 1) [+ angular momentum rate],
   each foot's spatial acceleration w.r.t. the world (w = 10, stance: angular damping
   only), pelvis orientation (w = 10, PD to the reference orientation), upper-body
   joint accelerations (w = 10, PD to the nominal posture); regularisation
   ``C_vdot = 0.05 I``, ``C_rho = 0.001 I``.
3. The momentum QP (3.3.3) over ``(vdot, rho)`` with four contact points per sole, four
   extreme rays each (mu = 0.8), warm started from the previous tick; by default in its
   condensed form (``vdot`` eliminated, a box QP in ``rho``,
   :func:`jaxloco.control.momentum.solve_condensed`) with a small iteration cap.
4. Joint torques by inverse dynamics (3.3.4) with the QP's contact forces, clipped to
   the effort limits.

The controller is the pure function :meth:`StandingController.__call__`,
``(params, state, mjx_data) -> (state, ctrl)``; :class:`StandingParams` is a per-world
pytree (gains, weights, references, contact activity), so a batch can vary it. With
``reuse_data=True`` (default) every rigid-body term is read from ``mjx_data`` as MJX's
position and velocity stages left it (``mjx.forward``, or the closed loop of
:mod:`jaxloco.sim`, which runs them once per tick for both the simulator and the
controller); ``reuse_data=False`` recomputes them from ``qpos``/``qvel``.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct
from mujoco import mjx

from jaxloco import robot as rb
from jaxloco.control import _terms, momentum
from jaxloco.control import contacts as ct
from jaxloco.control import tasks as tk

FEET = ("l_sole", "r_sole")
CORNER_SITES = (
    "l_heel_outer",
    "l_heel_inner",
    "l_toe_outer",
    "l_toe_inner",
    "r_heel_outer",
    "r_heel_inner",
    "r_toe_outer",
    "r_toe_inner",
)
"""Contact points: the four sole corners of each foot (thesis 3.4, Atlas reference)."""

UPPER_BODY_PREFIXES = ("back_", "l_arm_", "r_arm_", "neck_")

FORMULATIONS = ("condensed", "full")

FAST_QP_OPTIONS = (
    ("check_every", 5),
    ("adaptive_rho", False),
    ("polish", False),
    ("scaling_iters", 0),
    ("rho", 0.001),
)
"""``jaxloco.qp.solve`` options for the condensed QP: one factorisation, no polish,
warm-started ADMM with a penalty near the ``rho`` cost curvature ``2 c_rho`` (where 26 of
its 32 Hessian eigenvalues sit), convergence checked every 5 iterations."""


def _ang_lin(x):
    """Reorder rows ``[linear; angular]`` (jaxloco.robot) to ``(angular; linear)`` (thesis)."""
    return jnp.concatenate([x[3:], x[:3]], axis=0)


@struct.dataclass
class StandingParams:
    """Per-world parameters of the standing controller (a pytree; batch by leading axes).

    Attributes:
      com_ref: ``(3,)`` CoM reference: ``xi_r = com_ref[:2]``, height target ``com_ref[2]``.
      k_xi: ICP feedback gain (3.15), thesis 3.
      kp_z, kd_z: CoM height PD (critically damped, kp = 10).
      kd_k: angular momentum damping, 1/s.
      pelvis_R_ref: ``(3, 3)`` pelvis reference orientation.
      kp_pelvis, kd_pelvis: ``(3,)`` pelvis orientation PD (body axes; xy 100, z 50).
      kp_foot_ang, kd_foot_ang, kp_foot_lin, kd_foot_lin: foot SE(3) PD gains; stance feet
        use damping of the angular part only (3.4.2).
      q_upper_ref: ``(n_upper,)`` nominal upper-body joint angles.
      kp_joint, kd_joint: upper-body joint PD (100, 20).
      w_linear_momentum, w_angular_momentum, w_foot, w_pelvis, w_joint: task weights
        (Table 3.1: 1, -, 10, 10, 10).
      c_vdot, c_rho: regularisation (0.05, 0.001).
      contact_active: ``(8,)`` activity of the contact points (``CORNER_SITES`` order).
      mu: friction coefficient (0.8).
      max_normal_force: per-point normal force cap, N.
      gravity: ``(3,)`` gravitational acceleration.
      ground_z: ground height, m.
    """

    com_ref: jax.Array
    pelvis_R_ref: jax.Array
    q_upper_ref: jax.Array
    k_xi: jax.Array = 3.0
    kp_z: jax.Array = 10.0
    kd_z: jax.Array = 2.0 * np.sqrt(10.0)
    kd_k: jax.Array = 5.0
    kp_pelvis: jax.Array = dataclasses.field(
        default_factory=lambda: jnp.array([100.0, 100.0, 50.0])
    )
    kd_pelvis: jax.Array = dataclasses.field(
        default_factory=lambda: jnp.array([20.0, 20.0, 2.0 * np.sqrt(50.0)])
    )
    kp_foot_ang: jax.Array = 0.0
    kd_foot_ang: jax.Array = 20.0
    kp_foot_lin: jax.Array = 0.0
    kd_foot_lin: jax.Array = 0.0
    kp_joint: jax.Array = 100.0
    kd_joint: jax.Array = 20.0
    w_linear_momentum: jax.Array = 1.0
    w_angular_momentum: jax.Array = 0.1
    w_foot: jax.Array = 10.0
    w_pelvis: jax.Array = 10.0
    w_joint: jax.Array = 10.0
    c_vdot: jax.Array = 0.05
    c_rho: jax.Array = 0.001
    contact_active: jax.Array = dataclasses.field(default_factory=lambda: jnp.ones(8, bool))
    mu: jax.Array = ct.MU
    max_normal_force: jax.Array = 3000.0
    gravity: jax.Array = dataclasses.field(default_factory=lambda: jnp.array([0.0, 0.0, -9.81]))
    ground_z: jax.Array = 0.0


class TickInfo(NamedTuple):
    """Diagnostics of the last controller tick (kept in the controller state for logging).

    Attributes:
      com: ``(3,)`` CoM; icp: ``(2,)`` instantaneous capture point ``xi`` (2.15);
      cop: ``(3,)`` CoP of the QP's contact forces; cop_des: ``(2,)`` desired CoP (3.15);
      forces: ``(8, 3)`` QP contact forces; tau: ``(nu,)`` commanded torques (clipped);
      qp: :class:`jaxloco.control.momentum.QPInfo`; ldot_des: ``(3,)``; vdot: ``(nv,)``;
      saturated: bool, some torque hit its effort limit.
    """

    com: jax.Array
    icp: jax.Array
    cop: jax.Array
    cop_des: jax.Array
    forces: jax.Array
    tau: jax.Array
    qp: momentum.QPInfo
    ldot_des: jax.Array
    vdot: jax.Array
    saturated: jax.Array


class ControllerState(NamedTuple):
    """State carried between ticks: the QP warm start and the last tick's diagnostics."""

    warm: Any
    info: TickInfo


@dataclasses.dataclass(frozen=True)
class StandingController:
    """Momentum-based standing controller for Atlas (static configuration).

    Attributes:
      robot: the :class:`jaxloco.robot.Robot`.
      solver: ``"newton"`` (default, condensed only: projected Newton,
        :mod:`jaxloco.control.boxqp`), ``"jaxloco"`` (:func:`jaxloco.qp.solve`) or
        ``"boxosqp"`` (jaxopt), see :mod:`jaxloco.control.momentum`.
      max_iter: QP iteration cap per tick (Newton steps or ADMM iterations).
      tol: QP tolerance.
      solver_options: extra keyword arguments for the QP solver (a tuple of pairs);
        defaults to :data:`FAST_QP_OPTIONS` for the condensed ``jaxloco`` solve.
      formulation: ``"condensed"`` (default: box QP in ``rho``,
        :func:`~jaxloco.control.momentum.solve_condensed`) or ``"full"`` (the QP over
        ``(vdot, rho)``, :func:`~jaxloco.control.momentum.solve`); same minimiser.
      reuse_data: read the rigid-body terms from the ``mjx_data`` passed in (it must hold
        MJX's position and velocity stages at its ``qpos``/``qvel``, as after
        ``mjx.forward`` or inside :func:`jaxloco.sim.simulate`); ``False`` recomputes them.
    """

    robot: rb.Robot
    solver: str = "newton"
    max_iter: int = 8
    tol: float = 1e-4
    solver_options: tuple | None = None
    formulation: str = "condensed"
    reuse_data: bool = True

    def __post_init__(self):
        if self.formulation not in FORMULATIONS:
            raise ValueError(f"formulation must be one of {FORMULATIONS}; got {self.formulation!r}")
        condensed = self.formulation == "condensed"
        momentum._check_solver(
            self.solver, momentum.CONDENSED_SOLVERS if condensed else momentum.SOLVERS
        )
        if int(self.max_iter) < 1:
            raise ValueError(f"max_iter must be >= 1; got {self.max_iter}")
        if self.solver_options is None:
            fast = self.solver == "jaxloco" and self.formulation == "condensed"
            object.__setattr__(self, "solver_options", FAST_QP_OPTIONS if fast else ())
        mj = self.robot.mj_model
        for s in (*FEET, "pelvis", *CORNER_SITES):
            self.robot.site_id(s)
        hinge_dof = np.array([mj.jnt_dofadr[mj.actuator_trnid[i, 0]] for i in range(mj.nu)])
        upper = [
            i
            for i, name in enumerate(self.robot.joint_names)
            if name.startswith(UPPER_BODY_PREFIXES)
        ]
        object.__setattr__(self, "_actuator_dof", hinge_dof)
        object.__setattr__(self, "_upper_dof", np.array([6 + i for i in upper], dtype=int))
        object.__setattr__(self, "_upper_qpos", np.array([7 + i for i in upper], dtype=int))
        lim = np.asarray(mj.actuator_ctrlrange)
        object.__setattr__(self, "_ctrl_lo", lim[:, 0])
        object.__setattr__(self, "_ctrl_hi", lim[:, 1])
        ids = np.array([self.robot.site_id(s) for s in CORNER_SITES])
        object.__setattr__(self, "_corner_ids", ids)
        feet = [self.robot.site_id(s) for s in (*FEET, "pelvis")]
        object.__setattr__(self, "_term_sites", np.array([*feet, *ids]))
        object.__setattr__(self, "_mask", _terms.ancestor_mask(mj))

    def _config(self):
        return (
            id(self.robot),
            self.solver,
            self.max_iter,
            self.tol,
            self.solver_options,
            self.formulation,
            self.reuse_data,
        )

    # Equal configurations are interchangeable (they share compiled closed loops).
    def __hash__(self):
        return hash(self._config())

    def __eq__(self, other):
        return isinstance(other, StandingController) and self._config() == other._config()

    @property
    def n_rho(self) -> int:
        return len(CORNER_SITES) * ct.N_RAYS

    @property
    def upper_body_dofs(self) -> np.ndarray:
        """``qvel`` indices of the upper-body posture task (back, arms, neck)."""
        return self._upper_dof

    def default_params(self, q=None) -> StandingParams:
        """Parameters for standing at ``q`` (default: the ``stand`` keyframe): the CoM and
        pelvis orientation at ``q`` (computed on the host by MuJoCo C) become the
        references, its upper-body angles the nominal posture."""
        import mujoco

        q = np.asarray(self.robot.keyframes["stand"] if q is None else q, float)
        mj = self.robot.mj_model
        d = mujoco.MjData(mj)
        d.qpos[:] = q
        mujoco.mj_kinematics(mj, d)
        mujoco.mj_comPos(mj, d)
        dt = self.robot.model.body_mass.dtype
        R = d.site_xmat[self.robot.site_id("pelvis")].reshape(3, 3)
        return StandingParams(
            com_ref=jnp.asarray(d.subtree_com[1], dt),
            pelvis_R_ref=jnp.asarray(R, dt),
            q_upper_ref=jnp.asarray(q[self._upper_qpos], dt),
        )

    def init(self, params: StandingParams, data: mjx.Data) -> ControllerState:
        """Initial controller state (cold warm start, zero diagnostics)."""
        del params
        nv, nu = self.robot.nv, self.robot.nu
        dt = data.qvel.dtype
        n = nv + self.n_rho
        m = 6
        z = jnp.zeros
        if self.formulation == "condensed":
            warm = momentum.init_warm_start_condensed(self.n_rho, self.solver, dt)
        else:
            qp0 = momentum.MomentumQP(
                z((n, n), dt), z(n, dt), z((m, n), dt), z(m, dt), z(n, dt), z(n, dt)
            )
            warm = momentum.init_warm_start(qp0, self.solver)
        info = TickInfo(
            com=z(3, dt),
            icp=z(2, dt),
            cop=z(3, dt),
            cop_des=z(2, dt),
            forces=z((len(CORNER_SITES), 3), dt),
            tau=z(nu, dt),
            qp=momentum.QPInfo(jnp.int32(0), jnp.bool_(False), jnp.int32(0), z((), dt), z((), dt)),
            ldot_des=z(3, dt),
            vdot=z(nv, dt),
            saturated=jnp.bool_(False),
        )
        return ControllerState(warm, info)

    def terms(self, data: mjx.Data) -> _terms.Terms:
        """The tick's rigid-body terms: read from ``data`` (``reuse_data``) or recomputed
        from its ``qpos``/``qvel``."""
        robot = self.robot
        if self.reuse_data:
            return _terms.from_data(robot.model, robot.mj_model, data, self._term_sites, self._mask)
        return _terms.compute(
            robot.model, robot.mj_model, data.qpos, data.qvel, self._term_sites, self._mask
        )

    def build_qp(self, params: StandingParams, data: mjx.Data):
        """Assemble the momentum QP (3.3.3) for the state in ``data``.

        Returns:
          ``(qp, aux)`` with the :class:`~jaxloco.control.momentum.MomentumQP` and a dict of
          intermediate quantities (CoM, ICP, contact points and bases, ...).
        """
        robot = self.robot
        nv = robot.nv
        q, v = data.qpos, data.qvel
        dt = v.dtype
        T = self.terms(data)
        J_l, J_r, J_p = T.J[0], T.J[1], T.J[2]
        b_l, b_r, b_p = T.Jdot_v[0], T.Jdot_v[1], T.Jdot_v[2]
        A, Adot_v = T.A, T.Adot_v
        site_R = T.site_R
        mass = jnp.asarray(robot.total_mass, dt)
        com = T.com
        h = A @ v
        k_ang, lin = h[:3], h[3:]
        comd = lin / mass

        # --- desired momentum rate (3.15), (3.16) ------------------------------------
        g = jnp.abs(params.gravity[2])
        z = jnp.maximum(com[2] - params.ground_z, 0.1)
        omega = jnp.sqrt(g / z)
        xi = com[:2] + comd[:2] / omega
        xi_r = params.com_ref[:2]
        cop_des = xi + params.k_xi * (xi - xi_r)  # xi_dot_r = 0 when standing
        pts = T.site_pos[self._corner_ids]
        active = params.contact_active.astype(bool)
        big = jnp.asarray(1e6, dt)
        lo = jnp.min(jnp.where(active[:, None], pts[:, :2], big), axis=0)
        hi = jnp.max(jnp.where(active[:, None], pts[:, :2], -big), axis=0)
        cop_des = jnp.clip(cop_des, lo, hi)
        ldot_xy = mass * g / z * (com[:2] - cop_des)
        ldot_z = mass * (params.kp_z * (params.com_ref[2] - com[2]) - params.kd_z * comd[2])
        ldot_des = jnp.concatenate([ldot_xy, ldot_z[None]])
        kdot_des = -params.kd_k * k_ang

        # --- motion tasks (Table 3.1) ------------------------------------------------
        soft = [
            (
                tk.momentum_rate_task(A, Adot_v, jnp.concatenate([kdot_des, ldot_des]), tk.LINEAR),
                params.w_linear_momentum,
            ),
            (
                tk.momentum_rate_task(A, Adot_v, jnp.concatenate([kdot_des, ldot_des]), tk.ANGULAR),
                params.w_angular_momentum,
            ),
        ]
        for site, J, b in (("l_sole", J_l, b_l), ("r_sole", J_r, b_r)):
            sid = robot.site_id(site)
            R = site_R[sid]
            Jb, bb, twist = tk.body_jacobian(R, J, b, v)
            a_des = tk.se3_pd(
                R,
                T.site_pos[sid],
                twist,
                R,
                T.site_pos[sid],
                kp_angular=params.kp_foot_ang,
                kp_linear=params.kp_foot_lin,
                kd_angular=params.kd_foot_ang,
                kd_linear=params.kd_foot_lin,
            )
            soft.append((tk.spatial_acceleration_task(Jb, bb, a_des), params.w_foot))
        sid = robot.site_id("pelvis")
        R = site_R[sid]
        Jb, bb, twist = tk.body_jacobian(R, J_p, b_p, v)
        a_des = tk.se3_pd(
            R,
            T.site_pos[sid],
            twist,
            params.pelvis_R_ref,
            T.site_pos[sid],
            kp_angular=params.kp_pelvis,
            kd_angular=params.kd_pelvis,
        )
        soft.append((tk.spatial_acceleration_task(Jb, bb, a_des, tk.ANGULAR), params.w_pelvis))
        up_v = self._upper_dof
        vdot_up = tk.joint_pd(
            q[self._upper_qpos], v[up_v], params.q_upper_ref, params.kp_joint, params.kd_joint
        )
        soft.append((tk.joint_acceleration_task(nv, up_v, vdot_up), params.w_joint))

        # --- contacts (3.13), (3.14) -------------------------------------------------
        normals = site_R[self._corner_ids][:, :, 2]
        basis = ct.friction_cone_basis(normals, params.mu)  # (8, 4, 3)
        grasp = ct.stacked_grasp_map(pts, com, basis)
        rho_max = ct.rho_max(active, params.max_normal_force, params.mu).reshape(-1)
        qp = momentum.assemble(
            A=A,
            Adot_v=Adot_v,
            grasp=grasp,
            mass=mass,
            gravity=params.gravity,
            rho_max=rho_max,
            soft=soft,
            c_vdot=params.c_vdot,
            c_rho=params.c_rho,
        )
        aux = dict(
            com=com,
            icp=xi,
            cop_des=cop_des,
            pts=pts,
            basis=basis,
            ldot_des=ldot_des,
            terms=T,
            point_jac=T.J[3:, 3:],
        )
        return qp, aux

    def __call__(self, params: StandingParams, state: ControllerState, data: mjx.Data):
        """One controller tick: ``(params, state, mjx_data) -> (state, ctrl)``.

        Args:
          params: :class:`StandingParams` of this world.
          state: :class:`ControllerState` from :meth:`init` or the previous tick.
          data: the world's ``mjx.Data``: with ``reuse_data`` after MJX's position and
            velocity stages (``mjx.forward``), else only ``qpos`` and ``qvel`` are read.

        Returns:
          ``(state, ctrl)`` with ``ctrl`` the ``(nu,)`` actuator torques, N m.
        """
        state, ctrl, _, _ = self.tick(params, state, data)
        return state, ctrl

    def tick(self, params: StandingParams, state: ControllerState, data: mjx.Data):
        """:meth:`__call__` that also returns the QP and intermediate terms.

        Returns:
          ``(state, ctrl, qp, aux)``; ``aux`` adds ``tau_full`` (``(nv,)`` inverse-dynamics
          output before clipping, floating-base residual first) and ``x`` (QP solution).
        """
        robot = self.robot
        qp, aux = self.build_qp(params, data)
        solve = momentum.solve
        options = dict(self.solver_options)
        if self.formulation == "condensed":
            solve = functools.partial(momentum.solve_condensed, nv=robot.nv)
        elif self.solver == "jaxloco":
            # The contact weights (last) have a diagonal cost decoupled from vdot (3.3.3).
            options.setdefault("diagonal_tail", qp.q.shape[-1] - robot.nv)
        x, warm, qinfo = solve(
            qp, state.warm, solver=self.solver, max_iter=self.max_iter, tol=self.tol, **options
        )
        vdot, rho = momentum.split(x, robot.nv)
        rho = jnp.clip(rho, 0.0, qp.ub[robot.nv :])
        forces = ct.contact_forces(aux["basis"], rho.reshape(len(CORNER_SITES), ct.N_RAYS))
        tau_full = _terms.inverse_dynamics(aux["terms"], vdot, aux["point_jac"], forces)
        tau = tau_full[self._actuator_dof]
        ctrl = jnp.clip(tau, self._ctrl_lo, self._ctrl_hi)
        ctrl = jnp.where(jnp.all(jnp.isfinite(ctrl)), ctrl, 0.0)
        info = TickInfo(
            com=aux["com"],
            icp=aux["icp"],
            cop=ct.center_of_pressure(aux["pts"], forces),
            cop_des=aux["cop_des"],
            forces=forces,
            tau=ctrl,
            qp=qinfo,
            ldot_des=aux["ldot_des"],
            vdot=vdot,
            saturated=jnp.any((tau <= self._ctrl_lo) | (tau >= self._ctrl_hi)),
        )
        aux = dict(aux, tau_full=tau_full, x=x)
        return ControllerState(warm, info), ctrl, qp, aux
