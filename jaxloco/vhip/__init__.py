"""Variable-height inverted pendulum (VHIP): dynamics, orbital-energy control, attraction regions.

Thesis chapter 4. The state is ``x = (c_x, c_z, cd_x, cd_z)``: the CoM position relative to
the fixed point foot and its velocity, in the sagittal plane (m, m/s). ``g`` is the magnitude
of gravity (positive), ``z_f`` the desired final CoM height (positive).

Broadcasting (the rule of :mod:`jaxloco.lip` too): batch axes in front, physical axes last.
States ``(..., 4)`` set the batch shape ``x.shape[:-1]``; every per-world parameter (``z_f``,
``g``, ``u``) must broadcast to it without adding or enlarging an axis (``z_f`` shaped
``(n, 1)`` against states ``(n, 4)`` raises ``ValueError``), and point arrays whose batch
shapes do not broadcast raise ``ValueError``. Shape checks hold under ``jit``/``vmap``/
``grad``; value checks (finite, positive) run on concrete inputs only.

Modules: :mod:`~jaxloco.vhip.model` (the closed forms) and :mod:`~jaxloco.vhip.simulation`
(the plant, controllers and monitor on :mod:`jaxloco.rollout`, and :func:`simulate`).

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

from jaxloco.vhip.model import (
    DEFAULT_TOLERANCE,
    BalanceTolerance,
    G,
    clipped_control,
    closed_loop_control,
    critical_height,
    dynamics,
    height_trajectory,
    in_region_of_attraction,
    is_balanced,
    orbital_energy,
    orbital_energy_control,
    roa_margin,
    velocity_ratio_closed_form,
)
from jaxloco.vhip.simulation import (
    Params,
    SimulationResult,
    controller,
    default_max_steps,
    held_input_step,
    monitor,
    plant,
    simulate,
    sundman_rk4_step,
)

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
    "held_input_step",
    "velocity_ratio_closed_form",
]
