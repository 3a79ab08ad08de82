"""Standing balance with the momentum-based controller (thesis 3.3, 3.4.2, 3.4.3).

Per tick, from the observed ``qpos``/``qvel`` (:class:`~jaxloco.control.obs.RobotObs`,
perfect state estimation):

1. Desired linear momentum rate (:func:`desired_momentum_rate`): the ICP
   (:func:`jaxloco.lip.capture_point`, (2.15)) and the ICP law (3.15)
   (:func:`jaxloco.lip.icp_control`, ``k_xi = 3``), the desired CoP clipped to the support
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
4. Joint torques by inverse dynamics (3.3.4, :func:`jaxloco.robot.rnea` minus the passive
   joint damping) with the QP's contact forces, clipped to the effort limits.

:class:`StandingController` follows :mod:`jaxloco.protocol`: ``init(params, obs0) ->
cstate`` and ``step(params, cstate, obs) -> (cstate, ctrl, info)`` with ``info`` a
:class:`TickInfo`. :class:`StandingParams` is a per-world pytree (gains, weights,
references, contact activity), so a batch can vary it. Every rigid-body term comes from one
:class:`jaxloco.robot.RobotData` per tick: the plant's (``obs.data``) or
:func:`jaxloco.robot.forward` at the observed state.

The controller's own spatial vectors follow the thesis: **(angular; linear)** rows (2.3);
:mod:`jaxloco.robot` returns Pinocchio's [linear; angular], reordered once in
:func:`_terms`.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from flax import struct

from jaxloco import lip
from jaxloco import robot as rb
from jaxloco.control import contacts as ct
from jaxloco.control import momentum
from jaxloco.control import tasks as tk
from jaxloco.control.contacts import CORNER_SITES
from jaxloco.control.obs import RobotObs, robot_data

FEET = ("l_sole", "r_sole")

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


def _ang_lin(x, axis: int = 0):
    """Reorder ``[linear; angular]`` (jaxloco.robot) to ``(angular; linear)`` (thesis)."""
    lin, ang = jnp.split(x, 2, axis=axis)
    return jnp.concatenate([ang, lin], axis=axis)


@struct.dataclass
class StandingParams:
    """Per-world parameters of the standing controller (a pytree; batch by leading axes).

    Attributes:
      com_ref: ``(3,)`` CoM reference: ``xi_r = com_ref[:2]``, height target ``com_ref[2]``.
      pelvis_R_ref: ``(3, 3)`` pelvis reference orientation.
      q_upper_ref: ``(n_upper,)`` nominal upper-body joint angles.
      k_xi: ICP feedback gain (3.15), thesis 3.
      kp_z, kd_z: CoM height PD (critically damped, kp = 10).
      kd_k: angular momentum damping, 1/s.
      kp_pelvis, kd_pelvis: ``(3,)`` pelvis orientation PD (body axes; xy 100, z 50).
      kp_foot_ang, kd_foot_ang, kp_foot_lin, kd_foot_lin: foot SE(3) PD gains; stance feet
        use damping of the angular part only (3.4.2).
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
    """What one controller tick declares (the protocol's ``info``; monitors read it).

    Attributes:
      com: ``(3,)`` CoM; com_ref: ``(3,)`` the CoM reference tracked this tick;
      icp: ``(2,)`` instantaneous capture point ``xi`` (2.15);
      cop: ``(3,)`` CoP of the QP's contact forces; cop_des: ``(2,)`` desired CoP (3.15);
      forces: ``(8, 3)`` QP contact forces (world frame, ``CORNER_SITES`` order);
      tau: ``(nu,)`` commanded torques (clipped); qp: :class:`~jaxloco.control.momentum.QPInfo`;
      ldot_des: ``(3,)`` desired linear momentum rate; vdot: ``(nv,)`` QP accelerations;
      saturated: bool, some torque hit its effort limit;
      cone_violation: ``()`` max over points of ``|f_t| - mu f_n`` (N; <= 0 inside the cones).
    """

    com: jax.Array
    com_ref: jax.Array
    icp: jax.Array
    cop: jax.Array
    cop_des: jax.Array
    forces: jax.Array
    tau: jax.Array
    qp: momentum.QPInfo
    ldot_des: jax.Array
    vdot: jax.Array
    saturated: jax.Array
    cone_violation: jax.Array


class ControllerState(NamedTuple):
    """State carried between ticks: the QP solver's warm start."""

    warm: Any


