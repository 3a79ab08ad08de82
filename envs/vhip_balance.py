"""VHIPBalance: balance the variable-height inverted pendulum with the leg force alone.

Thesis chapter 4. The state ``x = (c_x, c_z, cd_x, cd_z)`` is the CoM relative to a fixed
point foot (:mod:`jaxloco.vhip`); the action sets the leg-force multiplier ``u >= 0`` of
(4.3), ``cdd = (0, -g) + c u``, held constant over one control period ``dt`` and
integrated with ``n_substeps`` RK4 steps. The goal is the fixed point ``(0, z_f, 0, 0)``.

Each episode starts from a sampled state whose label ``info["capturable"]`` is the closed-form
region of attraction of the clipped controller (4.22), i.e. ``c_x cd_x < 0`` (4.5) and
``c_z,crit(x0) > 0`` (4.7) -- by Lemma 1 also the set of all states from which balance is
possible -- so a learner's success can be compared with the analytic optimum
(:meth:`VHIPBalance.clipped_action`).

``observation="features"`` observes mirror-folded, scaled functions of the state
(:meth:`VHIPBalance.features`) in place of the raw state: the ICP offset, the variables
``a = cd_x / c_x`` and ``b = cd_z - a c_z`` of (4.21), and ``tanh``-magnified near-goal
errors, which resolve the 1 cm / 5 cm/s success test a policy is scored on.
"""

from __future__ import annotations

import dataclasses
from typing import ClassVar

import jax
import jax.numpy as jnp

from jaxloco import vhip

from .base import Env, State

__all__ = ["OBSERVATIONS", "VHIPBalance", "VHIPBalanceConfig"]

OBSERVATIONS = ("state", "features")
_A_CLIP = 15.0  # |a| bound of the a = cd_x / c_x feature [1/s]


