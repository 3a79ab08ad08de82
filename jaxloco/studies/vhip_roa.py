"""Chapter 4 reproduced: VHIP regions of attraction, closed form versus batched simulation.

``jaxloco vhip-roa`` (:mod:`jaxloco.commands.vhip_roa`, also ``experiments/vhip_roa.py`` and
``make demo``) runs :func:`run`:

1. the lower horizontal-velocity limits at ``c_z0 = z_f``, ``cd_z0 = 0`` as a multiple of
   ``sqrt(g / z_f)``, found (a) by a root-find on the closed-form regions (4.25) and (4.7) and
   (b) independently by bisection over simulated rollouts; their reduction relative to the
   LIP (4.15) and the equivalent CoP shifts for the thesis's example (section 4.7);
2. the agreement between simulated outcomes and the closed-form regions on random states,
   counted over samples farther than a margin from the region boundary: one sweep of the sweep
   engine per controller (:func:`jaxloco.sweeps.run_sweep`, resumable, in ``OUT/sweeps/``).
   Rollouts that neither fell nor pulled but had not settled by the horizon are undecided and
   counted apart.
"""

from __future__ import annotations

import math
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from scipy.optimize import brentq

from jaxloco import sweeps, vhip
from jaxloco._runinfo import run_info

# Sampling box of the agreement study, in (c_x, c_z, a / omega_f, cd_z) with cd_x = a c_x.
# Sampling the ratio a = cd_x / c_x (the regions are double cones in (c_x, cd_x)) keeps
# the states whose cubic height trajectory climbs to tens of metres out of the box.
BOX_LOW = np.array([-0.5, 0.6, -3.0, -0.5])
BOX_HIGH = np.array([0.5, 1.4, 3.0, 0.5])
ROA_BOX = sweeps.Box(sweeps.VHIP_RATIO_COORDS, tuple(BOX_LOW.tolist()), tuple(BOX_HIGH.tolist()))
MARGIN = 0.01  # near-boundary: label changes within +-1 % of the box width per coordinate
MAX_DT = sweeps.MAX_DT
THESIS = {
    "velocity_ratio_orbital_energy": 0.94,
    "velocity_ratio_clipped": 0.71,
    "velocity_reduction_orbital_energy": 0.06,
    "velocity_reduction_clipped": 0.39,
    "cop_equivalent_orbital_energy_m": 0.023,
    "cop_equivalent_clipped_m": 0.117,
}
EXAMPLE = {"c_x0": -0.4, "z": 1.0, "g": 9.8}  # thesis section 4.7
CONTROLLERS = ("orbital_energy", "clipped")


def closed_form_velocity_ratio(clipped: bool, g: float = vhip.G, z_f: float = 1.0) -> float:
    """Root-find of the boundary of (4.25) / (4.7) along ``cd_x0 = r omega c_x0`` at
    ``c_z0 = z_f``, ``cd_z0 = 0``; returns ``r`` (the LIP's is 1; (4.26), (4.27))."""
    return velocity_ratio_at_height(clipped, z_f, g, z_f)


def velocity_ratio_at_height(clipped: bool, c_z0: float, g: float, z_f: float) -> float:
    """The boundary ratio ``r`` of (4.25) (or (4.7) with ``clipped``) along ``cd_x0 = r omega
    c_x0`` at height ``c_z0``, ``cd_z0 = 0`` (the surface of Fig. 4-5)."""
    omega = math.sqrt(g / z_f)

    def margin(r):
        x = np.array([-1.0, c_z0, r * omega, 0.0])
        with jax.enable_x64(True):
            if clipped:
                return float(vhip.critical_height(jnp.asarray(x), g))
            return -float(vhip.roa_margin(jnp.asarray(x), z_f, g))

    lo, hi = (0.3, 1.0) if c_z0 == z_f else (0.05, 3.0)
    return brentq(margin, lo, hi, xtol=1e-14 if c_z0 == z_f else 1e-12)


def simulated_velocity_ratio(
    clipped: bool,
    g: float = vhip.G,
    z_f: float = 1.0,
    c_x0=(-0.1, -0.25, -0.4),
    iterations: int = 24,
    duration: float = 8.0,
    dt: float = 0.01,
) -> np.ndarray:
    """Bisection over simulated rollouts for the slowest balancing ``cd_x0 / (omega |c_x0|)``.

    Every iteration simulates all ``c_x0`` at once; returns the ratio per ``c_x0`` (the
    regions are cones, so they should agree)."""
    omega = math.sqrt(g / z_f)
    c = np.asarray(c_x0, np.float64)
    lo, hi = np.full_like(c, 0.3), np.full_like(c, 1.2)  # lo: falls, hi: balances
    ctrl = "clipped" if clipped else "orbital_energy"
    for _ in range(iterations):
        mid = 0.5 * (lo + hi)
        x0 = np.stack([c, np.full_like(c, z_f), -mid * omega * c, np.zeros_like(c)], -1)
        res = vhip.simulate(
            jnp.asarray(x0, jnp.float32), z_f, g, controller=ctrl, duration=duration, dt=dt
        )
        ok = np.asarray(res.balanced)
        hi = np.where(ok, mid, hi)
        lo = np.where(ok, lo, mid)
    return 0.5 * (lo + hi)


