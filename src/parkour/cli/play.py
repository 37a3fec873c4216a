"""``parkour play``: render a rollout of a trained policy (plain MuJoCo) to a GIF or MP4
(:func:`parkour.play.play`)."""

from __future__ import annotations

import dataclasses
import math
import os
import sys
import time
from pathlib import Path

import tyro

from parkour.common.cliargs import parse as parse_cli
from parkour.play import (
    GLUnavailableError,
    PlayConfig,
    VideoError,
    choose_gl_backend,
    gl_error_message,
    open_video,
    play,
)


@dataclasses.dataclass(frozen=True)
class PlayArgs:
    """The flags of ``parkour play``: the policy, the output file and a :class:`PlayConfig`."""

    run: tyro.conf.Positional[str]
    """policy.onnx, a directory holding it, or a run directory (exported first)."""
    out: str | None = None
    """Output .gif (always available) or .mp4 (needs ffmpeg); default RUN/play.gif."""
    play: tyro.conf.OmitArgPrefixes[PlayConfig] = PlayConfig()
    overwrite: bool = False
    """Replace an existing output file (default: refuse)."""


MAX_FRAME_PIXELS = 4096
"""Largest frame side ``parkour play`` renders (an offscreen buffer beyond it fails in GL)."""


def play_main(argv: list[str]) -> int:
    """Render a rollout of a trained policy (plain MuJoCo) to a GIF or MP4."""
    problem = _mujoco_import_problem()
    if problem:
        print(f"error: {problem}", file=sys.stderr)
        return 2
    from parkour.sim2sim.sweep import ORIENTATIONS

    a = parse_cli(PlayArgs, args=argv, prog="parkour play",
                  description="Render a rollout of an exported policy to a GIF or MP4 "
                  "(headless: MUJOCO_GL=egl or osmesa).")
    cfg = a.play
    problems = []
    if cfg.orientation not in ORIENTATIONS:
        problems.append(f"--orientation must be one of {ORIENTATIONS}, got {cfg.orientation!r}")
    for flag, x in (("--seconds", cfg.seconds), ("--fps", cfg.fps),
                    ("--box-height", cfg.box_height), ("--distance", cfg.camera.distance)):
        if not (math.isfinite(x) and x > 0):
            problems.append(f"{flag} must be a finite number > 0, got {x}")
    for flag, x in (("--azimuth", cfg.camera.azimuth), ("--elevation", cfg.camera.elevation)):
        if not math.isfinite(x):
            problems.append(f"{flag} must be a finite angle (deg), got {x}")
    for flag, n in (("--width", cfg.width), ("--height", cfg.height)):
        if not 16 <= n <= MAX_FRAME_PIXELS:
            problems.append(f"{flag} must lie in [16, {MAX_FRAME_PIXELS}] pixels, got {n}")
    if cfg.seed < 0:
        problems.append(f"--seed must be >= 0, got {cfg.seed}")
    if cfg.v_target is not None and not (math.isfinite(cfg.v_target) and cfg.v_target >= 0):
        problems.append("--v-target must be >= 0")
    run = Path(a.run)
    if not run.exists():
        problems.append(f"{run} does not exist")
    if problems:
        for p in problems:
            print(f"error: {p}", file=sys.stderr)
        return 2
    out = Path(a.out) if a.out else (run.parent if run.is_file() else run) / "play.gif"
    return _render_to_file(run, out, cfg, a.overwrite)


def _mujoco_import_problem() -> str | None:
    """``import mujoco`` itself fails when MUJOCO_GL names a backend whose library is missing
    (e.g. MUJOCO_GL=osmesa without libosmesa6): the reason, with the install hint."""
    try:
        import mujoco  # noqa: F401
    except Exception as err:  # PyOpenGL raises AttributeError for a missing library
        gl = os.environ.get("MUJOCO_GL", "")
        return gl_error_message({gl or "(unset)": f"import mujoco failed: "
                                 f"{type(err).__name__}: {err}"})
    return None


def _render_to_file(run: Path, out: Path, cfg: PlayConfig, overwrite: bool = False) -> int:
    from parkour.common.spec import NUM_WAYPOINTS
    from parkour.deploy.controller import ControlParams
    from parkour.export import ExportError
    from parkour.sim2sim.sweep import _resolve_policy

    try:
        writer = open_video(out, cfg.fps, cfg.width, cfg.height, overwrite)
    except VideoError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    try:
        backend = choose_gl_backend()
        policy = _resolve_policy(run)
        params = ControlParams.from_sidecar(policy.meta)
        t0 = time.perf_counter()
        res = play(policy, params, cfg, writer.add, (policy.robot or {}).get("mujoco"),
                   backend)
        writer.close()
    except (GLUnavailableError, ExportError, VideoError, ValueError) as err:
        writer.abort()
        print(f"error: {err}", file=sys.stderr)
        return 2
    except BaseException:  # e.g. Ctrl-C: no partial file left behind
        writer.abort()
        raise
    events = [f"waypoints reached {res.waypoints}/{NUM_WAYPOINTS}"]
    if res.fell_at_s is not None:
        events.append(f"fell at {res.fell_at_s:.2f} s")
    if res.box_contact_at_s is not None:
        events.append(f"trunk touched the box at {res.box_contact_at_s:.2f} s")
    if res.stop_reason:
        events.append(f"safety stop: {res.stop_reason}")
    print(f"{out}: {res.frames} frames, {cfg.width}x{cfg.height} at {cfg.fps:g} fps "
          f"({res.backend}, {time.perf_counter() - t0:.1f} s); " + ", ".join(events))
    return 0
