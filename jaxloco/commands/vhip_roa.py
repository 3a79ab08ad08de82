"""``jaxloco vhip-roa``: chapter 4 reproduced (:mod:`jaxloco.studies.vhip_roa`).

Writes to ``--out``: ``summary.json`` (the study's summary document), ``sweeps/`` (one
resumable sweep folder per controller: the agreement of simulated outcomes with the
closed-form regions) and Figures 4-3, 4-4, 4-5 and 4-6 with simulation results overlaid.
stdout carries the table of headline numbers, or with ``--json`` the summary document. Every
option is checked before ``--out`` is created.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import jax.numpy as jnp
import numpy as np
from matplotlib.figure import Figure

from jaxloco import vhip
from jaxloco.commands._common import (
    add_json_flag,
    bounded_int,
    emit,
    options_of,
    positive_float,
    write_json,
)
from jaxloco.studies import vhip_roa as study
from jaxloco.sweeps import MAX_SAMPLES

MAX_DURATION_S = 3600.0


def _trajectories(z_f, g, duration=3.0):
    x0 = np.array([[-0.3, 1.0, v, 0.0] for v in (1.0, 0.9, 0.8)])
    oe = vhip.simulate(
        jnp.asarray(x0),
        z_f,
        g,
        controller="orbital_energy",
        duration=duration,
        dt=0.002,
        trajectory=True,
        decimation=5,
    )
    cl = vhip.simulate(
        jnp.asarray(x0[2:]),
        z_f,
        g,
        controller="clipped",
        duration=duration,
        dt=0.002,
        trajectory=True,
        decimation=5,
    )
    return x0, oe, cl


def _plot_traj(ax_path, ax_force, result, labels, g):
    t, x, u = (np.asarray(a) for a in result.trajectory[:3])
    for i, lab in enumerate(labels):
        ax_path.plot(x[i, :, 0], x[i, :, 1], label=lab)
        force = u[i] * np.hypot(x[i, :, 0], x[i, :, 1]) / g
        ax_force.plot(t[i], force, label=lab)
    ax_path.set_xlabel("$c_x$ [m]")
    ax_path.set_ylabel("$c_z$ [m]")
    ax_force.set_xlabel("t [s]")
    ax_force.set_ylabel("normalised leg force $u\\|c\\|/g$")
    ax_force.axhline(0.0, color="k", lw=0.5)
    ax_path.legend(fontsize=8)


def make_figures(out: Path, z_f: float, g: float, ratios: dict) -> list[str]:
    """Figures 4-3 to 4-6 as PNGs in ``out``, simulation results overlaid (``vhip.simulate``);
    returns the file names."""
    files = []
    x0, oe, cl = _trajectories(z_f, g)
    fig = Figure(figsize=(10, 4))
    axes = fig.subplots(1, 2)
    _plot_traj(axes[0], axes[1], oe, [f"$\\dot c_{{x,0}}$ = {v:.1f} m/s" for v in x0[:, 2]], g)
    fig.suptitle("Fig. 4-3: orbital energy controller (4.20), $c_{x,0}=-0.3$ m (unclipped)")
    fig.tight_layout()
    fig.savefig(out / "fig4_3_orbital_energy.png", dpi=120)
    files.append("fig4_3_orbital_energy.png")

    fig = Figure(figsize=(10, 4))
    axes = fig.subplots(1, 2)
    _plot_traj(axes[0], axes[1], cl, ["$\\dot c_{x,0}$ = 0.8 m/s, clipped"], g)
    fig.suptitle("Fig. 4-4: clipped controller (4.22)")
    fig.tight_layout()
    fig.savefig(out / "fig4_4_clipped.png", dpi=120)
    files.append("fig4_4_clipped.png")

    # Fig. 4-5: slice cd_z0 = 0, the OE region in (c_x0, cd_x0, c_z0).
    omega = math.sqrt(g / z_f)
    rng = np.random.default_rng(1)
    n = 6000
    c_x = rng.uniform(-0.5, 0.5, n)
    c_z = rng.uniform(0.6, 1.4, n)
    cd_x = rng.uniform(-3.0, 3.0, n) * omega * c_x
    xs = np.stack([c_x, c_z, cd_x, np.zeros(n)], -1)
    res = vhip.simulate(
        jnp.asarray(xs, jnp.float32), z_f, g, controller="orbital_energy", duration=8.0
    )
    bal = np.asarray(res.balanced)
    zs = np.linspace(0.6, 1.4, 30)
    r_z = np.array([study.velocity_ratio_at_height(False, z, g, z_f) for z in zs])
    cx = np.linspace(-0.5, 0.5, 30)
    CX, ZZ = np.meshgrid(cx, zs)
    VX = -r_z[:, None] * omega * CX
    fig = Figure(figsize=(7, 6))
    ax = fig.add_subplot(projection="3d")
    ax.plot_surface(CX, VX, ZZ, alpha=0.35, color="tab:blue")
    ax.scatter(c_x[bal], cd_x[bal], c_z[bal], s=1, c="tab:green", label="simulated: balanced")
    ax.set_xlabel("$c_{x,0}$ [m]")
    ax.set_ylabel("$\\dot c_{x,0}$ [m/s]")
    ax.set_zlabel("$c_{z,0}$ [m]")
    ax.set_title("Fig. 4-5: OE region (4.25) at $\\dot c_{z,0}=0$ (surface: boundary)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "fig4_5_roa_3d.png", dpi=120)
    files.append("fig4_5_roa_3d.png")

    # Fig. 4-6: slice cd_z0 = 0, c_z0 = z_f.
    n = 8000
    c_x = rng.uniform(-0.5, 0.5, n)
    cd_x = rng.uniform(-3.0, 3.0, n) * omega * c_x
    xs = np.stack([c_x, np.full(n, z_f), cd_x, np.zeros(n)], -1)
    fig = Figure(figsize=(11, 4.5))
    axes = fig.subplots(1, 2, sharey=True)
    cxl = np.linspace(-0.5, 0.5, 3)
    for ax, ctrl, r in (
        (axes[0], "orbital_energy", ratios["orbital_energy"]),
        (axes[1], "clipped", ratios["clipped"]),
    ):
        res = vhip.simulate(jnp.asarray(xs, jnp.float32), z_f, g, controller=ctrl, duration=8.0)
        bal = np.asarray(res.balanced)
        ax.scatter(c_x[~bal], cd_x[~bal], s=1, c="0.8", label="simulated: falls")
        ax.scatter(c_x[bal], cd_x[bal], s=1, c="tab:green", label="simulated: balanced")
        ax.plot(cxl, -omega * cxl, "k--", label="LIP (4.15)")
        ax.plot(
            cxl, -r * omega * cxl, "tab:blue", label=f"closed-form boundary ({r:.3f} $\\omega$)"
        )
        if ctrl == "orbital_energy":
            ax.plot(
                cxl,
                -omega / math.sqrt(2) * cxl,
                "tab:red",
                lw=0.8,
                label="necessary condition (4.7)",
            )
        ax.set_title(f"{ctrl.replace('_', ' ')} controller")
        ax.set_xlabel("$c_{x,0}$ [m]")
        ax.legend(fontsize=7, markerscale=6)
    axes[0].set_ylabel("$\\dot c_{x,0}$ [m/s]")
    fig.suptitle("Fig. 4-6: slice $\\dot c_{z,0} = 0$, $c_{z,0} = z_f$")
    fig.tight_layout()
    fig.savefig(out / "fig4_6_roa_slice.png", dpi=120)
    files.append("fig4_6_roa_slice.png")
    return files


def _fmt(v, spec: str) -> str:
    return "n/a" if v is None else format(v, spec)


def format_table(s: dict) -> str:
    """A short human-readable table of the study's headline numbers."""
    agree = s["roa_agreement_by_controller"]
    rows = [
        ("quantity", "orbital energy", "clipped", "thesis (OE / clipped)"),
        (
            "velocity ratio (closed form)",
            f"{s['velocity_ratio_orbital_energy']:.4f}",
            f"{s['velocity_ratio_clipped']:.4f}",
            "0.94 / 0.71",
        ),
        (
            "velocity ratio (simulated)",
            f"{np.mean(s['velocity_ratio_orbital_energy_simulated']):.4f}",
            f"{np.mean(s['velocity_ratio_clipped_simulated']):.4f}",
            "",
        ),
        (
            "reduction vs LIP",
            f"{s['velocity_reduction_orbital_energy']:.1%}",
            f"{s['velocity_reduction_clipped']:.1%}",
            "6% / 39% (text; 29% by (4.27))",
        ),
        (
            "CoP equivalent (c_x0=-0.4 m)",
            f"{100 * s['cop_equivalent_orbital_energy_m']:.2f} cm",
            f"{100 * s['cop_equivalent_clipped_m']:.2f} cm",
            "2.3 cm / 11.7 cm",
        ),
        (
            "ROA agreement (off boundary)",
            _fmt(agree["orbital_energy"]["agreement_off_boundary"], ".5f"),
            _fmt(agree["clipped"]["agreement_off_boundary"], ".5f"),
            "",
        ),
        (
            "undecided at the horizon",
            str(agree["orbital_energy"]["undecided"]),
            str(agree["clipped"]["undecided"]),
            "",
        ),
    ]
    widths = [max(len(r[i]) for r in rows) for i in range(4)]
    lines = ["  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)) for r in rows]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)


def configure_parser(p: argparse.ArgumentParser) -> None:
    """Options of ``jaxloco vhip-roa`` (defaults shown in ``--help``)."""
    p.add_argument("--out", default="results/vhip_roa", help="output folder")
    p.add_argument(
        "--samples",
        type=bounded_int(1, MAX_SAMPLES),
        default=100_000,
        help="random states per controller (at most 2^31)",
    )
    p.add_argument("--g", type=positive_float(), default=vhip.G, help="gravity magnitude [m/s^2]")
    p.add_argument(
        "--z-final", type=positive_float(), default=1.0, help="desired final CoM height [m]"
    )
    p.add_argument(
        "--duration", type=positive_float(MAX_DURATION_S), default=8.0, help="rollout horizon [s]"
    )
    p.add_argument(
        "--dt",
        type=positive_float(study.MAX_DT),
        default=0.01,
        help="(rescaled-time) RK4 step [s]",
    )
    p.add_argument("--seed", type=bounded_int(0, 2**32 - 1), default=0, help="sampler seed")
    p.add_argument("--no-figures", action="store_true", help="skip the PNGs")
    p.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    add_json_flag(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Entry point of ``jaxloco vhip-roa``; returns the exit status."""
    study.check_options(args.samples, args.g, args.z_final, args.duration, args.dt)
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {str(out)!r} exists and is not a folder")
    s = study.run(
        out=out,
        z_f=args.z_final,
        progress=not args.no_progress,
        **options_of(args, ("samples", "g", "seed", "duration", "dt")),
    )
    if not args.no_figures:
        ratios = {k: s[f"velocity_ratio_{k}"] for k in study.CONTROLLERS}
        s["figures"] = make_figures(out, args.z_final, args.g, ratios)
    write_json(out / "summary.json", s)
    human = (
        format_table(s)
        + f"\nwrote {out / 'summary.json'} ({s['wall_time_s']:.1f} s, {s['device']})"
    )
    emit(args, s, human)
    return 0


__all__ = ["configure_parser", "format_table", "make_figures", "run"]
