"""``jaxloco.qp.solve``: checks, dtype and batch handling around the jitted solve."""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from jaxloco._checks import is_concrete
from jaxloco.qp import settings as _settings
from jaxloco.qp.diff import solve_diff
from jaxloco.qp.settings import Settings, Static
from jaxloco.qp.types import QPSolution


def solve(
    P,
    q,
    A=None,
    b=None,
    G=None,
    h=None,
    lb=None,
    ub=None,
    *,
    init: QPSolution | None = None,
    settings: Settings | None = None,
    **options,
) -> QPSolution:
    """Solve the convex QP ``min ½xᵀPx + qᵀx  s.t.  Ax = b, Gx ≤ h, lb ≤ x ≤ ub``.

    Implements the whole-body-control QP of thesis 3.3.3 ((3.14)–(3.19)) with an
    OSQP-style ADMM (Stellato et al. 2020; docs/qp.md). Jittable, ``vmap``-able and
    differentiable (``jax.grad`` w.r.t. all data arrays by implicit differentiation of
    the KKT conditions). Inputs may carry common leading batch axes (broadcast), in which
    case every output field carries them too.

    Args:
        P: ``(..., n, n)`` positive semidefinite cost matrix (symmetrised internally).
        q: ``(..., n)`` linear cost.
        A, b: ``(..., m_eq, n)``, ``(..., m_eq)`` equality constraints, or ``None``.
        G, h: ``(..., m_in, n)``, ``(..., m_in)`` inequality constraints, or ``None``;
            ``h_i = +inf`` disables row ``i``.
        lb, ub: ``(..., n)`` bounds (``±inf`` for none), or ``None``.
        init: a previous :class:`QPSolution` of the same shapes to warm start from (its
            ``x``, duals and ``rho``; a non-finite one is ignored).
        settings: the solver options, a :class:`Settings` (default ``Settings()``).
        **options: any :class:`Settings` field, overriding ``settings``
            (``solve(P, q, tol=1e-4)`` is ``solve(P, q, settings=Settings(tol=1e-4))``).

    Returns:
        A :class:`QPSolution`. Invalid data (NaN anywhere, Inf in ``P, q, A, b, G``)
        yields ``status == NAN_INPUT`` and a zero ``x``.

    Raises:
        ValueError: shapes that do not fit, options out of range, or concrete data that
            contradict ``diagonal_tail``.
        TypeError: an unknown option.
    """
    st = _settings.resolve(settings, options)
    host = lambda a: a if a is None or isinstance(a, jax.Array | np.ndarray) else np.asarray(a)  # noqa: E731
    P, q, A, b, G, h, lb, ub = (host(a) for a in (P, q, A, b, G, h, lb, ub))
    n = _check_shapes(P, q, A, b, G, h, lb, ub, init)
    static, numeric = _settings.split(st, n)
    if static.diagonal_tail:
        _check_diagonal_tail(P, G, static.diagonal_tail)
    return _solve_jit(static, P, q, A, b, G, h, lb, ub, init, numeric)


def _check_shapes(P, q, A, b, G, h, lb, ub, init) -> int:
    """ValueError unless the blocks fit together and their batch axes broadcast; returns n."""
    shape = lambda a: tuple(np.shape(a))  # noqa: E731
    sP, sq = shape(P), shape(q)
    if len(sP) < 2 or sP[-1] != sP[-2]:
        raise ValueError(f"P must have shape (..., n, n); got {sP}")
    n = sP[-1]
    if len(sq) < 1 or sq[-1] != n:
        raise ValueError(f"q must have shape (..., {n}); got {sq}")
    batch_shapes = [sP[:-2], sq[:-1]]
    ms = []
    for name, Mx, vx in (("A/b", A, b), ("G/h", G, h)):
        if (Mx is None) != (vx is None):
            raise ValueError(f"{name} must be given together")
        if Mx is None:
            ms.append(0)
            continue
        sM, sv = shape(Mx), shape(vx)
        if len(sM) < 2 or sM[-1] != n:
            raise ValueError(f"{name[0]} must have shape (..., m, {n}); got {sM}")
        if len(sv) < 1 or sv[-1] != sM[-2]:
            raise ValueError(f"{name[2]} must have shape (..., {sM[-2]}); got {sv}")
        ms.append(sM[-2])
        batch_shapes += [sM[:-2], sv[:-1]]
    for name, v in (("lb", lb), ("ub", ub)):
        if v is not None:
            sv = shape(v)
            if len(sv) < 1 or sv[-1] != n:
                raise ValueError(f"{name} must have shape (..., {n}); got {sv}")
            batch_shapes.append(sv[:-1])
    if init is not None:
        want = {"x": n, "y": ms[0], "z": ms[1], "w": n}
        for f, m in want.items():
            sv = shape(getattr(init, f))
            if len(sv) < 1 or sv[-1] != m:
                raise ValueError(f"init.{f} must have shape (..., {m}); got {sv}")
        batch_shapes += [shape(init.x)[:-1], shape(init.rho)]
    try:
        np.broadcast_shapes(*batch_shapes)
    except ValueError:
        raise ValueError(f"leading (batch) axes do not broadcast: {batch_shapes}") from None
    return n


