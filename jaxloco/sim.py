"""Closed-loop batched simulation: a controller driving MJX worlds (thesis 3.5, 3.6).

:func:`simulate` runs ``steps`` control ticks for a batch of worlds: each tick runs MJX's
position and velocity stages (:func:`stages_before_control`), calls the controller
``(params, state, mjx_data) -> (state, ctrl)`` on that data (so it reuses the simulator's
kinematics, mass matrix and bias forces instead of recomputing them), applies the torques
and any scheduled push (an external force on the pelvis), and finishes the MJX step
(:func:`stages_after_control`; the two halves equal ``mjx.step``), one model ``timestep``
(2 ms for Atlas, i.e. 500 Hz control as in the thesis). Ticks are a ``lax.scan``; worlds
are ``vmap``-ped. MuJoCo's JAX implementation (differentiable) is the default;
``impl="warp"`` uses MJX's Warp implementation (faster, not differentiable; needs the
``warp-lang`` package, an optional extra: ``make warp``; CUDA GPU or CPU), and a
controller with ``reuse_data=False``).

Logs are recorded every ``log_every`` ticks on request (:class:`SimLog`); per-world
summaries (falls, CoM error, QP failures, torque saturation, friction-cone violation) are
accumulated every tick regardless (:class:`SimSummary`).

Example::

    from jaxloco import robot as rb, sim
    from jaxloco.control.balance import StandingController
    atlas = rb.load("atlas")
    ctl = StandingController(atlas)
    d0 = sim.initial_data(atlas, batch=16)
    pushes = sim.Disturbances.pulse(force=..., t_start=..., duration=...)  # (16, 3), (16,)...
    out = sim.simulate(atlas, ctl, d0, steps=1000, disturbances=pushes, log_every=10)
"""

from __future__ import annotations

import importlib.util
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from mujoco import mjx

from jaxloco import robot as rb

IMPLS = ("jax", "warp")

FALL_PELVIS_Z = 0.55
"""A world has fallen once its pelvis is below this height (m); standing it is ~0.85 m."""


class Disturbances(NamedTuple):
    """A push per world: a constant world-frame force on the pelvis during a window.

    Attributes:
      force: ``(B, 3)`` N.
      t_start: ``(B,)`` s.
      duration: ``(B,)`` s.
    """

    force: jax.Array
    t_start: jax.Array
    duration: jax.Array

    @classmethod
    def pulse(cls, force, t_start, duration) -> Disturbances:
        """Build pushes, validating shapes: ``force (B, 3)``, ``t_start``/``duration (B,)``."""
        force = jnp.atleast_2d(jnp.asarray(force))
        if force.ndim != 2 or force.shape[-1] != 3:
            raise ValueError(f"force must have shape (B, 3); got {tuple(force.shape)}")
        b = force.shape[0]
        t_start = jnp.broadcast_to(jnp.asarray(t_start, force.dtype), (b,))
        duration = jnp.broadcast_to(jnp.asarray(duration, force.dtype), (b,))
        for name, x in (("force", force), ("t_start", t_start), ("duration", duration)):
            if not bool(jnp.all(jnp.isfinite(x))):
                raise ValueError(f"{name} must be finite")
        if bool(jnp.any(duration < 0)):
            raise ValueError("duration must be >= 0")
        return cls(force, t_start, duration)

    def impulse(self) -> jax.Array:
        """``(B,)`` impulse magnitude ``|F| D``, N s."""
        return jnp.linalg.norm(self.force, axis=-1) * self.duration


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


class SimResult(NamedTuple):
    """Output of :func:`simulate`: final data and controller state, summary, log."""

    data: mjx.Data
    controller_state: Any
    summary: SimSummary
    log: SimLog | None


def initial_data(robot: rb.Robot, batch: int, q=None, v=None, model: mjx.Model | None = None):
    """``batch`` copies of an ``mjx.Data`` at ``q`` (default: the ``stand`` keyframe) and
    ``v`` (default 0), after forward dynamics.

    For the robot's own (JAX) model the forward pass runs in MuJoCo C and is converted by
    ``mjx.put_data`` (milliseconds; an eager ``mjx.forward`` takes minutes on a small
    CPU); otherwise a jitted ``mjx.forward``."""
    if batch < 1:
        raise ValueError(f"batch must be >= 1; got {batch}")
    q = robot.keyframes["stand"] if q is None else q
    if model is None or model is robot.model:
        import mujoco

        mj = robot.mj_model
        dc = mujoco.MjData(mj)
        dc.qpos[:] = np.asarray(q, float)
        if v is not None:
            dc.qvel[:] = np.asarray(v, float)
        mujoco.mj_forward(mj, dc)
        d = mjx.put_data(mj, dc, impl="jax")
    elif model.impl == mjx.Impl.WARP:
        return _warp_initial_data(robot, model, batch, q, v)
    else:
        d = mjx.make_data(model).replace(qpos=jnp.asarray(q))
        if v is not None:
            d = d.replace(qvel=jnp.asarray(v))
        d = jax.jit(mjx.forward)(model, d)
    return jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (batch, *x.shape)), d)