def support_box(points, active):
    """Bounding box ``(lo, hi)`` (``(2,)`` each) of the active contact points ``(k, 3)``."""
    big = jnp.asarray(1e6, points.dtype)
    active = jnp.asarray(active).astype(bool)
    lo = jnp.min(jnp.where(active[:, None], points[:, :2], big), axis=0)
    hi = jnp.max(jnp.where(active[:, None], points[:, :2], -big), axis=0)
    return lo, hi


def desired_momentum_rate(params: StandingParams, com, comd, mass, support, xi_r, xid_r):
    """Desired linear momentum rate from the ICP law (3.15), (3.16) and a height PD.

    ``xi = c + c_dot / omega`` (:func:`jaxloco.lip.capture_point`, ``omega = sqrt(g / z)``
    at the measured height ``z`` above the ground), ``p_d`` from
    :func:`jaxloco.lip.icp_control` clipped to ``support``, ``l_dot_xy = m g / z (c - p_d)``,
    ``l_dot_z = m (kp_z (z_ref - c_z) - kd_z c_dot_z)`` with ``z_ref = params.com_ref[2]``.

    Args:
      params: the gains (``k_xi``, ``kp_z``, ``kd_z``), ``gravity``, ``ground_z``, ``com_ref``.
      com, comd: ``(3,)`` CoM position and velocity, world frame.
      mass: total mass, kg.
      support: ``(lo, hi)``, ``(2,)`` each: the box the desired CoP is clipped to.
      xi_r, xid_r: ``(2,)`` reference ICP and its rate (``com_ref[:2]`` and 0 when standing).

    Returns:
      ``(ldot_des (3,), cop_des (2,), xi (2,))``.
    """
    g = jnp.abs(params.gravity[2])
    z = jnp.maximum(com[2] - params.ground_z, 0.1)
    omega = jnp.sqrt(g / z)
    xi = lip.capture_point(com[:2], comd[:2], omega)
    cop_des = lip.icp_control(xi, xi_r, xid_r, omega, params.k_xi)
    cop_des = jnp.clip(cop_des, *support)
    ldot_xy = mass * g / z * (com[:2] - cop_des)
    ldot_z = mass * (params.kp_z * (params.com_ref[2] - com[2]) - params.kd_z * comd[2])
    return jnp.concatenate([ldot_xy, ldot_z[None]]), cop_des, xi


class Terms(NamedTuple):
    """The rigid-body terms of one tick in the controller's (angular; linear) order.

    Attributes:
      data: the tick's :class:`jaxloco.robot.RobotData`.
      A: ``(6, nv)`` centroidal momentum matrix; Adot_v: ``(6,)``.
      J: ``(3, 6, nv)`` world-aligned Jacobians of ``l_sole``, ``r_sole``, ``pelvis``;
      Jdot_v: ``(3, 6)`` their biases.
      point_J: ``(8, 3, nv)`` linear Jacobians of the contact points (``CORNER_SITES``).
    """

    data: rb.RobotData
    A: jax.Array
    Adot_v: jax.Array
    J: jax.Array
    Jdot_v: jax.Array
    point_J: jax.Array


_TASK_FRAMES = (*FEET, "pelvis")


def _terms(robot: rb.Robot, data: rb.RobotData) -> Terms:
    J = rb.frame_jacobian(robot, data, _TASK_FRAMES)
    Jdv = rb.frame_jacobian_dot_times_v(robot, data, _TASK_FRAMES)
    return Terms(
        data=data,
        A=_ang_lin(rb.ccrba(robot, data)),
        Adot_v=_ang_lin(rb.centroidal_momentum_bias(robot, data)),
        J=_ang_lin(J, axis=1),
        Jdot_v=_ang_lin(Jdv, axis=1),
        point_J=rb.frame_jacobian(robot, data, CORNER_SITES)[:, :3],
    )


