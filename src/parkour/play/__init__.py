"""``parkour play RUN``: render a rollout of a trained policy to a GIF or MP4, headless.

The rollout is the sim-to-sim deployment loop (``parkour.deploy``): the exported ONNX policy
(``parkour export``; a run directory without ``policy.onnx`` is exported first) drives a
:class:`~parkour.sim2sim.robot.MujocoRobot` through the
:class:`~parkour.deploy.controller.Controller`, with the episode layout of ``parkour sim2sim``
(:func:`~parkour.sim2sim.sweep.episode_setup`: the box of the chosen height and orientation,
the start pose, three waypoints, the target speed).

Frames come from MuJoCo's offscreen OpenGL renderer (``MjvScene`` / ``MjrContext`` /
``mjr_render`` / ``mjr_readPixels``, the pieces ``mujoco.Renderer`` is built from) in a headless
context: EGL (``libEGL``, e.g. Mesa's ``libegl-mesa0``) or OSMesa (Debian package
``libosmesa6``). The context is created here rather than by ``mujoco.Renderer``, because
``mujoco.Renderer`` takes its backend from ``MUJOCO_GL`` as it was when ``mujoco`` was first
imported, which a command cannot control once anything else has imported MuJoCo. ``MUJOCO_GL``
(``egl`` or ``osmesa``) picks the backend; unset, EGL is tried first, then OSMesa, each probed in
a short subprocess (a failed EGL attempt would pin PyOpenGL's platform in this process).

Each frame shows the three waypoints (spheres: green reached, yellow current, red pending) and
the 28 x 28 height-map points (small spheres at the terrain height under each grid point, as
``mocap_height_map`` reads it), added to the scene as extra geoms after ``mjv_updateScene``.

Parts: ``gl`` (the headless context), ``scene`` (renderer, camera, overlay markers), ``video``
(GIF / MP4 writers); this module holds the rollout (:class:`PlayConfig`, :func:`play`). The
command line is ``parkour.cli.play``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from parkour.play.gl import (
    GL_BACKENDS,
    GLUnavailableError,
    choose_gl_backend,
    gl_candidates,
    gl_error_message,
    probe_gl_backend,
)
from parkour.play.scene import (
    MAP_POINT_RADIUS,
    RGBA_CURRENT,
    RGBA_MAP_BOX,
    RGBA_MAP_FLOOR,
    RGBA_PENDING,
    RGBA_REACHED,
    WAYPOINT_RADIUS,
    CameraSpec,
    Marker,
    SceneRenderer,
    add_markers,
    height_map_markers,
    height_map_points,
    waypoint_markers,
)
from parkour.play.video import (
    VIDEO_SUFFIXES,
    GifWriter,
    VideoError,
    find_ffmpeg,
    open_video,
    partial_path,
)
from parkour.task.config import EnvConfig

__all__ = [
    "GL_BACKENDS", "MAP_POINT_RADIUS", "RGBA_CURRENT", "RGBA_MAP_BOX", "RGBA_MAP_FLOOR",
    "RGBA_PENDING", "RGBA_REACHED", "VIDEO_SUFFIXES", "WAYPOINT_RADIUS", "CameraSpec",
    "GLUnavailableError", "GifWriter", "Marker", "PlayConfig", "PlayResult", "SceneRenderer",
    "VideoError", "add_markers", "choose_gl_backend", "draw_frame", "find_ffmpeg",
    "frame_steps", "gl_candidates", "gl_error_message", "height_map_markers",
    "height_map_points", "make_rollout", "open_video", "partial_path", "play",
    "probe_gl_backend", "waypoint_markers",
]


@dataclass(frozen=True)
class PlayConfig:
    """One rendered rollout (the flags of ``parkour play`` are these fields)."""

    seconds: float = 10.0
    """Length of the rollout (s)."""
    box_height: float = 0.25
    """Box height (m)."""
    orientation: str = "width"
    """'width' (long side across the walking direction) or 'length' (along it)."""
    v_target: float | None = None
    """Target speed (m/s); default U(0.4, 1.0) from the seed."""
    width: int = 640
    """Frame width (pixels)."""
    height: int = 480
    """Frame height (pixels)."""
    fps: float = 25.0
    """Frames per second of the video."""
    seed: int = 0
    """Seed of the episode layout (box sides, start, waypoints, speed)."""
    overlay: bool = True
    """Draw the waypoints and height-map points (--no-overlay hides them)."""
    camera: CameraSpec = CameraSpec()


def frame_steps(seconds: float, fps: float, control_dt: float) -> np.ndarray:
    """For frame k (time k / fps; n = round(seconds * fps) frames, at least one, halves
    rounded up) the number of control steps done before it is drawn: round(k / (fps *
    control_dt)), halves up. Above 1 / control_dt fps frames repeat."""
    if not (seconds > 0 and fps > 0 and control_dt > 0):
        raise ValueError("seconds, fps and control_dt must be > 0")
    n = max(1, math.floor(seconds * fps + 0.5 + 1e-9))
    return np.floor(np.arange(n) / (fps * control_dt) + 0.5 + 1e-9).astype(np.int64)


@dataclass(frozen=True)
class PlayResult:
    frames: int
    steps: int
    waypoints: int
    fell_at_s: float | None
    box_contact_at_s: float | None
    stop_reason: str
    backend: str


def draw_frame(renderer: SceneRenderer, robot: Any, controller: Any, cam: CameraSpec,
               overlay: bool = True) -> np.ndarray:
    """One RGB frame of the robot's current state, with the waypoint and height-map markers."""
    pose = robot.base_pose()
    renderer.update(robot.data, pose.position, cam)
    if overlay:
        box = controller.height_map.box
        markers = waypoint_markers(controller.commander.waypoints, controller.commander.index,
                                   box)
        markers += height_map_markers(height_map_points(pose, box, controller.params))
        add_markers(renderer.scene, markers)
    return renderer.render()


