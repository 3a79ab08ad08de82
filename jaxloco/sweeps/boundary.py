"""Agreement between simulated outcomes and a closed-form region, away from its boundary.

``agreement`` is the fraction of decided samples whose simulated outcome matches the closed
form, counted over samples farther than a margin from the region's boundary. A sample is
*near* the boundary when the closed form changes at any of the perturbed points
``x + steps[k]`` (:func:`perturbations`: ``+-e_i`` and the corners of the cube over the free
coordinates, or the whole ``3^d`` stencil). A sample whose rollout is *undecided* (it neither
fell nor pulled, but had not settled by the horizon) is counted apart: it is no evidence for
or against the closed form.
"""

from __future__ import annotations

import itertools

import jax.numpy as jnp
import numpy as np


def perturbations(free: tuple[bool, ...], stencil: bool = False) -> np.ndarray:
    """Unit perturbation directions over the free coordinates, ``(K, n)`` float32.

    Args:
      free: which coordinates are sampled.
      stencil: ``False``: ``+-e_i`` and the ``2^d`` corners of the cube; ``True``: every
        point of the ``3^d`` stencil but the centre.
    """
    idx = [i for i, f in enumerate(free) if f]
    n = len(free)
    dirs = []
    if stencil:
        for signs in itertools.product((-1.0, 0.0, 1.0), repeat=len(idx)):
            if any(signs):
                e = np.zeros(n)
                e[idx] = signs
                dirs.append(e)
        return np.array(dirs, np.float32).reshape(-1, n)
    for i in idx:
        for s in (-1.0, 1.0):
            e = np.zeros(n)
            e[i] = s
            dirs.append(e)
    if len(idx) > 1:
        for signs in itertools.product((-1.0, 1.0), repeat=len(idx)):
            e = np.zeros(n)
            e[idx] = signs
            dirs.append(e)
    return np.array(dirs, np.float32).reshape(-1, n)


def near_boundary(classify, x, steps):
    """Whether ``classify`` changes between ``x`` and any of ``x + steps[k]``.

    Args:
      classify: ``(B, n) -> (B,)`` bool closed form.
      x: ``(B, n)`` samples.
      steps: ``(K, n)`` perturbations (e.g. ``margin * scale *`` :func:`perturbations`).

    Returns:
      ``(B,)`` bool.
    """
    c0 = classify(x)
    near = jnp.zeros_like(c0)
    for k in range(steps.shape[0]):
        near = near | (classify(x + steps[k]) != c0)
    return near


def agreement_counts(simulated, closed_form, near, undecided=None) -> dict:
    """Counts behind ``agreement`` (NumPy bool arrays in, ints out).

    Undecided samples are counted in ``undecided`` (and ``undecided_closed_form_positive``)
    and left out of the boundary and match counts.

    Args:
      simulated: ``(N,)`` the simulated outcome (balanced, captured).
      closed_form: ``(N,)`` the closed-form region's verdict.
      near: ``(N,)`` near the boundary.
      undecided: ``(N,)`` rollouts that ended undecided (default: none).
    """
    simulated, closed_form, near = (np.asarray(a, bool) for a in (simulated, closed_form, near))
    und = np.zeros_like(near) if undecided is None else np.asarray(undecided, bool)
    match = simulated == closed_form
    off = ~near & ~und
    near = near & ~und
    return {
        "samples": int(match.size),
        "undecided": int(und.sum()),
        "undecided_closed_form_positive": int((und & closed_form).sum()),
        "off_boundary_samples": int(off.sum()),
        "off_boundary_matches": int((match & off).sum()),
        "near_boundary_samples": int(near.sum()),
        "near_boundary_matches": int((match & near).sum()),
        "simulated_positive": int(simulated.sum()),
        "closed_form_positive": int(closed_form.sum()),
        "false_positive_off_boundary": int((simulated & ~closed_form & off).sum()),
        "false_negative_off_boundary": int((~simulated & closed_form & off).sum()),
    }


def add_counts(total: dict, counts: dict) -> dict:
    """``total + counts`` key by key (``total`` may be empty)."""
    return {k: total.get(k, 0) + v for k, v in counts.items()}


def agreement_summary(counts: dict) -> dict:
    """``agreement`` (off boundary, decided), near-boundary and undecided figures of
    :func:`agreement_counts` (``nan`` where nothing was counted)."""
    off, near = counts["off_boundary_samples"], counts["near_boundary_samples"]
    return {
        "agreement": counts["off_boundary_matches"] / off if off else float("nan"),
        "near_boundary_count": near,
        "near_boundary_agreement": counts["near_boundary_matches"] / near if near else float("nan"),
        "undecided_count": counts.get("undecided", 0),
        "counts": counts,
    }


__all__ = [
    "add_counts",
    "agreement_counts",
    "agreement_summary",
    "near_boundary",
    "perturbations",
]