@dataclasses.dataclass(frozen=True, eq=False)
class StandingController:
    """Momentum-based standing controller for Atlas (static configuration; protocol of
    :mod:`jaxloco.protocol`).

    Instances compare and hash by identity (a jit static argument is the instance itself).

    Attributes:
      robot: the :class:`jaxloco.robot.Robot`.
      solver: ``"newton"`` (default, condensed only: projected Newton,
        :mod:`jaxloco.qp.box`), ``"jaxloco"`` (:func:`jaxloco.qp.solve`) or
        ``"boxosqp"`` (jaxopt), see :mod:`jaxloco.control.momentum`.
      max_iter: QP iteration cap per tick (Newton steps or ADMM iterations).
      tol: QP tolerance.
      solver_options: extra keyword arguments for the QP solver (a tuple of pairs);
        ``None``: :data:`FAST_QP_OPTIONS` for the condensed ``jaxloco`` solve, else none
        (see :attr:`qp_options`).
      formulation: ``"condensed"`` (default: box QP in ``rho``,
        :func:`~jaxloco.control.momentum.solve_condensed`) or ``"full"`` (the QP over
        ``(vdot, rho)``, :func:`~jaxloco.control.momentum.solve`); same minimiser.
    """

    robot: rb.Robot
    solver: str = "newton"
    max_iter: int = 8
    tol: float = 1e-4
    solver_options: tuple | None = None
    formulation: str = "condensed"

    def __post_init__(self):
        if self.formulation not in FORMULATIONS:
            raise ValueError(f"formulation must be one of {FORMULATIONS}; got {self.formulation!r}")
        condensed = self.formulation == "condensed"
        momentum.check_solver(
            self.solver, momentum.CONDENSED_SOLVERS if condensed else momentum.SOLVERS
        )
        if int(self.max_iter) < 1:
            raise ValueError(f"max_iter must be >= 1; got {self.max_iter}")
        for s in (*_TASK_FRAMES, *CORNER_SITES):
            self.robot.site_id(s)

    @property
    def qp_options(self) -> tuple:
        """The solver options used (``solver_options`` or its default)."""
        if self.solver_options is not None:
            return tuple(self.solver_options)
        fast = self.solver == "jaxloco" and self.formulation == "condensed"
        return FAST_QP_OPTIONS if fast else ()

    @property
    def n_rho(self) -> int:
        """Number of contact-force multipliers (points x rays)."""
        return len(CORNER_SITES) * ct.N_RAYS

    @property
    def actuator_dofs(self) -> np.ndarray:
        """``qvel`` index of each actuator's joint, ``(nu,)``."""
        mj = self.robot.mj_model
        return np.array([mj.jnt_dofadr[mj.actuator_trnid[i, 0]] for i in range(mj.nu)])

    def _upper(self) -> list[int]:
        names = self.robot.joint_names
        return [i for i, n in enumerate(names) if n.startswith(UPPER_BODY_PREFIXES)]

    @property
    def upper_body_dofs(self) -> np.ndarray:
        """``qvel`` indices of the upper-body posture task (back, arms, neck)."""
        return np.array([6 + i for i in self._upper()], dtype=int)

    @property
    def upper_body_qpos(self) -> np.ndarray:
        """``qpos`` indices of the upper-body joints."""
        return np.array([7 + i for i in self._upper()], dtype=int)

    @property
    def ctrl_range(self) -> tuple[np.ndarray, np.ndarray]:
        """Actuator torque limits ``(lo, hi)``, ``(nu,)`` each, N m."""
        lim = np.asarray(self.robot.mj_model.actuator_ctrlrange)
        return lim[:, 0], lim[:, 1]

    def default_params(self, q=None) -> StandingParams:
        """Parameters for standing at ``q`` (default: the ``stand`` keyframe): the CoM and
        pelvis orientation at ``q`` (computed on the host by MuJoCo C) become the
        references, its upper-body angles the nominal posture."""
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
            q_upper_ref=jnp.asarray(q[self.upper_body_qpos], dt),
        )

    def init(self, params: StandingParams, obs: RobotObs) -> ControllerState:
        """Initial controller state: a cold warm start (protocol ``init``)."""
        del params
        dt = jnp.asarray(obs.qvel).dtype
        if self.formulation == "condensed":
            return ControllerState(momentum.init_warm_start_condensed(self.n_rho, self.solver, dt))
        n, m, z = self.robot.nv + self.n_rho, 6, jnp.zeros
        qp0 = momentum.MomentumQP(
            z((n, n), dt), z(n, dt), z((m, n), dt), z(m, dt), z(n, dt), z(n, dt)
        )
        return ControllerState(momentum.init_warm_start(qp0, self.solver))

    def terms(self, obs: RobotObs) -> Terms:
        """The tick's rigid-body terms (one :class:`~jaxloco.robot.RobotData`)."""
        return _terms(self.robot, robot_data(self.robot, obs))

    def build_qp(self, params: StandingParams, terms: Terms):
        """Assemble the momentum QP (3.3.3) for the state of ``terms``.

        Returns:
          ``(qp, aux)`` with the :class:`~jaxloco.control.momentum.MomentumQP` and a dict of
          intermediate quantities (CoM, ICP, contact points and bases, ...).
        """
        robot = self.robot
        nv = robot.nv
        data = terms.data
        q, v = data.qpos, data.qvel
        dt = v.dtype
        mass = jnp.asarray(robot.total_mass, dt)
        com = data.com
        h = terms.A @ v
        k_ang, comd = h[:3], h[3:] / mass

        # --- desired momentum rate (3.15), (3.16) ------------------------------------
        corner_ids = np.array([robot.site_id(s) for s in CORNER_SITES])
        pts = data.site_pos[corner_ids]
        support = support_box(pts, params.contact_active)
        ldot_des, cop_des, xi = desired_momentum_rate(
            params, com, comd, mass, support, params.com_ref[:2], jnp.zeros(2, dt)
        )
        hdot_des = jnp.concatenate([-params.kd_k * k_ang, ldot_des])

        # --- motion tasks (Table 3.1) ------------------------------------------------
        soft = [
            (
                tk.momentum_rate_task(terms.A, terms.Adot_v, hdot_des, tk.LINEAR),
                params.w_linear_momentum,
            ),
            (
                tk.momentum_rate_task(terms.A, terms.Adot_v, hdot_des, tk.ANGULAR),
                params.w_angular_momentum,
            ),
        ]
        for k, site in enumerate(_TASK_FRAMES):
            sid = robot.site_id(site)
            R, p = data.site_R[sid], data.site_pos[sid]
            Jb, bb, twist = tk.body_jacobian(R, terms.J[k], terms.Jdot_v[k], v)
            if site == "pelvis":
                a_des = tk.se3_pd(
                    R,
                    p,
                    twist,
                    params.pelvis_R_ref,
                    p,
                    kp_angular=params.kp_pelvis,
                    kd_angular=params.kd_pelvis,
                )
                task = tk.spatial_acceleration_task(Jb, bb, a_des, tk.ANGULAR)
                soft.append((task, params.w_pelvis))
            else:
                a_des = tk.se3_pd(
                    R,
                    p,
                    twist,
                    R,
                    p,
                    kp_angular=params.kp_foot_ang,
                    kp_linear=params.kp_foot_lin,
                    kd_angular=params.kd_foot_ang,
                    kd_linear=params.kd_foot_lin,
                )
                soft.append((tk.spatial_acceleration_task(Jb, bb, a_des), params.w_foot))
        up_v = self.upper_body_dofs
        vdot_up = tk.joint_pd(
            q[self.upper_body_qpos], v[up_v], params.q_upper_ref, params.kp_joint, params.kd_joint
        )
        soft.append((tk.joint_acceleration_task(nv, up_v, vdot_up), params.w_joint))

        # --- contacts (3.13), (3.14) -------------------------------------------------
        normals = data.site_R[corner_ids][:, :, 2]
        basis = ct.friction_cone_basis(normals, params.mu)  # (8, 4, 3)
        grasp = ct.stacked_grasp_map(pts, com, basis)
        rho_max = ct.rho_max(params.contact_active, params.max_normal_force, params.mu)
        qp = momentum.assemble(
            A=terms.A,
            Adot_v=terms.Adot_v,
            grasp=grasp,
            mass=mass,
            gravity=params.gravity,
            rho_max=rho_max.reshape(-1),
            soft=soft,
            c_vdot=params.c_vdot,
            c_rho=params.c_rho,
        )
        aux = dict(com=com, icp=xi, cop_des=cop_des, pts=pts, basis=basis, ldot_des=ldot_des)
        return qp, aux

    def solve(self, qp, warm):
        """Solve the momentum QP (3.3.3) with this controller's solver and formulation.

        Args:
          qp: the :class:`~jaxloco.control.momentum.MomentumQP` of :meth:`build_qp`.
          warm: the solver's warm start (``ControllerState.warm``).

        Returns:
          ``(x, warm, qinfo)``: the solution ``(vdot, rho)``, the next warm start and a
          :class:`~jaxloco.control.momentum.QPInfo`.
        """
        nv = self.robot.nv
        options = dict(self.qp_options)
        solve = momentum.solve
        if self.formulation == "condensed":
            solve = functools.partial(momentum.solve_condensed, nv=nv)
        elif self.solver == "jaxloco":
            # The contact weights (last) have a diagonal cost decoupled from vdot (3.3.3).
            options.setdefault("diagonal_tail", qp.q.shape[-1] - nv)
        return solve(qp, warm, solver=self.solver, max_iter=self.max_iter, tol=self.tol, **options)

    def torques(self, qp, x, terms: Terms, basis):
        """Actuator torques from the QP solution by inverse dynamics (3.3.4).

        The multipliers are clipped to the QP's box ``[0, rho_max]``, the contact forces
        (3.13) applied at the contact points, and :func:`jaxloco.robot.rnea` evaluated
        with the QP's accelerations.

        Args:
          qp: the solved :class:`~jaxloco.control.momentum.MomentumQP`; x: its solution.
          terms: the tick's :class:`Terms`.
          basis: ``(8, N_RAYS, 3)`` friction-cone bases of the contact points.

        Returns:
          ``(ctrl, forces, vdot, tau_full, saturated)``: ``(nu,)`` torques clipped to
          :attr:`ctrl_range` (zero if any is non-finite), ``(8, 3)`` contact forces,
          ``(nv,)`` accelerations, ``(nv,)`` inverse-dynamics output before clipping
          (floating-base residual first), and whether some torque hit its limit.
        """
        robot = self.robot
        vdot, rho = momentum.split(x, robot.nv)
        rho = jnp.clip(rho, 0.0, qp.ub[robot.nv :])
        forces = ct.contact_forces(basis, rho.reshape(len(CORNER_SITES), ct.N_RAYS))
        wrenches = {
            s: jnp.concatenate([forces[i], jnp.zeros_like(forces[i])])
            for i, s in enumerate(CORNER_SITES)
        }
        # MuJoCo applies the passive joint damping itself: compensate it (3.3.4).
        tau_full = rb.rnea(robot, terms.data, vdot, wrenches) - terms.data.passive
        tau = tau_full[self.actuator_dofs]
        lo, hi = self.ctrl_range
        ctrl = jnp.clip(tau, lo, hi)
        ctrl = jnp.where(jnp.all(jnp.isfinite(ctrl)), ctrl, 0.0)
        return ctrl, forces, vdot, tau_full, jnp.any((tau <= lo) | (tau >= hi))

    def tick(self, params: StandingParams, cstate: ControllerState, obs: RobotObs):
        """:meth:`step` that also returns the QP and intermediate terms.

        Returns:
          ``(cstate, ctrl, info, extras)``; ``extras`` holds ``qp``, ``x`` (QP solution),
          ``terms`` (:class:`Terms`), ``pts``, and ``tau_full`` (``(nv,)`` inverse-dynamics
          output before clipping, floating-base residual first).
        """
        terms = self.terms(obs)
        qp, aux = self.build_qp(params, terms)
        x, warm, qinfo = self.solve(qp, cstate.warm)
        ctrl, forces, vdot, tau_full, saturated = self.torques(qp, x, terms, aux["basis"])
        f_t = jnp.linalg.norm(forces[:, :2], axis=-1)
        info = TickInfo(
            com=aux["com"],
            com_ref=params.com_ref,
            icp=aux["icp"],
            cop=ct.center_of_pressure(aux["pts"], forces),
            cop_des=aux["cop_des"],
            forces=forces,
            tau=ctrl,
            qp=qinfo,
            ldot_des=aux["ldot_des"],
            vdot=vdot,
            saturated=saturated,
            cone_violation=jnp.max(f_t - params.mu * forces[:, 2]),
        )
        extras = dict(qp=qp, x=x, terms=terms, pts=aux["pts"], tau_full=tau_full)
        return ControllerState(warm), ctrl, info, extras

    def step(self, params: StandingParams, cstate: ControllerState, obs: RobotObs):
        """One controller tick (protocol ``step``).

        Args:
          params: :class:`StandingParams` of this world.
          cstate: :class:`ControllerState` from :meth:`init` or the previous tick.
          obs: the world's :class:`~jaxloco.control.obs.RobotObs`.

        Returns:
          ``(cstate, ctrl, info)``: ``ctrl`` the ``(nu,)`` actuator torques (N m),
          ``info`` a :class:`TickInfo`.
        """
        cstate, ctrl, info, _ = self.tick(params, cstate, obs)
        return cstate, ctrl, info
