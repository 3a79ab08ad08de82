"""Plots of sweep results: the sampled slice with the closed-form boundary."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
from matplotlib.figure import Figure

from jaxloco import vhip


def _plot_axes(box) -> tuple[int, int]:
    """The two free coordinates to plot (``c_x``, ``cd_x`` first for a VHIP box)."""
    free = [i for i, f in enumerate(box.free) if f]
    pref = [i for i in (0, 2) if i in free] if len(box.names) == 4 else free
    axes = (pref + [i for i in free if i not in pref] + [0, 1])[:2]
    if axes[0] == axes[1]:
        axes = [axes[0], (axes[0] + 1) % len(box.names)]
    return axes[0], axes[1]


def scatter(path, sub, box, classify, title: str, boundary_label: str) -> str:
    """Scatter of (a subsample of) a sweep on two free coordinates, colored by the simulated
    outcome, off-boundary mismatches marked, and the closed-form boundary ``classify``."""
    i, j = _plot_axes(box)
    names = box.names
    xs, ys = sub[names[i]], sub[names[j]]
    bal, cf, near = (np.asarray(sub[k], bool) for k in ("balanced", "closed_form", "near_boundary"))
    # Samples off the slice (free coordinates not plotted) are shown only near the slice.
    mid = [(lo + hi) / 2 for lo, hi in zip(box.low, box.high, strict=True)]
    band = np.ones(xs.shape, bool)
    for k, f in enumerate(box.free):
        if f and k not in (i, j):
            w = box.high[k] - box.low[k]
            band &= np.abs(sub[names[k]] - mid[k]) <= 0.05 * w
    fig = Figure(figsize=(6.4, 4.8), dpi=120)  # no pyplot: works under any backend
    ax = fig.subplots()
    m = band
    ax.scatter(xs[m & bal], ys[m & bal], s=2, c="tab:green", label="simulated: balanced", lw=0)
    ax.scatter(xs[m & ~bal], ys[m & ~bal], s=2, c="tab:red", label="simulated: not", lw=0)
    bad = m & (bal != cf) & ~near
    if bad.any():
        ax.scatter(xs[bad], ys[bad], s=14, marker="x", c="k", label="mismatch off boundary")
    gx = np.linspace(box.low[i], box.high[i], 401)
    gy = np.linspace(box.low[j], box.high[j], 401)
    if box.low[i] < box.high[i] and box.low[j] < box.high[j]:
        gxx, gyy = np.meshgrid(gx, gy)
        pts = np.tile(np.array(mid, np.float64), (gxx.size, 1))
        pts[:, i], pts[:, j] = gxx.ravel(), gyy.ravel()
        inside = np.asarray(classify(pts)).reshape(gxx.shape).astype(float)
        ax.contour(gxx, gyy, inside, levels=[0.5], colors="k", linewidths=1.0)
        ax.plot([], [], "k-", lw=1.0, label=boundary_label)
    ax.set_xlabel(names[i])
    ax.set_ylabel(names[j])
    ax.set_title(title, fontsize=9)
    ax.legend(loc="upper right", fontsize=7, markerscale=3)
    fig.tight_layout()
    fig.savefig(path)
    return path.name


def plot_vhip(path, sub, box, z_f, g, controller, backend) -> str:
    """:func:`scatter` of a VHIP sweep with the boundary of (4.5)&(4.7) or (4.25)."""
    clipped = controller == "clipped"

    def classify(x):
        return np.asarray(
            vhip.in_region_of_attraction(jnp.asarray(x, jnp.float32), z_f, g, clipped)
        )

    fixed = ", ".join(
        f"{n}={lo:g}" for n, lo, hi in zip(box.names, box.low, box.high, strict=True) if lo == hi
    )
    eq = "(4.5) & (4.7)" if clipped else "(4.25)"
    return scatter(
        path,
        sub,
        box,
        classify,
        f"VHIP {controller} controller, {backend} back end; slice {fixed or 'none'}",
        f"closed form {eq}",
    )


__all__ = ["plot_vhip", "scatter"]
