"""Video files of ``parkour play``: GIF (Pillow) or MP4 (ffmpeg), written to a partial file and
renamed when complete, so an error or Ctrl-C leaves no half video."""

from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path
from typing import Any

import numpy as np

VIDEO_SUFFIXES = (".gif", ".mp4")


class VideoError(ValueError):
    """The output file cannot be written (unknown suffix, no ffmpeg for MP4, ffmpeg failed)."""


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

