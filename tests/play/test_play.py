"""``parkour play``: frame bookkeeping, overlay markers, video writers, argument errors, and (with
a headless GL backend: EGL or OSMesa) a short rendered rollout of an untrained Go2 policy."""

from __future__ import annotations

import numpy as np
import pytest
from PIL import Image, ImageSequence

from parkour import play
from parkour.cli.play import play_main
from parkour.deploy import BoxPose, ControlParams, Pose, mocap_height_map
from parkour.deploy.geometry import go2_lidar_offset, quat_from_yaw
from parkour.deploy.observation import lidar_xy
from parkour.export import export_policy, load_onnx_policy
from tests.export.test_export import make_go2_run


@pytest.fixture(scope="module")
def go2_run(tmp_path_factory):
    """An exported untrained Go2 policy whose actions spread over (-1, 1), so the robot moves."""
    run = make_go2_run(tmp_path_factory.mktemp("play") / "run")
    export_policy(run, check_batch=8)
    return run


@pytest.fixture(scope="module")
def gl_backend() -> str:
    try:
        return play.choose_gl_backend()
    except play.GLUnavailableError as err:
        pytest.skip(f"no headless OpenGL backend (EGL / OSMesa) works here: {err}")


def _gif_frames(path) -> tuple[list[np.ndarray], list[int]]:
    with Image.open(path) as im:
        frames = [np.asarray(f.convert("RGB")) for f in ImageSequence.Iterator(im)]
        im.seek(0)
        durations = []
        for f in ImageSequence.Iterator(im):
            durations.append(f.info["duration"])
    return frames, durations


# ------------------------------------------------------------------------------------------------
# Without GL
# ------------------------------------------------------------------------------------------------
def test_frame_steps():
    np.testing.assert_array_equal(play.frame_steps(1.0, 25, 0.02), np.arange(25) * 2)
    assert len(play.frame_steps(0.5, 25, 0.02)) == 13  # 12.5 frames: halves round up
    assert len(play.frame_steps(0.01, 25, 0.02)) == 1
    np.testing.assert_array_equal(play.frame_steps(0.1, 100, 0.02),
                                  [0, 1, 1, 2, 2, 3, 3, 4, 4, 5])  # repeats above 50 fps
    np.testing.assert_array_equal(play.frame_steps(1.0, 10, 0.02), np.arange(10) * 5)
    for bad in ((0.0, 25, 0.02), (1.0, 0, 0.02), (1.0, 25, 0.0)):
        with pytest.raises(ValueError):
            play.frame_steps(*bad)


def test_height_map_points_match_the_observed_map():
    params = ControlParams.default()
    box = BoxPose((0.0, 0.0), (0.8, 1.4, 0.3))
    yaw = 0.4
    pose = Pose(np.array([-0.5, 0.1, 0.35], np.float32), quat_from_yaw(yaw))
    pts = play.height_map_points(pose, box, params)
    assert pts.shape == (784, 3) and pts.dtype == np.float32
    # z: the terrain height, i.e. the (trunk-relative) observed map plus the trunk height
    rel = mocap_height_map(pose, box)
    np.testing.assert_allclose(pts[:, 2], rel + pose.position[2], atol=1e-6)
    np.testing.assert_allclose(np.unique(pts[:, 2]), [0.0, 0.3])  # floor and box top both seen
    # xy: a 28 x 28 grid of 6 cm centred at the lidar site, rotated by the trunk yaw
    np.testing.assert_allclose(pts[:, :2].mean(0), lidar_xy(pose, go2_lidar_offset()),
                               atol=1e-5)
    step = pts[1, :2] - pts[0, :2]  # along the grid's second (y) index
    np.testing.assert_allclose(step, 0.06 * np.array([-np.sin(yaw), np.cos(yaw)]), atol=1e-6)
    step = pts[28, :2] - pts[0, :2]  # along the first (x) index
    np.testing.assert_allclose(step, 0.06 * np.array([np.cos(yaw), np.sin(yaw)]), atol=1e-6)
    markers = play.height_map_markers(pts)
    assert len(markers) == 784
    on_box = [m for m in markers if m.rgba == play.RGBA_MAP_BOX]
    assert 0 < len(on_box) < 784
    assert all(abs(m.pos[2] - 0.3 - play.MAP_POINT_RADIUS) < 1e-5 for m in on_box)


