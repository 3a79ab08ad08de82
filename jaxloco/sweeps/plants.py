"""VHIP plants (pure JAX and MJX), laws and the outcome monitor of the sweeps (thesis ch. 4).

Built on :mod:`jaxloco.rollout` (docs/protocol.md). The factories are cached on their
arguments, so the plants, controllers and monitors they return are the same objects on every
call (static arguments of the jitted engine: no recompilation between sweeps).
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp

from jaxloco import vhip
from jaxloco._paths import MODELS_DIR
from jaxloco.rollout.engine import Monitor, Plant
from jaxloco.rollout.mjx import mjx_plant

VHIP_XML = MODELS_DIR / "vhip.xml"
LIP_XML = MODELS_DIR / "lip.xml"

# MJX VHIP integration defaults: RK4, 1 ms, one physics step per control step (the choice
# that holds >= 99.9 % off-boundary agreement; see docs/sweeps.md).
MJX_TIMESTEP = 1e-3
MJX_SUBSTEPS = 1
JAX_DT = 0.01  # fictitious-time step of the Sundman RK4, as in vhip.simulate

# LIP N-step sweeps (sagittal plane, foot at the origin): CoP disc radius, maximum step
# length, minimum step time, settling time after the last possible step.
LIP_R_FOOT = 0.05
LIP_L_MAX = 0.6
LIP_DT_STEP = 0.3
LIP_SETTLE = 2.0
LIP_MJX_TIMESTEP = 2e-3


class VhipParams(NamedTuple):
    """Parameters of a VHIP rollout; every leaf is a scalar or per world ``(B,)``.

    Attributes:
      z_f: desired final CoM height [m].
      g: gravity magnitude [m/s^2] (per world in MJX through ``opt.gravity``).
      max_leg_force: leg-force limit in units of ``m g`` (``inf``: none); saturates ``u``.
      max_leg_length: kinematic limit on ``|c|`` [m] (``inf``: none); exceeding it is a fall.
      clipped: which controller :func:`vhip_switch_controller` runs (True: (4.22), False:
        (4.20)); traced, so one compiled program serves both.
    """

    z_f: jax.Array | float = 1.0
    g: jax.Array | float = vhip.G
    max_leg_force: jax.Array | float = float("inf")
    max_leg_length: jax.Array | float = float("inf")
    clipped: jax.Array | bool = True


def vhip_params(
    z_f=1.0, g=vhip.G, max_leg_force=None, max_leg_length=None, clipped=True, dtype=jnp.float32
) -> VhipParams:
    """A :class:`VhipParams` of arrays (``None`` limits become ``inf``)."""
    inf = float("inf")
    return VhipParams(
        jnp.asarray(z_f, dtype),
        jnp.asarray(g, dtype),
        jnp.asarray(inf if max_leg_force is None else max_leg_force, dtype),
        jnp.asarray(inf if max_leg_length is None else max_leg_length, dtype),
        jnp.asarray(clipped, bool),
    )


# ------------------------------------------------------------------------------ controllers


@functools.cache
def vhip_controller(name: str):
    """``(params, x) -> u``: (4.22) for ``"clipped"``, (4.20) for ``"orbital_energy"``.

    The leg-force limit ``params.max_leg_force`` saturates ``u |c| <= max_leg_force g``.
    """
    if name not in ("clipped", "orbital_energy"):
        raise ValueError(f"controller must be 'clipped' or 'orbital_energy'; got {name!r}")

    def controller(params, x):
        return vhip.closed_loop_control(x, params.z_f, params.g, name, params.max_leg_force)

    controller.__name__ = f"vhip_{name}"
    return controller


def vhip_switch_controller(params, x):
    """``(params, x) -> u``: (4.22) where ``params.clipped`` else (4.20), saturated like
    :func:`vhip_controller` (one compiled program for both controllers)."""
    args = (x, params.z_f, params.g)
    return jnp.where(
        params.clipped,
        vhip.closed_loop_control(*args, "clipped", params.max_leg_force),
        vhip.closed_loop_control(*args, "orbital_energy", params.max_leg_force),
    )


# ----------------------------------------------------------------------------------- plants


def vhip_jax_plant(dt: float = JAX_DT) -> Plant:
    """Pure-JAX VHIP plant: :func:`jaxloco.vhip.plant`, the Sundman RK4 of :func:`vhip.simulate`.

    One :func:`jaxloco.vhip.sundman_rk4_step` per step (the law is evaluated at every RK4
    stage); steps are truncated so the physical time lands on the horizon. State: ``(x, t)``.
    """
    return vhip.plant(float(dt))


def _load(path, timestep, integrator):
    # mujoco is imported when a MuJoCo model is loaded (the pure-JAX sweeps do not need it).
    import mujoco

    m = mujoco.MjModel.from_xml_path(str(path))
    if timestep is not None:
        m.opt.timestep = float(timestep)
    if integrator is not None:
        m.opt.integrator = getattr(mujoco.mjtIntegrator, f"mjINT_{integrator.upper()}")
    return m


def load_mj_model(name: str, timestep: float | None = None, integrator: str | None = None):
    """``mujoco.MjModel`` of ``models/<name>.xml`` (``"vhip"`` or ``"lip"``) with overrides."""
    paths = {"vhip": VHIP_XML, "lip": LIP_XML}
    if name not in paths:
        raise ValueError(f"model must be one of {sorted(paths)}; got {name!r}")
    return _load(paths[name], timestep, integrator)


def gravity_model(params, mx):
    """``mx`` with gravity ``(0, 0, -params.g)`` (per world through ``opt.gravity``)."""
    zero = jnp.zeros_like(params.g)
    return mx.replace(opt=mx.opt.replace(gravity=jnp.stack([zero, zero, -params.g])))


@functools.cache
def vhip_mjx_plant(
    timestep: float = MJX_TIMESTEP, substeps: int = MJX_SUBSTEPS, integrator: str = "rk4"
) -> Plant:
    """MJX VHIP plant on ``models/vhip.xml``: ``ctrl = u`` held over the control period.

    The actuator's affine gain makes the leg force ``m |c| u`` along the leg at every
    integrator stage, so the force on the CoM is ``m c u`` (4.2). Gravity per world comes
    from ``params.g`` through ``opt.gravity``.
    """
    mj = load_mj_model("vhip", timestep, integrator)

    def apply_action(params, d, u):
        return d.replace(ctrl=jnp.reshape(u, (1,)).astype(d.ctrl.dtype))

    def observe(params, d):
        return jnp.concatenate([d.qpos, d.qvel])

    def reset(params, d, x0):
        return d.replace(qpos=x0[:2].astype(d.qpos.dtype), qvel=x0[2:].astype(d.qvel.dtype))

    return mjx_plant(
        mj,
        substeps=substeps,
        apply_action=apply_action,
        observe=observe,
        reset=reset,
        model_for=gravity_model,
    )


def vhip_plant(backend: str, dt: float | None = None, substeps: int | None = None) -> Plant:
    """The VHIP plant of a back end: ``"jax"`` (Sundman RK4, ``dt`` fictitious) or ``"mjx"``."""
    if backend == "jax":
        return vhip_jax_plant(JAX_DT if dt is None else float(dt))
    if backend == "mjx":
        return vhip_mjx_plant(
            MJX_TIMESTEP if dt is None else float(dt),
            MJX_SUBSTEPS if substeps is None else int(substeps),
        )
    raise ValueError(f"backend must be 'jax' or 'mjx'; got {backend!r}")


# ---------------------------------------------------------------------------------- monitor


@functools.cache
def vhip_monitor(tolerance: vhip.BalanceTolerance = vhip.DEFAULT_TOLERANCE) -> Monitor:
    """:func:`jaxloco.vhip.monitor` (the outcomes of :func:`vhip.simulate`) plus the time to
    converge, one number per world (a table row).

    Balanced: the horizon was reached without falling (``c_z <= 0``, ``|c_x| > 100 z_f``, a
    non-finite state, or ``|c| > max_leg_length``), without pulling (``min u >= -pull g /
    z_f``), and :func:`vhip.is_balanced` holds at the end; undecided: it neither fell nor
    pulled but had not settled by the horizon (or the step budget). Outcomes per world:
    ``balanced``, ``undecided``, ``fell``, ``pulled``, ``finished``, ``time``,
    ``time_to_converge`` (the last time the state was outside the tolerance box; ``inf``
    unless balanced), ``peak_leg_force`` (units of ``m g``), ``min_c_z``, ``max_c_z``,
    ``min_u``, ``max_leg_length``, ``steps``.
    """
    base = vhip.monitor(tolerance)

    def outside(params, x):
        return ~vhip.is_balanced(x, params.z_f, tolerance)

    def init(params, x):
        t_out = jnp.where(outside(params, x), 0.0, -jnp.inf).astype(x.dtype)
        return base.init(params, x), t_out

    def update(params, carry, x, u, info, t, active):
        m, t_out = carry
        m, ok = base.update(params, m, x, u, info, t, active)
        t_out = jnp.where(active & ok & outside(params, x), t, t_out)
        return (m, t_out), ok

    def stopped(params, carry):
        return base.stopped(params, carry[0])

    def finalize(params, carry, x, t, duration):
        m, t_out = carry
        out = base.finalize(params, m, x, t, duration)
        del out["final_state"]  # not one number per world
        converged = jnp.maximum(t_out, 0.0)
        out["time_to_converge"] = jnp.where(out["balanced"], converged, jnp.inf)
        return out

    return Monitor(init, update, stopped, finalize)
