"""LIP N-step capturability sweeps: MJX stepping plant, greedy stepping law (thesis 2.5).

The sagittal LIP of ``models/lip.xml`` (foot point at the origin at t = 0) is compared with
the closed form of :func:`jaxloco.lip.is_n_step_capturable` (``|xi - foot| <= d_N``, Koolen et
al. 2012). Back ends: ``"jax"`` runs :func:`jaxloco.lip.simulate_stepping` (pure-JAX brute
force, greedy strategy); ``"mjx"`` runs the same greedy strategy as a feedback controller on
the MuJoCo model: CoP (the mocap foot point) at the point of the foot disc nearest the ICP,
a step of at most ``l_max`` toward the ICP every ``dt_step`` seconds, at most N steps, and
the CoP on the ICP once the ICP is inside the disc (the CoM then comes to rest).
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp

from jaxloco import lip
from jaxloco.rollout.engine import Monitor, Plant, batched
from jaxloco.sweeps import plants
from jaxloco.sweeps.boundary import near_boundary, perturbations
from jaxloco.sweeps.plot import scatter
from jaxloco.sweeps.runner import run_box_sweep
from jaxloco.sweeps.sampling import check_samples, make_sampler, parse_box

LIP_STATE = ("c_x", "cd_x")
BACKENDS = ("jax", "mjx")
MAX_DT = 0.05  # largest MJX timestep accepted [s] (the LIP time scale 1 / omega is ~0.3 s)
DEFAULT_LIP_BOX = "c_x=-0.5:0.5,cd_x=-2:2"

# Height servo of the leg force (on top of u = g / c_z, which alone keeps cdd_z = 0).
_KP, _KD = 25.0, 10.0
_STEP_EPS = 1e-4  # a step is due when the stance time reaches dt_step - _STEP_EPS [s]
# End-state tolerances of "captured" in MJX: CoM at rest over the foot disc.
_TOL_X, _TOL_Z, _TOL_V = 0.01, 0.01, 0.05
_JAX_SUBSTEPS = 32  # RK4 steps per stance in lip.simulate_stepping


class LipParams(NamedTuple):
    """LIP sweep parameters (scalars or per world).

    Attributes:
      z0: CoM height [m]; g: gravity [m/s^2]; r_foot: CoP disc radius [m]; l_max: maximum
      step length [m]; dt_step: minimum step time [s]; n_steps: N (float); tol: capture
      tolerance on the ICP-to-foot distance [m].
    """

    z0: jax.Array
    g: jax.Array
    r_foot: jax.Array
    l_max: jax.Array
    dt_step: jax.Array
    n_steps: jax.Array
    tol: jax.Array


def lip_params(z0, g, r_foot, l_max, dt_step, n_steps, tol=0.0, dtype=jnp.float32) -> LipParams:
    """A :class:`LipParams` of arrays."""
    return LipParams(
        *(jnp.asarray(v, dtype) for v in (z0, g, r_foot, l_max, dt_step, n_steps, tol))
    )


def _omega(p):
    return jnp.sqrt(p.g / p.z0)


def lip_controller(params: LipParams, obs):
    """Greedy N-step capture as feedback: ``obs = (c_x, c_z, cd_x, cd_z, foot, t_stance, n)``.

    Returns ``(u, cop_x, step, new_foot)``: leg-force multiplier (``u = (g + servo) / c_z``,
    the LIP's constant height), CoP, whether a step is taken now and where the foot goes.
    """
    c_x, c_z, cd_x, cd_z, foot, t_stance, n = (obs[i] for i in range(7))
    xi = c_x + cd_x / _omega(params)
    v = xi - foot
    captured = jnp.abs(v) <= params.r_foot + params.tol
    step = (~captured) & (t_stance >= params.dt_step - _STEP_EPS) & (n < params.n_steps)
    new_foot = foot + jnp.clip(v, -params.l_max, params.l_max)
    f = jnp.where(step, new_foot, foot)
    cop = f + jnp.clip(xi - f, -params.r_foot, params.r_foot)
    u = (params.g + _KP * (params.z0 - c_z) - _KD * cd_z) / jnp.maximum(c_z, 1e-3)
    return jnp.stack([u, cop, step.astype(u.dtype), new_foot])


@functools.cache
def lip_mjx_plant(timestep: float = plants.LIP_MJX_TIMESTEP, substeps: int = 1) -> Plant:
    """MJX plant of ``models/lip.xml`` with the stance foot, stance time and step count.

    State ``(data, k, foot, t_stance, n_taken)``; the action of :func:`lip_controller` moves
    the foot (instantaneous step) and writes ``mocap_pos`` (CoP) and ``ctrl`` (u).
    """
    # mujoco.mjx is an optional heavy import: loaded when an MJX plant is built.
    from mujoco import mjx

    mj = plants.load_mj_model("lip", timestep, "rk4")
    m = mjx.put_model(mj)
    d0 = mjx.make_data(mj)
    period = float(timestep) * int(substeps)

    def init(params, x0):
        dt = d0.qpos.dtype
        d = d0.replace(
            qpos=jnp.stack([x0[0], params.z0]).astype(dt),
            qvel=jnp.stack([x0[1], jnp.zeros_like(x0[1])]).astype(dt),
            mocap_pos=jnp.zeros((1, 3), dt),
        )
        z = jnp.zeros((), dt)
        return d, jnp.zeros((), jnp.int32), z, z, z

    def observe(params, s):
        d, _, foot, t_stance, n = s
        return jnp.stack([d.qpos[0], d.qpos[1], d.qvel[0], d.qvel[1], foot, t_stance, n])

    def step(params, s, a, feedback, duration):
        del feedback, duration
        d, k, foot, t_stance, n = s
        stepped = a[2] > 0.5
        foot = jnp.where(stepped, a[3], foot)
        t_stance = jnp.where(stepped, 0.0, t_stance)
        n = n + stepped.astype(n.dtype)
        zero = jnp.zeros_like(a[1])
        d = d.replace(
            ctrl=a[:1].astype(d.ctrl.dtype),
            mocap_pos=jnp.stack([a[1], zero, zero])[None].astype(d.mocap_pos.dtype),
        )
        mw = plants.gravity_model(params, m)
        for _ in range(substeps):
            d = mjx.step(mw, d)
        return d, k + 1, foot, t_stance + period, n

    def time(s):
        return s[1].astype(s[2].dtype) * period

    def n_steps(duration):
        return int(round(duration / period))

    return Plant(init, step, observe, time, n_steps)


@functools.cache
def lip_monitor() -> Monitor:
    """Outcomes of an MJX LIP rollout: ``balanced`` (captured: at rest over the stance foot
    disc at the horizon, at most N steps), ``steps_taken``, ``icp_offset`` (final
    ``|xi - foot|``), ``fell`` (escaped ``10 z0`` from the foot or non-finite)."""

    def init(params, obs):
        return jnp.zeros((), bool)

    def update(params, fell, obs, command, info, t, active):
        del command, info
        bad = ~jnp.all(jnp.isfinite(obs)) | (jnp.abs(obs[0] - obs[4]) > 10.0 * params.z0)
        bad |= obs[1] <= 0.0
        return fell | (active & bad), ~bad

    def stopped(params, fell):
        return fell

    def finalize(params, fell, obs, t, duration):
        c_x, c_z, cd_x, _, foot, _, n = (obs[i] for i in range(7))
        xi = c_x + cd_x / _omega(params)
        at_rest = (
            (jnp.abs(c_x - foot) <= params.r_foot + _TOL_X)
            & (jnp.abs(c_z - params.z0) <= _TOL_Z)
            & (jnp.abs(cd_x) <= _TOL_V)
        )
        finished = (t >= duration * (1.0 - 1e-6)) & ~fell
        return {
            "balanced": finished & at_rest & (n <= params.n_steps),
            "steps_taken": n.astype(jnp.int32),
            "icp_offset": jnp.abs(xi - foot),
            "fell": fell,
        }

    return Monitor(init, update, stopped, finalize)


def lip_duration(n_steps: int, dt_step: float, settle: float) -> float:
    """Horizon of an MJX LIP rollout: N stances plus a settling time [s]."""
    return n_steps * dt_step + settle


@dataclasses.dataclass(frozen=True)
class LipChunk:
    """The chunk program of a LIP sweep: ``(LipParams, x0 (C, 2) = (c_x, cd_x)) -> dict`` with
    ``balanced``, ``closed_form``, ``near_boundary`` and back-end outcomes (a value object,
    like :class:`jaxloco.sweeps.VhipChunk`).

    Attributes:
      backend: ``"jax"`` (:func:`jaxloco.lip.simulate_stepping`) or ``"mjx"``.
      n_steps: N; dt, substeps: MJX integration; duration: MJX horizon [s].
      free: which sampled coordinates vary; margin: near-boundary margin (natural units).
    """

    backend: str
    n_steps: int
    dt: float | None
    substeps: int | None
    duration: float
    free: tuple[bool, ...]
    margin: float

    def __post_init__(self):
        # Build the (cached) MJX plant now, outside any trace (see VhipChunk).
        if self.backend == "mjx":
            self._plant()

    @property
    def steps_per_rollout(self) -> int:
        """Integration steps per rollout (for steps/s)."""
        if self.backend == "jax":
            return self.n_steps * _JAX_SUBSTEPS
        return self._plant().n_steps(self.duration) * (self.substeps or 1)

    def _plant(self) -> Plant:
        return lip_mjx_plant(plants.LIP_MJX_TIMESTEP if self.dt is None else float(self.dt),
                             self.substeps or 1)  # fmt: skip

    def _simulate(self, params, x0):
        if self.backend == "mjx":
            run = batched(self._plant(), lip_controller, lip_monitor(), self.duration)
            return dict(run(params, x0).outcomes)
        zero = jnp.zeros_like(x0[:, :1])
        r = lip.simulate_stepping(
            jnp.concatenate([x0[:, :1], zero], -1),
            jnp.concatenate([x0[:, 1:], zero], -1),
            jnp.zeros_like(x0),
            self.n_steps,
            params.r_foot,
            params.l_max,
            params.dt_step,
            _omega(params),
            n_substeps=_JAX_SUBSTEPS,
            tol=params.tol,
        )
        return {
            "balanced": r.captured,
            "steps_taken": r.n_steps_taken,
            "icp_offset": jnp.linalg.norm(r.xi - r.foot, axis=-1),
        }

    def __call__(self, params, x0):
        out = self._simulate(params, x0)
        w = _omega(params)
        n = float(self.n_steps)

        def classify(x):
            zero = jnp.zeros_like(x[:, :1])
            return lip.is_n_step_capturable(
                jnp.concatenate([x[:, :1], zero], -1),
                jnp.concatenate([x[:, 1:], zero], -1),
                jnp.zeros((x.shape[0], 2), x.dtype),
                n,
                params.r_foot,
                params.l_max,
                params.dt_step,
                w,
            )

        dirs = jnp.asarray(perturbations(self.free))
        scale = self.margin * jnp.stack([params.z0, jnp.sqrt(params.g * params.z0)])
        out["closed_form"] = classify(x0)
        out["near_boundary"] = near_boundary(classify, x0, dirs * scale)
        out["x0"] = x0
        return out


def lip_chunk_fn(
    backend: str,
    n_steps: int,
    dt: float | None,
    substeps: int | None,
    duration: float,
    free: tuple[bool, ...],
    margin: float,
) -> LipChunk:
    """The :class:`LipChunk` of a sweep."""
    if backend not in BACKENDS:
        raise ValueError(f"backend must be 'jax' or 'mjx'; got {backend!r}")
    return LipChunk(backend, int(n_steps), dt, substeps, float(duration), tuple(free),
                    float(margin))  # fmt: skip


def sweep_lip(
    out,
    *,
    steps: int,
    backend: str = "jax",
    samples: int = 10_000,
    sampler: str = "uniform",
    box: str | None = None,
    seed: int = 0,
    z0: float = 1.0,
    g: float = 9.81,
    r_foot: float = plants.LIP_R_FOOT,
    l_max: float = plants.LIP_L_MAX,
    dt_step: float = plants.LIP_DT_STEP,
    settle: float = plants.LIP_SETTLE,
    dt: float | None = None,
    substeps: int | None = None,
    margin: float = 0.01,
    chunk_size: int | None = None,
    overwrite: bool = False,
    progress: bool = True,
    plot: bool = True,
    devices=None,
) -> dict:
    """Run (or resume) a LIP N-step capturability sweep into folder ``out``.

    Samples ``(c_x, cd_x)`` in ``box`` (default :data:`DEFAULT_LIP_BOX`, foot at the
    origin, ``c_z = z0``, ``cd_z = 0``), simulates greedy stepping with at most ``steps``
    steps and compares "captured" with :func:`jaxloco.lip.is_n_step_capturable`.

    Args:
      out: result folder.
      steps: N >= 0.
      backend: ``"jax"`` (:func:`lip.simulate_stepping`, 32 RK4 steps per stance) or
        ``"mjx"`` (``models/lip.xml``, RK4 timestep ``dt``, default 2 ms, horizon
        ``steps * dt_step + settle``).
      samples, sampler, box, seed, margin, chunk_size, overwrite, progress, plot, devices: as
        in :func:`jaxloco.sweeps.sweep_vhip`.
      z0, g, r_foot, l_max, dt_step: LIP height, gravity, CoP disc radius, maximum step
        length, minimum step time.
      settle: settling time after the last step (mjx) [s].

    Returns:
      the summary dict (also ``out/summary.json``).
    """
    if backend not in BACKENDS:
        raise ValueError(f"unknown backend {backend!r}; choose from {', '.join(BACKENDS)}")
    if int(steps) != steps or steps < 0:
        raise ValueError(f"--steps must be an integer >= 0; got {steps!r}")
    check_samples(samples)
    for name, v in (("z0", z0), ("g", g), ("dt_step", dt_step), ("settle", settle)):
        if not (math.isfinite(v) and v > 0):
            raise ValueError(f"{name} must be finite and > 0; got {v}")
    for name, v in (("r_foot", r_foot), ("l_max", l_max), ("margin", margin)):
        if not (math.isfinite(v) and v >= 0):
            raise ValueError(f"{name} must be finite and >= 0; got {v}")
    if dt is not None and not (math.isfinite(dt) and 0 < dt <= MAX_DT):
        raise ValueError(f"dt must be in (0, {MAX_DT}]; got {dt}")
    b = parse_box(box, LIP_STATE, DEFAULT_LIP_BOX, {"z0": z0})
    s = make_sampler(sampler, b, samples, seed)
    steps = int(steps)
    duration = lip_duration(steps, dt_step, settle)
    sub_eff = None if backend == "jax" else (substeps or 1)
    if backend == "jax" and (dt is not None or substeps is not None):
        raise ValueError("--dt/--substeps apply to the mjx backend of the LIP sweep only")
    dt_eff = None if backend == "jax" else float(dt or plants.LIP_MJX_TIMESTEP)
    fn = lip_chunk_fn(backend, steps, dt_eff, sub_eff, float(duration), b.free, float(margin))
    params = lip_params(z0, g, r_foot, l_max, dt_step, float(steps))
    model = {
        "z0": z0,
        "g": g,
        "r_foot": r_foot,
        "l_max": l_max,
        "dt_step": dt_step,
        "duration": duration,
        "dt": dt_eff,
        "substeps": sub_eff,
        "margin": margin,
    }

    def plot_fn(path, sub):
        def classify(x):
            x = jnp.asarray(x, jnp.float32)
            zero = jnp.zeros_like(x[:, :1])
            return lip.is_n_step_capturable(
                jnp.concatenate([x[:, :1], zero], -1),
                jnp.concatenate([x[:, 1:], zero], -1),
                jnp.zeros((x.shape[0], 2)),
                steps,
                r_foot,
                l_max,
                dt_step,
                math.sqrt(g / z0),
            )

        return scatter(
            path,
            sub,
            b,
            classify,
            f"LIP {steps}-step capturability, {backend} back end "
            f"(r={r_foot:g}, l_max={l_max:g}, dt_step={dt_step:g})",
            "closed form |xi - foot| <= d_N",
        )

    return run_box_sweep(
        out, head={"model": "lip", "backend": backend, "steps": steps}, tail=model, sampler=s,
        box=b, fn=fn, params=params, state_names=LIP_STATE, plot=plot_fn if plot else None,
        chunk_size=chunk_size, overwrite=overwrite, progress=progress, devices=devices,
    )  # fmt: skip


__all__ = [
    "DEFAULT_LIP_BOX",
    "LIP_STATE",
    "LipChunk",
    "LipParams",
    "lip_chunk_fn",
    "lip_controller",
    "lip_duration",
    "lip_monitor",
    "lip_mjx_plant",
    "lip_params",
    "sweep_lip",
]