# Warp buffers are shared by all worlds: contacts across the batch, constraint rows per world.
WARP_CONTACTS_PER_WORLD = 16
WARP_NJMAX = 128


def _warp_initial_data(robot, model, batch, q, v):
    qvel = np.zeros((batch, robot.nv)) if v is None else np.broadcast_to(v, (batch, robot.nv))
    return warp_data(robot.mj_model, model, q, qvel)


def warp_data(
    mj_model,
    model: mjx.Model,
    qpos,
    qvel,
    *,
    contacts_per_world: int = WARP_CONTACTS_PER_WORLD,
    njmax: int = WARP_NJMAX,
) -> mjx.Data:
    """Batched data for MJX's Warp implementation at one ``qpos`` and per-world ``qvel``
    ``(B, nv)``, after forward dynamics: a vmapped ``mjx.forward`` of one template, so the
    buffers MuJoCo Warp shares across worlds (contacts) keep their unbatched shapes."""
    qvel = jnp.asarray(qvel)
    template = mjx.make_data(
        mj_model, impl="warp", naconmax=contacts_per_world * qvel.shape[0], njmax=njmax
    )
    qpos = jnp.asarray(qpos, template.qpos.dtype)

    def one(v):
        return mjx.forward(model, template.replace(qpos=qpos, qvel=v.astype(template.qvel.dtype)))

    return jax.jit(jax.vmap(one))(qvel)


def sim_model(robot: rb.Robot, impl: str = "jax") -> mjx.Model:
    """The simulation model for an implementation (``"jax"``: the robot's own)."""
    if impl not in IMPLS:
        raise ValueError(f"impl must be one of {IMPLS}; got {impl!r}")
    if impl == "jax":
        return robot.model
    if importlib.util.find_spec("warp") is None:
        raise ValueError(
            "impl='warp' needs the warp-lang package (MJX bundles MuJoCo Warp but not Warp "
            "itself; `make warp`), which is not installed; use impl='jax'"
        )
    return warp_model(robot.mj_model)


def warp_model(mj_model) -> mjx.Model:
    """``mjx.put_model(mj_model, impl="warp")`` without Warp's per-step notice that the
    solver used all its iterations (models here run few by design, 500 Hz); the contact and
    constraint buffer overflow warnings stay on."""
    from mujoco.mjx.third_party.mujoco_warp._src.types import OverflowType

    m = mjx.put_model(mj_model, impl="warp")
    opt = m.opt._impl
    quiet = int(opt.warn_overflow) & ~int(OverflowType.ITERATIONS)
    return m.replace(opt=m.opt.replace(_impl=opt.replace(warn_overflow=quiet)))


def batch_params(params, batch: int):
    """Broadcast one world's controller parameters to ``batch`` worlds."""
    return jax.tree_util.tree_map(
        lambda x: jnp.broadcast_to(jnp.asarray(x), (batch, *jnp.shape(x))), params
    )


def _pelvis_body(robot: rb.Robot) -> int:
    return int(robot.mj_model.site_bodyid[robot.site_id("pelvis")])


def stages_before_control(m: mjx.Model, d: mjx.Data) -> mjx.Data:
    """The first half of ``mjx.step``: position and velocity stages (kinematics, CoM,
    inertias, mass matrix and its factor, collision, constraints, velocities, passive and
    bias forces). Nothing here depends on ``ctrl`` or ``xfrc_applied``, so a controller
    can read these quantities before choosing its torques."""
    d = mjx.fwd_position(m, d)
    d = mjx.sensor_pos(m, d)
    d = mjx.fwd_velocity(m, d)
    return mjx.sensor_vel(m, d)


