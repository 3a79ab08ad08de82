"""The ADMM's linear system with the equality rows eliminated through a Schur complement.

OSQP solves ``(P + σI + C̃ᵀ diag(ρ) C̃) x = r`` each step. Formed directly, the 10³ρ
penalty of the equality rows makes that matrix ill-conditioned (cond 10⁶–10⁸ on the Atlas
whole-body-control QPs, where float32 ADMM then diverges). Here the equality rows stay
apart,

    [[K0, Aᵀ], [A, -R⁻¹]],   K0 = P + σI + Gᵀ diag(ρ_G) G + diag(ρ_B B²),   R = ρ_eq,

which is the same system by the Woodbury identity, and K0 keeps the conditioning of P.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import jax.scipy.linalg as jsl


def factor(P, A, G, B, rv, reg, mask=None):
    """Cholesky factors of the system above (K0 and the Schur complement
    ``S = R⁻¹ + A K0⁻¹ Aᵀ``).

    Args:
        P, A, G: scaled blocks ``(n, n)``, ``(m_eq, n)``, ``(m_in, n)``; B: ``(n,)`` the
            bound rows' diagonal.
        rv: ``(m_eq + m_in + n,)`` row penalties ρ. reg: the proximal weight σ.
        mask: optional ``(m_eq + m_in + n,)`` multiplier of ``rv`` (0 drops a row).

    Returns:
        ``(L0, W, Ls)`` with ``W = K0⁻¹ Aᵀ``, for :func:`solve`.
    """
    rv = rv if mask is None else rv * mask
    me, mi = A.shape[0], G.shape[0]
    n = P.shape[0]
    rg, rb = rv[me : me + mi], rv[me + mi :]
    K0 = P + reg * jnp.eye(n, dtype=P.dtype) + G.T @ (rg[:, None] * G) + jnp.diag(rb * B * B)
    L0 = jnp.linalg.cholesky(K0)
    W = jsl.cho_solve((L0, True), A.T)
    S = jnp.diag(1.0 / rv[:me]) + A @ W
    return L0, W, jnp.linalg.cholesky(S)


def solve(fac, r, t):
    """Solve ``K0 x + Aᵀ μ = r, A x - R⁻¹ μ = t`` with the factors of :func:`factor`.

    Returns:
        ``(x, μ)``.
    """
    L0, W, Ls = fac
    mu = jsl.cho_solve((Ls, True), W.T @ r - t)
    return jsl.cho_solve((L0, True), r) - W @ mu, mu


class Operator(NamedTuple):
    """The explicit inverse of the system, for one matrix-vector product per ADMM step.

    Attributes:
        Kinv: ``(h + m_eq, h + m_eq)`` inverse of the (reduced) system, ``h = n - tail``.
        K: the system itself (for iterative refinement), or ``None`` when not needed.
        At: ``(m_eq, tail)`` the equality columns of the eliminated tail.
        dinv: ``(tail,)`` inverse of the tail's diagonal.
    """

    Kinv: jax.Array
    K: jax.Array | None
    At: jax.Array
    dinv: jax.Array


def operator(P, A, G, B, rv, reg, tail: int = 0, with_system: bool = True) -> Operator:
    """The explicit inverse of the system of :func:`factor`, ``(n + m_eq)²``.

    Each ADMM step is then one matrix-vector product (~0.3 µs at n = 68 on CPU instead of
    ~5 µs for the triangular solves, and a plain batched GEMV on GPU) plus one per
    refinement step. ``K0⁻¹ = L⁻ᵀ L⁻¹`` comes from one triangular inversion (cheaper than
    two solves against the identity).

    With ``tail = k > 0`` the last k variables have a diagonal block ``d`` of K0 that is
    decoupled from the others (``Settings.diagonal_tail``); they are eliminated first,
    ``x_t = (r_t - A_tᵀ μ) / d``, and the operator is the inverse of the reduced system
    ``[[K_hh, A_hᵀ], [A_h, -(R⁻¹ + A_t d⁻¹ A_tᵀ)]]`` of size ``(n - k + m_eq)²`` (42 instead
    of 74 for the Atlas WBC QP: 3.1× fewer bytes per step, 6.7× fewer Cholesky flops).

    Args:
        P, A, G, B, rv, reg: as :func:`factor`.
        tail: static size of the decoupled diagonal tail.
        with_system: also return the system (for refinement).

    Returns:
        An :class:`Operator`.
    """
    me, mi = A.shape[0], G.shape[0]
    n = P.shape[0]
    h = n - tail
    dt = P.dtype
    rg, rb = rv[me : me + mi], rv[me + mi :]
    kdiag = reg + rb * B * B
    K0 = P[:h, :h] + jnp.diag(kdiag[:h])
    if mi:
        Gh = G[:, :h]
        K0 = K0 + Gh.T @ (rg[:, None] * Gh)
    dinv = 1.0 / (jnp.diagonal(P)[h:] + kdiag[h:])
    Ah, At = A[:, :h], A[:, h:]
    # K0 is symmetric by construction (no symmetrising pass); L⁻¹ from the right-sided
    # solve X L = I: on XLA CPU ~15 µs faster at n = 68 than the left-sided one.
    L = jax.lax.linalg.cholesky(K0, symmetrize_input=False)
    Linv = jax.lax.linalg.triangular_solve(L, jnp.eye(h, dtype=dt), left_side=False, lower=True)
    K0inv = Linv.T @ Linv
    if me == 0:
        return Operator(K0inv, K0 if with_system else None, At, dinv)
    W = K0inv @ Ah.T
    S22 = jnp.diag(1.0 / rv[:me])
    if tail:
        S22 = S22 + (At * dinv[None, :]) @ At.T
    S = S22 + Ah @ W
    Sinv = jsl.cho_solve((jnp.linalg.cholesky(S), True), jnp.eye(me, dtype=dt))
    N = W @ Sinv
    M = K0inv - N @ W.T
    Kinv = jnp.block([[M, N], [N.T, -Sinv]])
    K = jnp.block([[K0, Ah.T], [Ah, -S22]]) if with_system else None
    return Operator(Kinv, K, At, dinv)
