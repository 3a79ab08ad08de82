"""Variable-height inverted pendulum (VHIP): dynamics, orbital-energy control, attraction regions.

Thesis chapter 4. The state is ``x = (c_x, c_z, cd_x, cd_z)``: the CoM position relative to
the fixed point foot and its velocity, in the sagittal plane (m, m/s). ``g`` is the magnitude
of gravity (positive), ``z_f`` the desired final CoM height (positive). Every function
broadcasts over leading axes, so scalars, grids and batches share one code path.

Notation (4.21): ``a = cd_x / c_x`` and ``b = cd_z - a c_z``.

Typos in the thesis text that this module corrects (each is proven by a test):

* The third row of the 4x4 system of section 4.5 has right-hand side ``cd_z0``; the
  continuity constraint (4.9b) it encodes is ``f'(c_x0) = cd_z0 / cd_x0``.
* The text after (4.27) says the clipped controller balances from velocities "about 39 %"
  lower than the LIP; (4.27) itself gives ``1 - 1/sqrt(2) = 29.3 %`` (and the thesis's own
  11.7 cm CoP equivalent at ``c_x0 = -0.4`` m agrees with 29.3 %, not 39 %).
* (4.10) is printed as ``u = (g + f'' cd_x^2) / f``; the derivation gives ``/ f_bar`` with
  ``f_bar`` of (4.11).

Simulation uses a time-rescaled (Sundman-transformed) RK4: the closed loop is integrated
in a fictitious time ``tau`` with ``dt/dtau = s(x)``, where ``s`` shrinks when the local rate
``|a| + sqrt(|u|)`` grows. Near the foot ``u`` grows like ``a^2`` and the physical dynamics
are stiff, while in ``tau`` they are not; the extra cost is only logarithmic in how close
the CoM passes the foot (``int |a| dt = log(c_x0 / c_x)`` on a ballistic arc).
"""

from __future__ import annotations

import functools
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxloco import rollout
from jaxloco._checks import batch_shape, check_param, check_trailing
from jaxloco.protocol import Controller, stateless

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


# ----------------------------------------------------------------------------- simulation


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


def _time_scale(x, u, omega_f):
    """``ds/dtau``: 1 at the fixed point, ~ 1 / (|a| + sqrt|u|) far from it (Sundman transform)."""
    c_x, _, cd_x, _ = _split(x)
    a = _safe_div(cd_x, c_x)
    abs_a = jnp.sqrt(a * a + 1e-12)
    abs_u = jnp.sqrt(u * u + 1e-12)
    # Local rates: |a| (position), sqrt|u| (pendulum), |u| / |a| (d log cd_x / dt = u / a).
    rate = abs_a + jnp.sqrt(abs_u) + abs_u / (abs_a + omega_f)
    lam = rate / (2.5 * omega_f)  # = 1 at the fixed point
    return jnp.sqrt(2.0 / (1.0 + lam * lam))


def sundman_rk4_step(control_fn, x, t, h, duration, g, omega_f, u0=None):
    """One RK4 step in the rescaled time ``tau`` (see the module docstring) of size ``<= h``.

    The step is truncated so that the physical time ``t`` lands (to first order) on
    ``duration``; ``control_fn(x) -> u`` is evaluated at every RK4 stage (continuous
    feedback). Works for one world (``x`` of shape ``(4,)``) or a batch ``(..., 4)``.

    Args:
      control_fn: closed-loop input ``u(x)``, shaped ``x.shape[:-1]``.
      x: state ``(..., 4)``; t: physical time ``(...)``; h: fictitious-time step.
      duration: physical horizon [s]; g: gravity; omega_f: ``sqrt(g / z_f)``.
      u0: ``control_fn(x)`` if already known (the first stage then reuses it).

    Returns:
      ``(x_new, t_new, u)`` with ``u`` the input at the step's start.
    """

    def f(y, u=None):
        u = control_fn(y) if u is None else u
        s = _time_scale(y, u, omega_f)
        return s[..., None] * dynamics(y, u, g), s, u

    k1, s1, u1 = f(x, u0)
    h = jnp.minimum(h, jnp.maximum(duration - t, 0.0) / s1)
    hx = h[..., None]
    k2, s2, _ = f(x + 0.5 * hx * k1)
    k3, s3, _ = f(x + 0.5 * hx * k2)
    k4, s4, _ = f(x + hx * k3)
    x_new = x + hx / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    t_new = t + h / 6.0 * (s1 + 2.0 * s2 + 2.0 * s3 + s4)
    return x_new, t_new, u1


