"""Boxes of initial states and deterministic samplers (uniform, Sobol, grid).

A :class:`Box` is an axis-aligned box of initial states; ``low == high`` fixes a coordinate
(a slice such as ``cd_z = 0, c_z = z_f``). A :class:`Sampler` draws sample ``i`` of a sweep as a
function of ``i`` alone, so results depend neither on the chunking nor on the device count.
"""

from __future__ import annotations

import functools
import math
import warnings
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from scipy.stats import qmc

SAMPLERS = ("uniform", "sobol", "grid")
# Sample indices are folded into the random key as uint32 and the grid index is int32: a
# sweep has at most 2^31 samples.
MAX_SAMPLES = 2**31


class Box(NamedTuple):
    """An axis-aligned box of initial states; ``low == high`` fixes a coordinate (a slice)."""

    names: tuple[str, ...]
    low: tuple[float, ...]
    high: tuple[float, ...]

    @property
    def free(self) -> tuple[bool, ...]:
        """Which coordinates are sampled (``low < high``)."""
        return tuple(lo != hi for lo, hi in zip(self.low, self.high, strict=True))

    def as_dict(self) -> dict:
        """``{name: [low, high]}``."""
        return {n: [lo, hi] for n, lo, hi in zip(self.names, self.low, self.high, strict=True)}


def parse_box(spec: str | None, names, default: str, symbols: dict | None = None) -> Box:
    """Parse ``"c_x=-0.5:0.5,cd_z=0,c_z=z_f"`` (ranges ``lo:hi``, slices ``value``).

    Items of ``spec`` override those of ``default``; ``symbols`` maps names such as ``z_f``
    to numbers.

    Raises:
      ValueError: an unknown coordinate, a bound that is not a finite number, ``lo > hi``, or
        a coordinate without a range.
    """
    symbols = symbols or {}

    def number(tok: str) -> float:
        tok = tok.strip()
        if tok in symbols:
            return float(symbols[tok])
        try:
            v = float(tok)
        except ValueError:
            raise ValueError(f"--box: cannot read {tok!r} as a number") from None
        if not math.isfinite(v):
            raise ValueError(f"--box: bounds must be finite; got {tok!r}")
        return v

    values: dict[str, tuple[float, float]] = {}
    for part_spec in (default, spec or ""):
        for item in filter(None, (s.strip() for s in part_spec.split(","))):
            if "=" not in item:
                raise ValueError(f"--box: expected name=lo:hi or name=value; got {item!r}")
            name, rng = (s.strip() for s in item.split("=", 1))
            if name not in names:
                raise ValueError(f"--box: unknown coordinate {name!r}; choose from {list(names)}")
            lo, _, hi = rng.partition(":")
            lo_v = number(lo)
            hi_v = number(hi) if hi else lo_v
            if hi_v < lo_v:
                raise ValueError(f"--box: {name} needs lo <= hi; got {rng!r}")
            values[name] = (lo_v, hi_v)
    missing = [n for n in names if n not in values]
    if missing:
        raise ValueError(f"--box: no range for {missing}")
    return Box(tuple(names), tuple(values[n][0] for n in names), tuple(values[n][1] for n in names))


@functools.partial(jax.jit, static_argnums=(2, 3))
def _uniform_unit(seed, start, count: int, d: int):
    key = jax.random.key(seed)
    idx = start + jnp.arange(count, dtype=jnp.uint32)
    keys = jax.vmap(lambda i: jax.random.fold_in(key, i))(idx)
    return jax.vmap(lambda k: jax.random.uniform(k, (d,)))(keys)


@functools.partial(jax.jit, static_argnums=(1, 2))
def _grid_unit(start, count: int, shape: tuple[int, ...]):
    idx = start + jnp.arange(count, dtype=jnp.int64 if jax.config.x64_enabled else jnp.int32)
    cols = []
    for n in reversed(shape):
        cols.append(jnp.where(n > 1, (idx % n) / max(n - 1, 1), 0.5))
        idx = idx // n
    return jnp.stack(cols[::-1], axis=-1).astype(jnp.float32)


class Sampler(NamedTuple):
    """Deterministic sampler of a :class:`Box`: ``sample(start, count)`` depends only on the
    sample indices ``start ... start + count - 1`` (not on the chunking or device count).

    Attributes:
      kind: ``"uniform"`` (JAX threefry, one key per sample index folded into ``seed``),
        ``"sobol"`` (scrambled Sobol, ``scipy.stats.qmc``, seeded) or ``"grid"``.
      box: the box (fixed coordinates are not sampled).
      seed: random seed (recorded in the manifest).
      n_samples: number of samples (for ``"grid"``: the product of ``grid_shape``).
      grid_shape: points per free coordinate (grid only).
    """

    kind: str
    box: Box
    seed: int
    n_samples: int
    grid_shape: tuple[int, ...] = ()

    def sample(self, start: int, count: int) -> jax.Array:
        """Samples ``start ... start + count - 1`` as ``(count, n)`` float32."""
        free = np.array(self.box.free)
        d = int(free.sum())
        lo = np.array(self.box.low, np.float32)
        hi = np.array(self.box.high, np.float32)
        if d == 0:
            unit = jnp.zeros((count, 0), jnp.float32)
        elif self.kind == "uniform":
            unit = _uniform_unit(np.uint32(self.seed % 2**32), np.uint32(start), count, d)
        elif self.kind == "grid":
            unit = _grid_unit(start, count, self.grid_shape)
        else:
            eng = qmc.Sobol(d, scramble=True, seed=self.seed)
            if start:
                eng.fast_forward(start)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")  # "balance properties" for non-powers of 2
                unit = jnp.asarray(eng.random(count), jnp.float32)
        x = jnp.broadcast_to(jnp.asarray(lo), (count, lo.size))
        span = jnp.asarray((hi - lo)[free])
        return x.at[:, np.nonzero(free)[0]].add(unit * span)


def check_samples(n) -> int:
    """``n`` as an int if it is an integer in ``[1, MAX_SAMPLES]``; ``ValueError`` otherwise."""
    if not isinstance(n, (int, np.integer)) or isinstance(n, bool) or not 1 <= n <= MAX_SAMPLES:
        raise ValueError(f"--samples must be a positive integer <= 2^31; got {n!r}")
    return int(n)


def make_sampler(kind: str, box: Box, n_samples: int, seed: int = 0) -> Sampler:
    """A :class:`Sampler`; for ``"grid"`` the points per free axis are ``round(n^(1/d))``.

    Raises:
      ValueError: an unknown kind, ``n_samples`` outside ``[1, 2^31]``, a seed outside
        ``[0, 2^32)``.
    """
    if kind not in SAMPLERS:
        raise ValueError(f"sampler must be one of {SAMPLERS}; got {kind!r}")
    check_samples(n_samples)
    if not 0 <= int(seed) < 2**32:
        raise ValueError(f"seed must be in [0, 2^32); got {seed}")
    shape: tuple[int, ...] = ()
    if kind == "grid":
        d = sum(box.free)
        per = max(2, int(round(n_samples ** (1.0 / max(d, 1)))))
        shape = (per,) * d
        n_samples = per**d if d else 1
        check_samples(n_samples)
    return Sampler(kind, box, int(seed), int(n_samples), shape)


__all__ = [
    "MAX_SAMPLES",
    "SAMPLERS",
    "Box",
    "Sampler",
    "check_samples",
    "make_sampler",
    "parse_box",
]
