"""Episode videos: ``rgb_array`` frames with a caption, written as MP4 or GIF.

:func:`write_video` picks the format from the file's suffix: ``.mp4`` (H.264 through
imageio's FFMPEG plugin, with the ffmpeg binary that the imageio-ffmpeg wheel ships) or
``.gif`` (imageio's pillow plugin, looping). Each frame can carry caption lines (for the
benchmark: controller, scenario, mu and the env time of the frame, :func:`caption_lines`),
drawn by PIL on a dark box in the top-left corner. All of it is the ``media`` extra:
``pip install 'rmpc-env[media]'``.
"""

from __future__ import annotations

import importlib.util
import os
from collections.abc import Sequence
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from rmpc_env._optional import install_command

__all__ = [
    "MEDIA_INSTALL",
    "VIDEO_FORMATS",
    "caption_box",
    "caption_lines",
    "draw_caption",
    "missing_video_modules",
    "video_format",
    "write_video",
]

VIDEO_FORMATS: tuple[str, ...] = ("mp4", "gif")
"""Video formats of :func:`write_video`, named by their file suffix (the first is the default)."""

MEDIA_INSTALL = install_command("media")
"""The command that installs every library a video format needs."""

_FORMAT_MODULES: dict[str, tuple[tuple[str, str], ...]] = {
    "mp4": (("imageio", "imageio"), ("imageio_ffmpeg", "imageio-ffmpeg"), ("PIL", "pillow")),
    "gif": (("imageio", "imageio"), ("PIL", "pillow")),
}
"""Per format, the ``(module, distribution)`` pairs it imports."""

MP4_MACRO_BLOCK = 16
"""H.264 encodes 16 x 16 macro blocks: MP4 frames are padded to multiples of this (px)."""

MP4_QUALITY = 8
"""imageio-ffmpeg quality, 0 (worst) to 10 (best): 8 keeps the caption text sharp."""

_FONT_FILE = Path("fonts") / "ttf" / "DejaVuSansMono.ttf"
"""Monospaced font of matplotlib's data directory (matplotlib is a core dependency)."""

_BOX_RGBA = (0, 0, 0, 180)
_TEXT_RGB = (255, 255, 255)


def video_format(path: str | os.PathLike[str]) -> str:
    """The format of ``path`` from its suffix.

    :param path: a video file name ending in ``.mp4`` or ``.gif``
    :return: one of :data:`VIDEO_FORMATS`
    :raises ValueError: another suffix
    """
    suffix = Path(path).suffix.lower().lstrip(".")
    if suffix not in VIDEO_FORMATS:
        raise ValueError(f"video file {str(path)!r} must end in one of {', '.join('.' + f for f in VIDEO_FORMATS)}")
    return suffix


def missing_video_modules(fmt: str) -> list[str]:
    """The distributions that writing ``fmt`` needs and that are not installed (``[]``: none).

    :param fmt: one of :data:`VIDEO_FORMATS`
    """
    if fmt not in _FORMAT_MODULES:
        raise ValueError(f"video format must be one of {', '.join(VIDEO_FORMATS)}, got {fmt!r}")
    return [dist for module, dist in _FORMAT_MODULES[fmt] if importlib.util.find_spec(module) is None]


def caption_lines(label: str, scenario: str, mu: float, time_s: float) -> tuple[str, str]:
    """The caption of one benchmark frame.

    :param label: the controller's label
    :param scenario: the env scenario
    :param mu: road adhesion coefficient (-)
    :param time_s: env time of the frame (s)
    :return: ``("<label>  <scenario>  mu=<mu>", "t = <time> s")``
    """
    return f"{label}  {scenario}  mu={mu:.2f}", f"t = {time_s:5.2f} s"


@lru_cache(maxsize=8)
def _font(size: int) -> Any:
    import matplotlib
    from PIL import ImageFont

    return ImageFont.truetype(str(Path(matplotlib.get_data_path()) / _FONT_FILE), size)