def test_waypoint_markers():
    box = BoxPose((0.0, 0.0), (0.8, 1.4, 0.3))
    wps = np.array([[0.0, 0.0], [1.0, 0.05], [2.0, -0.05]], np.float32)
    for index, colours in ((0, ["current", "pending", "pending"]),
                           (1, ["reached", "current", "pending"]),
                           (3, ["reached", "reached", "reached"])):
        ms = play.waypoint_markers(wps, index, box)
        want = {"reached": play.RGBA_REACHED, "current": play.RGBA_CURRENT,
                "pending": play.RGBA_PENDING}
        assert [m.rgba for m in ms] == [want[c] for c in colours]
    r = play.WAYPOINT_RADIUS
    assert [round(m.pos[2], 5) for m in ms] == [round(0.3 + r, 5), round(r, 5), round(r, 5)]
    assert ms[1].pos[:2] == pytest.approx((1.0, 0.05))


def test_add_markers_fills_the_scene():
    """MjvScene needs no GL context: the markers become decor spheres, capped at maxgeom."""
    import mujoco

    model = mujoco.MjModel.from_xml_string("<mujoco><worldbody/></mujoco>")
    scene = mujoco.MjvScene(model, maxgeom=5)
    ms = [play.Marker((float(i), 2.0, 3.0), 0.1 * (i + 1), (1.0, 0.0, 0.0, 1.0))
          for i in range(3)]
    assert play.add_markers(scene, ms) == 3 and scene.ngeom == 3
    g = scene.geoms[2]
    assert g.type == mujoco.mjtGeom.mjGEOM_SPHERE
    assert g.category == mujoco.mjtCatBit.mjCAT_DECOR
    np.testing.assert_allclose(g.pos, [2.0, 2.0, 3.0])
    np.testing.assert_allclose(g.size, [0.3, 0.3, 0.3], rtol=1e-6)
    np.testing.assert_allclose(g.rgba, [1, 0, 0, 1])
    assert play.add_markers(scene, ms) == 2 and scene.ngeom == 5  # full


def test_gif_writer_bookkeeping(tmp_path):
    rng = np.random.default_rng(0)
    path = tmp_path / "x.gif"
    w = play.open_video(path, 25.0, 32, 24)
    assert isinstance(w, play.GifWriter)
    for _ in range(4):
        w.add(rng.integers(0, 255, (24, 32, 3), dtype=np.uint8))
    w.close()
    frames, durations = _gif_frames(path)
    assert len(frames) == 4 and frames[0].shape == (24, 32, 3)
    assert durations == [40] * 4


@pytest.mark.skipif(play.find_ffmpeg() is None, reason="no ffmpeg (PATH or imageio-ffmpeg)")
def test_mp4_writer(tmp_path):
    path = tmp_path / "x.mp4"
    w = play.open_video(path, 25.0, 33, 25)  # odd sizes are padded
    for k in range(10):
        w.add(np.full((25, 33, 3), 20 * k, np.uint8))
    w.close()
    assert path.stat().st_size > 100


def test_argument_errors(go2_run, tmp_path, capsys, monkeypatch):
    assert play_main([str(tmp_path / "missing")]) == 2
    assert "does not exist" in capsys.readouterr().err
    assert play_main([str(go2_run), "--orientation", "diagonal"]) == 2
    assert "--orientation" in capsys.readouterr().err
    assert play_main([str(go2_run), "--seconds", "0"]) == 2
    capsys.readouterr()
    assert play_main([str(go2_run), "--out", str(tmp_path / "x.avi")]) == 2
    assert ".gif or .mp4" in capsys.readouterr().err
    monkeypatch.setattr(play.video, "find_ffmpeg", lambda: None)
    assert play_main([str(go2_run), "--out", str(tmp_path / "x.mp4")]) == 2
    err = capsys.readouterr().err
    assert "ffmpeg" in err and ".gif" in err
    assert not (tmp_path / "x.mp4").exists()


