"""The offscreen OpenGL back end of MuJoCo's renderer for the MuJoCo-backed envs.

MuJoCo picks its GL back end from ``MUJOCO_GL`` once, when ``mujoco`` is imported; unset,
it is GLFW, which needs a display: on a headless machine ``mujoco.Renderer`` then ends in
``mujoco.FatalError`` ("an OpenGL platform library has not been loaded"). Before ``mujoco``
is first imported, :func:`select_offscreen_gl` sets ``MUJOCO_GL`` to the first back end
that opens a context in a child process (EGL, then OSMesa) when neither ``MUJOCO_GL`` nor
a display is set (the env modules call it before they import ``mujoco``).
"""

from __future__ import annotations

import os
import subprocess
import sys

__all__ = ["OFFSCREEN_BACKENDS", "select_offscreen_gl"]

OFFSCREEN_BACKENDS = ("egl", "osmesa")
_PROBE = (
    "import mujoco; m = mujoco.MjModel.from_xml_string('<mujoco/>');"
    "r = mujoco.Renderer(m, 8, 8); r.close()"
)
_PROBE_TIMEOUT_S = 60.0
_CHOICE: dict[str, str | None] = {}


def _opens_context(backend: str) -> bool:
    env = dict(os.environ, MUJOCO_GL=backend)
    env.pop("PYOPENGL_PLATFORM", None)
    try:
        done = subprocess.run(
            [sys.executable, "-c", _PROBE],
            env=env,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            timeout=_PROBE_TIMEOUT_S,
        )
    except (OSError, subprocess.TimeoutExpired):
        return False
    return done.returncode == 0


def select_offscreen_gl() -> str | None:
    """Set ``MUJOCO_GL`` to a working offscreen back end if it is unset and headless.

    Does nothing when ``MUJOCO_GL`` is set, when ``DISPLAY`` or ``WAYLAND_DISPLAY`` is set
    (GLFW works), or when ``mujoco`` is already imported (its choice is made); otherwise
    tries :data:`OFFSCREEN_BACKENDS` in order, each in a child process, once per process.

    Returns:
      the back end in ``MUJOCO_GL`` afterwards, or ``None`` (unset).
    """
    if os.environ.get("MUJOCO_GL"):
        return os.environ["MUJOCO_GL"]
    if os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY") or "mujoco" in sys.modules:
        return None
    if "choice" not in _CHOICE:
        _CHOICE["choice"] = next((b for b in OFFSCREEN_BACKENDS if _opens_context(b)), None)
    if _CHOICE["choice"] is not None:
        os.environ["MUJOCO_GL"] = _CHOICE["choice"]
    return _CHOICE["choice"]
