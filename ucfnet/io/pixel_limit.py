"""The pixel limit: an image larger than it is refused from its header, before it is decoded.

A 69 KB PNG can decode to 8000×8000 pixels (192 MB as float RGB, far more inside the network), so
every image read (:func:`ucfnet.data.formats.read_image` / ``image_size``) checks the size its
header declares first. Pillow reads only the header here (``Image.open`` is lazy); OpenCV, which
decodes the pixels afterwards, has no header-only reader.

The limit is one process-wide setting: the stages set it from ``common.max_pixels``, the CLI from
``--max-pixels``; :data:`DEFAULT_MAX_PIXELS` otherwise.
"""

from __future__ import annotations

import os
import warnings
from pathlib import Path

from ucfnet.errors import InputFileError

#: 16 MP: four times a full-size Middlebury 2014 pair (2964×2000), well above KITTI and ETH3D.
DEFAULT_MAX_PIXELS = 16_000_000

_limit = DEFAULT_MAX_PIXELS


class ImageTooLargeError(InputFileError):
    """An image declares more pixels than the pixel limit allows."""


def set_max_pixels(limit: int) -> None:
    """Set the process-wide pixel limit (a positive number of pixels, height × width)."""
    global _limit
    if isinstance(limit, bool) or not isinstance(limit, int) or limit < 1:
        raise ValueError(f"max_pixels={limit!r}: expected a positive whole number of pixels")
    _limit = limit


def max_pixels() -> int:
    """The pixel limit in force."""
    return _limit


def header_size(path: str | os.PathLike[str]) -> tuple[int, int] | None:
    """(height, width) an image file's header declares, or None when Pillow cannot parse it
    (the decoder then reports the file)."""
    from PIL import Image

    bomb_limit, Image.MAX_IMAGE_PIXELS = Image.MAX_IMAGE_PIXELS, None  # this limit is ours to apply
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", Image.DecompressionBombWarning)
            with Image.open(path) as image:
                width, height = image.size
    except (OSError, ValueError, SyntaxError):
        return None
    finally:
        Image.MAX_IMAGE_PIXELS = bomb_limit
    return int(height), int(width)


def check_pixel_limit(path: str | os.PathLike[str]) -> None:
    """Raise :class:`ImageTooLargeError` naming ``path`` when its header declares more than the limit."""
    size = header_size(path)
    if size is None:
        return
    height, width = size
    if height * width > _limit:
        raise ImageTooLargeError(
            f"{Path(path)}: {width}x{height} = {height * width / 1e6:.1f} MP exceeds the pixel limit of"
            f" {_limit / 1e6:.1f} MP (raise common.max_pixels in params.yaml or --max-pixels)"
        )
