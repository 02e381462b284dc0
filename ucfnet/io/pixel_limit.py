"""The pixel limit: an image larger than it is refused from its header, before it is decoded.

A 69 KB PNG can decode to 8000×8000 pixels (192 MB as float RGB, far more inside the network), so
every image read (:func:`ucfnet.data.formats.read_image` / ``image_size``) checks the size its
header declares first. Pillow reads only the header here (``Image.open`` is lazy); OpenCV, which
decodes the pixels afterwards, has no header-only reader. OpenCV decodes formats Pillow cannot
parse (PAM, Radiance HDR, OpenEXR, … whatever the file name says): PAM's text header is read here
too, and a file whose size neither can bound is refused, never handed to the decoder.

The limit is one process-wide setting: the stages set it from ``common.max_pixels``, the CLI from
``--max-pixels``; :data:`DEFAULT_MAX_PIXELS` otherwise.
"""

from __future__ import annotations

import os
import warnings
from pathlib import Path

from ucfnet.errors import ConfigError, InputFileError

#: 16 MP: four times a full-size Middlebury 2014 pair (2964×2000), well above KITTI and ETH3D.
DEFAULT_MAX_PIXELS = 16_000_000

_limit = DEFAULT_MAX_PIXELS


class ImageTooLargeError(InputFileError):
    """An image declares more pixels than the pixel limit allows."""


def set_max_pixels(limit: int) -> None:
    """Set the process-wide pixel limit (a positive number of pixels, height × width); anything else
    is a :class:`ConfigError` (one user error, caught like every other)."""
    global _limit
    if isinstance(limit, bool) or not isinstance(limit, int) or limit < 1:
        raise ConfigError(f"max_pixels={limit!r}: expected a positive whole number of pixels")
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


class UnboundedImageError(InputFileError):
    """An image file whose size cannot be read from its header (corrupt, or a format we never decode)."""


#: how much of a PAM (``P7``) file its header may take
_PAM_HEADER_BYTES = 4096


def pam_header_size(path: str | os.PathLike[str]) -> tuple[int, int] | None:
    """(height, width) of a PAM (``P7``) file's text header, which Pillow does not parse; None otherwise."""
    try:
        with open(path, "rb") as handle:
            head = handle.read(_PAM_HEADER_BYTES)
    except OSError:
        return None
    if not head.startswith(b"P7\n") or b"ENDHDR" not in head:
        return None
    fields: dict[bytes, bytes] = {}
    for line in head.split(b"ENDHDR", 1)[0].splitlines()[1:]:
        key, _, value = line.partition(b" ")
        fields[key.strip()] = value.strip()
    try:
        height, width = int(fields[b"HEIGHT"]), int(fields[b"WIDTH"])
    except (KeyError, ValueError):
        return None
    return (height, width) if height > 0 and width > 0 else None


def bounded_size(path: str | os.PathLike[str]) -> tuple[int, int] | None:
    """(height, width) from Pillow's header read or, failing that, the PAM probe; None when neither can tell."""
    return header_size(path) or pam_header_size(path)


def check_pixel_limit(path: str | os.PathLike[str]) -> None:
    """Raise :class:`ImageTooLargeError` naming ``path`` when its header declares more than the limit,
    and :class:`UnboundedImageError` when no header read can tell its size (it is then never decoded)."""
    size = bounded_size(path)
    if size is None:
        raise UnboundedImageError(
            f"{Path(path)}: unreadable or corrupt image: no header read gives its size, so it is not"
            " decoded (expected an 8- or 16-bit PNG, JPEG, TIFF, BMP, PPM/PGM or PAM)"
        )
    height, width = size
    if height * width > _limit:
        raise ImageTooLargeError(
            f"{Path(path)}: {width}x{height} = {height * width / 1e6:.1f} MP exceeds the pixel limit of"
            f" {_limit / 1e6:.1f} MP (raise common.max_pixels in params.yaml or --max-pixels)"
        )
