"""Figures and headline numbers of the committed results.

Reads ``experiments/results/<benchmark>/<device>.json`` and writes
``experiments/results/report/*.png`` (each panel's legend names the device and the date of
the run) and ``headlines.md`` (the numbers the README quotes, with their devices)::

    python experiments/report.py [--results DIR] [--out DIR]

A result's date is its ``date`` field, else the date of the commit that last changed its
content (git), else "undated".
"""

from __future__ import annotations

import argparse
import functools
import json
import subprocess
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

HERE = Path(__file__).resolve().parent
DEVICE_ORDER = ("cpu", "h100", "h200")
DEVICE_NAMES = {"cpu": "CPU (2 cores)", "h100": "H100 80 GB", "h200": "H200"}
COLORS = {"cpu": "tab:gray", "h100": "tab:blue", "h200": "tab:orange"}


def _strict_load(path: Path):
    def reject(constant):
        raise ValueError(f"{path}: non-strict JSON constant {constant}")

    return json.loads(path.read_text(), parse_constant=reject)


class Results:
    """The result files under one folder: ``get(benchmark)`` -> {device: document}."""

    def __init__(self, root: Path):
        self.root = root

    def get(self, benchmark: str) -> dict[str, dict]:
        folder = self.root / benchmark
        if not folder.is_dir():
            return {}
        docs = {p.stem: _strict_load(p) for p in sorted(folder.glob("*.json"))}
        return dict(sorted(docs.items(), key=lambda kv: _device_rank(kv[0])))

    def date(self, benchmark: str, device: str) -> str:
        path = self.root / benchmark / f"{device}.json"
        doc = _strict_load(path)
        if isinstance(doc.get("date"), str):
            return doc["date"][:10]
        return _git_date(path, self.root)


def _device_rank(device: str) -> tuple[int, str]:
    return (DEVICE_ORDER.index(device) if device in DEVICE_ORDER else len(DEVICE_ORDER), device)


@functools.cache
def _git_dates(root: Path) -> dict[str, str]:
    """Path (relative to the repository) -> date of the last commit that changed its content.

    One ``git log`` over ``root``; pure renames (R100) are followed back to the older name.
    """
    try:
        top = subprocess.run(["git", "-C", str(root), "rev-parse", "--show-toplevel"],
                             capture_output=True, text=True, timeout=30)  # fmt: skip
        log = subprocess.run(
            ["git", "-C", str(root), "log", "-M", "--name-status", "--format=@%cs", "--", "."],
            capture_output=True,
            text=True,
            timeout=60,
        )
    except (OSError, subprocess.SubprocessError):
        return {}
    if top.returncode != 0 or log.returncode != 0:
        return {}
    dates: dict[str, str] = {}
    alias: dict[str, str] = {}  # older name -> current name
    date = None
    for line in log.stdout.splitlines():
        if line.startswith("@"):
            date = line[1:]
            continue
        fields = line.split("\t")
        if len(fields) < 2:
            continue
        status, path = fields[0], fields[-1]
        current = alias.get(path, path)
        if status == "R100":
            alias[fields[1]] = current
        elif status[0] in "AMR" and current not in dates:
            dates[current] = date
    return {str(Path(top.stdout.strip()) / k): v for k, v in dates.items()}


def _git_date(path: Path, root: Path) -> str:
    """Date of the last commit that changed ``path``'s content (renames do not count)."""
    return _git_dates(root.resolve()).get(str(path.resolve()), "undated")


def _label(results: Results, benchmark: str, device: str, what: str = "") -> str:
    name = DEVICE_NAMES.get(device, device)
    return f"{name}{', ' + what if what else ''} ({results.date(benchmark, device)})"


def _loglog(ax, title, ylabel):
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("batch")
    ax.set_ylabel(ylabel)
    ax.set_title(title, fontsize=10)
    ax.grid(True, which="both", alpha=0.3)
    if ax.lines:
        ax.legend(fontsize=7)


def _series(ax, rows, x, y, **style):
    pts = sorted((r[x], r[y]) for r in rows if r.get(x) and r.get(y))
    if pts:
        ax.plot(*zip(*pts, strict=True), marker="o", ms=3, **style)
    return pts


