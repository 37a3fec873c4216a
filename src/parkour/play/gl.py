"""The headless OpenGL context of ``parkour play``: EGL or OSMesa, picked by ``MUJOCO_GL`` or,
unset, probed in a short subprocess each (a failed EGL attempt would pin PyOpenGL's platform in
this process)."""

from __future__ import annotations

import importlib
import os
import subprocess
import sys
from typing import Any

GL_BACKENDS = ("egl", "osmesa")


GL_INSTALL_HINT = (
    "Install a headless OpenGL library and select it with MUJOCO_GL: OSMesa (software, works "
    "anywhere; Debian/Ubuntu package libosmesa6: `apt-get install libosmesa6`) with "
    "MUJOCO_GL=osmesa, or EGL (Debian/Ubuntu packages libegl1 and libegl-mesa0, or the NVIDIA "
    "driver's libEGL) with MUJOCO_GL=egl. PyOpenGL (a mujoco dependency) must be installed."
)


class GLUnavailableError(RuntimeError):
    """No headless OpenGL backend works; the message names the packages and MUJOCO_GL values."""


_PROBE_SCRIPT = """
import importlib, sys
import mujoco
ctx = importlib.import_module("mujoco." + sys.argv[1]).GLContext(16, 16)
ctx.make_current()
m = mujoco.MjModel.from_xml_string("<mujoco><worldbody><geom size='1'/></worldbody></mujoco>")
mujoco.MjrContext(m, mujoco.mjtFontScale.mjFONTSCALE_100.value)
print("ok")
"""


def gl_error_message(reasons: dict[str, str]) -> str:
    """The error text for backends that failed, with the reason of each."""
    lines = ["no OpenGL backend for headless rendering works:"]
    lines += [f"  MUJOCO_GL={b}: {r}" for b, r in reasons.items()]
    return "\n".join([*lines, GL_INSTALL_HINT])


def probe_gl_backend(backend: str, timeout_s: float = 60.0) -> str | None:
    """None if ``backend`` can create an offscreen MuJoCo context (tried in a subprocess),
    else the reason it cannot."""
    env = {**os.environ, "MUJOCO_GL": backend, "PYOPENGL_PLATFORM": backend}
    try:
        p = subprocess.run([sys.executable, "-c", _PROBE_SCRIPT, backend], env=env,
                           capture_output=True, text=True, timeout=timeout_s)
    except subprocess.TimeoutExpired:
        return f"timed out after {timeout_s:g} s"
    if p.returncode == 0 and p.stdout.strip().endswith("ok"):
        return None
    errs = [ln.strip() for ln in p.stderr.splitlines() if ln.strip()]
    return errs[-1] if errs else f"exit status {p.returncode}"


def gl_candidates() -> tuple[str, ...]:
    """Backends to try: ``MUJOCO_GL`` if it names one, else the platform PyOpenGL was already
    set to in this process, else EGL then OSMesa."""
    forced = os.environ.get("MUJOCO_GL", "").strip().lower()
    platform = os.environ.get("PYOPENGL_PLATFORM", "").strip().lower()
    if forced in GL_BACKENDS:
        return (forced,)
    if platform in GL_BACKENDS:
        return (platform,)
    return GL_BACKENDS


_probed: dict[str, str | None] = {}


def choose_gl_backend() -> str:
    """The first working backend of :func:`gl_candidates` (probes are cached per process);
    raises :class:`GLUnavailableError`."""
    reasons: dict[str, str] = {}
    for b in gl_candidates():
        if b not in _probed:
            _probed[b] = probe_gl_backend(b)
        reason = _probed[b]
        if reason is None:
            return b
        reasons[b] = reason
    raise GLUnavailableError(gl_error_message(reasons))


def make_gl_context(backend: str, width: int, height: int) -> Any:
    """A current offscreen ``mujoco.<backend>.GLContext``."""
    if backend not in GL_BACKENDS:
        raise GLUnavailableError(gl_error_message({backend: f"not one of {GL_BACKENDS}"}))
    try:
        ctx = importlib.import_module(f"mujoco.{backend}").GLContext(width, height)
        ctx.make_current()
    except Exception as err:  # ImportError, OSError, PyOpenGL / EGL errors, ...
        raise GLUnavailableError(
            gl_error_message({backend: f"{type(err).__name__}: {err}"})) from err
    return ctx