def _rescale_horizontal(x):
    """Scale ``(c_x, cd_x)`` by ``2^50`` once both are below ``1e8`` x the dtype's smallest
    normal number.

    The closed loop and the time scale depend on them only through ``a = cd_x / c_x``, which
    is lost when both underflow (after ~15-20 s at the fixed point in float32); a horizontal
    state below ``1e-30`` m is zero for every tolerance, so rescaling changes no outcome.
    """
    small = jnp.maximum(jnp.abs(x[..., 0]), jnp.abs(x[..., 2])) < 1e8 * jnp.finfo(x.dtype).tiny
    s = jnp.where(small, 2.0**50, 1.0).astype(x.dtype)
    one = jnp.ones_like(s)
    return x * _stack(s, one, s, one)


def default_max_steps(duration: float, dt: float) -> int:
    """Fictitious-time step budget of :func:`simulate`: the horizon at ``dt`` plus 40 %.

    Typical rollouts use about ``0.75 duration / dt`` steps (``s`` is ~1.4 on slow arcs);
    the budget covers the logarithmic extra cost of passes close to the foot.
    """
    return int(math.ceil(1.4 * duration / dt)) + 64


class Params(NamedTuple):
    """Parameters of one VHIP world for :func:`plant`, :func:`controller` and :func:`monitor`.

    Attributes:
      z_f: desired final CoM height [m].
      g: gravity magnitude [m/s^2].
      max_leg_force: leg-force limit in units of ``m g`` that saturates ``u``; ``None``: none
        (traced when an array, so one program serves every limit).
      max_leg_length: kinematic limit on ``|c|`` [m]; exceeding it is a fall; ``None``: none.
    """

    z_f: jax.Array | float
    g: jax.Array | float = G
    max_leg_force: jax.Array | float | None = None
    max_leg_length: jax.Array | float | None = None


@functools.cache
def plant(dt: float = 0.01) -> rollout.Plant:
    """The pure-JAX VHIP plant of :func:`simulate` on the rollout engine (one world).

    State ``(x, t)``; observation ``x``; each step is one :func:`sundman_rk4_step` of
    fictitious size ``dt`` that re-evaluates the controller at every RK4 stage and is
    truncated onto the horizon. ``(c_x, cd_x)`` are kept out of float underflow (a pure
    rescaling that changes no input, see :func:`simulate`).
    """
    if not (dt > 0 and math.isfinite(dt)):
        raise ValueError(f"dt must be finite and > 0; got {dt}")

    def step(params, s, command, feedback, duration):
        omega_f = jnp.sqrt(params.g / params.z_f)
        x, t, _ = sundman_rk4_step(feedback, *s, dt, duration, params.g, omega_f, command)
        return _rescale_horizontal(x), t

    return rollout.Plant(
        init=lambda params, x0: (x0, jnp.zeros((), x0.dtype)),
        step=step,
        observe=lambda params, s: s[0],
        time=lambda s: s[1],
        n_steps=lambda duration: default_max_steps(duration, dt),
    )


def _law(name, params, x):
    return closed_loop_control(x, params.z_f, params.g, name, params.max_leg_force)


@functools.cache
def controller(name: str = "clipped") -> Controller:
    """``"clipped"`` (4.22) or ``"orbital_energy"`` (4.20) as a protocol controller.

    A memoryless law of :class:`Params` and the state ``x`` (saturated by
    ``params.max_leg_force``), lifted by :func:`jaxloco.protocol.stateless`.
    """
    if name not in _CONTROLLERS:
        raise ValueError(f"controller must be one of {_CONTROLLERS}; got {name!r}")
    return stateless(functools.partial(_law, name))


class _Carry(NamedTuple):
    fell: jax.Array
    min_u: jax.Array
    min_c_z: jax.Array
    max_c_z: jax.Array
    peak_leg_force: jax.Array
    max_leg_length: jax.Array
    leg: jax.Array  # |c| of the state kept after the last step
    steps: jax.Array


