"""Frames to video files: ``.mp4`` (H.264, yuv420p) or ``.gif``, chosen by the suffix.

:func:`write_video` checks every frame, streams them into the encoder and renames the file
into place only when it is complete (an error leaves no file, or the old one).
"""
from __future__ import annotations

import math
from pathlib import Path
from typing import Iterable, Iterator

import numpy as np

from .errors import InputError
from .fileio import atomic_path

VIDEO_SUFFIXES = (".mp4", ".gif")
MP4_QUALITY = 7          # imageio-ffmpeg's 0..10 scale; 7 -> x264 crf 15: sharp lines, small files



def write_video(frames: np.ndarray | Iterable[np.ndarray], path: str | Path, fps: float) -> Path:
    """Write RGB frames ((F, H, W, 3) uint8, or an iterable of (H, W, 3)) to ``path``.

    The suffix picks the format: ``.mp4`` (H.264, yuv420p, playable everywhere; an odd width
    or height is padded by one replicated pixel, since yuv420p needs even sizes) or ``.gif``
    (looping; GIF stores delays in 1/100 s, and identical consecutive frames may be merged
    into one longer frame). ``fps`` is frames per second of playback. Written atomically:
    on any error no file (or the old one) is left at ``path``. Returns ``path``.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in VIDEO_SUFFIXES:
        raise InputError(f"{path}: unsupported video format {path.suffix or '(no suffix)'!r}; "
                         "use .mp4 or .gif")
    fps = float(fps)
    if not math.isfinite(fps) or fps <= 0:
        raise InputError(f"{path}: fps must be a positive number, got {fps}")
    frames = iter(frames)
    first = next(frames, None)
    if first is None:
        raise InputError(f"{path}: no frames to write")
    shape = _check_frame(first, None, path, 0)
    try:
        with atomic_path(path) as tmp:
            writer = _write_mp4 if suffix == ".mp4" else _write_gif
            n = writer(tmp, _checked(first, frames, shape, path), shape, fps)
    except OSError as err:
        raise InputError(f"{path}: cannot write video: {err.strerror or err}") from None
    if n < 1:
        raise InputError(f"{path}: no frames written")
    return path


def _checked(first, rest, shape, path) -> Iterator[np.ndarray]:
    yield first
    for k, frame in enumerate(rest, start=1):
        _check_frame(frame, shape, path, k)
        yield frame


def _check_frame(frame, shape, path, k) -> tuple:
    if not isinstance(frame, np.ndarray) or frame.dtype != np.uint8 or frame.ndim != 3 \
            or frame.shape[2] != 3 or (shape is not None and frame.shape != shape):
        want = f"{shape}" if shape is not None else "(H, W, 3)"
        got = getattr(frame, "shape", type(frame).__name__)
        raise InputError(f"{path}: frame {k} must be a uint8 array of shape {want}, got {got} "
                         f"{getattr(frame, 'dtype', '')}".rstrip())
    return frame.shape


def _write_mp4(tmp: Path, frames: Iterator[np.ndarray], shape: tuple, fps: float) -> int:
    import imageio_ffmpeg

    h, w = shape[0] + shape[0] % 2, shape[1] + shape[1] % 2
    pad = ((0, h - shape[0]), (0, w - shape[1]), (0, 0))
    writer = imageio_ffmpeg.write_frames(str(tmp), (w, h), fps=fps, codec="libx264",
                                         pix_fmt_out="yuv420p", quality=MP4_QUALITY,
                                         macro_block_size=1, ffmpeg_log_level="error",
                                         output_params=["-movflags", "+faststart"])
    writer.send(None)
    n = 0
    try:
        for frame in frames:
            writer.send(np.ascontiguousarray(np.pad(frame, pad, mode="edge")))
            n += 1
    finally:
        writer.close()
    return n


def _write_gif(tmp: Path, frames: Iterator[np.ndarray], shape: tuple, fps: float) -> int:
    import imageio.v3 as iio

    stack = np.stack(list(frames))  # Pillow assembles a GIF in memory anyway
    iio.imwrite(tmp, stack, extension=".gif", plugin="pillow", duration=1000.0 / fps, loop=0)
    return len(stack)
