"""``parkour play RUN``: render a rollout of a trained policy to a GIF or MP4, headless.

The rollout is the sim-to-sim deployment loop (``parkour.deploy``): the exported ONNX policy
(``parkour export``; a run directory without ``policy.onnx`` is exported first) drives a
:class:`~parkour.deploy.mujoco_robot.MujocoRobot` through the
:class:`~parkour.deploy.controller.Controller`, with the episode layout of ``parkour sim2sim``
(:func:`~parkour.deploy.sim2sim.episode_setup`: the box of the chosen height and orientation,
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
"""

from __future__ import annotations

import importlib
import math
import os
import shutil
import subprocess
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

GL_BACKENDS = ("egl", "osmesa")
GL_INSTALL_HINT = (
    "Install a headless OpenGL library and select it with MUJOCO_GL: OSMesa (software, works "
    "anywhere; Debian/Ubuntu package libosmesa6: `apt-get install libosmesa6`) with "
    "MUJOCO_GL=osmesa, or EGL (Debian/Ubuntu packages libegl1 and libegl-mesa0, or the NVIDIA "
    "driver's libEGL) with MUJOCO_GL=egl. PyOpenGL (a mujoco dependency) must be installed."
)
VIDEO_SUFFIXES = (".gif", ".mp4")

WAYPOINT_RADIUS = 0.07
MAP_POINT_RADIUS = 0.012
RGBA_REACHED = (0.2, 0.85, 0.3, 1.0)
RGBA_CURRENT = (1.0, 0.85, 0.1, 1.0)
RGBA_PENDING = (0.9, 0.2, 0.2, 1.0)
RGBA_MAP_FLOOR = (0.2, 0.6, 1.0, 1.0)
RGBA_MAP_BOX = (1.0, 0.45, 0.1, 1.0)


class GLUnavailableError(RuntimeError):
    """No headless OpenGL backend works; the message names the packages and MUJOCO_GL values."""


class VideoError(ValueError):
    """The output file cannot be written (unknown suffix, no ffmpeg for MP4, ffmpeg failed)."""


# ------------------------------------------------------------------------------------------------
# OpenGL backend
# ------------------------------------------------------------------------------------------------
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


# ------------------------------------------------------------------------------------------------
# Overlay markers
# ------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Marker:
    """A sphere drawn into the scene (decoration only, no physics)."""

    pos: tuple[float, float, float]
    radius: float
    rgba: tuple[float, float, float, float]


def waypoint_markers(waypoints: np.ndarray, index: int, box: Any) -> list[Marker]:
    """One sphere per waypoint, resting on the terrain under it; green below ``index``
    (reached), yellow at it (current), red beyond."""
    from parkour.deploy.observation import box_height_at

    wp = np.asarray(waypoints, np.float32).reshape(-1, 2)
    ground = box_height_at(wp, box)
    out = []
    for i, ((x, y), z) in enumerate(zip(wp, ground, strict=True)):
        rgba = RGBA_REACHED if i < index else RGBA_CURRENT if i == index else RGBA_PENDING
        out.append(Marker((float(x), float(y), float(z) + WAYPOINT_RADIUS), WAYPOINT_RADIUS,
                          rgba))
    return out


def height_map_points(pose: Any, box: Any, params: Any) -> np.ndarray:
    """World positions [size^2, 3] of the height-map grid for the trunk at ``pose``: xy as in
    ``mocap_height_map`` (``map_world_points``: the grid centred at the lidar site, rotated by
    the trunk yaw), z the terrain height there (``box_height_at``, i.e. ``mocap_height_map``
    with ``relative_to_trunk=False``)."""
    from parkour.deploy.observation import box_height_at, map_world_points

    xy = map_world_points(pose, size=params.map_size, spacing=params.map_spacing,
                          lidar_offset=params.lidar_offset)
    z = box_height_at(xy, box)
    return np.concatenate([xy, z[:, None]], axis=1).astype(np.float32)


def height_map_markers(points: np.ndarray) -> list[Marker]:
    """Small spheres at the height-map points: blue on the floor, orange on the box."""
    return [Marker((float(x), float(y), float(z) + MAP_POINT_RADIUS), MAP_POINT_RADIUS,
                   RGBA_MAP_BOX if z > 1e-6 else RGBA_MAP_FLOOR) for x, y, z in points]


def add_markers(scene: Any, markers: Sequence[Marker]) -> int:
    """Append spheres to an ``mujoco.MjvScene`` after ``mjv_updateScene``; returns how many fit
    (the scene holds at most ``maxgeom``)."""
    import mujoco

    n = min(len(markers), scene.maxgeom - scene.ngeom)
    eye = np.eye(3).ravel()
    for m in markers[:n]:
        g = scene.geoms[scene.ngeom]
        mujoco.mjv_initGeom(g, mujoco.mjtGeom.mjGEOM_SPHERE, np.full(3, m.radius),
                            np.asarray(m.pos, np.float64), eye, np.asarray(m.rgba, np.float32))
        g.category = mujoco.mjtCatBit.mjCAT_DECOR
        g.castshadow = 0
        scene.ngeom += 1
    return n


