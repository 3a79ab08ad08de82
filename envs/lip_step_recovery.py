"""LIPStepRecovery: recover from a push by stepping, with the 3D LIP and a finite foot.

Thesis section 2.5.1 and the N-step capturability analysis of Koolen et al. 2012 (thesis
reference [1]) as implemented in :mod:`jaxloco.lip`: the CoM moves at constant height
``z0`` with ``cdd = omega^2 (c - p)`` (2.14); the CoP ``p`` lies in a disc of radius
``r_foot`` around the stance foot point; a step moves the foot point by at most ``l_max``
and happens no earlier than ``dt_step`` after the previous one.

One env step is one stance phase plus the step that ends it: the action chooses the next
foothold (relative to the stance foot, within ``l_max``) and, optionally, the stance
duration ``T`` in ``[dt_step, t_step_max]``. During stance the CoP sits at the point of the
foot nearest the instantaneous capture point (the CoP policy of the capturability
analysis), so ``p`` is constant and the stance is integrated in closed form with
:func:`jaxloco.lip.icp_evolution`: ``xi(T) = p + (xi0 - p) e^(omega T)`` for the ICP
``xi = c + cd / omega`` (2.15), (2.16) and, backwards in time, ``s(T) = p + (s0 - p)
e^(-omega T)`` for the stable component ``s = c - cd / omega``.
"""

from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp

from jaxloco import lip

from .base import Env, State

__all__ = ["LIPState", "LIPStepRecovery", "LIPStepRecoveryConfig"]


@dataclasses.dataclass(frozen=True)
class LIPStepRecoveryConfig:
    """Locked defaults of :class:`LIPStepRecovery` (override by keyword).

    Attributes:
      g: gravity magnitude [m/s^2].
      z0: constant CoM height [m] (``omega = sqrt(g / z0)``).
      r_foot: radius of the CoP disc [m].
      l_max: maximum step length between successive foot points [m] (kinematic limit).
      dt_step: minimum stance duration [s].
      t_step_max: maximum stance duration [s] (when ``variable_step_time``).
      variable_step_time: the action's third component sets ``T``; else ``T = dt_step``.
      episode_length: time limit in steps.
      com_offset_max: initial ``|c - foot|`` is uniform in a disc of this radius [m].
      push_speed_range: initial ``|cd|`` uniform in this range [m/s], random direction.
      fall_distance: fall when ``|c - foot| > fall_distance`` at the end of a stance [m].
      n_max: the largest N reported by the N-step capturability label.
      sigma_icp: length scale of the reward ``exp(-(|xi - foot| / sigma_icp)^2)`` [m].
      step_cost: weight of ``(step length / l_max)^2``.
      fall_penalty: reward subtracted on a fall.
    """

    g: float = 9.81
    z0: float = 1.0
    r_foot: float = 0.05
    l_max: float = 0.5
    dt_step: float = 0.3
    t_step_max: float = 0.8
    variable_step_time: bool = True
    episode_length: int = 10
    com_offset_max: float = 0.05
    push_speed_range: tuple[float, float] = (0.2, 1.4)
    fall_distance: float = 0.8
    n_max: int = 4
    sigma_icp: float = 0.1
    step_cost: float = 0.05
    fall_penalty: float = 5.0


class LIPState(NamedTuple):
    """Physical state of :class:`LIPStepRecovery` (world frame, metres and m/s)."""

    c: jax.Array  # (2,) horizontal CoM position
    cd: jax.Array  # (2,) horizontal CoM velocity
    foot: jax.Array  # (2,) stance foot point (centre of the CoP disc)


def _clip_disc(v: jax.Array, radius) -> jax.Array:
    """``v`` scaled into the disc ``|v| <= radius`` (guarded at ``v = 0``)."""
    n2 = jnp.sum(v * v, axis=-1, keepdims=True)
    n = jnp.sqrt(jnp.where(n2 > 0, n2, 1.0))
    return jnp.where(n > radius, v * (radius / n), v)