@dataclasses.dataclass(frozen=True)
class VHIPBalanceConfig:
    """Locked defaults of :class:`VHIPBalance` (override by keyword).

    Attributes:
      g: gravity magnitude [m/s^2].
      z_f: desired final CoM height [m].
      dt: control period [s]; ``u`` is held constant over it.
      n_substeps: RK4 steps per control period.
      episode_length: time limit in control periods (3 s, the thesis's horizon).
      u_max: upper bound of ``u`` [1/s^2]; action ``-1 -> 0``, ``0 -> g / z_f``, ``1 -> u_max``
        (piecewise linear, so the zero action is the static-equilibrium force).
      abs_c_x_range: ``|c_x0|`` is uniform in this range [m]; the sign is random.
      c_z_range: ``c_z0`` uniform in this range [m].
      cd_z_range: ``cd_z0`` uniform in this range [m/s].
      lip_velocity_ratio_range: ``cd_x0 = -c_x0 * sqrt(g / c_z0) * r``, ``r`` uniform in this
        range: ``r = 1`` puts the LIP capture point on the foot, the clipped controller's
        region reaches down to ``r ~ 0.7`` and ``r`` above 1 needs large forces.
      c_z_min: fall when ``c_z <= c_z_min`` [m].
      c_x_max: terminate when ``|c_x| > c_x_max`` [m] (unbounded ``c_x``).
      c_z_max: terminate when ``c_z > c_z_max`` [m].
      speed_max: terminate when ``|cd| > speed_max`` [m/s].
      alive_bonus: reward per step before termination.
      sigma_position: length scale of the tracking reward [m].
      sigma_velocity: velocity scale of the tracking reward [m/s].
      sigma_position_fine: length scale of a second, sharp tracking kernel [m] (rewards
        converging within centimetres, not just staying up).
      sigma_velocity_fine: velocity scale of the sharp kernel [m/s].
      height_weight: weight of the vertical errors relative to the horizontal ones in the
        tracking reward (height excursions are part of the optimal strategy, ch. 4).
      effort_weight: weight of ``((u - g / z_f) / u_max)^2``.
      fall_penalty: reward subtracted on termination.
      balance_tolerance: ``(c_x, c_z - z_f, cd_x, cd_z)`` bounds of ``metrics["balanced"]``
        (defaults: :data:`jaxloco.vhip.DEFAULT_TOLERANCE`, 1 cm and 5 cm/s).
      observation: ``"state"`` (``(c_x, c_z, cd_x, cd_z, z_f)``) or ``"features"``
        (:meth:`VHIPBalance.features`, 13 values).
      feature_a_eps: smoothing length of the ``a = cd_x / c_x`` feature,
        ``cd_x c_x / (c_x^2 + eps^2)`` [m]. ``a`` obeys ``da/dt = u - a^2`` whatever ``c_x``
        is, so it is what a policy stabilises on the final approach, where ``|c_x|`` is
        millimetres; a larger length would erase it there.
      feature_fine_scale: scales of the ``tanh`` near-goal features of ``|c_x|``, the ICP
        offset, ``cd_x``, ``c_z - z_f`` and ``cd_z`` [m, m/s].
      feature_relative_icp_scale: scale of ``tanh((1 + a / omega) / s)``, ``omega =
        sqrt(g / z_f)``: the ICP offset relative to ``c_x`` (``xi / c_x``), which stays
        visible at millimetre ``c_x`` where the absolute offset vanishes.
    """

    g: float = 9.81
    z_f: float = 1.0
    dt: float = 0.02
    n_substeps: int = 4
    episode_length: int = 150
    u_max: float = 60.0
    abs_c_x_range: tuple[float, float] = (0.05, 0.4)
    c_z_range: tuple[float, float] = (0.9, 1.1)
    cd_z_range: tuple[float, float] = (-0.2, 0.2)
    lip_velocity_ratio_range: tuple[float, float] = (0.5, 1.5)
    c_z_min: float = 0.0
    c_x_max: float = 0.6
    c_z_max: float = 3.0
    speed_max: float = 20.0
    alive_bonus: float = 1.0
    sigma_position: float = 0.3
    sigma_velocity: float = 1.0
    sigma_position_fine: float = 0.03
    sigma_velocity_fine: float = 0.1
    height_weight: float = 0.3
    effort_weight: float = 0.05
    fall_penalty: float = 10.0
    balance_tolerance: tuple[float, float, float, float] = (
        vhip.DEFAULT_TOLERANCE.c_x,
        vhip.DEFAULT_TOLERANCE.c_z,
        vhip.DEFAULT_TOLERANCE.cd_x,
        vhip.DEFAULT_TOLERANCE.cd_z,
    )
    observation: str = "state"
    feature_a_eps: float = 1e-5
    feature_fine_scale: tuple[float, float, float, float, float] = (0.01, 0.01, 0.05, 0.01, 0.05)
    feature_relative_icp_scale: float = 0.1


