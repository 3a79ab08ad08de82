"""Linear inverted pendulum (LIP), instantaneous capture point (ICP) and N-step capture regions.

Implements thesis section 2.5.1 ((2.14)-(2.16)), the ICP control law of section 3.4.3
((3.15)) and the N-step capturability analysis of the 3D LIP with a finite-sized foot,
a maximum step length and a minimum step time (Koolen et al. 2012, Part 1, thesis
reference [1]).

Conventions: points are horizontal ground-plane coordinates shaped ``(..., 2)`` (world
frame, metres); ``omega = sqrt(g / z0)`` is the LIP natural frequency in 1/s.

Broadcasting (one rule for every function here and in :mod:`jaxloco.vhip`): batch axes in
front, physical axes last. The points of a call broadcast against each other over their
batch axes ``shape[:-1]``, which gives the call's batch shape; every per-world parameter
(``omega``, ``t``, ``k``, ``n``, ``r_foot``, ...) must broadcast to that batch shape
without adding or enlarging an axis. A parameter ``(n,)`` or ``(n, 1)`` fits points
``(m, n, 2)``; ``(n, 1)`` against points ``(n, 2)`` raises ``ValueError``, as do points
whose batch shapes do not broadcast. Functions of parameters only (``natural_frequency``,
the radii) broadcast their parameters against each other. The checks use static shapes,
so they hold under ``jit``/``vmap``/``grad``; value checks (finite, positive) run on
concrete inputs only.

Capturability model (derived in ``docs/lip.md``):

* the foot is a **disc** of radius ``r_foot`` centred at the foot point (the "ankle");
  the CoP may be anywhere in it;
* a step moves the foot point by at most ``l_max`` (distance between successive foot
  points) and happens instantaneously, no earlier than ``dt_step`` after the previous
  step; for the first step ``dt_step`` is counted from the current time (the worst case
  of the paper: the robot has just landed);
* a state is N-step capturable iff ``|xi - foot| <= d_N`` with
  ``d_0 = r_foot`` and ``d_N = (d_{N-1} + l_max - r_foot) * b + r_foot``, ``b = exp(-omega
  dt_step)``, i.e. ``d_N = r_foot + l_max * sum_{i=1..N} b**i``. In the paper's normalised
  units (lengths over ``z0``, time over ``1/omega``) this is the same recursion with
  ``b = exp(-dt_step')``.

Modules: :mod:`~jaxloco.lip.capture` (the closed forms and capture regions) and
:mod:`~jaxloco.lip.stepping` (the brute-force stepping plant, laws and monitor on
:mod:`jaxloco.rollout`, and :func:`simulate_stepping`).
"""

from jaxloco.lip.capture import (
    CaptureRegion,
    capture_point,
    capture_point_dynamics,
    capture_region,
    capture_region_radii,
    capture_region_radius,
    dynamics,
    icp_control,
    icp_evolution,
    in_capture_region,
    is_n_step_capturable,
    natural_frequency,
)
from jaxloco.lip.stepping import (
    StepCommand,
    StepObs,
    StepParams,
    SteppingPlan,
    SteppingResult,
    greedy_stepping_law,
    monitor,
    plan_stepping_law,
    plant,
    simulate_stepping,
)

__all__ = [
    "CaptureRegion",
    "StepCommand",
    "StepObs",
    "StepParams",
    "SteppingPlan",
    "SteppingResult",
    "capture_point",
    "capture_point_dynamics",
    "capture_region",
    "capture_region_radii",
    "capture_region_radius",
    "dynamics",
    "greedy_stepping_law",
    "icp_control",
    "icp_evolution",
    "in_capture_region",
    "is_n_step_capturable",
    "monitor",
    "natural_frequency",
    "plan_stepping_law",
    "plant",
    "simulate_stepping",
]
