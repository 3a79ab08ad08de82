"""VHIP region-of-attraction sweeps: rollouts against the closed-form regions (thesis 4.6).

The closed form is the region of attraction (4.25) of the orbital-energy controller (4.20), or
(4.5) & (4.7) for the clipped controller (4.22) (section 4.6.2). A sample is near the boundary
when the closed form changes within ``margin`` of it, in natural units (lengths over ``z_f``,
velocities over ``sqrt(g z_f)``) or in units of the sampling box (:class:`VhipChunk`).
"""

from __future__ import annotations

import dataclasses
import math

import jax.numpy as jnp

from jaxloco import vhip
from jaxloco.rollout.engine import batched
from jaxloco.sweeps import plants
from jaxloco.sweeps.boundary import near_boundary, perturbations
from jaxloco.sweeps.plot import plot_vhip
from jaxloco.sweeps.runner import run_box_sweep
from jaxloco.sweeps.sampling import check_samples, make_sampler, parse_box

VHIP_STATE = ("c_x", "c_z", "cd_x", "cd_z")
# Coordinates of a box sampled in velocity ratios: cd_x = a_ratio * omega_f * c_x.
VHIP_RATIO_COORDS = ("c_x", "c_z", "a_ratio", "cd_z")
BACKENDS = ("jax", "mjx")
CONTROLLERS = ("clipped", "orbital_energy")
DEFAULT_MARGIN = 0.01
DEFAULT_VHIP_BOX = "c_x=-0.5:-0.3,c_z=z_f,cd_x=-0.5:1.7,cd_z=0"
# Largest integration step accepted [s]: the Sundman RK4 and MJX's RK4 resolve the closed
# loop's time scale (1 / omega_f ~ 0.3 s at g = 9.81, z_f = 1) only with steps well below it.
MAX_DT = 0.05


@dataclasses.dataclass(frozen=True)
class VhipChunk:
    """The chunk program of a VHIP sweep: ``(VhipParams, u (C, 4)) -> dict``.

    Rollouts (:mod:`jaxloco.rollout`), the closed-form region ((4.25) or (4.5) & (4.7)) and the
    near-boundary flag in one compiled program. The controller is ``params.clipped`` (traced:
    both controllers share the program). A value object: equal fields give an equal program
    (the compile cache of :func:`jaxloco.rollout.compile_chunked` is keyed on it).

    Attributes:
      backend: ``"jax"`` or ``"mjx"``; dt, substeps: integration (see :func:`sweep_vhip`).
      duration: horizon [s].
      free: which sampled coordinates vary.
      margin: near-boundary margin.
      ratio_coords: ``u`` is ``(c_x, c_z, a_ratio, cd_z)`` with ``cd_x = a_ratio omega_f c_x``
        (False: ``u`` is the state).
      box_scale: the margin's unit per coordinate of ``u`` (``None``: natural units).
      stencil: probe the whole ``3^d`` stencil (False: ``+-e_i`` and the corners).
    """

    backend: str
    dt: float | None
    substeps: int | None
    duration: float
    free: tuple[bool, ...]
    margin: float
    ratio_coords: bool = False
    box_scale: tuple[float, ...] | None = None
    stencil: bool = False

    def __post_init__(self):
        # Build the (cached) plant now, outside any trace: an MJX plant made while a
        # shard_map over one mesh traces would keep arrays typed for that mesh.
        self.plant  # noqa: B018

    @property
    def plant(self):
        """The VHIP plant of the back end."""
        return plants.vhip_plant(self.backend, self.dt, self.substeps)

    @property
    def steps_per_rollout(self) -> int:
        """Physics steps per rollout (for steps/s)."""
        return self.plant.n_steps(self.duration) * (self.substeps or 1)

    def state(self, params, u):
        """The VHIP state ``(C, 4)`` of sampled coordinates ``u``."""
        if not self.ratio_coords:
            return u
        omega = jnp.sqrt(params.g / params.z_f)
        return u.at[:, 2].set(u[:, 2] * omega * u[:, 0])

    def __call__(self, params, u):
        run = batched(
            self.plant, plants.vhip_switch_controller, plants.vhip_monitor(), self.duration
        )
        x0 = self.state(params, u)
        out = dict(run(params, x0).outcomes)

        def classify(y):
            x = self.state(params, y)
            return jnp.where(
                params.clipped,
                vhip.in_region_of_attraction(x, params.z_f, params.g, clipped=True),
                vhip.in_region_of_attraction(x, params.z_f, params.g, clipped=False),
            )

        if self.box_scale is None:
            v = jnp.sqrt(params.g * params.z_f)
            unit = jnp.stack([params.z_f, params.z_f, v, v])
        else:
            unit = jnp.asarray(self.box_scale, u.dtype)
        dirs = jnp.asarray(perturbations(self.free, self.stencil))
        out["closed_form"] = classify(u)
        out["near_boundary"] = near_boundary(classify, u, dirs * (self.margin * unit))
        out["x0"] = x0
        return out