def make_rollout(policy: Any, params: Any, cfg: PlayConfig,
                 mujoco_opts: dict[str, Any] | None = None) -> tuple[Any, Any]:
    """(robot, controller) at the start of an episode laid out like ``parkour sim2sim``."""
    from parkour.sim2sim.robot import MujocoRobot
    from parkour.sim2sim.sweep import episode_setup, sim_config, start_episode

    setup = episode_setup(np.random.default_rng(cfg.seed), cfg.box_height, cfg.orientation,
                          cfg.v_target)
    robot = MujocoRobot(setup.box, sim_cfg=sim_config(params, mujoco_opts),
                        torque_limits=params.torque_limits)
    return robot, start_episode(policy, params, robot, setup)


def play(policy: Any, params: Any, cfg: PlayConfig, write: Callable[[np.ndarray], None],
         mujoco_opts: dict[str, Any] | None = None, backend: str | None = None,
         fall_tilt: float = EnvConfig.fall_tilt,
         fall_height: float = EnvConfig.fall_height) -> PlayResult:
    """Run the policy for ``cfg.seconds`` and hand each frame to ``write``. The controller's
    tilt stop (damping) stays on, as on the robot; falls and box contacts (the sim2sim
    criteria) are reported, not acted on."""
    from parkour.sim2sim.sweep import control_step

    robot, ctl = make_rollout(policy, params, cfg, mujoco_opts)
    schedule = frame_steps(cfg.seconds, cfg.fps, params.control_dt)
    fell_at = box_at = None
    step = 0
    with SceneRenderer(robot.model, cfg.width, cfg.height, backend) as renderer:
        for target in schedule:
            while step < target:
                step += 1
                _, fell, box_hit = control_step(ctl, robot, step, fall_tilt, fall_height)
                t = step * params.control_dt
                if box_at is None and box_hit:
                    box_at = t
                if fell_at is None and fell:
                    fell_at = t
            write(draw_frame(renderer, robot, ctl, cfg.camera, cfg.overlay))
        used = renderer.backend
    return PlayResult(frames=len(schedule), steps=step, waypoints=int(ctl.commander.index),
                      fell_at_s=fell_at, box_contact_at_s=box_at, stop_reason=ctl.stop_reason,
                      backend=used)
