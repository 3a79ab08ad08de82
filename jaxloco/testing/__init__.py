"""Fixtures shared by the tests and the benchmarks (host-side NumPy data builders).

``qp_problems``: random and real whole-body-control QPs for :mod:`jaxloco.qp`.
"""

from jaxloco.testing import qp_problems

__all__ = ["qp_problems"]
