"""Tile frames of a ``parkour play`` GIF into one PNG (the README's pictures):

    python tools/gif_frames.py climb.gif docs/img/climb_275cm.png --times 0 1.2 2.4 3.6 4.8 6

Frame i of a GIF at ``fps`` frames a second shows time i / fps; each requested time t takes
frame round(t * fps), clipped to the last. The tiles go in rows of ``--cols``. OUT must not
exist unless ``--overwrite``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
from PIL import Image


def frame_indices(times: list[float], fps: float, n_frames: int) -> list[int]:
    """Frame index of each time: round(t * fps), clipped to [0, n_frames - 1]."""
    return [min(max(round(t * fps), 0), n_frames - 1) for t in times]


def tile(frames: list[np.ndarray], cols: int) -> np.ndarray:
    """Frames (each (H, W, 3)) into rows of ``cols``; a short last row is padded white."""
    h, w, _ = frames[0].shape
    rows = -(-len(frames) // cols)
    out = np.full((rows * h, cols * w, 3), 255, np.uint8)  # (rows H, cols W, 3)
    for k, f in enumerate(frames):
        r, c = divmod(k, cols)
        out[r * h:(r + 1) * h, c * w:(c + 1) * w] = f
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("gif")
    p.add_argument("out")
    p.add_argument("--times", type=float, nargs="+", required=True, help="seconds")
    p.add_argument("--fps", type=float, default=25.0, help="the GIF's frame rate")
    p.add_argument("--cols", type=int, default=3)
    p.add_argument("--overwrite", action="store_true")
    a = p.parse_args(argv)
    out = Path(a.out)
    if out.exists() and not a.overwrite:
        print(f"error: {out} exists (--overwrite replaces it)", file=sys.stderr)
        return 2
    try:
        gif = Image.open(a.gif)
    except OSError as e:
        print(f"error: cannot read {a.gif}: {e}", file=sys.stderr)
        return 2
    idx = frame_indices(a.times, a.fps, gif.n_frames)
    frames = []
    for i in idx:
        gif.seek(i)
        frames.append(np.asarray(gif.convert("RGB")))
    Image.fromarray(tile(frames, a.cols)).save(out)
    print(f"wrote {out}: frames {idx} of {gif.n_frames}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