def throughput(results: Results, out: Path) -> Path:
    """Rollouts, physics steps and env steps per second against batch size, per device."""
    fig, axes = plt.subplots(2, 2, figsize=(11, 8))
    ax = axes[0, 0]
    for dev, doc in results.get("bench_vhip").items():
        lab = _label(results, "bench_vhip", dev)
        c = COLORS.get(dev)
        _series(ax, doc["rows"], "batch", "ours_rollouts_per_s", color=c, label=lab)
        _series(ax, doc["rows"], "batch", "baseline_rollouts_per_s", color=c, ls=":",
                label=f"{lab}, fixed 1 ms RK4")  # fmt: skip
    _loglog(ax, "vhip.simulate, 3 s horizon (rescaled-time RK4)", "rollouts / s")

    ax = axes[0, 1]
    for dev, doc in results.get("bench_sweep").items():
        rows = doc.get("rows", {})
        lab = _label(results, "bench_sweep", dev)
        _series(ax, rows.get("jax", []), "batch", "rollouts_per_s", color=COLORS.get(dev),
                label=f"{lab}, pure JAX")  # fmt: skip
    _loglog(ax, "sweep engine, VHIP, 3 s horizon", "rollouts / s")

    ax = axes[1, 0]
    for bench in ("bench_robot", "bench_robot_step"):
        for dev, doc in results.get(bench).items():
            atlas = (doc.get("step_jax") or {}).get("atlas") or []
            if atlas:
                _series(ax, atlas, "batch", "steps_per_s", color=COLORS.get(dev),
                        label=_label(results, bench, dev, "JAX impl."))  # fmt: skip
    for dev, doc in results.get("bench_robot_warp").items():
        atlas = (doc.get("step_warp") or {}).get("atlas") or []
        _series(ax, atlas, "batch", "steps_per_s", color=COLORS.get(dev), ls="--",
                label=_label(results, "bench_robot_warp", dev, "Warp impl."))  # fmt: skip
    _loglog(ax, "mjx.step, Atlas", "physics steps / s")

    ax = axes[1, 1]
    styles = {"VHIPBalance": "-", "LIPStepRecovery": "--", "AtlasBalance": ":"}
    for dev, doc in results.get("bench_envs").items():
        for env, res in doc.get("results", {}).items():
            lab = _label(results, "bench_envs", dev, env)
            _series(ax, res.get("functional", []), "batch", "steps_per_s",
                    color=COLORS.get(dev), ls=styles.get(env, "-"), label=lab)  # fmt: skip
    _loglog(ax, "environments, functional (jit) step", "env steps / s")
    fig.tight_layout()
    return _save(fig, out / "throughput.png")


QP_MODES = {
    "fixed_warm": "jaxloco.qp, 30 warm steps",
    "warm": "jaxloco.qp, warm start",
    "cold": "jaxloco.qp, cold start",
    "qpax": "qpax",
}
QP_COLORS = {"fixed_warm": "tab:blue", "warm": "tab:orange", "cold": "tab:green", "qpax": "tab:red"}


def qp(results: Results, out: Path) -> Path:
    """Batched QP solves per second (Atlas whole-body-control QPs) per device and mode."""
    docs = results.get("bench_qp")
    fig, axes = plt.subplots(1, max(len(docs), 1), figsize=(4.2 * max(len(docs), 1), 3.8),
                             squeeze=False)  # fmt: skip
    for ax, (dev, doc) in zip(axes[0], docs.items(), strict=False):
        for mode, name in QP_MODES.items():
            rows = [
                {"batch": b["batch"], "rate": b[mode].get("solves_per_s")}
                for b in doc.get("batches", [])
                if isinstance(b.get(mode), dict)
            ]
            style = {"ls": ":" if mode == "qpax" else "-", "color": QP_COLORS[mode]}
            _series(ax, rows, "batch", "rate", label=name, **style)
        _loglog(ax, _label(results, "bench_qp", dev), "solves / s")
    fig.suptitle("QP solver on real Atlas WBC QPs (n = 68), float32", fontsize=11)
    fig.tight_layout()
    return _save(fig, out / "qp.png")


def _closed_loop_rows(results: Results):
    """(label, controlled steps/s, device) of every closed-loop configuration measured."""
    rows = []
    for bench in ("bench_wbc", "bench_wbc_warp"):
        for dev, doc in results.get(bench).items():
            seen = set()
            for key in ("closed_loop", "closed_loop_solvers", "closed_loop_warp"):
                for r in doc.get(key, []):
                    rate = r.get("controlled_steps_per_s")
                    if not rate:
                        continue
                    what = f"{r.get('solver', '?')}, {r.get('impl', 'jax')} sim"
                    if r.get("sim_options"):
                        what += f" ({r['sim_options']})"
                    what += f", batch {r.get('batch')}"
                    if (what, dev) in seen:
                        continue
                    seen.add((what, dev))
                    rows.append((_label(results, bench, dev, what), rate, dev))
    return rows


def closed_loop(results: Results, out: Path) -> Path:
    """Controlled Atlas steps per second (MJX step + whole-body controller), per setup."""
    rows = sorted(_closed_loop_rows(results), key=lambda r: r[1])
    fig, ax = plt.subplots(figsize=(11, 0.35 * len(rows) + 1.5))
    ax.barh(range(len(rows)), [r[1] for r in rows], color=[COLORS.get(r[2]) for r in rows])
    ax.set_yticks(range(len(rows)), [r[0] for r in rows], fontsize=7)
    ax.set_xscale("log")
    ax.axvline(1e6, color="k", lw=0.8, ls="--")
    ax.set_xlabel("controlled steps / s (MJX step + momentum QP controller, pushes)")
    ax.set_title("Atlas closed loop", fontsize=10)
    fig.tight_layout()
    fig.subplots_adjust(left=0.36)
    return _save(fig, out / "closed_loop.png")