class VHIPBalance(Env):
    """The variable-height pendulum from a sampled initial state (thesis ch. 4).

    Observation ``(5,)``: ``(c_x, c_z, cd_x, cd_z, z_f)``, or ``(13,)`` with
    ``observation="features"`` (:meth:`features`). Action ``(1,)`` in ``[-1, 1]``:
    the leg-force multiplier ``u`` (see :class:`VHIPBalanceConfig.u_max`). Reward:
    ``alive + sum_k exp(-(|c_x| + h |c_z - z_f|) / s_p,k - (|cd_x| + h |cd_z|) / s_v,k)
    - w ((u - g / z_f) / u_max)^2`` (a coarse and a fine kernel), minus ``fall_penalty``
    on termination. Termination: ``c_z <= c_z_min`` (fall), ``|c_x| > c_x_max``,
    ``c_z > c_z_max``, ``|cd| > speed_max``, a non-finite state or a non-finite action.

    ``info``: ``rng``; ``capturable`` (1.0 iff ``x0`` is in the ROA (4.5) & (4.7) of the
    clipped controller); ``x0``. ``metrics``: ``balanced`` (the state is at the fixed point
    within ``balance_tolerance``), ``fell``, ``u``, ``invalid_action``.
    ``pipeline_state`` is the state ``x`` ``(4,)``. :attr:`randomizable` config fields may
    be per-world arrays (:meth:`~jaxloco.envs.Env.with_params`, domain randomisation).
    """

    Config = VHIPBalanceConfig
    randomizable: ClassVar[tuple[str, ...]] = ("g", "z_f", "u_max")

    def _validate_config(self) -> None:
        super()._validate_config()
        c = self.config
        for name in (
            "g",
            "z_f",
            "dt",
            "u_max",
            "sigma_position",
            "sigma_velocity",
            "sigma_position_fine",
            "sigma_velocity_fine",
        ):
            if not float(getattr(c, name)) > 0:
                raise ValueError(f"{name} must be > 0; got {getattr(c, name)!r}")
        if int(c.n_substeps) < 1:
            raise ValueError(f"n_substeps must be >= 1; got {c.n_substeps!r}")
        if not c.u_max > c.g / c.z_f:
            raise ValueError(f"u_max must exceed g / z_f = {c.g / c.z_f:.3g}; got {c.u_max!r}")
        for name in ("abs_c_x_range", "c_z_range", "cd_z_range", "lip_velocity_ratio_range"):
            lo, hi = getattr(c, name)
            if not lo <= hi:
                raise ValueError(f"{name} must be (low, high) with low <= high; got {(lo, hi)}")
        if len(c.balance_tolerance) != 4 or not all(t >= 0 for t in c.balance_tolerance):
            raise ValueError(
                f"balance_tolerance must be 4 values >= 0; got {c.balance_tolerance!r}"
            )
        if not c.c_z_range[0] > 0:
            raise ValueError(f"c_z_range must be positive; got {c.c_z_range!r}")
        if c.observation not in OBSERVATIONS:
            raise ValueError(f"observation must be one of {OBSERVATIONS}; got {c.observation!r}")
        scales = (c.feature_a_eps, c.feature_relative_icp_scale, *c.feature_fine_scale)
        if len(c.feature_fine_scale) != 5 or not all(float(v) > 0 for v in scales):
            raise ValueError(
                "feature_a_eps, feature_relative_icp_scale and the 5 feature_fine_scale "
                f"values must be > 0; got {scales!r}"
            )

    @property
    def observation_size(self) -> int:
        return 13 if self.config.observation == "features" else 5

    @property
    def action_size(self) -> int:
        return 1

    @property
    def tolerance(self) -> vhip.BalanceTolerance:
        """The :class:`jaxloco.vhip.BalanceTolerance` of ``metrics["balanced"]``."""
        return vhip.BalanceTolerance(*self.config.balance_tolerance)

    # ---------------------------------------------------------------- action mapping
    @property
    def u_equilibrium(self) -> float | jax.Array:
        """``g / z_f``, the force multiplier that holds the fixed point."""
        return self.config.g / self.config.z_f

    def action_to_u(self, action: jax.Array) -> jax.Array:
        """Map a normalised action ``(..., 1)`` in ``[-1, 1]`` to ``u (...)`` in ``[0, u_max]``."""
        a = jnp.clip(action[..., 0], -1.0, 1.0)
        u_eq, u_max = self.u_equilibrium, self.config.u_max
        return jnp.where(a < 0, (1.0 + a) * u_eq, u_eq + a * (u_max - u_eq))

    def u_to_action(self, u: jax.Array) -> jax.Array:
        """Inverse of :meth:`action_to_u` (``u`` clipped to ``[0, u_max]``), shape ``(..., 1)``."""
        u_eq, u_max = self.u_equilibrium, self.config.u_max
        u = jnp.clip(u, 0.0, u_max)
        a = jnp.where(u < u_eq, u / u_eq - 1.0, (u - u_eq) / (u_max - u_eq))
        return a[..., None]

    def clipped_action(self, state: State) -> jax.Array:
        """The analytic optimum: the clipped controller (4.22) ``u = max(U(x), 0)``, saturated
        at ``u_max``, as a normalised action ``(1,)`` (batched states give ``(..., 1)``)."""
        u = vhip.clipped_control(state.pipeline_state, self.config.z_f, self.config.g)
        return self.u_to_action(u)

    # ---------------------------------------------------------------- dynamics
    def _integrate(self, x: jax.Array, u: jax.Array) -> jax.Array:
        """(4.3) over ``dt`` with ``u`` held constant (:func:`jaxloco.vhip.held_input_step`)."""
        c = self.config
        return vhip.held_input_step(x, u, c.dt, c.g, int(c.n_substeps))

    def features(self, x: jax.Array) -> jax.Array:
        """The ``"features"`` observation ``(13,)`` of one state ``x (4,)``.

        Mirror-folded (``side = sign(c_x)``, so ``x`` and its mirror image give the same
        features), scaled: ``side c_x / 0.2``, ``side cd_x``, ``(c_z - z_f) / 0.1``,
        ``cd_z / 0.5``, ``side xi / 0.1`` with the ICP offset ``xi = c_x + cd_x sqrt(c_z / g)``
        (2.15), ``a / 5`` and ``b / 5`` with the smoothed, clipped ``a = cd_x / c_x`` and
        ``b = cd_z - a c_z`` of (4.21); then ``tanh`` of the near-goal errors ``side c_x``,
        ``side xi``, ``side cd_x``, ``c_z - z_f``, ``cd_z`` over ``feature_fine_scale``; and
        ``tanh((1 + a / omega) / feature_relative_icp_scale)``, ``omega = sqrt(g / z_f)``.
        """
        c = self.config
        c_x, c_z, cd_x, cd_z = x[0], x[1], x[2], x[3]
        side = jnp.where(c_x < 0, -1.0, 1.0)
        icp = c_x + cd_x * jnp.sqrt(jnp.maximum(c_z, 0.05) / c.g)
        a = jnp.clip(cd_x * c_x / (c_x**2 + c.feature_a_eps**2), -_A_CLIP, _A_CLIP)
        b = cd_z - a * c_z
        coarse = jnp.stack(
            [
                side * c_x / 0.2,
                side * cd_x / 1.0,
                (c_z - c.z_f) / 0.1,
                cd_z / 0.5,
                side * icp / 0.1,
                a / 5.0,
                b / 5.0,
            ]
        )
        errors = jnp.stack([side * c_x, side * icp, side * cd_x, c_z - c.z_f, cd_z])
        fine = jnp.tanh(errors / jnp.asarray(c.feature_fine_scale, x.dtype))
        rel = 1.0 + a / jnp.sqrt(c.g / c.z_f)
        relative = jnp.tanh(rel / c.feature_relative_icp_scale)[None]
        return jnp.concatenate([coarse, fine, relative]).astype(x.dtype)

    def _obs(self, x: jax.Array) -> jax.Array:
        if self.config.observation == "features":
            return self.features(x)
        return jnp.concatenate([x, jnp.full((1,), self.config.z_f, x.dtype)])

    def _terminated(self, x: jax.Array) -> tuple[jax.Array, jax.Array]:
        c = self.config
        fell = x[1] <= c.c_z_min
        out = (
            (jnp.abs(x[0]) > c.c_x_max)
            | (x[1] > c.c_z_max)
            | (jnp.hypot(x[2], x[3]) > c.speed_max)
            | ~jnp.all(jnp.isfinite(x))
        )
        return fell, fell | out

    def _reward(self, x: jax.Array, u: jax.Array) -> jax.Array:
        c = self.config
        # A Laplacian kernel: its slope does not vanish at the goal, which rewards precision.
        w = c.height_weight
        pos = jnp.abs(x[0]) + w * jnp.abs(x[1] - c.z_f)
        vel = jnp.abs(x[2]) + w * jnp.abs(x[3])
        tracking = jnp.exp(-pos / c.sigma_position - vel / c.sigma_velocity) + jnp.exp(
            -pos / c.sigma_position_fine - vel / c.sigma_velocity_fine
        )
        effort = c.effort_weight * ((u - self.u_equilibrium) / c.u_max) ** 2
        return c.alive_bonus + tracking - effort

    # ---------------------------------------------------------------- API
    def sample_initial_state(self, rng: jax.Array) -> jax.Array:
        """Sample ``x0 (4,)`` from the configured ranges (see :class:`VHIPBalanceConfig`)."""
        c = self.config
        k_side, k_x, k_z, k_zd, k_r = jax.random.split(rng, 5)
        side = jnp.where(jax.random.bernoulli(k_side), 1.0, -1.0)
        c_x = side * jax.random.uniform(
            k_x, (), minval=c.abs_c_x_range[0], maxval=c.abs_c_x_range[1]
        )
        c_z = jax.random.uniform(k_z, (), minval=c.c_z_range[0], maxval=c.c_z_range[1])
        cd_z = jax.random.uniform(k_zd, (), minval=c.cd_z_range[0], maxval=c.cd_z_range[1])
        r = jax.random.uniform(
            k_r,
            (),
            minval=c.lip_velocity_ratio_range[0],
            maxval=c.lip_velocity_ratio_range[1],
        )
        cd_x = -c_x * jnp.sqrt(c.g / c_z) * r
        return jnp.stack([c_x, c_z, cd_x, cd_z])

    def reset_to(self, x0: jax.Array, rng: jax.Array | None = None) -> State:
        """A state at the given initial condition ``x0 (4,)`` (used for evaluation grids)."""
        c = self.config
        rng = jax.random.PRNGKey(0) if rng is None else rng
        x0 = jnp.asarray(x0, dtype=jnp.result_type(float))
        capturable = vhip.in_region_of_attraction(x0, c.z_f, c.g, clipped=True)
        zero = jnp.zeros((), x0.dtype)
        metrics = {
            "balanced": vhip.is_balanced(x0, c.z_f, self.tolerance).astype(x0.dtype),
            "fell": zero,
            "u": zero,
            "invalid_action": zero,
        }
        info = {"rng": rng, "capturable": capturable.astype(x0.dtype), "x0": x0}
        return State(x0, self._obs(x0), zero, zero, metrics, info)

    def reset(self, rng: jax.Array) -> State:
        """Sample an initial state; ``info["capturable"]`` is the (4.5) & (4.7) label."""
        rng, key = jax.random.split(rng)
        return self.reset_to(self.sample_initial_state(key), rng)

    def step(self, state: State, action: jax.Array) -> State:
        """Integrate (4.3) over ``dt`` with ``u = action_to_u(action)``; a done state is frozen."""
        c = self.config
        action, bad = self._sanitize_action(action, 1)
        u = self.action_to_u(action)
        x = state.pipeline_state
        x_new = self._integrate(x, u)
        fell, done = self._terminated(x_new)
        done = done | bad
        finite = jnp.all(jnp.isfinite(x_new))
        x_new = jnp.where(finite & ~bad, x_new, x)  # keep a finite state (status via metrics)
        reward = self._reward(x_new, u) - c.fall_penalty * done
        # A state that is already done does not move (the wrappers reset it).
        x_new = self._hold_if_done(state, x_new, x)
        reward, done = self._latch_done(state, reward, done)
        dtype = x.dtype
        metrics = {
            "balanced": (vhip.is_balanced(x_new, c.z_f, self.tolerance) & ~done).astype(dtype),
            "u": u.astype(dtype),
            "invalid_action": bad.astype(dtype),
        }
        return self._next_state(state, x_new, self._obs(x_new), reward, done, fell, metrics, dtype)
