"""Capturability sweeps at scale: closed-form regions against batched rollouts.

A sweep samples initial states (uniform box, Sobol, grid; slices fix coordinates, e.g.
``cd_z = 0, c_z = z_f``), rolls each out with :mod:`jaxloco.rollout` (pure-JAX or MJX back
end) and compares the simulated outcome with the closed-form region:

* VHIP (thesis ch. 4): region of attraction (4.25) of the orbital-energy controller (4.20), or
  (4.5) & (4.7) for the clipped controller (4.22) (section 4.6.2);
* LIP (thesis 2.5, Koolen et al. 2012): N-step capturability ``|xi - foot| <= d_N``.

``agreement`` is the fraction of decided samples farther than ``margin`` from the boundary
whose outcome matches the closed form; near-boundary and undecided samples are counted apart
(:mod:`~jaxloco.sweeps.boundary`). Every sweep writes ``DIR/manifest.json``,
``DIR/outcomes.parquet/`` (one file per chunk), ``DIR/summary.json`` and ``DIR/slice.png``;
rerunning the same sweep resumes (:mod:`~jaxloco.sweeps.store`).

Modules: :mod:`~jaxloco.sweeps.sampling` (boxes, samplers), :mod:`~jaxloco.sweeps.boundary`
(near-boundary flag, agreement counts), :mod:`~jaxloco.sweeps.store` (result folders),
:mod:`~jaxloco.sweeps.runner` (the chunked run), :mod:`~jaxloco.sweeps.plants` (VHIP plants,
laws, monitor), :mod:`~jaxloco.sweeps.vhip_sweep`, :mod:`~jaxloco.sweeps.lip_sweep`,
:mod:`~jaxloco.sweeps.plot`. The command is ``jaxloco sweep`` (docs/sweeps.md).
"""

from jaxloco.sweeps.boundary import (
    add_counts,
    agreement_counts,
    agreement_summary,
    near_boundary,
    perturbations,
)
from jaxloco.sweeps.lip_sweep import (
    DEFAULT_LIP_BOX,
    LIP_STATE,
    LipChunk,
    LipParams,
    lip_chunk_fn,
    lip_controller,
    lip_duration,
    lip_mjx_plant,
    lip_monitor,
    lip_params,
    sweep_lip,
)
from jaxloco.sweeps.plants import (
    JAX_DT,
    LIP_DT_STEP,
    LIP_L_MAX,
    LIP_MJX_TIMESTEP,
    LIP_R_FOOT,
    LIP_SETTLE,
    MJX_SUBSTEPS,
    MJX_TIMESTEP,
    VhipParams,
    gravity_model,
    load_mj_model,
    vhip_controller,
    vhip_jax_plant,
    vhip_mjx_plant,
    vhip_monitor,
    vhip_params,
    vhip_plant,
    vhip_switch_controller,
)
from jaxloco.sweeps.plot import plot_vhip, scatter
from jaxloco.sweeps.runner import columns, run_box_sweep, run_sweep
from jaxloco.sweeps.sampling import (
    MAX_SAMPLES,
    SAMPLERS,
    Box,
    Sampler,
    check_samples,
    make_sampler,
    parse_box,
)
from jaxloco.sweeps.store import (
    IncompleteSweepWarning,
    Outcomes,
    fingerprint,
    read_manifest,
    read_outcomes,
)
from jaxloco.sweeps.vhip_sweep import (
    BACKENDS,
    CONTROLLERS,
    DEFAULT_MARGIN,
    DEFAULT_VHIP_BOX,
    MAX_DT,
    VHIP_RATIO_COORDS,
    VHIP_STATE,
    VhipChunk,
    check_vhip_options,
    sweep_vhip,
    vhip_chunk_fn,
)

__all__ = [
    "BACKENDS",
    "CONTROLLERS",
    "DEFAULT_LIP_BOX",
    "DEFAULT_MARGIN",
    "DEFAULT_VHIP_BOX",
    "JAX_DT",
    "LIP_DT_STEP",
    "LIP_L_MAX",
    "LIP_MJX_TIMESTEP",
    "LIP_R_FOOT",
    "LIP_SETTLE",
    "LIP_STATE",
    "MAX_DT",
    "MAX_SAMPLES",
    "MJX_SUBSTEPS",
    "MJX_TIMESTEP",
    "SAMPLERS",
    "VHIP_RATIO_COORDS",
    "VHIP_STATE",
    "Box",
    "IncompleteSweepWarning",
    "LipChunk",
    "LipParams",
    "Outcomes",
    "Sampler",
    "VhipChunk",
    "VhipParams",
    "add_counts",
    "agreement_counts",
    "agreement_summary",
    "check_samples",
    "check_vhip_options",
    "columns",
    "fingerprint",
    "gravity_model",
    "lip_chunk_fn",
    "lip_controller",
    "lip_duration",
    "lip_mjx_plant",
    "lip_monitor",
    "lip_params",
    "load_mj_model",
    "make_sampler",
    "near_boundary",
    "parse_box",
    "perturbations",
    "plot_vhip",
    "read_manifest",
    "read_outcomes",
    "run_box_sweep",
    "run_sweep",
    "scatter",
    "sweep_lip",
    "sweep_vhip",
    "vhip_chunk_fn",
    "vhip_controller",
    "vhip_jax_plant",
    "vhip_mjx_plant",
    "vhip_monitor",
    "vhip_params",
    "vhip_plant",
    "vhip_switch_controller",
]