def chapter4(results: Results, out: Path) -> Path:
    """Chapter 4: lower velocity limits, closed form vs simulated bisection vs the thesis."""
    docs = results.get("vhip_roa")
    fig, ax = plt.subplots(figsize=(6, 3.6))
    thesis = {"orbital_energy": 0.94, "clipped": 0.71}
    for i, (dev, _) in enumerate(docs.items()):
        doc = _strict_load(results.root / "vhip_roa" / dev / "summary.json")
        for j, ctrl in enumerate(("orbital_energy", "clipped")):
            sim = doc[f"velocity_ratio_{ctrl}_simulated"]
            vals = [doc[f"velocity_ratio_{ctrl}"], max(sim), thesis[ctrl]]
            xs = [3 * j + k + 0.25 * i for k in range(3)]
            ax.bar(xs, vals, width=0.8, color=["tab:blue", "tab:green", "tab:gray"])
            for x, v in zip(xs, vals, strict=True):
                ax.text(x, v + 0.01, f"{v:.3f}", ha="center", fontsize=7)
    ax.set_xticks([0, 1, 2, 3, 4, 5], ["closed form", "simulated", "thesis"] * 2, fontsize=7)
    ax.text(1, -0.16, "orbital energy (4.20)", ha="center", transform=ax.get_xaxis_transform())
    ax.text(4, -0.16, "clipped (4.22)", ha="center", transform=ax.get_xaxis_transform())
    ax.set_ylabel("lower velocity limit / sqrt(g / z_f)")
    when = ", ".join(f"{DEVICE_NAMES.get(d, d)} ({_vhip_roa_date(results, d)})" for d in docs)
    ax.set_title(f"Chapter 4 regions of attraction: {when}", fontsize=9)
    fig.tight_layout()
    return _save(fig, out / "chapter4.png")


def _vhip_roa_date(results: Results, device: str) -> str:
    path = results.root / "vhip_roa" / device / "summary.json"
    doc = _strict_load(path)
    return doc["date"][:10] if isinstance(doc.get("date"), str) else _git_date(path, results.root)


class _Folders(Results):
    """Command output folders (``vhip_roa/<device>/summary.json``) as benchmarks."""

    def get(self, benchmark):
        folder = self.root / benchmark
        if not folder.is_dir():
            return {}
        return {p.parent.name: {} for p in sorted(folder.glob("*/summary.json"))}


def _best(rows, key):
    rows = [r for r in rows if r.get(key)]
    return max(rows, key=lambda r: r[key]) if rows else None


def headlines(results: Results) -> list[str]:
    """The README's headline numbers, each with its device and date."""
    out = []

    def add(bench, dev, text):
        out.append(f"- {text} — {DEVICE_NAMES.get(dev, dev)}, {results.date(bench, dev)}")

    for dev, doc in results.get("bench_vhip").items():
        r = _best(doc["rows"], "ours_rollouts_per_s")
        add("bench_vhip", dev, f"`vhip.simulate` (3 s horizon): {r['ours_rollouts_per_s']:.3g} "
            f"rollouts/s at batch {r['batch']:,}, {r['speed_ratio_ours_over_baseline']:.2g}× "
            "the fixed 1 ms RK4")  # fmt: skip
    for dev, doc in results.get("bench_sweep").items():
        r = _best(doc.get("rows", {}).get("jax", []), "rollouts_per_s")
        if r:
            add("bench_sweep", dev, f"sweep engine (pure JAX): {r['rollouts_per_s']:.3g} "
                f"rollouts/s at batch {r['batch']:,}")  # fmt: skip
    for dev, doc in results.get("bench_qp").items():
        best = {}
        for b in doc.get("batches", []):
            for mode in QP_MODES:
                rate = (b.get(mode) or {}).get("solves_per_s") if mode != "qpax" else None
                if rate and rate > best.get(mode, 0):
                    best[mode] = rate
        if best:
            mode = max(best, key=best.get)
            add("bench_qp", dev, f"`jaxloco.qp` on Atlas WBC QPs: {best[mode]:.3g} solves/s "
                f"({QP_MODES.get(mode, mode)})")  # fmt: skip
    for label, rate, _dev in sorted(_closed_loop_rows(results), key=lambda r: -r[1])[:1]:
        out.append(f"- Atlas closed loop: {rate:.3g} controlled steps/s — {label}")
    for dev, doc in results.get("bench_envs").items():
        for env, res in doc.get("results", {}).items():
            r = _best(res.get("functional", []), "steps_per_s")
            if r:
                add("bench_envs", dev, f"`{env}` functional env: {r['steps_per_s']:.3g} env "
                    f"steps/s at batch {r['batch']:,}")  # fmt: skip
    return out


def _save(fig, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__.splitlines()[0],
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    parser.add_argument("--results", type=Path, default=HERE / "results", help="results folder")
    parser.add_argument("--out", type=Path, default=None, help="figures (default: RESULTS/report)")
    args = parser.parse_args(argv)
    if not args.results.is_dir():
        parser.error(f"no results folder {args.results}")
    results = Results(args.results)
    out = args.out or args.results / "report"
    written = [
        throughput(results, out),
        qp(results, out),
        closed_loop(results, out),
        chapter4(_Folders(args.results), out),
    ]
    lines = headlines(results)
    (out / "headlines.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    for path in written:
        print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