def test_no_gl_backend_is_a_clear_error(go2_run, tmp_path, capsys, monkeypatch):
    monkeypatch.delenv("MUJOCO_GL", raising=False)
    monkeypatch.delenv("PYOPENGL_PLATFORM", raising=False)
    monkeypatch.setattr(play.gl, "_probed", {})
    monkeypatch.setattr(play.gl, "probe_gl_backend", lambda b: f"cannot load lib for {b}")
    with pytest.raises(play.GLUnavailableError) as info:
        play.choose_gl_backend()
    msg = str(info.value)
    for part in ("MUJOCO_GL=egl: cannot load lib for egl", "MUJOCO_GL=osmesa", "libosmesa6"):
        assert part in msg
    assert play_main([str(go2_run), "--out", str(tmp_path / "p.gif")]) == 2
    assert "libosmesa6" in capsys.readouterr().err
    assert not (tmp_path / "p.gif").exists()
    monkeypatch.setenv("MUJOCO_GL", "osmesa")
    assert play.gl_candidates() == ("osmesa",)


# ------------------------------------------------------------------------------------------------
# With GL
# ------------------------------------------------------------------------------------------------
def test_play_writes_a_gif(go2_run, gl_backend, tmp_path, capsys):
    out = tmp_path / "play.gif"
    rc = play_main([str(go2_run), "--out", str(out), "--seconds", "0.5", "--width", "160",
                         "--height", "120", "--box-height", "0.2", "--seed", "1"])
    assert rc == 0, capsys.readouterr().err
    assert f"13 frames, 160x120 at 25 fps ({gl_backend}" in capsys.readouterr().out
    frames, durations = _gif_frames(out)
    assert len(frames) == 13 and frames[0].shape == (120, 160, 3)
    assert durations == [40] * 13
    stack = np.stack(frames).astype(np.float32)
    assert 10 < stack.mean() < 245 and stack.std() > 10  # not blank
    assert all(f.std() > 10 for f in stack)
    diffs = [np.abs(stack[k + 1] - stack[k]).mean() for k in range(len(stack) - 1)]
    assert max(diffs) > 0.5  # the robot and its height map move


def test_overlay_changes_the_frame(go2_run, gl_backend):
    policy = load_onnx_policy(go2_run)
    params = ControlParams.from_sidecar(policy.meta)
    cfg = play.PlayConfig(box_height=0.3)
    robot, ctl = play.make_rollout(policy, params, cfg)
    with play.SceneRenderer(robot.model, 160, 120, gl_backend) as r:
        plain = play.draw_frame(r, robot, ctl, cfg.camera, overlay=False).astype(np.int16)
        n_plain = r.scene.ngeom
        marked = play.draw_frame(r, robot, ctl, cfg.camera, overlay=True).astype(np.int16)
        assert r.scene.ngeom == n_plain + 3 + 784
        again = play.draw_frame(r, robot, ctl, cfg.camera, overlay=False).astype(np.int16)
    np.testing.assert_array_equal(plain, again)  # deterministic; the markers are per frame
    changed = np.any(plain != marked, axis=-1)
    assert changed.mean() > 0.01
    # the floor points are blue: more blue-dominant pixels with the overlay
    blue = lambda im: np.mean((im[..., 2] > im[..., 0] + 60) & (im[..., 2] > 120))
    assert blue(marked) > blue(plain) + 0.005


def test_existing_output_needs_overwrite_and_abort_leaves_nothing(tmp_path):
    path = tmp_path / "x.gif"
    path.write_bytes(b"old video")
    with pytest.raises(play.VideoError, match="--overwrite"):
        play.open_video(path, 25.0, 32, 24)
    w = play.open_video(path, 25.0, 32, 24, overwrite=True)
    w.add(np.zeros((24, 32, 3), np.uint8))
    w.abort()
    assert path.read_bytes() == b"old video"  # untouched by the aborted write
    assert not play.partial_path(path).exists()
    w = play.open_video(path, 25.0, 32, 24, overwrite=True)
    for k in range(3):
        w.add(np.full((24, 32, 3), 80 * k, np.uint8))
    w.close()
    assert len(_gif_frames(path)[0]) == 3 and not play.partial_path(path).exists()


@pytest.mark.skipif(play.find_ffmpeg() is None, reason="no ffmpeg (PATH or imageio-ffmpeg)")
def test_mp4_abort_keeps_the_old_file(tmp_path):
    path = tmp_path / "x.mp4"
    path.write_bytes(b"old video")
    w = play.open_video(path, 25.0, 32, 24, overwrite=True)
    w.add(np.zeros((24, 32, 3), np.uint8))
    w.abort()
    assert path.read_bytes() == b"old video" and not play.partial_path(path).exists()