def stages_after_control(m: mjx.Model, d: mjx.Data) -> mjx.Data:
    """The rest of ``mjx.step`` after :func:`stages_before_control`: actuation, smooth
    acceleration, the constraint solver and the integrator. The two together equal
    ``mjx.step(m, d)`` (the tests check it)."""
    d = mjx.fwd_actuation(m, d)
    d = mjx.fwd_acceleration(m, d)
    if d._impl.efc_J.size == 0:
        d = d.replace(qacc=d.qacc_smooth)
    else:
        d = mjx.solve(m, d)
        d = mjx.sensor_acc(m, d)
    integrator = m.opt.integrator
    if integrator == mjx.IntegratorType.EULER:
        return mjx.euler(m, d)
    if integrator == mjx.IntegratorType.RK4:
        return mjx.rungekutta4(m, d)
    if integrator == mjx.IntegratorType.IMPLICITFAST:
        return mjx.implicit(m, d)
    raise NotImplementedError(f"integrator {integrator} not implemented")


def _tick_fn(robot, controller, model, pelvis, split: bool):
    def tick(carry, _):
        params, cstate, d, push, summ = carry
        if split:  # one kinematics pass per tick, shared by the controller and MJX
            d = stages_before_control(model, d)
        cstate, ctrl = controller(params, cstate, d)
        t = d.time
        on = (t >= push.t_start) & (t < push.t_start + push.duration)
        xfrc = d.xfrc_applied.at[pelvis, :3].set(jnp.where(on, push.force, 0.0))
        d = d.replace(ctrl=ctrl.astype(d.ctrl.dtype), xfrc_applied=xfrc)
        d = stages_after_control(model, d) if split else mjx.step(model, d)
        info = cstate.info
        f = info.forces
        ft = jnp.linalg.norm(f[:, :2], axis=-1)
        cone = jnp.max(ft - params.mu * f[:, 2])
        err = jnp.linalg.norm(info.com - params.com_ref)
        summ = SimSummary(
            fell=summ.fell | (d.qpos[2] < FALL_PELVIS_Z),
            max_com_error=jnp.maximum(summ.max_com_error, err),
            qp_nonconverged=summ.qp_nonconverged + (~info.qp.converged).astype(jnp.int32),
            qp_max_iterations=jnp.maximum(summ.qp_max_iterations, info.qp.iterations),
            max_centroidal_residual=jnp.maximum(
                summ.max_centroidal_residual, info.qp.centroidal_residual
            ),
            saturated_ticks=summ.saturated_ticks + info.saturated.astype(jnp.int32),
            max_cone_violation=jnp.maximum(summ.max_cone_violation, cone),
            min_normal_force=jnp.minimum(summ.min_normal_force, jnp.sum(f[:, 2])),
        )
        return (params, cstate, d, push, summ), None

    return tick


def _log_entry(cstate, d) -> SimLog:
    i = cstate.info
    return SimLog(
        time=d.time,
        com=i.com,
        icp=i.icp,
        cop=i.cop,
        cop_des=i.cop_des,
        forces=i.forces,
        tau=i.tau,
        qp_status=i.qp.status,
        qp_iterations=i.qp.iterations,
        pelvis_z=d.qpos[2],
        qpos=d.qpos,
    )


class Simulator:
    """The jitted, batched closed loop ``(params, initial_data, disturbances) -> SimResult``.

    Compiled executables are kept per input signature (shapes, dtypes, tree structure), so
    ahead-of-time :meth:`compile` (to time compilation separately) and later calls share
    one compilation.
    """

    def __init__(self, fn):
        self._fn = fn
        self._compiled: dict = {}

    @staticmethod
    def _key(args):
        leaves, tree = jax.tree_util.tree_flatten(args)
        return tree, tuple((jnp.shape(x), jnp.result_type(x)) for x in leaves)

    def compile(self, params, data, disturbances):
        """Compile for these inputs (no-op if already compiled); returns the executable."""
        key = self._key((params, data, disturbances))
        if key not in self._compiled:
            self._compiled[key] = self._fn.lower(params, data, disturbances).compile()
        return self._compiled[key]

    def __call__(self, params, data, disturbances) -> SimResult:
        return self.compile(params, data, disturbances)(params, data, disturbances)


def make_simulator(robot, controller, steps: int, *, impl: str = "jax", log_every: int = 0):
    """The :class:`Simulator` that :func:`simulate` uses, cached per robot, controller
    (by equality), impl, steps and log_every."""
    return _rollout(robot, controller, impl, int(steps), int(log_every))


_CACHE: dict = {}


def _rollout(robot, controller, impl: str, steps: int, log_every: int) -> Simulator:
    key = (id(robot), controller, impl, steps, log_every)
    if key not in _CACHE:
        # Keep the robot alive with the entry so its id stays unique.
        fn = _build_rollout(robot, controller, impl, steps, log_every)
        _CACHE[key] = (robot, Simulator(fn))
    return _CACHE[key][1]


