"""Checking and preparing network inputs: shape checks, ImageNet normalisation, pad to a multiple.

Shared by the area-level uncertainty network and the monocular depth network (and usable by any
other network of ``ucfnet.models``); the losses and depth metrics use the shape checks too.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from ucfnet.errors import InvalidInputError

#: ImageNet channel statistics, the normalisation the ResNet-34 encoders expect
IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


def check_image_batch(image: torch.Tensor, name: str) -> None:
    """Raise unless ``image`` is a (B,3,H,W) tensor."""
    if not isinstance(image, torch.Tensor) or image.dim() != 4 or image.shape[1] != 3:
        shape = tuple(image.shape) if hasattr(image, "shape") else type(image).__name__
        raise InvalidInputError(f"{name} must be a (B,3,H,W) tensor, got {shape}")


def check_map_batch(value: torch.Tensor, name: str, batch: int, height: int, width: int) -> None:
    """Raise unless ``value`` is a (B,H,W) tensor matching the image batch."""
    if not isinstance(value, torch.Tensor) or tuple(value.shape) != (batch, height, width):
        shape = tuple(value.shape) if hasattr(value, "shape") else type(value).__name__
        expected = (batch, height, width)
        raise InvalidInputError(f"{name} must have shape {expected} (B,H,W of the image), got {shape}")


def check_same_shape(**arrays: object) -> None:
    """Raise unless every keyword argument has the same ``.shape``; the message names them all."""
    shapes = {name: tuple(getattr(value, "shape", ())) for name, value in arrays.items()}
    if len(set(shapes.values())) > 1:
        listed = ", ".join(f"{name} {shape}" for name, shape in shapes.items())
        raise InvalidInputError(f"shapes must match: {listed}")


def imagenet_normalize(image: torch.Tensor) -> torch.Tensor:
    """Map a (B,3,H,W) image in [0, 1] to ImageNet-normalised values."""
    mean = image.new_tensor(IMAGENET_MEAN).view(1, 3, 1, 1)
    std = image.new_tensor(IMAGENET_STD).view(1, 3, 1, 1)
    return (image - mean) / std


def pad_to_multiple(x: torch.Tensor, multiple: int) -> tuple[torch.Tensor, tuple[int, int]]:
    """Replicate-pad the bottom and right of a (B,C,H,W) tensor so H and W divide by ``multiple``.

    Returns the padded tensor and the original (H, W) for :func:`crop_to`. Replicate padding keeps
    the border statistics of images, disparities and uncertainties alike (zeros would look like
    black pixels or zero disparity).
    """
    height, width = x.shape[-2:]
    pad_h = (-height) % multiple
    pad_w = (-width) % multiple
    if pad_h or pad_w:
        x = F.pad(x, (0, pad_w, 0, pad_h), mode="replicate")
    return x, (height, width)


def crop_to(x: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
    """Undo :func:`pad_to_multiple` on the last two dimensions."""
    return x[..., : size[0], : size[1]]