def vhip_chunk_fn(
    backend: str,
    dt: float | None,
    substeps: int | None,
    duration: float,
    free: tuple[bool, ...],
    margin: float,
) -> VhipChunk:
    """The :class:`VhipChunk` of a sweep in state coordinates with a natural-units margin."""
    return VhipChunk(backend, dt, substeps, float(duration), tuple(free), float(margin))


def _positive(name, v, hi=None):
    try:
        ok = math.isfinite(float(v)) and float(v) > 0
    except (TypeError, ValueError):
        ok = False
    if not ok:
        raise ValueError(f"{name} must be a finite number > 0; got {v!r}")
    if hi is not None and v > hi:
        raise ValueError(f"{name} must be <= {hi}; got {v!r}")


def check_vhip_options(
    *, z_f=1.0, g=vhip.G, duration=3.0, dt=None, margin=DEFAULT_MARGIN, max_leg_force=None,
    max_leg_length=None,
) -> None:  # fmt: skip
    """Raise ``ValueError`` for options no VHIP rollout can use (non-finite, out of range)."""
    for name, v in (("z_f", z_f), ("g", g), ("duration", duration)):
        _positive(name, v)
    if dt is not None:
        _positive("dt", dt, MAX_DT)
    if not (math.isfinite(margin) and margin >= 0):
        raise ValueError(f"margin must be finite and >= 0; got {margin}")
    if max_leg_force is not None:
        _positive("max_leg_force", max_leg_force)
    if max_leg_length is not None:
        _positive("max_leg_length", max_leg_length)