def _caption_layout(
    lines: Sequence[str], height: int, font_size: int | None
) -> tuple[Any, tuple[int, int], tuple[int, int, int, int], int]:
    """Font, text origin, box ``(x0, y0, x1, y1)`` (px) and line spacing of a caption on a frame of ``height`` px."""
    from PIL import Image, ImageDraw

    size = font_size if font_size is not None else max(11, round(0.07 * height))
    font = _font(size)
    margin, pad, spacing = max(2, size // 4), max(2, size // 4), max(1, size // 5)
    origin = (margin + pad, margin + pad)
    _, _, right, bottom = ImageDraw.Draw(Image.new("RGBA", (1, 1))).multiline_textbbox(
        origin, "\n".join(lines), font=font, spacing=spacing
    )
    return font, origin, (margin, margin, int(right) + pad, int(bottom) + pad), spacing


def caption_box(lines: Sequence[str], height: int, font_size: int | None = None) -> tuple[int, int, int, int]:
    """The box ``(x0, y0, x1, y1)`` (px, inclusive) that :func:`draw_caption` covers on a frame of ``height`` px."""
    return _caption_layout(lines, height, font_size)[2]


def draw_caption(frame: np.ndarray, lines: Sequence[str], font_size: int | None = None) -> np.ndarray:
    """``frame`` with ``lines`` of white text on a dark translucent box in its top-left corner.

    :param frame: image (H, W, 3) uint8
    :param lines: the caption, one string per line
    :param font_size: text height (px); default: 7 % of the frame height, at least 11 px
    :return: a new (H, W, 3) uint8 image (``frame`` is not changed)
    """
    from PIL import Image, ImageDraw

    font, origin, box, spacing = _caption_layout(lines, frame.shape[0], font_size)
    image = Image.fromarray(frame).convert("RGBA")
    layer = Image.new("RGBA", image.size, (0, 0, 0, 0))
    draw = ImageDraw.Draw(layer)
    draw.rectangle(box, fill=_BOX_RGBA)
    draw.multiline_text(origin, "\n".join(lines), font=font, fill=_TEXT_RGB, spacing=spacing)
    return np.asarray(Image.alpha_composite(image, layer).convert("RGB"))


def _checked_frames(frames: Sequence[ArrayLike]) -> list[np.ndarray]:
    if len(frames) == 0:
        raise ValueError("no frames to write")
    checked = [np.asarray(frame) for frame in frames]
    first = checked[0]
    for k, frame in enumerate(checked):
        if frame.ndim != 3 or frame.shape[2] != 3 or frame.dtype != np.uint8:
            raise ValueError(f"frame {k} must be an (H, W, 3) uint8 image, got shape {frame.shape} dtype {frame.dtype}")
        if frame.shape != first.shape:
            raise ValueError(f"frame {k} has shape {frame.shape}, frame 0 has {first.shape}: all frames must have one size")
    return checked


def _pad_to_macro_blocks(frame: np.ndarray) -> np.ndarray:
    """``frame`` extended (edge pixels repeated, bottom and right) to multiples of :data:`MP4_MACRO_BLOCK`."""
    height, width = frame.shape[:2]
    pad_h, pad_w = -height % MP4_MACRO_BLOCK, -width % MP4_MACRO_BLOCK
    if pad_h == 0 and pad_w == 0:
        return frame
    return np.pad(frame, ((0, pad_h), (0, pad_w), (0, 0)), mode="edge")


def write_video(
    frames: Sequence[ArrayLike],
    path: str | os.PathLike[str],
    fps: float,
    captions: Sequence[Sequence[str]] | None = None,
) -> Path:
    """Write ``frames`` as a video, MP4 or GIF after the suffix of ``path``.

    MP4 frames are padded to multiples of 16 px (edge pixels repeated) so that the H.264
    encoder gets whole macro blocks without a resize. The file appears only once it is
    complete (written under a temporary name, then renamed).

    :param frames: images, each (H, W, 3) uint8, all of one size
    :param path: the video file, ``*.mp4`` or ``*.gif`` (parent folders are created)
    :param fps: frames per second (1/s), > 0
    :param captions: per frame, the caption lines drawn on it (:func:`draw_caption`); None: no caption
    :return: ``path``
    :raises ValueError: a bad suffix, fps, frame or caption count
    :raises ImportError: a library of the format is missing (see :data:`MEDIA_INSTALL`)
    """
    path = Path(path)
    fmt = video_format(path)
    if not (np.isfinite(fps) and fps > 0):
        raise ValueError(f"fps must be a finite number > 0, got {fps!r}")
    missing = missing_video_modules(fmt)
    if missing:
        raise ImportError(f"writing {fmt.upper()} needs {', '.join(missing)}, not installed: {MEDIA_INSTALL}")
    images = _checked_frames(frames)
    if captions is not None:
        if len(captions) != len(images):
            raise ValueError(f"{len(captions)} captions for {len(images)} frames: give one per frame")
        images = [draw_caption(image, lines) for image, lines in zip(images, captions, strict=True)]
    import imageio.v2 as imageio
    import imageio.v3 as iio

    path.parent.mkdir(parents=True, exist_ok=True)
    partial = path.with_name(f".{path.stem}.partial{path.suffix}")
    try:
        if fmt == "mp4":
            writer: Any = imageio.get_writer(
                partial,
                format="FFMPEG",
                mode="I",
                fps=float(fps),
                codec="libx264",
                pixelformat="yuv420p",
                quality=MP4_QUALITY,
                macro_block_size=MP4_MACRO_BLOCK,
                ffmpeg_log_level="error",
            )
            with writer:
                for image in images:
                    writer.append_data(_pad_to_macro_blocks(image))
        else:
            iio.imwrite(partial, np.stack(images), plugin="pillow", extension=".gif", duration=1000.0 / fps, loop=0)
        os.replace(partial, path)
    finally:
        partial.unlink(missing_ok=True)
    return path
