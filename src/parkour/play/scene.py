"""The scene of ``parkour play``: the offscreen MuJoCo renderer around the robot model, a free
camera on the trunk, and the overlay (waypoint spheres: green reached, yellow current, red
pending; the 28 x 28 height-map points at the terrain height under each grid point)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from parkour.play.gl import (
    GLUnavailableError,
    choose_gl_backend,
    gl_error_message,
    make_gl_context,
)

WAYPOINT_RADIUS = 0.07


MAP_POINT_RADIUS = 0.012


RGBA_REACHED = (0.2, 0.85, 0.3, 1.0)


RGBA_CURRENT = (1.0, 0.85, 0.1, 1.0)


RGBA_PENDING = (0.9, 0.2, 0.2, 1.0)


RGBA_MAP_FLOOR = (0.2, 0.6, 1.0, 1.0)


RGBA_MAP_BOX = (1.0, 0.45, 0.1, 1.0)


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