# ------------------------------------------------------------------------------------------------
# Renderer
# ------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class CameraSpec:
    """A free camera looking at the trunk."""

    distance: float = 3.5
    """Camera distance to the trunk (m)."""
    azimuth: float = 60.0
    """Camera azimuth (deg)."""
    elevation: float = -20.0
    """Camera elevation (deg)."""


class SceneRenderer:
    """Offscreen RGB frames of a model in a headless GL context (see the module docstring)."""

    def __init__(self, model: Any, width: int, height: int, backend: str | None = None,
                 max_geom: int = 4000, sphere_quality: tuple[int, int] | None = (12, 6)):
        """``sphere_quality`` (slices, stacks) lowers the tessellation of spheres / capsules
        in ``model.vis.quality`` (default 28 x 16): software GL spends most of a frame on the
        784 height-map spheres, 12 x 6 cuts it about threefold; None keeps the model's."""
        import mujoco

        self.model, self.width, self.height = model, int(width), int(height)
        self.backend = backend or choose_gl_backend()
        vis = model.vis.global_  # the offscreen buffer must hold the image
        vis.offwidth = max(int(vis.offwidth), self.width)
        vis.offheight = max(int(vis.offheight), self.height)
        if sphere_quality is not None:
            model.vis.quality.numslices, model.vis.quality.numstacks = sphere_quality
        self._gl = make_gl_context(self.backend, self.width, self.height)
        self._con: Any = None
        try:
            self._con = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_100.value)
            mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN.value, self._con)
        except Exception as err:
            self.close()
            raise GLUnavailableError(
                gl_error_message({self.backend: f"{type(err).__name__}: {err}"})) from err
        self.scene = mujoco.MjvScene(model, maxgeom=max_geom)
        self.option = mujoco.MjvOption()
        self.camera = mujoco.MjvCamera()
        mujoco.mjv_defaultFreeCamera(model, self.camera)
        self._rect = mujoco.MjrRect(0, 0, self.width, self.height)
        self._pixels = np.empty((self.height, self.width, 3), np.uint8)

    def update(self, data: Any, lookat: Sequence[float], cam: CameraSpec) -> None:
        """Rebuild the scene from ``data`` with the camera on ``lookat``."""
        import mujoco

        self.camera.lookat[:] = lookat
        self.camera.distance, self.camera.azimuth = cam.distance, cam.azimuth
        self.camera.elevation = cam.elevation
        mujoco.mjv_updateScene(self.model, data, self.option, None, self.camera,
                               mujoco.mjtCatBit.mjCAT_ALL.value, self.scene)

    def render(self) -> np.ndarray:
        """The scene as an RGB image [height, width, 3] uint8 (top row first)."""
        import mujoco

        self._gl.make_current()
        mujoco.mjr_render(self._rect, self.scene, self._con)
        mujoco.mjr_readPixels(self._pixels, None, self._rect, self._con)
        return np.flipud(self._pixels).copy()

    def close(self) -> None:
        if self._con is not None:
            self._gl.make_current()
            self._con.free()
            self._con = None
        if self._gl is not None:
            self._gl.free()
            self._gl = None

    def __enter__(self) -> SceneRenderer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


# ------------------------------------------------------------------------------------------------
# Video files
# ------------------------------------------------------------------------------------------------
def find_ffmpeg() -> str | None:
    """An ``ffmpeg`` executable: on PATH, else the one bundled with ``imageio-ffmpeg``."""
    exe = shutil.which("ffmpeg")
    if exe:
        return exe
    try:
        import imageio_ffmpeg  # type: ignore[import-not-found]

        return str(imageio_ffmpeg.get_ffmpeg_exe())
    except Exception:  # not installed, or its binary is missing
        return None


def partial_path(path: Path) -> Path:
    """The temporary file a writer fills before renaming it to ``path`` (same folder and
    suffix, so the format is still inferred from it)."""
    return path.with_name(f".{path.stem}.partial{path.suffix}")


def _discard(path: Path) -> None:
    path.unlink(missing_ok=True)


class GifWriter:
    """Collects frames as palette images and writes an animated GIF on :meth:`close`.

    GIF stores frame durations in whole 1/100 s, so each frame lasts round(100 / fps) / 100 s
    (at least 0.02 s in most viewers): the playback time is exact only when 100 / fps is a
    whole number (25 fps: 4/100 s), otherwise it is off by the rounding. Pillow merges
    identical consecutive frames (adding their durations), so the file may hold fewer frames.
    The file is written to :func:`partial_path` and renamed to ``path`` when complete."""

    def __init__(self, path: Path, fps: float):
        self.path, self.fps = path, fps
        self._frames: list[Any] = []

    def add(self, frame: np.ndarray) -> None:
        from PIL import Image

        self._frames.append(Image.fromarray(frame).quantize(colors=256))

    def close(self) -> None:
        if not self._frames:
            raise VideoError("no frames to write")
        first, *rest = self._frames
        tmp = partial_path(self.path)
        try:
            first.save(tmp, save_all=True, append_images=rest, loop=0,
                       duration=max(10, int(round(1000 / self.fps))))
            os.replace(tmp, self.path)
        except BaseException:
            _discard(tmp)
            raise
        finally:
            self._frames = []

    def abort(self) -> None:
        self._frames = []
        _discard(partial_path(self.path))