def _build_rollout(robot, controller, impl: str, steps: int, log_every: int):
    split = impl == "jax"
    if not split and getattr(controller, "reuse_data", False):
        raise ValueError(f"impl={impl!r} needs a controller with reuse_data=False")
    model = sim_model(robot, impl)
    pelvis = _pelvis_body(robot)
    tick = _tick_fn(robot, controller, model, pelvis, split)

    def one_world(params, d, push):
        cstate = controller.init(params, d)
        dt = d.qvel.dtype
        summ = SimSummary(
            fell=jnp.bool_(False),
            max_com_error=jnp.zeros((), dt),
            qp_nonconverged=jnp.int32(0),
            qp_max_iterations=jnp.int32(0),
            max_centroidal_residual=jnp.zeros((), dt),
            saturated_ticks=jnp.int32(0),
            max_cone_violation=jnp.asarray(-jnp.inf, dt),
            min_normal_force=jnp.asarray(jnp.inf, dt),
        )
        carry = (params, cstate, d, push, summ)
        if log_every == 0:
            carry, _ = jax.lax.scan(tick, carry, None, length=steps)
            log = None
        else:

            def block(carry, _):
                carry, _ = jax.lax.scan(tick, carry, None, length=log_every)
                return carry, _log_entry(carry[1], carry[2])

            carry, log = jax.lax.scan(block, carry, None, length=steps // log_every)
        _, cstate, d, _, summ = carry
        return SimResult(d, cstate, summ, log)

    return jax.jit(jax.vmap(one_world))


def simulate(
    robot: rb.Robot,
    controller,
    initial_data: mjx.Data,
    steps: int,
    disturbances: Disturbances | None = None,
    *,
    params=None,
    impl: str = "jax",
    log_every: int = 0,
) -> SimResult:
    """Simulate a batch of worlds in closed loop with ``controller``.

    Args:
      robot: the robot (its MJX model is simulated, and used by the controller).
      controller: a callable ``(params, state, mjx_data) -> (state, ctrl)`` with methods
        ``init(params, data) -> state`` and ``default_params() -> params`` (e.g.
        :class:`jaxloco.control.balance.StandingController`); its state must expose
        ``state.info`` (:class:`jaxloco.control.balance.TickInfo`) for logging.
      initial_data: ``mjx.Data`` with a leading batch axis ``(B, ...)``
        (see :func:`initial_data`).
      steps: number of control ticks (= MJX steps).
      disturbances: optional :class:`Disturbances` with batch ``B`` (pelvis pushes).
      params: controller parameters with a leading batch axis ``B`` (default: the
        controller's defaults for every world, see :func:`batch_params`).
      impl: ``"jax"`` (default, differentiable) or ``"warp"`` (needs ``warp-lang``;
        then ``initial_data`` comes from :func:`initial_data` with
        ``model=sim_model(robot, "warp")``).
      log_every: record a :class:`SimLog` entry every this many ticks (0: no log);
        must divide ``steps``.

    Returns:
      :class:`SimResult` with batch axis ``B`` on every field.
    """
    steps = int(steps)
    log_every = int(log_every)
    if steps < 1:
        raise ValueError(f"steps must be >= 1; got {steps}")
    if log_every < 0 or (log_every and steps % log_every):
        raise ValueError(f"log_every must be >= 0 and divide steps={steps}; got {log_every}")
    if initial_data.qpos.ndim != 2:
        raise ValueError(
            f"initial_data must carry a batch axis, qpos (B, nq); got {initial_data.qpos.shape}"
        )
    if (type(initial_data._impl).__name__ == "DataWarp") != (impl == "warp"):
        raise ValueError(
            f"initial_data does not match impl={impl!r}: build it with "
            "initial_data(robot, B, model=sim_model(robot, impl))"
        )
    batch = initial_data.qpos.shape[0]
    dt = initial_data.qvel.dtype
    if disturbances is None:
        disturbances = Disturbances(
            jnp.zeros((batch, 3), dt), jnp.zeros((batch,), dt), jnp.zeros((batch,), dt)
        )
    if disturbances.force.shape != (batch, 3):
        raise ValueError(
            f"disturbances.force must have shape ({batch}, 3); got {disturbances.force.shape}"
        )
    if params is None:
        params = batch_params(controller.default_params(), batch)
    leaves = jax.tree_util.tree_leaves(params)
    if any(jnp.shape(x)[:1] != (batch,) for x in leaves):
        raise ValueError(f"params must have a leading batch axis of size {batch}")
    fn = _rollout(robot, controller, impl, steps, log_every)
    disturbances = Disturbances(*(jnp.asarray(x, dt) for x in disturbances))
    return fn(params, initial_data, disturbances)
