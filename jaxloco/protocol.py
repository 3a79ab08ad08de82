"""The controller protocol that every jaxloco controller follows.

A controller is a pair of pure functions of ONE world::

    init(params, obs0) -> cstate
    step(params, cstate, obs) -> (cstate, command, info)

``params`` is a pytree of (possibly per-world) parameters, ``cstate`` the controller's own
state (warm starts, filters, the footstep index, ...; ``()`` for a memoryless law), ``obs``
what the plant exposes to controllers (a reduced state ``(c_x, c_z, cd_x, cd_z)``, or the
measured robot state of an MJX world), ``command`` what the plant applies (a leg force, a
foothold, joint torques) and ``info`` a pytree the controller declares (CoM, ICP, contact
forces, QP status, ...). Monitors of :mod:`jaxloco.rollout` reduce ``info`` to what a study
keeps, so the engine never reads a controller's own fields.

The standing, walking and plan-tracking controllers of :mod:`jaxloco.control`, the VHIP and
LIP laws and learned policies all have this shape; :func:`stateless` lifts a memoryless law
``(params, obs) -> command`` into it. See ``docs/protocol.md``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any, NamedTuple, Protocol, runtime_checkable


@runtime_checkable
class ControllerLike(Protocol):
    """Anything with the two protocol methods (a :class:`Controller`, or a class)."""

    def init(self, params: Any, obs: Any) -> Any: ...

    def step(self, params: Any, cstate: Any, obs: Any) -> tuple[Any, Any, Any]: ...


class Controller(NamedTuple):
    """A controller as two pure functions (hashable: use it as a static argument).

    Attributes:
      init: ``(params, obs0) -> cstate``.
      step: ``(params, cstate, obs) -> (cstate, command, info)``.
    """

    init: Callable
    step: Callable


def _no_state(params, obs):
    del params, obs
    return ()


@dataclasses.dataclass(frozen=True)
class _Stateless:
    # A frozen dataclass, not a NamedTuple: hashable and equal by ``law`` (a static jit
    # argument), and weakly referenceable, so ``jax.jit(controller.step)`` works.
    law: Callable

    def __call__(self, params, cstate, obs):
        return cstate, self.law(params, obs), {}


def stateless(law: Callable[[Any, Any], Any]) -> Controller:
    """Lift a memoryless law ``(params, obs) -> command`` into the protocol.

    The controller's state is ``()`` and its ``info`` is ``{}``. Equal laws give equal
    (hash-equal) controllers, so jitted rollouts keyed on the controller are reused.
    """
    if not callable(law):
        raise TypeError(f"law must be callable; got {type(law).__name__}")
    return Controller(_no_state, _Stateless(law))


def as_controller(obj: Any) -> ControllerLike:
    """``obj`` itself if it follows the protocol; a plain callable is lifted by
    :func:`stateless`. Raises ``TypeError`` otherwise."""
    if isinstance(obj, ControllerLike):
        return obj
    if callable(obj):
        return stateless(obj)
    raise TypeError(
        "a controller needs init(params, obs) and step(params, cstate, obs), "
        f"or is a law (params, obs) -> command; got {type(obj).__name__}"
    )


__all__ = ["Controller", "ControllerLike", "as_controller", "stateless"]
