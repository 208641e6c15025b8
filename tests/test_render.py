"""The video writer's formats and byte budget, on synthetic frames (no GL context needed)."""

import logging
import sys

import numpy as np
import pytest
from PIL import Image, ImageSequence

from mjx_gait import render

COLOURS = np.array([[0, 0, 0], [255, 255, 255], [200, 30, 30], [30, 200, 30], [30, 30, 200],
                    [128, 128, 128], [250, 200, 0], [0, 180, 180]], np.uint8)


def _frames(n=60, h=120, w=160, seed=0):
    # Noise of 8 exact colours: it does not compress, and the GIF palette keeps every pixel exactly.
    return COLOURS[np.random.default_rng(seed).integers(0, len(COLOURS), (n, h, w))]


def _read_gif(path):
    with Image.open(path) as im:
        durations = [f.info["duration"] for f in ImageSequence.Iterator(im)]
        im.seek(0)
        frames = np.stack([np.asarray(f.convert("RGB")) for f in ImageSequence.Iterator(im)])
    return frames, durations


@pytest.fixture
def no_imageio(monkeypatch):
    monkeypatch.setitem(sys.modules, "imageio", None)
    monkeypatch.setitem(sys.modules, "imageio.v2", None)


def test_gif_fits_the_byte_budget_by_dropping_frames_then_pixels(no_imageio, tmp_path, caplog):
    caplog.set_level(logging.INFO, logger="mjx_gait.render")
    frames = _frames()
    full = render.write_video(frames, tmp_path / "full.mp4", fps=30.0, max_bytes=None)
    assert full.suffix == ".gif"
    got, durations = _read_gif(full)
    np.testing.assert_array_equal(got, frames)
    assert sum(durations) == 2000 and set(durations) == {30, 40}  # 60 frames at 30 fps, in centiseconds

    budget = full.stat().st_size // 3  # every other frame alone is about half: too big
    small = render.write_video(frames, tmp_path / "small.mp4", fps=30.0, max_bytes=budget)
    assert small.stat().st_size <= budget
    got, durations = _read_gif(small)
    np.testing.assert_array_equal(got, frames[::2, ::2, ::2])
    assert sum(durations) == 2000 and set(durations) == {60, 70}  # half the frames: the same clip length
    assert "every 2. frame at 1/2 size" in caplog.text


def test_gif_over_any_budget_is_still_written_with_a_warning(no_imageio, tmp_path, caplog):
    frames = _frames(n=12)
    path = render.write_video(frames, tmp_path / "v.gif", max_bytes=100)
    got, _ = _read_gif(path)
    np.testing.assert_array_equal(got, frames[::3, ::3, ::3])
    assert "over the 100-byte budget" in caplog.text


def test_write_video_refuses_bad_input(tmp_path):
    frames = _frames(n=2)
    for bad in (0, -5, True, float("nan")):
        with pytest.raises(ValueError, match=f"max_bytes must be a positive byte count.*got {bad!r}"):
            render.write_video(frames, tmp_path / "v.gif", max_bytes=bad)
    for shape in ((0, 4, 4, 3), (2, 4, 4), (2, 4, 4, 4)):
        with pytest.raises(ValueError, match=r"frames must be \[frames >= 1, height, width, 3\]"):
            render.write_video(np.zeros(shape, np.uint8), tmp_path / "v.gif")
    assert not list(tmp_path.iterdir())


def test_mp4_with_imageio_ffmpeg(tmp_path):
    pytest.importorskip("imageio_ffmpeg", reason="MP4 needs mjx_gait[video]")
    import imageio.v2 as imageio

    frames = np.repeat(_frames(n=1, h=96, w=128), 45, axis=0)
    path = render.write_video(frames, tmp_path / "v.gif", fps=30.0)
    assert path.suffix == ".mp4" and path.stat().st_size <= render.MAX_BYTES
    with imageio.get_reader(path) as reader:
        assert reader.get_meta_data()["fps"] == 30.0
        assert sum(1 for _ in reader) == 45