@functools.cache
def monitor(tolerance: BalanceTolerance = DEFAULT_TOLERANCE) -> rollout.Monitor:
    """The outcome monitor of :func:`simulate` (the fields of :class:`SimulationResult`).

    A world falls at ``c_z <= 0``, ``|c_x| > 100 z_f``, a non-finite state or ``|c| >
    params.max_leg_length``; it pulled if ``min u < -tolerance.pull g / z_f``; it balanced
    if it reached the horizon without either and :func:`is_balanced` holds at the end;
    otherwise it is undecided.
    """

    def bad_state(params, x):
        bad = ~jnp.all(jnp.isfinite(x)) | (x[1] <= 0.0)
        if params.max_leg_length is not None:
            bad |= _leg(x) > params.max_leg_length
        return bad

    def init(params, x):
        inf = jnp.asarray(jnp.inf, x.dtype)
        leg = _leg(x)
        steps = jnp.zeros((), jnp.int32)
        return _Carry(bad_state(params, x), inf, x[1], x[1], -inf, leg, leg, steps)

    def update(params, m, x, u, info, t, active):
        bad = bad_state(params, x) | (jnp.abs(x[0]) > 100.0 * params.z_f)
        keep = active & ~bad
        leg = jnp.where(keep, _leg(x), m.leg)
        m = _Carry(
            fell=m.fell | (active & bad),
            min_u=jnp.where(active, jnp.minimum(m.min_u, u), m.min_u),
            min_c_z=jnp.where(active, jnp.minimum(m.min_c_z, x[1]), m.min_c_z),
            max_c_z=jnp.where(keep, jnp.maximum(m.max_c_z, x[1]), m.max_c_z),
            peak_leg_force=jnp.where(
                active, jnp.maximum(m.peak_leg_force, u * leg / params.g), m.peak_leg_force
            ),
            max_leg_length=jnp.where(keep, jnp.maximum(m.max_leg_length, leg), m.max_leg_length),
            leg=leg,
            steps=m.steps + active.astype(jnp.int32),
        )
        return m, ~bad

    def finalize(params, m, x, t, duration):
        finished = (t >= duration * (1.0 - 1e-6)) & ~m.fell
        pulled = m.min_u < -tolerance.pull * params.g / params.z_f
        balanced = finished & ~pulled & is_balanced(x, params.z_f, tolerance)
        return {
            "balanced": balanced,
            "final_state": x,
            "finished": finished,
            "fell": m.fell,
            "pulled": pulled,
            "undecided": ~(balanced | m.fell | pulled),
            "time": t,
            "min_u": m.min_u,
            "min_c_z": m.min_c_z,
            "max_c_z": m.max_c_z,
            "peak_leg_force": m.peak_leg_force,
            "max_leg_length": m.max_leg_length,
            "steps": m.steps,
        }

    return rollout.Monitor(init, update, lambda params, m: m.fell, finalize)


class SimulationResult(NamedTuple):
    """Outcome of :func:`simulate`; fields shaped ``x0.shape[:-1]`` unless noted.

    Every world is exactly one of: ``balanced``; failed (``fell`` or ``pulled``, possibly
    both); ``undecided``.

    Attributes:
      balanced: reached the horizon, never fell or pulled, end state within tolerance.
      final_state: ``(..., 4)`` state at the horizon (or where the rollout stopped).
      finished: the horizon was reached within the step budget (False: stalled or fell).
      fell: ``c_z <= 0``, ``|c_x| > 100 z_f``, a non-finite state, or ``|c| >
        max_leg_length`` occurred.
      pulled: the controller pulled on the ground (``min_u < -tolerance.pull g / z_f``).
      undecided: neither balanced nor failed: no fall, no pull, but the end state is not
        (yet) within tolerance or the step budget ran out. A longer horizon decides it.
      time: physical time reached [s].
      min_u: minimum of ``u`` seen (negative: the controller pulled on the ground).
      min_c_z: minimum CoM height [m].
      max_c_z: maximum CoM height [m].
      peak_leg_force: maximum of ``u |c| / g``, the leg force in units of ``m g``.
      max_leg_length: maximum ``|c|`` [m].
      steps: fictitious-time steps taken.
      trajectory: ``None``, or ``(t, x, u)`` every ``decimation`` steps from ``t = 0``,
        shaped ``(..., K)``, ``(..., K, 4)``, ``(..., K)`` when ``trajectory=True``.
    """

    balanced: jax.Array
    final_state: jax.Array
    finished: jax.Array
    fell: jax.Array
    pulled: jax.Array
    undecided: jax.Array
    time: jax.Array
    min_u: jax.Array
    min_c_z: jax.Array
    max_c_z: jax.Array
    peak_leg_force: jax.Array
    max_leg_length: jax.Array
    steps: jax.Array
    trajectory: tuple | None = None


