"""VHIP closed forms (thesis ch. 4): dynamics, cubic height trajectories, orbital-energy
controllers and their regions of attraction, the end-state test of balance.

See :mod:`jaxloco.vhip` for the state, the notation and the broadcasting rule.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax.numpy as jnp

from jaxloco._checks import batch_shape, check_param, check_trailing

G = 9.81
_EPS = 1e-12
_A_MAX = 1e6  # |a| clamp [1/s]: keeps u ~ a^4 finite in float32 at c_x = 0


def _split(x):
    return x[..., 0], x[..., 1], x[..., 2], x[..., 3]


def _stack(*cols):
    """``jnp.stack(cols, -1)`` as a concatenation: under ``vmap`` it stays in the batch-first
    layout (``stack`` is batched along a new leading axis plus a transpose)."""
    cols = jnp.broadcast_arrays(*cols)
    return jnp.concatenate([c[..., None] for c in cols], axis=-1)


def _safe_div(num, den, eps=None):
    """num / den with den pushed away from zero (keeps the sign; gradients stay finite).

    The default ``eps`` is tiny (1e6 x the dtype's smallest normal number): ``a = cd_x / c_x``
    stays a well-defined ratio while both decay towards zero over long horizons.
    """
    if eps is None:
        den = jnp.asarray(den)
        dtype = den.dtype if jnp.issubdtype(den.dtype, jnp.floating) else jnp.float32
        eps = float(jnp.finfo(dtype).tiny) * 1e6
    den_safe = jnp.where(jnp.abs(den) < eps, jnp.where(den < 0, -eps, eps), den)
    return num / den_safe


def _validate(x, finite=True, **params):
    """``x`` ``(..., 4)`` and its per-world parameters (each > 0) by the broadcasting rule."""
    x = check_trailing(x, 4, "x") if finite else jnp.asarray(x)
    if x.ndim == 0 or x.shape[-1] != 4:
        raise ValueError(f"x must have shape (..., 4); got shape {tuple(x.shape)}")
    batch = x.shape[:-1]
    return (x, *(check_param(v, k, batch, "positive") for k, v in params.items()))


def dynamics(x, u, g=G):
    """Time derivative of the VHIP state under leg-force multiplier ``u``.

    Implements (4.3): ``cdd = (0, -g) + c u``.

    Args:
      x: state ``(..., 4)`` = (c_x, c_z, cd_x, cd_z), CoM relative to the foot [m, m/s].
      u: leg force per unit mass and leg length ``(...)`` [1/s^2]; ``f_c = m c u``.
      g: gravity magnitude [m/s^2].

    Returns:
      ``xd`` shaped like ``x``.
    """
    x, g = _validate(x, g=g)
    u = check_param(u, "u", x.shape[:-1])
    c_x, c_z, cd_x, cd_z = _split(x)
    return _stack(cd_x, cd_z, c_x * u, c_z * u - g)


def critical_height(x, g=G):
    """``c_z``-intercept of the ballistic trajectory through ``x`` (the ``c_z,crit`` of (4.7)).

    ``c_z,crit = c_z - cd_z c_x / cd_x - g c_x^2 / (2 cd_x^2)``; balance needs it > 0.
    At ``cd_x = 0`` the division is guarded, giving a large negative (finite) value.

    Args:
      x: state ``(..., 4)``.
      g: gravity magnitude.

    Returns:
      ``(...)`` height [m].
    """
    x, g = _validate(x, g=g)
    c_x, c_z, cd_x, cd_z = _split(x)
    t = jnp.clip(_safe_div(c_x, cd_x), -1e6, 1e6)  # = -T, minus the time to reach c_x = 0
    return c_z - cd_z * t - 0.5 * g * t * t


def height_trajectory(x, z_f, g=G):
    """Coefficients of the cubic height trajectory ``f(c_x) = sum_i alpha_i c_x^i`` of section 4.5.

    Solves the 4x4 system of 4.5: ``f(0) = z_f``, ``f(c_x0) = c_z0``, ``f'(c_x0) = cd_z0 /
    cd_x0`` (4.9) and the zero-orbital-energy constraint (4.18). In the scaled unknowns
    ``beta_i = alpha_i c_x0^i`` the last three rows become a constant 3x3 system
    ``M beta = (c_z - z_f, cd_z / a, b^2 / (6 g) + c_z / 3 - z_f / 2)``, solved here in closed
    form. Singular at ``c_x0 = 0`` (determinant ``g c_x0^7 / 10``) and ``cd_x0 = 0``; the
    divisions are guarded so the result is finite but meaningless there.

    Args:
      x: initial state ``(..., 4)``.
      z_f: desired final CoM height [m].
      g: gravity magnitude.

    Returns:
      ``alpha`` ``(..., 4)`` = (alpha_0, alpha_1, alpha_2, alpha_3).
    """
    x, z_f, g = _validate(x, z_f=z_f, g=g)
    c_x, c_z, cd_x, cd_z = _split(x)
    a = _safe_div(cd_x, c_x)
    b = cd_z - a * c_z
    z_f = jnp.broadcast_to(z_f, c_x.shape)
    r1 = c_z - z_f
    r2 = _safe_div(cd_z, a)
    r3 = b * b / (6.0 * g) + c_z / 3.0 - z_f / 2.0
    # M = [[1, 1, 1], [1, 2, 3], [1/3, 1/4, 1/5]]; its inverse, exactly:
    beta1 = -10.5 * r1 + 1.5 * r2 + 30.0 * r3
    beta2 = 24.0 * r1 - 4.0 * r2 - 60.0 * r3
    beta3 = -12.5 * r1 + 2.5 * r2 + 30.0 * r3
    inv_c = _safe_div(1.0, c_x, _EPS)
    return _stack(z_f, beta1 * inv_c, beta2 * inv_c**2, beta3 * inv_c**3)


def orbital_energy(c_x, cd_x, alpha, g=G):
    """Orbital energy of the horizontal motion on the height trajectory ``alpha``.

    Implements (4.16):
    ``E_f = 1/2 cd_x^2 f_bar(c_x)^2 + g c_x^2 f(c_x) - 3 g int_0^{c_x} f(s) s ds``
    with ``f_bar = f - f' c_x`` (4.11). Conserved along (4.12) for any C2 ``f``.

    Args:
      c_x: horizontal CoM position ``(...)`` [m].
      cd_x: horizontal CoM velocity ``(...)`` [m/s].
      alpha: cubic coefficients ``(..., 4)`` (see :func:`height_trajectory`).
      g: gravity magnitude.

    Returns:
      ``(...)`` energy [m^4/s^2].
    """
    alpha = check_trailing(alpha, 4, "alpha")
    batch = batch_shape(("c_x", c_x, 0), ("cd_x", cd_x, 0), ("alpha", alpha, 1))
    c_x, cd_x = check_param(c_x, "c_x", batch), check_param(cd_x, "cd_x", batch)
    g = check_param(g, "g", batch, "positive")
    f = alpha[..., 0] + c_x * (alpha[..., 1] + c_x * (alpha[..., 2] + c_x * alpha[..., 3]))
    fp = alpha[..., 1] + c_x * (2.0 * alpha[..., 2] + 3.0 * c_x * alpha[..., 3])
    f_bar = f - fp * c_x
    integral = c_x**2 * (
        alpha[..., 0] / 2.0
        + c_x * (alpha[..., 1] / 3.0 + c_x * (alpha[..., 2] / 4.0 + c_x * alpha[..., 3] / 5.0))
    )
    return 0.5 * cd_x**2 * f_bar**2 + g * c_x**2 * f - 3.0 * g * integral


def orbital_energy_control(x, z_f, g=G):
    """The orbital energy controller (4.20).

    ``u = -7 a^2 + (3 z_f a^3 - g a) / b - 10 a^3 b / g`` with ``a``, ``b`` of (4.21). It
    re-solves the cubic height trajectory from the current state every instant and enforces
    it as a virtual constraint via (4.10). The singularities at ``c_x = 0`` and ``b = 0`` are
    guarded (finite output); ``b = 0`` lies outside the region of attraction.

    Args:
      x: state ``(..., 4)``.
      z_f: desired final CoM height [m].
      g: gravity magnitude.

    Returns:
      ``u`` ``(...)`` [1/s^2]; may be negative (pulling on the ground).
    """
    x, z_f, g = _validate(x, z_f=z_f, g=g)
    c_x, c_z, cd_x, cd_z = _split(x)
    a = jnp.clip(_safe_div(cd_x, c_x), -_A_MAX, _A_MAX)
    b = cd_z - a * c_z
    a3 = a * a * a
    return -7.0 * a * a + _safe_div(3.0 * z_f * a3 - g * a, b) - 10.0 * a3 * b / g


def clipped_control(x, z_f, g=G):
    """The clipped orbital energy controller (4.22): ``u = max(U(x), 0)``.

    Args:
      x: state ``(..., 4)``.
      z_f: desired final CoM height [m].
      g: gravity magnitude.

    Returns:
      ``u >= 0`` ``(...)`` [1/s^2].
    """
    return jnp.maximum(orbital_energy_control(x, z_f, g), 0.0)


def roa_margin(x, z_f, g=G):
    """Margin of the orbital energy controller's region of attraction (4.25).

    ``7 g + 20 a b + sqrt(9 g^2 + 120 a^2 g z_f)`` with ``a``, ``b`` of (4.21); (4.25) holds
    iff ``a < 0`` and the margin is ``<= 0``.

    Args:
      x: state ``(..., 4)``.
      z_f: desired final CoM height [m].
      g: gravity magnitude.

    Returns:
      ``(...)`` margin [m/s^2].
    """
    x, z_f, g = _validate(x, z_f=z_f, g=g)
    c_x, c_z, cd_x, cd_z = _split(x)
    a = _safe_div(cd_x, c_x)
    b = cd_z - a * c_z
    return 7.0 * g + 20.0 * a * b + jnp.sqrt(9.0 * g * g + 120.0 * a * a * g * z_f)


def in_region_of_attraction(x, z_f, g=G, clipped=False):
    """Closed-form region of attraction of the orbital-energy controllers.

    ``clipped=False``: (4.25), ``a < 0 and 7 g + 20 a b + sqrt(9 g^2 + 120 a^2 g z_f) <= 0``
    (see :func:`roa_margin`). ``clipped=True``: (4.5) and (4.7), ``c_x cd_x < 0 and
    c_z,crit(x) > 0`` (section 4.6.2), which is also the outer approximation of all
    balanceable states (Lemma 1).

    Args:
      x: state ``(..., 4)``.
      z_f: desired final CoM height [m].
      g: gravity magnitude.
      clipped: which controller.

    Returns:
      boolean ``(...)``.
    """
    x, z_f, g = _validate(x, z_f=z_f, g=g)
    approaching = x[..., 0] * x[..., 2] < 0.0
    if clipped:
        return approaching & (critical_height(x, g) > 0.0)
    return approaching & (roa_margin(x, z_f, g) <= 0.0)


class BalanceTolerance(NamedTuple):
    """End-state tolerances that define "balanced" (see :func:`is_balanced`)."""

    c_x: float = 0.01  # |c_x| [m]
    c_z: float = 0.01  # |c_z - z_f| [m]
    cd_x: float = 0.05  # |cd_x| [m/s]
    cd_z: float = 0.05  # |cd_z| [m/s]
    pull: float = 1e-6  # min u >= -pull * g / z_f counts as "never pulled"


DEFAULT_TOLERANCE = BalanceTolerance()


def is_balanced(x_final, z_f, tolerance: BalanceTolerance = DEFAULT_TOLERANCE):
    """Whether an end state is at the fixed point ``(0, z_f, 0, 0)`` within ``tolerance``.

    The full definition used by :func:`simulate` is: the rollout reached its horizon without
    the CoM falling (``c_z > 0`` throughout) and without pulling on the ground (``min u >=
    -tolerance.pull * g / z_f``), and the final state satisfies ``|c_x| <= 0.01`` m,
    ``|c_z - z_f| <= 0.01`` m, ``|cd_x| <= 0.05`` m/s, ``|cd_z| <= 0.05`` m/s (defaults).
    This function checks the end-state part; a non-finite state is not balanced.

    Args:
      x_final: ``(..., 4)`` final state.
      z_f: desired final height.
      tolerance: a :class:`BalanceTolerance`.

    Returns:
      boolean ``(...)``.
    """
    x_final, z_f = _validate(x_final, finite=False, z_f=z_f)
    c_x, c_z, cd_x, cd_z = _split(x_final)
    return (
        (jnp.abs(c_x) <= tolerance.c_x)
        & (jnp.abs(c_z - z_f) <= tolerance.c_z)
        & (jnp.abs(cd_x) <= tolerance.cd_x)
        & (jnp.abs(cd_z) <= tolerance.cd_z)
    )


_CONTROLLERS = ("clipped", "orbital_energy")


def closed_loop_control(x, z_f, g, controller: str, max_leg_force=None):
    """The closed-loop input ``u`` for a named controller, optionally saturated.

    Args:
      x: state ``(..., 4)``.
      z_f, g: as elsewhere.
      controller: ``"clipped"`` (4.22) or ``"orbital_energy"`` (4.20).
      max_leg_force: optional leg-force limit in units of ``m g``: ``u |c| <= max_leg_force g``.

    Returns:
      ``u`` ``(...)``.
    """
    if controller == "clipped":
        u = clipped_control(x, z_f, g)
    elif controller == "orbital_energy":
        u = orbital_energy_control(x, z_f, g)
    else:
        raise ValueError(f"controller must be one of {_CONTROLLERS}; got {controller!r}")
    if max_leg_force is not None:
        u = jnp.minimum(u, max_leg_force * g / jnp.maximum(_leg(x), 1e-6))
    return u


def _leg(x):
    return jnp.sqrt(x[..., 0] ** 2 + x[..., 1] ** 2)


def velocity_ratio_closed_form(clipped: bool) -> float:
    """Lower horizontal-velocity limit ``-a / sqrt(g / z_f)`` at ``c_z0 = z_f``, ``cd_z0 = 0``.

    Closed forms: (4.26) ``sqrt((5 + sqrt 15) / 10)`` for the orbital energy controller and
    (4.27) ``1 / sqrt 2`` for the clipped controller. The study in
    :mod:`jaxloco.studies.vhip_roa` recomputes both numerically.
    """
    return 1.0 / math.sqrt(2.0) if clipped else math.sqrt((5.0 + math.sqrt(15.0)) / 10.0)
