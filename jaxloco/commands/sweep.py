"""``jaxloco sweep {vhip,lip}``: capturability sweeps at scale (docs/sweeps.md).

Runs :func:`jaxloco.sweeps.sweep_vhip` or :func:`jaxloco.sweeps.sweep_lip` into ``--out``
(``manifest.json``, ``outcomes.parquet/``, ``summary.json``, ``slice.png``; rerunning the same
command resumes). stdout carries a one-paragraph summary, or with ``--json`` the summary
document. With several processes (``--coordinator``/``--num-processes``/``--process-id`` or
``--distributed``) only process 0 writes and reports (docs/multihost.md).
"""

from __future__ import annotations

import argparse
import contextlib
import os
import sys
from pathlib import Path

from jaxloco import sweeps, vhip
from jaxloco.commands._common import (
    add_json_flag,
    bounded_int,
    emit,
    finite_float,
    options_of,
    positive_float,
)
from jaxloco.rollout import distributed as dist

MAX_DURATION_S = 3600.0
MAX_STEPS = 64  # LIP N
MAX_SUBSTEPS = 1000


def _add_common(p: argparse.ArgumentParser, default_box: str) -> None:
    p.add_argument("--backend", choices=sweeps.BACKENDS, default="jax", help="rollout back end")
    p.add_argument(
        "--samples",
        type=bounded_int(1, sweeps.MAX_SAMPLES),
        required=True,
        help="number of initial states (at most 2^31)",
    )
    p.add_argument("--out", required=True, help="result folder (resumed if it exists)")
    p.add_argument("--sampler", choices=sweeps.SAMPLERS, default="uniform", help="sampler")
    p.add_argument("--seed", type=bounded_int(0, 2**32 - 1), default=0, help="sampler seed")
    p.add_argument(
        "--box",
        default=default_box,
        help="box/slice spec, name=lo:hi or name=value per coordinate (items given replace "
        "the default's)",
    )
    p.add_argument(
        "--margin",
        type=finite_float(0.0),
        default=sweeps.DEFAULT_MARGIN,
        help="boundary margin in natural units",
    )
    p.add_argument(
        "--dt",
        type=positive_float(sweeps.MAX_DT),
        default=None,
        help="integration step [s]; unset: jax 0.01 (fictitious time), mjx 1e-3 (VHIP) or "
        "2e-3 (LIP)",
    )
    p.add_argument(
        "--substeps",
        type=bounded_int(1, MAX_SUBSTEPS),
        default=None,
        help="mjx physics steps per control step; unset: 1",
    )
    p.add_argument(
        "--chunk-size",
        type=bounded_int(1, sweeps.MAX_SAMPLES),
        default=None,
        help="worlds per chunk; unset: measured from device memory",
    )
    p.add_argument("--overwrite", action="store_true", help="discard an existing sweep in --out")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--no-plot", action="store_true", help="do not write slice.png")
    add_json_flag(p)
    g = p.add_argument_group(
        "multi-process (jax.distributed; see docs/multihost.md)",
        "one process per host or per GPU; process 0 writes --out and reports",
    )
    g.add_argument("--coordinator", default=None, metavar="HOST:PORT", help="process 0's address")
    g.add_argument("--num-processes", type=bounded_int(1), default=None, help="number of processes")
    g.add_argument("--process-id", type=bounded_int(0), default=None, help="this process's index")
    g.add_argument(
        "--distributed",
        action="store_true",
        help="jax.distributed.initialize() with the cluster detected from the environment "
        "(SLURM, Open MPI)",
    )


