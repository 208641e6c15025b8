"""Headless videos of evaluated gaits: `mujoco.Renderer` over qpos frames, MP4 (imageio) or GIF (Pillow).

Host code, no JAX. MuJoCo picks its GL backend from `MUJOCO_GL` once, when `mujoco` is first imported, and
the default (GLFW) needs a display. Evaluation imports mujoco long before it knows it will render, so
`render_video` renders in a child process (`python -m mjx_gait.render`) with `MUJOCO_GL` set to each
backend in turn (the caller's own setting first, then egl, then osmesa). That also keeps a GL driver that
crashes from taking the evaluation with it. Where no backend works, it logs why and returns None.
`render_frames` is the in-process renderer for callers whose mujoco already has a headless context.
"""

from __future__ import annotations

import argparse
import logging
import os
import subprocess
import sys
import tempfile
from collections.abc import Sequence
from pathlib import Path

import mujoco
import numpy as np

log = logging.getLogger(__name__)

BACKENDS = ("egl", "osmesa")
TRACK_BODY = "pelvis"


def _tracking_camera(m: mujoco.MjModel, distance: float, azimuth: float, elevation: float):
    cam = mujoco.MjvCamera()
    cam.type = mujoco.mjtCamera.mjCAMERA_TRACKING
    body = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, TRACK_BODY)
    cam.trackbodyid = body if body >= 0 else 0
    cam.distance, cam.azimuth, cam.elevation = distance, azimuth, elevation
    return cam


def render_frames(
    m: mujoco.MjModel,
    qpos: np.ndarray,
    *,
    width: int = 480,
    height: int = 360,
    distance: float = 3.0,
    azimuth: float = 90.0,
    elevation: float = -10.0,
) -> np.ndarray:
    """RGB frames `[F, height, width, 3]` uint8 of qpos `[F, nq]`, the camera tracking the pelvis from the
    side (azimuth 90 looks along +y at a gait moving along +x). Needs a working GL context in this process."""
    qpos = np.asarray(qpos, np.float64)
    if qpos.ndim != 2 or qpos.shape[1] != m.nq:
        raise ValueError(f"qpos must be [frames, nq={m.nq}], got {qpos.shape}")
    # The offscreen buffer bounds the image size; grow it rather than fail on a larger request.
    m.vis.global_.offwidth = max(m.vis.global_.offwidth, width)
    m.vis.global_.offheight = max(m.vis.global_.offheight, height)
    d = mujoco.MjData(m)
    cam = _tracking_camera(m, distance, azimuth, elevation)
    renderer = mujoco.Renderer(m, height=height, width=width)
    try:
        frames = np.empty((len(qpos), height, width, 3), np.uint8)
        for i, q in enumerate(qpos):
            d.qpos[:] = q
            mujoco.mj_forward(m, d)
            renderer.update_scene(d, camera=cam)
            frames[i] = renderer.render()
    finally:
        renderer.close()  # explicitly: a GL context freed at interpreter exit raises from its finalizer
    return frames


MAX_BYTES = 5_000_000
"""What a written video may weigh (5 MB: small enough to commit beside the results)."""


def _write_gif(frames: np.ndarray, path: Path, fps: float) -> None:
    from PIL import Image

    # One palette for every frame: the scene's colours hardly change, and per-frame palettes flicker.
    first = Image.fromarray(frames[0]).quantize(colors=128, method=Image.Quantize.MEDIANCUT)
    images = [Image.fromarray(f).quantize(palette=first, dither=Image.Dither.NONE) for f in frames]
    # GIF delays are whole centiseconds: round the frame times, not each delay, so the clip keeps real
    # time (30 fps plays as 30, 40, 30 ms, ...).
    ticks = np.round(np.arange(len(images) + 1) * 100.0 / fps).astype(int)
    images[0].save(path, save_all=True, append_images=images[1:], duration=(10 * np.diff(ticks)).tolist(),
                   loop=0, optimize=True)


def _fit_gif(frames: np.ndarray, path: Path, fps: float, max_bytes: int) -> Path:
    """A GIF under `max_bytes`: full rate and size first, then every other frame, then half the size."""
    tries = [(1, 1), (2, 1), (2, 2), (3, 2), (3, 3)]  # (frame stride, pixel stride)
    for i, (every, shrink) in enumerate(tries):
        _write_gif(frames[::every, ::shrink, ::shrink], path, fps / every)
        size = path.stat().st_size
        if size <= max_bytes:
            if i:
                log.info("GIF reduced to every %d. frame at 1/%d size to fit %d bytes: %d bytes, %s",
                         every, shrink, max_bytes, size, path)
            return path
    log.warning("GIF is %d bytes even at every %d. frame and 1/%d size, over the %d-byte budget: %s",
                size, every, shrink, max_bytes, path)
    return path


