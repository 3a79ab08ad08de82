"""The QP's data in the solver's form ``l ≤ [A; G; I] x ≤ u``, with its validity flags."""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

INF = 1e20
"""A bound of magnitude above this is infinite."""


class Problem(NamedTuple):
    """One QP ``min ½xᵀPx + qᵀx  s.t.  l ≤ C̃ x ≤ u`` with ``C̃ = [A; G; I]``.

    The bound rows ``I`` are never formed: ``l`` and ``u`` have ``m_eq + m_in + n`` entries,
    ``C = [A; G]`` only the first ``m_eq + m_in`` rows. Non-finite entries of ``P, q, A,
    G`` are replaced by 0 (``valid`` records that there were none).

    Attributes:
        P: ``(n, n)`` symmetrised cost. q: ``(n,)``.
        A: ``(m_eq, n)``. G: ``(m_in, n)``. C: ``(m_eq + m_in, n)``, ``[A; G]``.
        l, u: ``(m_eq + m_in + n,)`` row bounds (``±inf`` where absent).
        valid: scalar bool, no NaN anywhere, no Inf in ``P, q, A, b, G``, no wrong-signed
            infinite bound.
        l_fin, u_fin: finite lower / upper row bounds.
        is_eq: rows held at one value (``l = u``). is_free: rows with no finite bound.
    """

    P: jax.Array
    q: jax.Array
    A: jax.Array
    G: jax.Array
    C: jax.Array
    l: jax.Array
    u: jax.Array
    valid: jax.Array
    l_fin: jax.Array
    u_fin: jax.Array
    is_eq: jax.Array
    is_free: jax.Array

    @property
    def n_eq(self) -> int:
        return self.A.shape[0]

    @property
    def n_in(self) -> int:
        return self.G.shape[0]


def stack(P, q, A, b, G, h, lb, ub) -> Problem:
    """The :class:`Problem` of ``min ½xᵀPx + qᵀx  s.t.  Ax = b, Gx ≤ h, lb ≤ x ≤ ub``.

    Args:
        P: ``(n, n)``; q: ``(n,)``; A, b: ``(m_eq, n)``, ``(m_eq,)``; G, h: ``(m_in, n)``,
            ``(m_in,)``; lb, ub: ``(n,)``; one dtype. ``h_i = +inf`` disables row ``i``.
    """
    dt = q.dtype
    mi = G.shape[0]
    # One reduction over all flags: on XLA CPU each small reduction costs ~1 µs.
    bad = [~jnp.isfinite(a).ravel() for a in (P, q, A, b, G)]
    bad += [jnp.isnan(h) | (h == -jnp.inf), jnp.isnan(lb) | (lb == jnp.inf)]
    valid = ~jnp.any(jnp.concatenate(bad + [jnp.isnan(ub) | (ub == -jnp.inf)]))
    zero_bad = lambda a: jnp.where(jnp.isfinite(a), a, 0.0)  # noqa: E731
    P, q, A, b, G = (zero_bad(a) for a in (P, q, A, b, G))
    P = 0.5 * (P + P.T)
    C = jnp.concatenate([A, G], 0)
    l = jnp.concatenate([b, jnp.full(mi, -jnp.inf, dt), jnp.where(jnp.isnan(lb), -jnp.inf, lb)])
    u = jnp.concatenate(
        [b, jnp.where(jnp.isnan(h), jnp.inf, h), jnp.where(jnp.isnan(ub), jnp.inf, ub)]
    )
    l = jnp.where(l < -INF, -jnp.inf, l)
    u = jnp.where(u > INF, jnp.inf, u)
    l_fin, u_fin = jnp.isfinite(l), jnp.isfinite(u)
    is_eq = l_fin & u_fin & (u - l <= 1e-12 * (1.0 + jnp.abs(l)))
    is_free = ~l_fin & ~u_fin
    return Problem(P, q, A, G, C, l, u, valid, l_fin, u_fin, is_eq, is_free)
