"""Where a benchmark or experiment ran: the fields every result JSON starts with."""

from __future__ import annotations

import platform

import jax


def run_info() -> dict[str, str]:
    """Backend, device kind, host name and jax version of this process."""
    return {
        "backend": jax.default_backend(),
        "device": str(jax.devices()[0].device_kind),
        "host": platform.node(),
        "jax": jax.__version__,
    }