def write_video(frames: np.ndarray, path, fps: float = 30.0, max_bytes: int | None = MAX_BYTES) -> Path:
    """Write frames `[F, H, W, 3]` as MP4 when imageio with ffmpeg is installed (`mjx_gait[video]`), else
    as a GIF (Pillow) that drops frames and pixels until it is at most `max_bytes` (None: no budget).
    The suffix of `path` is replaced by the format actually written; returns the written path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    frames = np.asarray(frames, np.uint8)
    if frames.ndim != 4 or frames.shape[-1] != 3 or len(frames) == 0:
        raise ValueError(f"frames must be [frames >= 1, height, width, 3] RGB, got {frames.shape}")
    if max_bytes is not None and (isinstance(max_bytes, bool) or not max_bytes > 0):
        raise ValueError(f"max_bytes must be a positive byte count or None (no budget), got {max_bytes!r}")
    try:
        import imageio.v2 as imageio

        mp4 = path.with_suffix(".mp4")
        with imageio.get_writer(mp4, fps=fps, macro_block_size=1) as writer:
            for frame in frames:
                writer.append_data(frame)
        if max_bytes is not None and mp4.stat().st_size > max_bytes:
            log.warning("MP4 is %d bytes, over the %d-byte budget: %s", mp4.stat().st_size, max_bytes, mp4)
        return mp4
    except Exception as err:  # noqa: BLE001 - no imageio, no ffmpeg plugin or binary: fall back to GIF
        log.info("MP4 unavailable (%s: %s); writing a GIF", type(err).__name__, err)
    gif = path.with_suffix(".gif")
    if max_bytes is None:
        _write_gif(frames, gif, fps)
        return gif
    return _fit_gif(frames, gif, fps, max_bytes)


def _backends(backends: Sequence[str] | None) -> list[str]:
    if backends is not None:
        return list(backends)
    user = os.environ.get("MUJOCO_GL", "").strip().lower()
    return [user] + [b for b in BACKENDS if b != user] if user else list(BACKENDS)


def render_video(
    m: mujoco.MjModel,
    qpos: np.ndarray,
    path,
    *,
    fps: float = 30.0,
    width: int = 480,
    height: int = 360,
    backends: Sequence[str] | None = None,
    timeout: float = 600.0,
) -> Path | None:
    """Render qpos frames `[F, nq]` (e.g. one env at the control rate) to a video at `path` (`.mp4`, or
    `.gif` without imageio). Tries each GL backend in a child process; returns the written path, or None
    after logging every backend's failure. Never raises for a missing or broken renderer."""
    qpos = np.asarray(qpos, np.float64)
    if qpos.ndim != 2 or qpos.shape[1] != m.nq or len(qpos) == 0:
        log.warning("video skipped: qpos must be [frames >= 1, nq=%d], got %s", m.nq, qpos.shape)
        return None
    if os.environ.get("MUJOCO_GL", "").strip().lower() in ("disable", "disabled", "off", "false", "0"):
        log.warning("video skipped: rendering disabled by MUJOCO_GL=%s", os.environ["MUJOCO_GL"])
        return None
    reasons = []
    with tempfile.TemporaryDirectory(prefix="mjx_gait_render_") as tmp:
        model_path, frames_path = Path(tmp) / "model.mjb", Path(tmp) / "qpos.npy"
        mujoco.mj_saveModel(m, str(model_path), None)
        np.save(frames_path, qpos)
        for backend in _backends(backends):
            cmd = [
                sys.executable,
                "-m",
                "mjx_gait.render",
                str(model_path),
                str(frames_path),
                str(path),
                "--fps",
                str(fps),
                "--width",
                str(width),
                "--height",
                str(height),
            ]
            env = dict(os.environ, MUJOCO_GL=backend)
            # mujoco refuses egl / osmesa when PyOpenGL is set to another platform.
            if backend in BACKENDS:
                env["PYOPENGL_PLATFORM"] = backend
            try:
                proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=timeout)
            except subprocess.TimeoutExpired:
                reasons.append(f"{backend}: timed out after {timeout:.0f} s")
                continue
            written = proc.stdout.strip().splitlines()[-1:] if proc.returncode == 0 else []
            if written and Path(written[0]).is_file():
                log.info("video written with MUJOCO_GL=%s: %s", backend, written[0])
                return Path(written[0])
            tail = (proc.stderr.strip().splitlines() or [f"exit status {proc.returncode}"])[-1]
            reasons.append(f"{backend}: {tail}")
    log.warning("video skipped: no headless renderer works here (%s)", "; ".join(reasons))
    return None


def main(argv: Sequence[str] | None = None) -> int:
    """Child process of `render_video`: render a saved model and qpos array, print the written path."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("model", help="binary MuJoCo model (.mjb, mj_saveModel)")
    parser.add_argument("qpos", help=".npy array [frames, nq]")
    parser.add_argument("output", help="video path; the suffix becomes .mp4 or .gif")
    parser.add_argument("--fps", type=float, default=30.0)
    parser.add_argument("--width", type=int, default=480)
    parser.add_argument("--height", type=int, default=360)
    args = parser.parse_args(argv)
    m = mujoco.MjModel.from_binary_path(args.model)
    frames = render_frames(m, np.load(args.qpos), width=args.width, height=args.height)
    if frames.size and frames.std() == 0:
        raise RuntimeError("the renderer produced blank (uniform) frames")
    print(write_video(frames, args.output, args.fps))
    return 0


if __name__ == "__main__":
    sys.exit(main())