class LIPStepRecovery(Env):
    """Push recovery by stepping for the LIP with a finite foot.

    Observation ``(6,)``: ``(c - foot, cd, xi - foot)``. Action ``(3,)`` (or ``(2,)``
    without ``variable_step_time``) in ``[-1, 1]``: the foothold offset ``l_max * a[:2]``
    (scaled into the unit disc) and ``T = dt_step + (a[2] + 1) / 2 (t_step_max - dt_step)``.
    Reward after the step: ``exp(-(|xi - foot| / sigma_icp)^2) - step_cost (|offset| /
    l_max)^2``, minus ``fall_penalty`` on a fall. Termination: a fall (``|c - foot| >
    fall_distance`` at the end of a stance), a non-finite state or action.

    ``info``: ``rng``; ``n_capturable_initial`` (the smallest ``N <= n_max`` for which the initial
    state is N-step capturable, :func:`jaxloco.lip.is_n_step_capturable`, else
    ``n_max + 1``); ``capturable`` (1.0 iff that N is ``<= n_max``). ``metrics``:
    ``captured`` (0-step capturable now: ``|xi - foot| <= r_foot``), ``n_capturable``
    (of the current state), ``fell``, ``step_length``, ``step_time``, ``invalid_action``.
    """

    Config = LIPStepRecoveryConfig

    def _validate_config(self) -> None:
        super()._validate_config()
        c = self.config
        for name in ("g", "z0", "dt_step", "fall_distance", "sigma_icp"):
            if not float(getattr(c, name)) > 0:
                raise ValueError(f"{name} must be > 0; got {getattr(c, name)!r}")
        for name in ("r_foot", "l_max", "com_offset_max"):
            if not float(getattr(c, name)) >= 0:
                raise ValueError(f"{name} must be >= 0; got {getattr(c, name)!r}")
        if not c.t_step_max >= c.dt_step:
            raise ValueError(f"t_step_max must be >= dt_step; got {c.t_step_max!r}")
        lo, hi = c.push_speed_range
        if not 0 <= lo <= hi:
            raise ValueError(f"push_speed_range must satisfy 0 <= low <= high; got {(lo, hi)}")
        if int(c.n_max) < 0:
            raise ValueError(f"n_max must be >= 0; got {c.n_max!r}")

    @property
    def omega(self) -> float:
        """LIP natural frequency ``sqrt(g / z0)`` [1/s]."""
        return math.sqrt(self.config.g / self.config.z0)

    @property
    def dt(self) -> float:
        """The minimum stance duration ``dt_step`` (env steps have variable duration)."""
        return float(self.config.dt_step)

    @property
    def observation_size(self) -> int:
        return 6

    @property
    def action_size(self) -> int:
        return 3 if self.config.variable_step_time else 2

    # ---------------------------------------------------------------- model
    def _obs(self, s: LIPState) -> jax.Array:
        xi = lip.capture_point(s.c, s.cd, self.omega)
        return jnp.concatenate([s.c - s.foot, s.cd, xi - s.foot])

    def n_step_capturability(self, s: LIPState) -> jax.Array:
        """Smallest ``N`` in ``0..n_max`` with ``s`` N-step capturable, else ``n_max + 1``."""
        c = self.config
        ns = jnp.arange(int(c.n_max) + 1)
        ok = jax.vmap(
            lambda n: lip.is_n_step_capturable(
                s.c, s.cd, s.foot, n, c.r_foot, c.l_max, c.dt_step, self.omega
            )
        )(ns)
        return jnp.where(jnp.any(ok), jnp.argmax(ok), int(c.n_max) + 1)

    def stance(self, s: LIPState, duration: jax.Array) -> LIPState:
        """Closed-form stance of ``duration`` seconds with the CoP at the foot point nearest
        the ICP (constant over the stance)."""
        w = self.omega
        xi0 = lip.capture_point(s.c, s.cd, w)
        s0 = lip.capture_point(s.c, -s.cd, w)  # the stable component c - cd / omega
        p = s.foot + _clip_disc(xi0 - s.foot, self.config.r_foot)
        xi = lip.icp_evolution(xi0, p, w, duration)
        # s' = -omega (s - p): the ICP's evolution run backwards in time.
        st = lip.icp_evolution(s0, p, w, -duration)
        return LIPState(0.5 * (xi + st), 0.5 * w * (xi - st), s.foot)

    def decode_action(self, action: jax.Array) -> tuple[jax.Array, jax.Array]:
        """Normalised action -> (foothold offset ``(2,)`` [m], stance duration [s])."""
        c = self.config
        offset = c.l_max * _clip_disc(jnp.clip(action[:2], -1.0, 1.0), 1.0)
        if c.variable_step_time:
            frac = 0.5 * (jnp.clip(action[2], -1.0, 1.0) + 1.0)
            t = c.dt_step + frac * (c.t_step_max - c.dt_step)
        else:
            t = jnp.asarray(c.dt_step, offset.dtype)
        return offset, t

    def capture_step_action(self, state: State) -> jax.Array:
        """The capture-point stepping baseline: stance for ``dt_step``, then step onto the
        predicted ICP, clipped to ``l_max`` -- the policy that attains the N-step capture
        regions of :func:`jaxloco.lip.capture_region_radius`. Returns a normalised action."""
        c = self.config
        s = state.pipeline_state
        after = self.stance(s, jnp.asarray(c.dt_step))
        xi = lip.capture_point(after.c, after.cd, self.omega)
        a_xy = _clip_disc((xi - s.foot) / max(c.l_max, 1e-12), 1.0)
        if c.variable_step_time:
            return jnp.concatenate([a_xy, -jnp.ones((1,), a_xy.dtype)])
        return a_xy

    # ---------------------------------------------------------------- API
    def reset_to(self, c, cd, foot=None, rng: jax.Array | None = None) -> State:
        """A state at the given CoM position/velocity ``(2,)`` and stance foot ``(2,)``."""
        dtype = jnp.result_type(float)
        c = jnp.asarray(c, dtype)
        cd = jnp.asarray(cd, dtype)
        foot = jnp.zeros(2, dtype) if foot is None else jnp.asarray(foot, dtype)
        s = LIPState(c, cd, foot)
        n_cap = self.n_step_capturability(s)
        zero = jnp.zeros((), dtype)
        xi = lip.capture_point(c, cd, self.omega)
        metrics = {
            "captured": (jnp.linalg.norm(xi - foot) <= self.config.r_foot).astype(dtype),
            "n_capturable": n_cap.astype(dtype),
            "fell": zero,
            "step_length": zero,
            "step_time": zero,
            "invalid_action": zero,
        }
        info = {
            "rng": jax.random.PRNGKey(0) if rng is None else rng,
            "n_capturable_initial": n_cap.astype(dtype),
            "capturable": (n_cap <= self.config.n_max).astype(dtype),
        }
        return State(s, self._obs(s), zero, zero, metrics, info)

    def reset(self, rng: jax.Array) -> State:
        """Stand on the origin with a small CoM offset and a random push velocity."""
        c = self.config
        rng, k_dir, k_r, k_v, k_dv = jax.random.split(rng, 5)
        ang = jax.random.uniform(k_dir, (), minval=0.0, maxval=2 * jnp.pi)
        rad = c.com_offset_max * jnp.sqrt(jax.random.uniform(k_r, ()))
        ang_v = jax.random.uniform(k_dv, (), minval=0.0, maxval=2 * jnp.pi)
        speed = jax.random.uniform(
            k_v, (), minval=c.push_speed_range[0], maxval=c.push_speed_range[1]
        )
        com = rad * jnp.stack([jnp.cos(ang), jnp.sin(ang)])
        vel = speed * jnp.stack([jnp.cos(ang_v), jnp.sin(ang_v)])
        return self.reset_to(com, vel, None, rng)

    def step(self, state: State, action: jax.Array) -> State:
        """One stance of the chosen duration, then the step to the chosen foothold."""
        c = self.config
        action, bad = self._sanitize_action(action, self.action_size)
        offset, t_stance = self.decode_action(action)
        s = state.pipeline_state
        after = self.stance(s, t_stance)
        fell = jnp.linalg.norm(after.c - s.foot) > c.fall_distance
        new = LIPState(after.c, after.cd, s.foot + offset)
        finite = jnp.all(jnp.isfinite(jnp.concatenate([new.c, new.cd, new.foot])))
        done = fell | bad | ~finite
        new = jax.tree.map(lambda a, b: jnp.where(finite & ~bad, a, b), new, s)
        new = self._hold_if_done(state, new, s)
        dtype = new.c.dtype
        xi = lip.capture_point(new.c, new.cd, self.omega)
        d_icp = jnp.linalg.norm(xi - new.foot)
        step_len = jnp.linalg.norm(offset)
        reward = (
            jnp.exp(-((d_icp / c.sigma_icp) ** 2))
            - c.step_cost * (step_len / max(c.l_max, 1e-12)) ** 2
            - c.fall_penalty * done
        )
        reward, done = self._latch_done(state, reward, done)
        metrics = {
            "captured": ((d_icp <= c.r_foot) & ~done).astype(dtype),
            "n_capturable": self.n_step_capturability(new).astype(dtype),
            "step_length": step_len.astype(dtype),
            "step_time": t_stance.astype(dtype),
            "invalid_action": bad.astype(dtype),
        }
        return self._next_state(state, new, self._obs(new), reward, done, fell, metrics, dtype)