def configure_parser(parser: argparse.ArgumentParser) -> None:
    """``jaxloco sweep {vhip,lip}``: see :func:`jaxloco.sweeps.sweep_vhip` and ``sweep_lip``."""
    sub = parser.add_subparsers(dest="model", metavar="<model>")
    sub.required = True
    pv = sub.add_parser("vhip", help="VHIP region-of-attraction sweep (thesis 4.6)")
    _add_common(pv, sweeps.DEFAULT_VHIP_BOX)
    pv.add_argument(
        "--controller", choices=sweeps.CONTROLLERS, default="clipped", help="(4.22) or (4.20)"
    )
    pv.add_argument("--z-f", type=positive_float(), default=1.0, help="desired final height [m]")
    pv.add_argument("--g", type=positive_float(), default=vhip.G, help="gravity [m/s^2]")
    pv.add_argument(
        "--duration", type=positive_float(MAX_DURATION_S), default=3.0, help="horizon [s]"
    )
    pv.add_argument(
        "--max-leg-force", type=positive_float(), default=None, help="leg-force limit [m g]"
    )
    pv.add_argument(
        "--max-leg-length", type=positive_float(), default=None, help="leg-length limit [m]"
    )
    pl = sub.add_parser("lip", help="LIP N-step capturability sweep (thesis 2.5)")
    _add_common(pl, sweeps.DEFAULT_LIP_BOX)
    pl.add_argument(
        "--steps", type=bounded_int(0, MAX_STEPS), required=True, help="N, the number of steps"
    )
    pl.add_argument("--z0", type=positive_float(), default=1.0, help="CoM height [m]")
    pl.add_argument("--g", type=positive_float(), default=vhip.G, help="gravity [m/s^2]")
    pl.add_argument(
        "--r-foot", type=finite_float(0.0), default=sweeps.LIP_R_FOOT, help="CoP disc radius [m]"
    )
    pl.add_argument(
        "--l-max", type=finite_float(0.0), default=sweeps.LIP_L_MAX, help="max step length [m]"
    )
    pl.add_argument(
        "--dt-step", type=positive_float(), default=sweeps.LIP_DT_STEP, help="min step time [s]"
    )
    pl.add_argument(
        "--settle",
        type=positive_float(MAX_DURATION_S),
        default=sweeps.LIP_SETTLE,
        help="mjx: settling time after the last step [s]",
    )
    parser.set_defaults(func=run)


@contextlib.contextmanager
def _native_stdout_to_stderr():
    """Point file descriptor 1 at stderr while the sweep runs.

    Native libraries write to fd 1 behind Python's back: the gloo collectives of a
    multi-process run print their connection messages from several threads at once, so
    pieces of them land on stdout as stray lines. stdout carries only the summary.
    """
    sys.stdout.flush()
    try:
        saved = os.dup(1)
    except OSError:  # no fd 1 (embedded interpreter): nothing to protect
        yield
        return
    try:
        os.dup2(2, 1)
        yield
    finally:
        sys.stdout.flush()
        os.dup2(saved, 1)
        os.close(saved)


def _human(s: dict, out) -> str:
    c = s["counts"]
    text = (
        f"{s['model']} sweep: {s['samples']} samples on {s['device']} ({s['backend']}), "
        f"{s['wall_time_s']:.2f} s; agreement {s['agreement']:.5f} off boundary "
        f"({c['off_boundary_samples']} samples, margin {s['agreement_margin']}), "
        f"{c['near_boundary_samples']} near boundary"
    )
    if c.get("undecided"):
        text += f", {c['undecided']} undecided (not settled by the horizon)"
    return text + f" -> {Path(out) / 'summary.json'}"


def run(args: argparse.Namespace) -> int:
    """Entry point of ``jaxloco sweep``; returns the exit status."""
    common = options_of(
        args,
        ("backend", "samples", "sampler", "box", "seed", "dt", "substeps", "margin"),
        chunk_size=args.chunk_size,
        overwrite=args.overwrite,
        progress=not args.no_progress,
        plot=not args.no_plot,
    )
    with _native_stdout_to_stderr():
        dist.initialize(
            args.coordinator, args.num_processes, args.process_id, auto=args.distributed
        )
        if args.model == "vhip":
            names = ("controller", "z_f", "g", "duration", "max_leg_force", "max_leg_length")
            summary = sweeps.sweep_vhip(args.out, **options_of(args, names), **common)
        else:
            names = ("steps", "z0", "g", "r_foot", "l_max", "dt_step", "settle")
            summary = sweeps.sweep_lip(args.out, **options_of(args, names), **common)
    if dist.is_main():
        emit(args, summary, _human(summary, args.out))
    return 0


__all__ = ["configure_parser", "run"]