def _check_diagonal_tail(P, G, k: int) -> None:
    """ValueError if concrete ``P``/``G`` contradict the ``diagonal_tail=k`` hint
    (non-finite entries are left to the solver, which reports ``NAN_INPUT``)."""
    h = np.shape(P)[-1] - k
    finite = lambda a: np.where(np.isfinite(a), a, 0.0)  # noqa: E731
    if is_concrete(P):
        Pn = finite(np.asarray(P))
        tail = Pn[..., h:, h:]
        off = tail - tail * np.eye(k, dtype=bool)
        if np.any(Pn[..., :h, h:] != 0) or np.any(Pn[..., h:, :h] != 0) or np.any(off != 0):
            raise ValueError(
                f"diagonal_tail={k}: P must be block diagonal with a diagonal last {k}x{k} block"
            )
    if G is not None and is_concrete(G) and np.any(finite(np.asarray(G))[..., h:] != 0):
        raise ValueError(f"diagonal_tail={k}: G must not involve the last {k} variables")


@functools.partial(jax.jit, static_argnums=(0,))
def _solve_jit(s: Static, P, q, A, b, G, h, lb, ub, init, numeric):
    # Full float32 matmuls: TF32 (the GPU default) breaks the explicit-inverse ADMM.
    with jax.default_matmul_precision("highest"):
        return _solve_prepared(s, P, q, A, b, G, h, lb, ub, init, numeric)


# The core shapes of (P, q, A, b, G, h, lb, ub, x0, y0, rho0), for broadcasting.
def _core_shapes(n, me, mi):
    return ((n, n), (n,), (me, n), (me,), (mi, n), (mi,), (n,), (n,), (n,), (me + mi + n,), ())


def _solve_prepared(s: Static, P, q, A, b, G, h, lb, ub, init, numeric):
    """Everything after the checks, inside one jit: casts, defaults for the missing
    blocks, the warm start unpacked and the batch axes broadcast (eager array ops in the
    wrapper would cost more than a warm-started solve on CPU)."""
    arrays = [a for a in (P, q, A, b, G, h, lb, ub) if a is not None]
    dt = jnp.result_type(*arrays, jnp.float32)
    if not jnp.issubdtype(dt, jnp.floating):
        dt = jnp.float32
    cast = lambda a: jnp.asarray(a, dt)  # noqa: E731
    n = P.shape[-1]
    A, b = (jnp.zeros((0, n), dt), jnp.zeros(0, dt)) if A is None else (cast(A), cast(b))
    G, h = (jnp.zeros((0, n), dt), jnp.zeros(0, dt)) if G is None else (cast(G), cast(h))
    lb = jnp.full((n,), -jnp.inf, dt) if lb is None else cast(lb)
    ub = jnp.full((n,), jnp.inf, dt) if ub is None else cast(ub)
    P, q = cast(P), cast(q)
    me, mi = A.shape[-2], G.shape[-2]
    # The proximal weight σ also bounds cond(K): float32 needs a larger one (1e-6 lets a
    # few WBC problems diverge in float32; 1e-4 solves all 64 of the benchmark set).
    default_sigma = 1e-6 if dt == jnp.float64 else 1e-4
    numeric = tuple(default_sigma if v is None else v for v in numeric)
    prm = jnp.stack([cast(v) for v in numeric])
    if init is None:
        x0, y0, rho0 = jnp.zeros(n, dt), jnp.zeros(me + mi + n, dt), prm[3]
    else:
        x0 = cast(init.x)
        y0 = jnp.concatenate([cast(init.y), cast(init.z), cast(init.w)], -1)
        rho0 = cast(init.rho)
    cores = _core_shapes(n, me, mi)
    data = [P, q, A, b, G, h, lb, ub, x0, y0, rho0]
    batch = jnp.broadcast_shapes(
        *[a.shape[: a.ndim - len(cs)] for a, cs in zip(data, cores, strict=True)]
    )
    data = [jnp.broadcast_to(a, batch + cs) for a, cs in zip(data, cores, strict=True)]
    return _solve_batched(s, prm, batch, *data)


def _solve_batched(s: Static, prm, batch, *data):
    if not batch:
        return solve_diff(s, *data, prm)
    nb = int(np.prod(batch))
    if nb == 1:  # no vmap: keeps lax.cond a real branch (the ρ refactorisations)
        one = [a.reshape(a.shape[len(batch) :]) for a in data]
        sol = solve_diff(s, *one, prm)
        return jax.tree_util.tree_map(lambda a: a.reshape(batch + a.shape), sol)
    flat = [a.reshape((nb,) + a.shape[len(batch) :]) for a in data]
    sol = jax.vmap(lambda *a: solve_diff(s, *a, prm))(*flat)
    return jax.tree_util.tree_map(lambda a: a.reshape(batch + a.shape[1:]), sol)