def sweep_vhip(
    out,
    *,
    backend: str = "jax",
    controller: str = "clipped",
    samples: int = 10_000,
    sampler: str = "uniform",
    box: str | None = None,
    seed: int = 0,
    z_f: float = 1.0,
    g: float = vhip.G,
    duration: float = 3.0,
    dt: float | None = None,
    substeps: int | None = None,
    margin: float = DEFAULT_MARGIN,
    max_leg_force: float | None = None,
    max_leg_length: float | None = None,
    chunk_size: int | None = None,
    overwrite: bool = False,
    progress: bool = True,
    plot: bool = True,
    devices=None,
) -> dict:
    """Run (or resume) a VHIP region-of-attraction sweep into folder ``out``.

    Samples initial states in ``box`` (default :data:`DEFAULT_VHIP_BOX`, the slice
    ``cd_z = 0, c_z = z_f`` of Fig. 4-6), simulates the clipped (4.22) or orbital-energy
    (4.20) controller for ``duration`` seconds and compares ``balanced`` with the closed form
    ((4.5) & (4.7), or (4.25)). Rollouts that neither fell nor pulled but had not settled by
    the horizon are ``undecided``: counted apart, never as a mismatch. Writes
    ``summary.json``, ``outcomes.parquet/``, ``slice.png``.

    Args:
      out: result folder (created; resumed if it holds the same sweep).
      backend: ``"jax"`` (Sundman RK4 of :mod:`jaxloco.vhip`, fictitious step ``dt``, default
        0.01) or ``"mjx"`` (``models/vhip.xml``, RK4 with timestep ``dt``, default 1 ms,
        ``substeps`` physics steps per control step, default 1).
      controller: ``"clipped"`` or ``"orbital_energy"``.
      samples: number of samples, in ``[1, 2^31]``.
      sampler: ``"uniform"``, ``"sobol"`` or ``"grid"``.
      box: box spec, e.g. ``"c_x=-0.5:0.5,cd_x=-3:3"`` (overrides the default's items).
      seed: sampler seed.
      z_f, g: desired final height [m], gravity [m/s^2].
      duration: horizon [s].
      dt: integration step [s], at most :data:`MAX_DT`.
      substeps: MJX physics steps per control step.
      margin: boundary margin in natural units.
      max_leg_force, max_leg_length: optional limits (units of ``m g``; m), > 0. The closed
        form stays the ideal (limit-free) region, so agreement then measures what the limits
        cost.
      chunk_size: worlds per chunk (default: measured from memory).
      overwrite: discard an existing sweep in ``out``.
      progress, plot: progress bar; write ``slice.png``.
      devices: devices to shard over (default: all local devices).

    Returns:
      the summary dict (also written to ``out/summary.json``).

    Raises:
      ValueError: an option out of range (before anything is written).
    """
    if backend not in BACKENDS:
        raise ValueError(f"unknown backend {backend!r}; choose from {', '.join(BACKENDS)}")
    if controller not in CONTROLLERS:
        raise ValueError(f"controller must be 'clipped' or 'orbital_energy'; got {controller!r}")
    check_samples(samples)
    check_vhip_options(
        z_f=z_f, g=g, duration=duration, dt=dt, margin=margin, max_leg_force=max_leg_force,
        max_leg_length=max_leg_length,
    )  # fmt: skip
    if substeps is not None and substeps < 1:
        raise ValueError(f"substeps must be >= 1; got {substeps}")
    if backend == "jax" and substeps not in (None, 1):
        raise ValueError("substeps applies to the mjx backend only")
    b = parse_box(box, VHIP_STATE, DEFAULT_VHIP_BOX, {"z_f": z_f})
    s = make_sampler(sampler, b, samples, seed)
    dt_eff = (plants.JAX_DT if backend == "jax" else plants.MJX_TIMESTEP) if dt is None else dt
    sub_eff = None if backend == "jax" else (substeps or plants.MJX_SUBSTEPS)
    fn = vhip_chunk_fn(backend, float(dt_eff), sub_eff, float(duration), b.free, float(margin))
    params = plants.vhip_params(z_f, g, max_leg_force, max_leg_length, controller == "clipped")
    model = {
        "z_f": z_f,
        "g": g,
        "duration": duration,
        "dt": dt_eff,
        "substeps": sub_eff,
        "margin": margin,
        "max_leg_force": max_leg_force,
        "max_leg_length": max_leg_length,
        "tolerance": vhip.DEFAULT_TOLERANCE._asdict(),
    }

    def plot_fn(path, sub):
        return plot_vhip(path, sub, b, z_f, g, controller, backend)

    return run_box_sweep(
        out, head={"model": "vhip", "backend": backend, "controller": controller}, tail=model,
        sampler=s, box=b, fn=fn, params=params, state_names=VHIP_STATE,
        plot=plot_fn if plot else None, chunk_size=chunk_size, overwrite=overwrite,
        progress=progress, devices=devices,
    )  # fmt: skip


__all__ = [
    "BACKENDS",
    "CONTROLLERS",
    "DEFAULT_MARGIN",
    "DEFAULT_VHIP_BOX",
    "MAX_DT",
    "VHIP_RATIO_COORDS",
    "VHIP_STATE",
    "VhipChunk",
    "check_vhip_options",
    "sweep_vhip",
    "vhip_chunk_fn",
]