def roa_chunk(duration: float = 8.0, dt: float = 0.01) -> sweeps.VhipChunk:
    """The sweep engine's chunk program of the agreement study: states sampled in
    :data:`ROA_BOX` (ratio coordinates), margin :data:`MARGIN` of the box width, ``3^4``
    stencil."""
    return sweeps.VhipChunk(
        "jax", float(dt), None, float(duration), ROA_BOX.free, MARGIN,
        ratio_coords=True, box_scale=tuple((BOX_HIGH - BOX_LOW).tolist()), stencil=True,
    )  # fmt: skip


def sample_box(n: int, seed: int, z_f: float, g: float) -> np.ndarray:
    """States ``(n, 4)`` of the sweep engine's uniform sampler of :data:`ROA_BOX` (samples
    ``0 ... n - 1``), mapped from ratio coordinates to ``(c_x, c_z, cd_x, cd_z)``."""
    s = sweeps.make_sampler("uniform", ROA_BOX, sweeps.check_samples(n), seed)
    params = sweeps.vhip_params(z_f, g)
    return np.asarray(roa_chunk().state(params, s.sample(0, n)))


def near_boundary(x: np.ndarray, z_f: float, g: float, clipped: bool) -> np.ndarray:
    """The sweep engine's near-boundary flag of states ``x (n, 4)`` in the study's metric:
    the closed-form label changes on the ``3^4`` stencil of +-:data:`MARGIN` of the box width
    around ``x`` in ratio coordinates."""
    x = jnp.asarray(x, jnp.float32)
    omega = math.sqrt(g / z_f)
    c_x = jnp.where(x[:, 0] == 0, 1e-30, x[:, 0])
    u = x.at[:, 2].set(x[:, 2] / c_x / omega)
    chunk = roa_chunk()
    params = sweeps.vhip_params(z_f, g)

    def classify(y):
        return vhip.in_region_of_attraction(chunk.state(params, y), z_f, g, clipped=clipped)

    steps = jnp.asarray(sweeps.perturbations(ROA_BOX.free, stencil=True))
    steps = steps * jnp.asarray(MARGIN * (BOX_HIGH - BOX_LOW), jnp.float32)
    return np.asarray(sweeps.near_boundary(classify, u, steps))


def _controller_summary(s: dict) -> dict:
    c = s["counts"]
    decided = c["off_boundary_samples"] + c["near_boundary_samples"]
    matches = c["off_boundary_matches"] + c["near_boundary_matches"]
    off = c["off_boundary_samples"]
    return {
        "samples": c["samples"],
        "near_boundary": c["near_boundary_samples"],
        "off_boundary": off,
        "undecided": c["undecided"],
        "undecided_in_region": c["undecided_closed_form_positive"],
        "agreement_off_boundary": s["agreement"] if off else None,
        "agreement_all": matches / decided if decided else None,
        "mismatches_off_boundary": off - c["off_boundary_matches"],
        "in_region_fraction": c["closed_form_positive"] / c["samples"],
        "rollouts_per_s": s["rollouts_per_s"],
        "sweep": s["config"]["controller"],
    }


def agreement(
    out: str | Path,
    samples: int,
    z_f: float,
    g: float,
    seed: int = 0,
    duration: float = 8.0,
    dt: float = 0.01,
    progress: bool = True,
    chunk_size: int | None = None,
) -> dict:
    """Simulated outcome versus closed form on ``samples`` random states, for both controllers.

    One sweep per controller into ``out/<controller>`` (resumed when rerun).

    Returns:
      ``{controller: summary}`` with the agreement off the boundary, the near-boundary and
      undecided counts.
    """
    sampler = sweeps.make_sampler("uniform", ROA_BOX, samples, seed)
    fn = roa_chunk(duration, dt)
    res = {}
    for name in CONTROLLERS:
        config = {
            "model": "vhip",
            "study": "vhip_roa",
            "backend": "jax",
            "controller": name,
            "samples": sampler.n_samples,
            "sampler": sampler.kind,
            "seed": sampler.seed,
            "box": ROA_BOX.as_dict(),
            "z_f": z_f,
            "g": g,
            "duration": duration,
            "dt": dt,
            "margin": MARGIN,
            "margin_units": "box width per coordinate of (c_x, c_z, cd_x / (omega_f c_x), cd_z);"
            " 3^4 stencil",
            "tolerance": vhip.DEFAULT_TOLERANCE._asdict(),
            "dtype": "float32",
        }
        params = sweeps.vhip_params(z_f, g, clipped=name == "clipped")
        s = sweeps.run_sweep(
            Path(out) / name,
            config=config,
            fn=fn,
            params=params,
            sampler=sampler,
            state_names=sweeps.VHIP_STATE,
            chunk_size=chunk_size,
            progress=progress,
        )
        res[name] = _controller_summary(s)
    return res