def simulate(
    x0,
    z_f,
    g=G,
    controller: str = "clipped",
    dt: float = 0.01,
    duration: float = 3.0,
    *,
    max_steps: int | None = None,
    trajectory: bool = False,
    decimation: int = 5,
    tolerance: BalanceTolerance = DEFAULT_TOLERANCE,
    max_leg_force=None,
    max_leg_length=None,
    unroll: int = 1,
) -> SimulationResult:
    """Batched closed-loop rollouts of the VHIP under an orbital-energy controller.

    Integrates (4.3) with ``u`` from (4.20) or (4.22) by RK4 in a rescaled time ``tau``
    (``dt/dtau = s(x)``, see the module docstring) with fixed step ``dt`` in ``tau``, so that
    physical steps shrink automatically where the closed loop is stiff. Each world stops at
    the horizon ``duration``, when it falls, or when the step budget ``max_steps`` runs out
    (``finished=False``, never counted as balanced). ``balanced`` is defined in
    :func:`is_balanced`; a world that neither balanced nor fell nor pulled is ``undecided``
    (typically one still on its way down a high cubic: a longer horizon decides it). With
    ``max_leg_force`` (units of ``m g``) the input is saturated; with ``max_leg_length``
    [m], exceeding it counts as a fall (kinematic limit). The rollout is the engine of
    :mod:`jaxloco.rollout` on :func:`plant`, :func:`controller` and :func:`monitor`.

    Args:
      x0: initial states ``(..., 4)``.
      z_f: desired final height [m], > 0, per world: broadcasts to ``x0.shape[:-1]``.
      g: gravity magnitude [m/s^2], > 0, per world like ``z_f``.
      controller: ``"clipped"`` or ``"orbital_energy"``.
      dt: fictitious-time step (equals the physical step at the fixed point) [s], finite,
        ``0 < dt <= duration``.
      duration: horizon [s], finite and > 0.
      max_steps: step budget (integer >= 1); default :func:`default_max_steps`.
      trajectory: also return a decimated trajectory (every ``decimation`` steps).
      tolerance: end-state tolerances (finite, >= 0).
      max_leg_force: leg-force limit in units of ``m g``, a number > 0; ``None`` or ``inf``:
        no limit.
      max_leg_length: limit on ``|c|`` [m], a number > 0; ``None`` or ``inf``: no limit.
      unroll: scan unroll factor (speed only; on the CPU 1 is fastest, larger factors
        let XLA duplicate work across the unrolled steps).

    Returns:
      a :class:`SimulationResult`.

    Raises:
      ValueError: bad shapes (see the module's broadcasting rule), non-finite states,
        ``z_f``/``g`` <= 0, or an option that is non-finite, out of range or not a number.
    """
    ctrl = controller
    if ctrl not in _CONTROLLERS:
        raise ValueError(f"controller must be one of {_CONTROLLERS}; got {ctrl!r}")
    x0, z_f, g = _validate(x0, z_f=z_f, g=g)
    duration = _option(duration, "duration")
    dt = _option(dt, "dt")
    if dt > duration:
        raise ValueError(f"dt must be <= duration; got dt={dt}, duration={duration}")
    max_steps = default_max_steps(duration, dt) if max_steps is None else max_steps
    counts = {"max_steps": max_steps, "decimation": decimation, "unroll": unroll}
    max_steps, decimation, unroll = (_count(v, k) for k, v in counts.items())
    tol = BalanceTolerance(
        *(_option(v, f"tolerance.{k}", 0.0) for k, v in tolerance._asdict().items())
    )
    dtype = x0.dtype if jnp.issubdtype(x0.dtype, jnp.floating) else jnp.float32
    batch = x0.shape[:-1]
    n = math.prod(batch)

    def per_world(v):  # shared scalars stay shared (param_axes None)
        v = jnp.asarray(v, dtype)
        return (v, None) if v.ndim == 0 else (jnp.broadcast_to(v, batch).reshape(n), 0)

    limits = [_limit(max_leg_force, "max_leg_force"), _limit(max_leg_length, "max_leg_length")]
    (z_f, z_ax), (g, g_ax) = per_world(z_f), per_world(g)
    limits = [None if v is None else jnp.asarray(v, dtype) for v in limits]
    params, axes = Params(z_f, g, *limits), Params(z_ax, g_ax, None, None)
    static = (ctrl, dt, duration, max_steps, bool(trajectory), decimation, tol, unroll, axes)
    out = _simulate(x0.astype(dtype).reshape(n, 4), params, *static)
    return jax.tree.map(lambda a: a.reshape(batch + a.shape[1:]), out)