class FfmpegWriter:
    """Pipes raw RGB frames to ``ffmpeg`` (H.264, yuv420p, padded to even sizes) writing
    :func:`partial_path`; :meth:`close` renames it to ``path`` once ffmpeg succeeded,
    :meth:`abort` (or a failure) deletes it, so ``path`` never holds a truncated video."""

    def __init__(self, path: Path, fps: float, width: int, height: int, exe: str):
        self.path = path
        self._tmp = partial_path(path)
        cmd = [exe, "-y", "-loglevel", "error", "-f", "rawvideo", "-pix_fmt", "rgb24",
               "-s", f"{width}x{height}", "-r", f"{fps:g}", "-i", "-",
               "-vf", "pad=ceil(iw/2)*2:ceil(ih/2)*2", "-c:v", "libx264",
               "-pix_fmt", "yuv420p", str(self._tmp)]
        self._proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stderr=subprocess.PIPE)

    def add(self, frame: np.ndarray) -> None:
        assert self._proc.stdin is not None
        try:
            self._proc.stdin.write(np.ascontiguousarray(frame, np.uint8).tobytes())
        except BrokenPipeError:
            self.close()  # raises with ffmpeg's message

    def close(self) -> None:
        _, err = self._proc.communicate()
        if self._proc.returncode != 0:
            _discard(self._tmp)
            raise VideoError(f"ffmpeg failed ({self._proc.returncode}): "
                             f"{err.decode(errors='replace').strip()}")
        os.replace(self._tmp, self.path)

    def abort(self) -> None:
        self._proc.kill()
        self._proc.communicate()
        _discard(self._tmp)


def open_video(path: Path, fps: float, width: int, height: int,
               overwrite: bool = False) -> GifWriter | FfmpegWriter:
    """A writer for ``path`` by its suffix (.gif always; .mp4 needs ffmpeg). An existing
    ``path`` is an error unless ``overwrite`` (it is replaced only once the new file is
    complete)."""
    suffix = path.suffix.lower()
    if suffix not in VIDEO_SUFFIXES:
        raise VideoError(f"{path}: the output must end in .gif or .mp4")
    if path.exists() and not overwrite:
        raise VideoError(f"{path} already exists; pass --overwrite to replace it")
    path.parent.mkdir(parents=True, exist_ok=True)
    if suffix == ".gif":
        return GifWriter(path, fps)
    exe = find_ffmpeg()
    if exe is None:
        raise VideoError(
            f"{path}: MP4 output needs ffmpeg, which was not found (install the ffmpeg binary, "
            "e.g. `apt-get install ffmpeg`, or `pip install imageio imageio-ffmpeg`); "
            "or write a .gif instead (--out FILE.gif)")
    return FfmpegWriter(path, fps, width, height, exe)


# ------------------------------------------------------------------------------------------------
# Rollout
# ------------------------------------------------------------------------------------------------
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
    from parkour.deploy.controller import Controller
    from parkour.deploy.mujoco_robot import MujocoRobot
    from parkour.deploy.observation import MocapHeightMap, WaypointCommander
    from parkour.deploy.pose import SimPoseSource
    from parkour.deploy.sim2sim import episode_setup, sim_config

    setup = episode_setup(np.random.default_rng(cfg.seed), cfg.box_height, cfg.orientation,
                          cfg.v_target)
    robot = MujocoRobot(setup.box, sim_cfg=sim_config(params, mujoco_opts),
                        torque_limits=params.torque_limits)
    robot.reset(setup.start_xy, setup.yaw)
    hmap = MocapHeightMap(setup.box, params.map_size, params.map_spacing,
                          params.map_relative_to_trunk, params.lidar_offset)
    ctl = Controller(policy, robot, SimPoseSource(robot), hmap,
                     WaypointCommander(setup.waypoints, setup.v_target), params)
    return robot, ctl


def play(policy: Any, params: Any, cfg: PlayConfig, write: Callable[[np.ndarray], None],
         mujoco_opts: dict[str, Any] | None = None, backend: str | None = None,
         fall_tilt: float = 1.0, fall_height: float = 0.12) -> PlayResult:
    """Run the policy for ``cfg.seconds`` and hand each frame to ``write``. The controller's
    tilt stop (damping) stays on, as on the robot; falls and box contacts (the sim2sim
    criteria) are reported, not acted on."""
    from parkour.deploy.sim2sim import failure_events

    robot, ctl = make_rollout(policy, params, cfg, mujoco_opts)
    schedule = frame_steps(cfg.seconds, cfg.fps, params.control_dt)
    fell_at = box_at = None
    step = 0
    with SceneRenderer(robot.model, cfg.width, cfg.height, backend) as renderer:
        for target in schedule:
            while step < target:
                ctl.step()
                robot.step_time(params.control_dt)
                step += 1
                ctl.commander.advance(robot.base_pose().position[:2])
                fell, box_hit = failure_events(robot, fall_tilt, fall_height)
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
