"""``jaxloco stand``: batched Atlas standing with random pelvis pushes (thesis ch. 3).

Runs :class:`~jaxloco.control.balance.StandingController` in ``B`` MJX worlds from the
``stand`` keyframe. World 0 is never pushed (the standing reference); every other world
gets one horizontal push on the pelvis with a uniformly random direction, a magnitude
uniform in ``[0, F]`` and duration ``D``, starting at a random time in
``[0.3, 0.6] s``. Writes to ``--out``:

- ``summary.json``: ``fall_rate``, ``max_com_error_m`` (worlds that did not fall),
  ``qp_nonconverged`` (ticks, all worlds), ``controlled_steps_per_s``, ``device``, and
  more (see :func:`summarize`);
- ``trajectories.png``: CoM / ICP / CoP of a few worlds over the support polygon;
- ``fall_rate_vs_impulse.png``: fall rate vs push impulse, with the LIP prediction (the
  ICP leaving the support polygon, :func:`lip_max_impulse`);
- ``stand.gif``: one world rendered with MuJoCo, when offscreen OpenGL works
  (``MUJOCO_GL=egl`` on a GPU machine; the rendering runs in a subprocess).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from jaxloco import robot as rb
from jaxloco import sim
from jaxloco.control.balance import StandingController

_PUSH_WINDOW = (0.3, 0.6)


def lip_max_impulse(distance, omega, mass, duration):
    """Largest push impulse the LIP rejects without stepping (ICP stays in the polygon).

    With the CoP held at the polygon edge a distance ``d`` from the initial ICP in the push
    direction and a constant push force ``F`` for ``D`` seconds, the ICP error
    ``e = xi - p`` obeys ``e_dot = omega e + F / (m omega)`` (from (2.16) with the push), so
    ``e(D) <= 0`` iff ``F D <= m omega^2 d D e^{omega D} / (e^{omega D} - 1)``; for
    ``D -> 0`` this is ``m omega d``.

    Args:
      distance: ICP-to-edge distance in the push direction, m (broadcasts).
      omega: ``sqrt(g / z0)``, 1/s.
      mass: kg.
      duration: push duration ``D``, s.

    Returns:
      Maximum impulse, N s.
    """
    wD = np.asarray(omega * np.asarray(duration, float))
    factor = np.where(wD > 1e-9, wD * np.exp(wD) / np.expm1(np.maximum(wD, 1e-9)), 1.0)
    return mass * omega * np.asarray(distance) * factor


def edge_distance(origin, direction, lo, hi):
    """Distance from ``origin`` (inside) to the boundary of the box ``[lo, hi]`` along unit
    ``direction``; ``(..., 2)`` arrays."""
    direction = np.asarray(direction, float)
    with np.errstate(divide="ignore", invalid="ignore"):
        t_hi = np.where(direction > 1e-12, (hi - origin) / direction, np.inf)
        t_lo = np.where(direction < -1e-12, (lo - origin) / direction, np.inf)
    return np.min(np.minimum(t_hi, t_lo), axis=-1)


def configure_parser(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--batch", type=int, default=32, help="number of worlds B")
    parser.add_argument("--duration", type=float, default=3.0, help="simulated time T, s")
    parser.add_argument(
        "--push-force", type=float, default=400.0, help="max push force F (uniform in [0, F]), N"
    )
    parser.add_argument("--push-duration", type=float, default=0.1, help="push duration D, s")
    parser.add_argument("--out", type=Path, required=True, help="output directory")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--solver",
        choices=("newton", "jaxloco", "boxosqp"),
        default="newton",
        help="QP solver (newton: projected Newton on the condensed QP, condensed only)",
    )
    parser.add_argument(
        "--formulation",
        choices=("condensed", "full"),
        default="condensed",
        help="QP over rho only (vdot eliminated) or over (vdot, rho)",
    )
    parser.add_argument(
        "--max-iter",
        type=int,
        default=None,
        help="QP iterations per tick (default: 8 Newton steps)",
    )
    parser.add_argument("--impl", choices=sim.IMPLS, default="jax", help="MJX implementation")
    parser.add_argument("--log-every", type=int, default=10, help="log decimation (ticks)")
    parser.add_argument("--no-render", action="store_true", help="skip the GIF")
    parser.add_argument(
        "--render-seconds", type=float, default=2.5, help="length of the GIF (from t = 0), s"
    )
    parser.set_defaults(func=run)


def make_pushes(batch: int, max_force: float, duration: float, seed: int):
    """World 0 unpushed; the others a random horizontal push (see module docstring)."""
    rng = np.random.default_rng(seed)
    theta = rng.uniform(0, 2 * np.pi, batch)
    mag = rng.uniform(0, max_force, batch)
    mag[0] = 0.0
    force = np.stack([mag * np.cos(theta), mag * np.sin(theta), np.zeros(batch)], -1)
    t0 = rng.uniform(*_PUSH_WINDOW, batch)
    return force, t0, np.full(batch, duration)


def summarize(robot, ctl, result, force, t0, duration, steps, wall_s, compile_s, args):
    """The ``summary.json`` dictionary (plain Python types)."""
    s = jax.tree_util.tree_map(np.asarray, result.summary)
    batch = force.shape[0]
    fell = s.fell.astype(bool)
    params = ctl.default_params()
    com_ref = np.asarray(params.com_ref)
    mass = robot.total_mass
    z0 = float(com_ref[2])
    omega = float(np.sqrt(9.81 / z0))
    corners = _corner_positions(robot)
    lo, hi = corners[:, :2].min(0), corners[:, :2].max(0)
    mag = np.linalg.norm(force, axis=-1)
    direction = force[:, :2] / np.maximum(mag[:, None], 1e-12)
    dist = edge_distance(com_ref[:2], direction, lo, hi)
    impulse = mag * duration
    lip = lip_max_impulse(dist, omega, mass, duration)
    pushed = mag > 0
    ok = ~fell
    out = {
        "fall_rate": float(fell.mean()),
        "max_com_error_m": float(s.max_com_error[ok].max()) if ok.any() else None,
        "max_com_error_unpushed_m": float(s.max_com_error[0]),
        "com_drift_unpushed_m": float(
            np.linalg.norm(np.asarray(result.log.com[0, -1] - result.log.com[0, 0]))
        ),
        "qp_nonconverged": int(s.qp_nonconverged.sum()),
        "qp_nonconverged_fraction": float(s.qp_nonconverged.sum() / (batch * steps)),
        "qp_max_iterations": int(s.qp_max_iterations.max()),
        "max_centroidal_residual": float(s.max_centroidal_residual.max()),
        "saturated_tick_fraction": float(s.saturated_ticks.sum() / (batch * steps)),
        "max_cone_violation_N": float(s.max_cone_violation.max()),
        "controlled_steps_per_s": float(batch * steps / wall_s),
        "device": f"{jax.default_backend()}: {jax.devices()[0].device_kind}",
        "batch": batch,
        "duration_s": steps * float(robot.mj_model.opt.timestep),
        "steps": steps,
        "solver": ctl.solver,
        "formulation": ctl.formulation,
        "qp_max_iter": ctl.max_iter,
        "impl": args.impl,
        "push_force_max_N": args.push_force,
        "push_duration_s": duration,
        "push_window_s": list(_PUSH_WINDOW),
        "wall_s": wall_s,
        "compile_s": compile_s,
        "lip": {
            "omega": omega,
            "z0": z0,
            "mass": mass,
            "support_lo": lo.tolist(),
            "support_hi": hi.tolist(),
        },
        "lip_agreement": {
            # Pushes the LIP says are recoverable (impulse below its bound) vs outcome.
            "pushed": int(pushed.sum()),
            "lip_recoverable_and_stood": int((pushed & (impulse <= lip) & ok).sum()),
            "lip_recoverable_but_fell": int((pushed & (impulse <= lip) & fell).sum()),
            "lip_unrecoverable_but_stood": int((pushed & (impulse > lip) & ok).sum()),
            "lip_unrecoverable_and_fell": int((pushed & (impulse > lip) & fell).sum()),
        },
        "worlds": {
            "impulse_Ns": impulse.tolist(),
            "lip_max_impulse_Ns": lip.tolist(),
            "direction_rad": np.arctan2(direction[:, 1], direction[:, 0]).tolist(),
            "push_start_s": np.asarray(t0).tolist(),
            "fell": fell.tolist(),
        },
    }
    return out


def _corner_positions(robot) -> np.ndarray:
    import mujoco

    from jaxloco.control.balance import CORNER_SITES

    mj = robot.mj_model
    d = mujoco.MjData(mj)
    d.qpos[:] = np.asarray(robot.keyframes["stand"])
    mujoco.mj_kinematics(mj, d)
    return np.array([d.site_xpos[mj.site(s).id] for s in CORNER_SITES])


def plot(out_dir: Path, robot, result, summary, n_worlds: int = 4) -> list[str]:
    """Write the trajectory and fall-rate plots; returns their file names."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    log = jax.tree_util.tree_map(np.asarray, result.log)
    corners = _corner_positions(robot)
    impulse = np.asarray(summary["worlds"]["impulse_Ns"])
    fell = np.asarray(summary["worlds"]["fell"])
    order = np.argsort(impulse)
    pick = [0] + [int(i) for i in order[np.linspace(1, len(order) - 1, n_worlds - 1).astype(int)]]
    pick = sorted(set(pick))[:n_worlds] if len(order) > 1 else [0]
    fig, axes = plt.subplots(1, 2, figsize=(12, 5))
    ax = axes[0]
    for foot in (corners[:4], corners[4:]):
        hull = foot[[0, 2, 3, 1, 0], :2]
        ax.plot(hull[:, 0], hull[:, 1], "k-", lw=1)
    for i in pick:
        (line,) = ax.plot(
            log.com[i, :, 0],
            log.com[i, :, 1],
            "-",
            lw=1.5,
            label=f"world {i}: {impulse[i]:.0f} N s{' (fell)' if fell[i] else ''}",
        )
        ax.plot(log.icp[i, :, 0], log.icp[i, :, 1], "--", color=line.get_color(), lw=1)
        ax.plot(log.cop[i, :, 0], log.cop[i, :, 1], ":", color=line.get_color(), lw=1)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title("CoM (solid), ICP (dashed), CoP (dotted)")
    ax.legend(fontsize=7)
    ax = axes[1]
    t = log.time[0]
    for i in pick:
        ax.plot(t, log.com[i, :, 0] - log.com[i, 0, 0], label=f"world {i} x")
        ax.plot(t, log.com[i, :, 1] - log.com[i, 0, 1], "--", label=f"world {i} y")
    ax.set_xlabel("t (s)")
    ax.set_ylabel("CoM displacement (m)")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out_dir / "trajectories.png", dpi=120)
    plt.close(fig)

    lip = np.asarray(summary["worlds"]["lip_max_impulse_Ns"])
    pushed = impulse > 0
    ratio = impulse[pushed] / lip[pushed]
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.5))
    for ax, xval, xlabel, vline in (
        (axes[0], impulse[pushed], "push impulse |F| D (N s)", None),
        (axes[1], ratio, "impulse / LIP bound (ICP leaves the support polygon)", 1.0),
    ):
        if xval.size:
            edges = np.linspace(0, xval.max() * 1.0001 + 1e-9, min(12, max(2, xval.size // 4)) + 1)
            idx = np.clip(np.digitize(xval, edges) - 1, 0, len(edges) - 2)
            rate = [
                fell[pushed][idx == k].mean() if np.any(idx == k) else np.nan
                for k in range(len(edges) - 1)
            ]
            centers = 0.5 * (edges[1:] + edges[:-1])
            ax.plot(centers, rate, "o-", label="MJX Atlas + momentum QP")
            ax.scatter(xval, fell[pushed] * 1.0, s=8, alpha=0.3, c="gray", label="worlds")
        if vline is not None:
            ax.axvline(vline, color="r", ls="--", label="LIP prediction")
        else:
            lo_hi = (lip[pushed].min(), lip[pushed].max()) if pushed.any() else (0, 0)
            ax.axvspan(*lo_hi, color="r", alpha=0.15, label="LIP bound range (all directions)")
        ax.set_xlabel(xlabel)
        ax.set_ylabel("fall rate")
        ax.set_ylim(-0.05, 1.05)
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out_dir / "fall_rate_vs_impulse.png", dpi=120)
    plt.close(fig)
    return ["trajectories.png", "fall_rate_vs_impulse.png"]


def render(out_dir: Path, qpos: np.ndarray, fps: float, timeout: float = 600) -> str:
    """Render ``qpos`` frames to ``stand.gif`` in a subprocess (``MUJOCO_GL`` egl, then
    osmesa); the frames stay in ``render_qpos.npz`` for re-rendering. Returns a status
    string for the summary."""
    npz = out_dir / "render_qpos.npz"
    np.savez(npz, qpos=qpos, fps=fps)
    errors = []
    for gl in [os.environ["MUJOCO_GL"]] if "MUJOCO_GL" in os.environ else ["egl", "osmesa"]:
        env = dict(os.environ, MUJOCO_GL=gl)
        cmd = [sys.executable, "-m", "jaxloco.control.render", str(npz), str(out_dir / "stand.gif")]
        p = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=timeout)
        if p.returncode == 0:
            return f"ok (MUJOCO_GL={gl})"
        errors.append(f"MUJOCO_GL={gl}: {(p.stderr.strip().splitlines() or ['?'])[-1]}")
    return "unavailable: " + "; ".join(errors)


def run(args) -> int:
    if args.batch < 1:
        raise ValueError(f"--batch must be >= 1; got {args.batch}")
    if not args.duration > 0:
        raise ValueError(f"--duration must be > 0; got {args.duration}")
    if args.push_force < 0 or args.push_duration < 0:
        raise ValueError("--push-force and --push-duration must be >= 0")
    max_iter, formulation = args.max_iter, args.formulation
    if max_iter is None:
        max_iter = 8 if args.solver == "newton" else 100
    if args.log_every < 1 or max_iter < 1:
        raise ValueError("--log-every and --max-iter must be >= 1")
    if args.solver == "newton" and formulation != "condensed":
        raise ValueError("--solver newton needs --formulation condensed")
    out_dir = Path(args.out)
    out_dir.mkdir(parents=True, exist_ok=True)
    robot = rb.load("atlas")
    ctl = StandingController(robot, solver=args.solver, max_iter=max_iter, formulation=formulation)
    dt = float(robot.mj_model.opt.timestep)
    steps = int(np.ceil(args.duration / dt / args.log_every)) * args.log_every
    model = sim.sim_model(robot, args.impl)
    d0 = sim.initial_data(robot, args.batch, model=model)
    force, t0, dur = make_pushes(args.batch, args.push_force, args.push_duration, args.seed)
    push = sim.Disturbances.pulse(jnp.asarray(force, d0.qvel.dtype), t0, dur)
    params = sim.batch_params(ctl.default_params(), args.batch)
    fn = sim.make_simulator(robot, ctl, steps, impl=args.impl, log_every=args.log_every)
    print(f"stand: compiling {args.batch} worlds x {steps} ticks ...", file=sys.stderr)
    t = time.perf_counter()
    compiled = fn.compile(params, d0, push)
    compile_s = time.perf_counter() - t
    t = time.perf_counter()
    result = jax.block_until_ready(compiled(params, d0, push))
    wall_s = time.perf_counter() - t
    summary = summarize(
        robot, ctl, result, force, t0, args.push_duration, steps, wall_s, compile_s, args
    )
    summary["plots"] = plot(out_dir, robot, result, summary)
    if args.no_render:
        summary["render"] = "skipped"
    else:
        imp = np.asarray(summary["worlds"]["impulse_Ns"])
        stood = ~np.asarray(summary["worlds"]["fell"])
        world = int(np.argmax(np.where(stood, imp, -1.0)))
        summary["render_world"] = world
        fps = 1.0 / (dt * args.log_every)
        n = max(1, int(round(getattr(args, "render_seconds", 2.5) * fps)))
        summary["render"] = render(out_dir, np.asarray(result.log.qpos[world, :n]), fps=fps)
    (out_dir / "summary.json").write_text(json.dumps(summary, indent=2))
    keys = ("fall_rate", "max_com_error_m", "qp_nonconverged", "controlled_steps_per_s", "render")
    print(json.dumps({k: summary[k] for k in keys}))
    return 0