@functools.partial(jax.jit, static_argnums=tuple(range(2, 11)))
def _simulate(x0, params, ctrl, dt, duration, n_steps, trajectory, decimation, tol, unroll, axes):
    run = rollout.batched(
        plant(dt),
        controller(ctrl),
        monitor(tol),
        duration,
        param_axes=axes,
        n_steps=n_steps,
        trajectory=trajectory,
        decimation=decimation,
        unroll=unroll,
    )
    res = run(params, x0)
    traj = None
    if trajectory:
        t = jnp.concatenate([jnp.zeros_like(res.trajectory.t[:, :1]), res.trajectory.t], 1)
        xs = jnp.concatenate([x0[:, None], res.trajectory.obs], 1)
        z_f, g = (
            v if a is None else v[:, None] for v, a in ((params.z_f, axes.z_f), (params.g, axes.g))
        )
        traj = (t, xs, closed_loop_control(xs, z_f, g, ctrl, params.max_leg_force))
    return SimulationResult(**res.outcomes, trajectory=traj)


def _option(v, name: str, low: float | None = None) -> float:
    """A finite real scalar option, > 0 (or >= ``low`` when given)."""
    if np.ndim(v) != 0 or isinstance(v, jax.core.Tracer):
        raise ValueError(f"{name} must be a real number; got {v!r}")
    v = float(v)
    if not (math.isfinite(v) and (v > 0 if low is None else v >= low)):
        raise ValueError(
            f"{name} must be finite and {'> 0' if low is None else f'>= {low}'}; got {v}"
        )
    return v


def _count(v, name: str) -> int:
    if isinstance(v, bool) or int(v) != v or v < 1:
        raise ValueError(f"{name} must be an integer >= 1; got {v!r}")
    return int(v)


def _limit(v, name: str) -> float | None:
    """An optional limit: ``None`` or ``inf`` (none), else finite and > 0."""
    if v is None or (np.ndim(v) == 0 and float(v) == math.inf):
        return None
    return _option(v, name)


def velocity_ratio_closed_form(clipped: bool) -> float:
    """Lower horizontal-velocity limit ``-a / sqrt(g / z_f)`` at ``c_z0 = z_f``, ``cd_z0 = 0``.

    Closed forms: (4.26) ``sqrt((5 + sqrt 15) / 10)`` for the orbital energy controller and
    (4.27) ``1 / sqrt 2`` for the clipped controller. The study in
    :mod:`jaxloco.studies.vhip_roa` recomputes both numerically.
    """
    return 1.0 / math.sqrt(2.0) if clipped else math.sqrt((5.0 + math.sqrt(15.0)) / 10.0)


__all__ = [
    "G",
    "BalanceTolerance",
    "DEFAULT_TOLERANCE",
    "Params",
    "SimulationResult",
    "dynamics",
    "critical_height",
    "height_trajectory",
    "orbital_energy",
    "orbital_energy_control",
    "clipped_control",
    "closed_loop_control",
    "controller",
    "roa_margin",
    "sundman_rk4_step",
    "in_region_of_attraction",
    "is_balanced",
    "monitor",
    "plant",
    "simulate",
    "default_max_steps",
    "velocity_ratio_closed_form",
]
