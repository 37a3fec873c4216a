"""tools/gif_frames.py: the frame each time picks (round(t * fps), clipped) and where each tile
lands, against a GIF whose frames are solid colours (frame k has red = 10 k)."""

import numpy as np
from PIL import Image

from tests.tools import load_tool


def _tool():
    return load_tool("gif_frames")


def test_frame_indices_round_and_clip() -> None:
    """25 fps, 150 frames: 0 -> 0, 1.2 -> 30, 2.42 -> 60.5 -> 60 (half to even), 6 -> 150,
    clipped to 149; -1 -> 0."""
    assert _tool().frame_indices([0, 1.2, 2.42, 6.0, -1.0], 25.0, 150) == [0, 30, 60, 149, 0]


def test_tiles_land_in_rows_and_a_short_row_is_white(tmp_path) -> None:
    """Five frames 4 x 6 at 10 fps, times 0 / 0.1 / 0.4 in rows of 2: tiles (0, 0) = frame 0,
    (0, 1) = frame 1, (1, 0) = frame 4, (1, 1) white; the picture is 8 x 12."""
    gif = tmp_path / "a.gif"
    frames = [Image.fromarray(np.full((4, 6, 3), (10 * k, 0, 0), np.uint8)) for k in range(5)]
    frames[0].save(gif, save_all=True, append_images=frames[1:], duration=100)
    out = tmp_path / "t.png"
    mod = _tool()
    assert mod.main([str(gif), str(out), "--times", "0", "0.1", "0.4", "--fps", "10",
                     "--cols", "2"]) == 0
    img = np.asarray(Image.open(out).convert("RGB"))
    assert img.shape == (8, 12, 3)
    red = img[..., 0]
    # a palette GIF keeps these reds within 1 of 0, 10, 40
    assert abs(int(red[0, 0]) - 0) <= 1 and abs(int(red[0, 6]) - 10) <= 1
    assert abs(int(red[4, 0]) - 40) <= 1
    assert (img[4:, 6:] == 255).all()
    assert mod.main([str(gif), str(out), "--times", "0"]) == 2  # exists: refused