def check_options(samples, g, z_f, duration, dt) -> None:
    """Raise ``ValueError`` for options the study cannot use (before anything is written)."""
    sweeps.check_samples(samples)
    sweeps.check_vhip_options(z_f=z_f, g=g, duration=duration, dt=dt)


def run(
    out: str | Path,
    samples: int = 100_000,
    g: float = vhip.G,
    z_f: float = 1.0,
    seed: int = 0,
    duration: float = 8.0,
    dt: float = 0.01,
    progress: bool = True,
) -> dict:
    """Run the chapter-4 study (sweeps in ``out/sweeps/``); returns the summary document."""
    check_options(samples, g, z_f, duration, dt)
    t_start = time.perf_counter()
    ratio_cf = {k: closed_form_velocity_ratio(k == "clipped", g, z_f) for k in CONTROLLERS}
    ratio_sim = {
        k: simulated_velocity_ratio(k == "clipped", g, z_f, duration=duration, dt=dt)
        for k in CONTROLLERS
    }
    agree = agreement(
        Path(out) / "sweeps", samples, z_f, g, seed=seed, duration=duration, dt=dt,
        progress=progress,
    )  # fmt: skip
    c_ex = abs(EXAMPLE["c_x0"])
    summary = {
        **run_info(),
        "g": g,
        "z_f": z_f,
        "samples": int(samples),
        "seed": seed,
        "duration_s": duration,
        "dt_s": dt,
        "velocity_ratio_orbital_energy": ratio_cf["orbital_energy"],
        "velocity_ratio_clipped": ratio_cf["clipped"],
        "velocity_ratio_orbital_energy_simulated": ratio_sim["orbital_energy"].tolist(),
        "velocity_ratio_clipped_simulated": ratio_sim["clipped"].tolist(),
        "velocity_ratio_closed_form_expressions": {
            "orbital_energy": vhip.velocity_ratio_closed_form(False),
            "clipped": vhip.velocity_ratio_closed_form(True),
        },
        "velocity_reduction_orbital_energy": 1.0 - ratio_cf["orbital_energy"],
        "velocity_reduction_clipped": 1.0 - ratio_cf["clipped"],
        # LIP with a CoP shift dp balances cd_x0 = -omega (c_x0 - dp); equate with r omega |c_x0|.
        "cop_equivalent_orbital_energy_m": c_ex * (1.0 - ratio_cf["orbital_energy"]),
        "cop_equivalent_clipped_m": c_ex * (1.0 - ratio_cf["clipped"]),
        "cop_example": EXAMPLE,
        "roa_agreement": min(
            (a["agreement_off_boundary"] for a in agree.values()),
            key=lambda v: math.inf if v is None else v,
        ),
        "roa_undecided": sum(a["undecided"] for a in agree.values()),
        "roa_agreement_by_controller": agree,
        "sampling_box": {
            "coordinates": ["c_x", "c_z", "cd_x / (omega_f c_x)", "cd_z"],
            "low": BOX_LOW.tolist(),
            "high": BOX_HIGH.tolist(),
            "near_boundary_margin": f"+-{MARGIN:.0%} of the box width per coordinate",
            "sampler": "uniform (jaxloco.sweeps, threefry per sample index)",
        },
        "balanced_definition": (
            "reached the horizon without c_z <= 0 and without u < 0 (beyond 1e-6 g/z_f), "
            "and |c_x| <= 0.01 m, |c_z - z_f| <= 0.01 m, |cd_x| <= 0.05 m/s, |cd_z| <= 0.05 "
            "m/s at the horizon; undecided: neither fell nor pulled, not settled by the horizon"
        ),
        "thesis": THESIS,
        "files": {"sweeps": "sweeps/"},
    }
    summary["wall_time_s"] = time.perf_counter() - t_start
    return summary


__all__ = [
    "BOX_HIGH",
    "BOX_LOW",
    "CONTROLLERS",
    "EXAMPLE",
    "MARGIN",
    "ROA_BOX",
    "THESIS",
    "agreement",
    "check_options",
    "closed_form_velocity_ratio",
    "near_boundary",
    "roa_chunk",
    "run",
    "sample_box",
    "simulated_velocity_ratio",
    "velocity_ratio_at_height",
]
