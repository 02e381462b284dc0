"""Synthetic stereo domains with exact ground truth: a SceneFlow-like source, a shifted target, a held-out third.

A scene is a stack of planar layers (a slanted background plane, often a ground plane,
then textured polygons and ellipses, some slanted), painted far to near. A plane has disparity
``d(x, y) = a·x + b·y + c`` in the left view, which is affine, so the right view is rendered
exactly: right pixel ``x_r`` sees the left point ``x = (x_r + b·y + c) / (1 − a)`` of every layer,
and compositing the layers in the same painter's order gives the correct occlusions in both views.
Each layer's texture is attached to its surface (sampled at the left-view coordinate), so both
views show the same surface point. The left-view disparity is exact; a pixel is non-occluded
when the right view shows the same layer at its match (``mask0nocc.png``).

The domains differ on purpose (the domain gap UCFNet adapts across):

* **source** — colour photographs (astronaut, coffee, chelsea, rocket, …) and procedural noise,
  stripes and checkers; many objects; a ground plane in half the scenes, reaching the largest
  disparities at the bottom row; clean images; disparity ``min_disparity…max_disparity``.
* **target** — a different photo set (mostly grayscale photos, tinted), a different procedural
  family (fractal plasma, dots, interference waves), a ground plane, fewer and larger objects,
  sensor noise, blur, gamma and exposure changes (slightly different between left and right),
  optional grayscale output, and its own disparity range.
* **holdout** — an evaluation domain no choice of the project is tuned on: textures of its own
  (text, a phantom, silhouettes, Voronoi cells, rings), vignetting and JPEG compression.

Textures live in :mod:`ucfnet.data.textures`. Everything is drawn from
``numpy.random.default_rng([seed, domain, index])`` (:func:`scene_rng`), so a pair depends only on
(seed, kind, index) and generation is reproducible bit for bit.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

from ucfnet.config import SyntheticDomainParams
from ucfnet.data.formats import Calibration, write_calib, write_image, write_occlusion_mask, write_pfm
from ucfnet.data.textures import random_texture, texture_affine
from ucfnet.errors import DatasetError
from ucfnet.io.atomic import atomic_directory

DOMAIN_KINDS = ("source", "target", "holdout")


@dataclass(frozen=True)
class SyntheticSpec:
    """Size and disparity range of one synthetic domain (every pipeline knob, none hard-coded)."""

    n_pairs: int
    height: int
    width: int
    min_disparity: float
    max_disparity: float
    seed: int
    grayscale: bool = False
    #: focal length in pixels written to calib.txt; None → the image width
    focal: float | None = None
    baseline_mm: float = 100.0

    @classmethod
    def from_params(cls, domain: SyntheticDomainParams) -> SyntheticSpec:
        """The generator's spec of one synthetic domain, from its validated params section."""
        return cls(n_pairs=domain.n_pairs, height=domain.height, width=domain.width,
                   min_disparity=domain.min_disparity, max_disparity=domain.max_disparity,
                   seed=domain.seed, grayscale=domain.grayscale)


@dataclass(frozen=True)
class DomainStyle:
    """What makes a domain look the way it does."""

    photos: tuple[str, ...]
    procedural: tuple[str, ...]
    photo_probability: float
    n_objects: tuple[int, int]
    #: object radius as a fraction of the image's shorter side
    object_radius: tuple[float, float]
    slanted_probability: float
    max_slant: float
    #: chance of a ground plane from a horizon down to the image's bottom row
    ground_probability: float
    tint_photos: bool
    gamma: tuple[float, float]
    exposure: tuple[float, float]
    #: relative exposure difference between left and right
    stereo_exposure_jitter: float
    blur_sigma: tuple[float, float]
    noise_sigma: tuple[float, float]
    #: the ground's disparity at the bottom row, as fractions of the disparity range
    ground_bottom: tuple[float, float] = (0.45, 0.8)
    #: radial fall-off of brightness at the corners (0 = none), the same lens for both views
    vignetting: tuple[float, float] = (0.0, 0.0)
    #: JPEG quality range both views are compressed with; None = lossless
    jpeg_quality: tuple[int, int] | None = None


STYLES = {
    "source": DomainStyle(
        photos=("astronaut", "coffee", "chelsea", "rocket", "immunohistochemistry", "hubble_deep_field",
                "colorwheel", "logo"),
        procedural=("noise", "stripes", "checker"), photo_probability=0.6, n_objects=(10, 20),
        object_radius=(0.06, 0.28), slanted_probability=0.5, max_slant=0.12, ground_probability=0.5,
        tint_photos=False, gamma=(1.0, 1.0), exposure=(1.0, 1.0), stereo_exposure_jitter=0.0,
        blur_sigma=(0.0, 0.0), noise_sigma=(0.0, 0.0), ground_bottom=(0.5, 1.0),
    ),
    "target": DomainStyle(
        photos=("camera", "coins", "moon", "brick", "grass", "gravel", "page", "clock", "cell", "retina"),
        procedural=("plasma", "dots", "waves"), photo_probability=0.5, n_objects=(4, 10),
        object_radius=(0.12, 0.4), slanted_probability=0.7, max_slant=0.2, ground_probability=1.0,
        tint_photos=True, gamma=(0.6, 1.6), exposure=(0.6, 1.4), stereo_exposure_jitter=0.06,
        blur_sigma=(0.3, 1.2), noise_sigma=(0.008, 0.03),
    ),
    # Held out: no choice of the project is tuned on it. Textures of its own (text, a phantom,
    # Voronoi cells, rings), a lens with vignetting, JPEG compression.
    "holdout": DomainStyle(
        photos=("text", "shepp_logan_phantom", "horse", "microaneurysms"),
        procedural=("cells", "rings"), photo_probability=0.35, n_objects=(6, 14),
        object_radius=(0.08, 0.35), slanted_probability=0.6, max_slant=0.15, ground_probability=0.6,
        tint_photos=True, gamma=(0.8, 1.3), exposure=(0.7, 1.2), stereo_exposure_jitter=0.03,
        blur_sigma=(0.0, 0.6), noise_sigma=(0.004, 0.015), ground_bottom=(0.4, 0.9),
        vignetting=(0.2, 0.5), jpeg_quality=(35, 75),
    ),
}


@dataclass
class SyntheticScene:
    """One rendered pair: float32 RGB images in [0, 1] and exact left/right disparities."""

    left: np.ndarray
    right: np.ndarray
    disparity: np.ndarray
    right_disparity: np.ndarray
    nonoccluded: np.ndarray


@dataclass
class _Layer:
    texture: np.ndarray           # (Ht, Wt, 3) float32
    texture_affine: np.ndarray    # (2, 3): image (x, y, 1) → texture (u, v)
    plane: tuple[float, float, float]  # d = a·x + b·y + c
    mask: np.ndarray | None       # (H, canvas width) float32 in {0, 1}; None covers everything
    box: tuple[float, float, float, float] | None = None  # mask's (x0, y0, x1, y1) in the left view


# ------------------------------------------------------------------------------- geometry


def _texture(rng: np.random.Generator, style: DomainStyle) -> np.ndarray:
    return random_texture(rng, style.photos, style.procedural, style.photo_probability, style.tint_photos)


def _chance(rng: np.random.Generator, probability: float) -> bool:
    """True with ``probability``; draws from ``rng`` only when the outcome is not certain."""
    if probability <= 0 or probability >= 1:
        return probability >= 1
    return bool(rng.uniform() < probability)


def _fit_plane(rng: np.random.Generator, centre_d: float, slant: float, box: tuple[float, float, float, float],
               d_range: tuple[float, float]) -> tuple[float, float, float]:
    """A plane through ``centre_d`` at the box centre with gradient ≤ ``slant``, kept in range."""
    x0, y0, x1, y1 = box
    cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
    a, b = rng.uniform(-slant, slant, size=2)
    lo, hi = d_range
    for _ in range(8):
        c = centre_d - a * cx - b * cy
        corners = [a * x + b * y + c for x in (x0, x1) for y in (y0, y1)]
        low, high = min(corners), max(corners)
        if high - low <= hi - lo:
            shift = max(0.0, lo - low) - max(0.0, high - hi)
            return float(a), float(b), float(c + shift)
        a, b = a / 2, b / 2
    return 0.0, 0.0, float(np.clip(centre_d, lo, hi))


def _shape_mask(rng: np.random.Generator, height: int, canvas_width: int, radius: float) -> np.ndarray:
    """A random ellipse or star-shaped polygon, rasterised with sub-pixel vertices."""
    mask = np.zeros((height, canvas_width), np.uint8)
    centre = rng.uniform([0, 0], [canvas_width, height])
    shift = 4  # sub-pixel vertex precision (1/16 px)
    if rng.uniform() < 0.4:
        axes = radius * rng.uniform(0.4, 1.0, size=2)
        cv2.ellipse(mask, tuple(int(v * 2 ** shift) for v in centre), tuple(int(v * 2 ** shift) for v in axes),
                    float(rng.uniform(0, 180)), 0, 360, 1, -1, cv2.LINE_8, shift)
    else:
        n = int(rng.integers(3, 10))
        angles = np.sort(rng.uniform(0, 2 * math.pi, size=n))
        radii = radius * rng.uniform(0.45, 1.0, size=n)
        points = centre + np.stack([np.cos(angles) * radii, np.sin(angles) * radii], axis=1)
        cv2.fillPoly(mask, [np.round(points * 2 ** shift).astype(np.int32)], 1, cv2.LINE_8, shift)
    return mask.astype(np.float32)


def _bounding_box(mask: np.ndarray | None, height: int, width: int) -> tuple[float, float, float, float]:
    if mask is None:
        return 0.0, 0.0, float(width - 1), float(height - 1)
    ys, xs = np.nonzero(mask)
    return float(xs.min()), float(ys.min()), float(xs.max()), float(ys.max())


def _scene_layers(rng: np.random.Generator, style: DomainStyle, height: int, width: int,
                  d_range: tuple[float, float]) -> list[_Layer]:
    lo, hi = d_range
    canvas_width = width + math.ceil(hi) + 2
    full_box = (0.0, 0.0, float(canvas_width - 1), float(height - 1))
    layers = []
    background_d = rng.uniform(lo, lo + 0.2 * (hi - lo))
    texture = _texture(rng, style)
    layers.append(_Layer(texture, texture_affine(rng, texture),
                         _fit_plane(rng, background_d, 0.02, full_box, (lo, lo + 0.35 * (hi - lo))), None))
    ground: tuple[float, float, float] | None = None
    if _chance(rng, style.ground_probability):
        horizon = rng.uniform(0.35, 0.6) * height
        bottom_d = lo + rng.uniform(*style.ground_bottom) * (hi - lo)
        b = (bottom_d - background_d) / max(height - 1 - horizon, 1.0)
        ground = (0.0, float(b), float(background_d - b * horizon))
        mask = np.zeros((height, canvas_width), np.float32)
        mask[math.ceil(horizon):] = 1.0
        texture = _texture(rng, style)
        layers.append(_Layer(texture, texture_affine(rng, texture), ground, mask))
    n_objects = int(rng.integers(style.n_objects[0], style.n_objects[1] + 1))
    objects = []
    for _ in range(n_objects):
        radius = rng.uniform(*style.object_radius) * min(height, width)
        mask = _shape_mask(rng, height, canvas_width, radius)
        if not mask.any():
            continue
        box = _bounding_box(mask, height, canvas_width)
        centre_d = rng.uniform(lo + 0.1 * (hi - lo), hi)
        if ground is not None:
            # Objects stand on or in front of the ground where their base touches it.
            centre_d = min(max(centre_d, ground[1] * box[3] + ground[2]), hi)
        slant = style.max_slant if rng.uniform() < style.slanted_probability else 0.0
        texture = _texture(rng, style)
        objects.append(_Layer(texture, texture_affine(rng, texture),
                              _fit_plane(rng, centre_d, slant, box, (lo, hi)), mask, box))
    # Painter's order: far (small disparity) first.
    objects.sort(key=lambda layer: layer.plane[2] + layer.plane[0] * width / 2 + layer.plane[1] * height / 2)
    return layers + objects


def _view_window(layer: _Layer, height: int, width: int, right: bool) -> tuple[slice, slice]:
    """Rows and columns of a view the layer can cover (the whole view for unmasked layers)."""
    if layer.box is None:
        return slice(0, height), slice(0, width)
    x0, y0, x1, y1 = layer.box
    if right:
        a, b, c = layer.plane
        corners = [a * x + b * y + c for x in (x0, x1) for y in (y0, y1)]
        x0, x1 = x0 - max(corners), x1 - min(corners)
    columns = slice(max(0, math.floor(x0) - 2), min(width, math.ceil(x1) + 3))
    return slice(int(y0), int(y1) + 1), columns


def _render_view(layers: list[_Layer], height: int, width: int, right: bool) -> tuple[np.ndarray, ...]:
    """Composite the layers for one view: image, disparity and the index of the visible layer."""
    image = np.zeros((height, width, 3), np.float32)
    disparity = np.zeros((height, width), np.float32)
    visible = np.zeros((height, width), np.int16)
    for index, layer in enumerate(layers):
        rows, columns = _view_window(layer, height, width, right)
        if columns.start >= columns.stop:
            continue
        ys, xs = np.mgrid[rows, columns].astype(np.float32)
        a, b, c = layer.plane
        # Left-view x of the surface point each pixel of this view sees on this layer.
        source_x = ((xs + b * ys + c) / (1.0 - a)).astype(np.float32) if right else xs
        if layer.mask is None:
            covered = np.ones(xs.shape, bool)
        elif right:
            covered = cv2.remap(layer.mask, source_x, ys, cv2.INTER_LINEAR,
                                borderMode=cv2.BORDER_CONSTANT, borderValue=0) > 0.5
        else:
            covered = layer.mask[rows, columns] > 0.5
        A = layer.texture_affine
        u = (A[0, 0] * source_x + A[0, 1] * ys + A[0, 2]).astype(np.float32)
        v = (A[1, 0] * source_x + A[1, 1] * ys + A[1, 2]).astype(np.float32)
        colour = cv2.remap(layer.texture, u, v, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT_101)
        image[rows, columns][covered] = colour[covered]
        disparity[rows, columns][covered] = (a * source_x + b * ys + c)[covered]
        visible[rows, columns][covered] = index
    return image, disparity, visible


def _nonoccluded(disparity: np.ndarray, visible_left: np.ndarray, visible_right: np.ndarray) -> np.ndarray:
    """Left pixels whose match lies inside the right image and shows the same layer there."""
    _height, width = disparity.shape
    match_x = np.arange(width, dtype=np.float32)[None, :] - disparity
    inside = (match_x >= 0) & (match_x <= width - 1)
    clipped = np.clip(match_x, 0, width - 1)
    same = np.ones_like(inside)
    # Both neighbouring right pixels must show the layer, so edges are judged conservatively.
    for neighbour in (np.floor(clipped), np.ceil(clipped)):
        same &= np.take_along_axis(visible_right, neighbour.astype(np.int64), axis=1) == visible_left
    return inside & same


def _vignette(rng: np.random.Generator, style: DomainStyle, height: int, width: int) -> np.ndarray | None:
    """A radial gain of the lens (1 at the centre), or None for a domain without vignetting."""
    if style.vignetting[1] <= 0:
        return None
    strength = rng.uniform(*style.vignetting)
    ys, xs = np.mgrid[0:height, 0:width].astype(np.float32)
    radius2 = ((xs - (width - 1) / 2) ** 2 + (ys - (height - 1) / 2) ** 2) / (((width - 1) / 2) ** 2
                                                                             + ((height - 1) / 2) ** 2)
    return (1.0 - strength * radius2)[..., None].astype(np.float32)


def _jpeg(image: np.ndarray, quality: int) -> np.ndarray:
    encoded = cv2.imencode(".jpg", np.round(image * 255).astype(np.uint8), [cv2.IMWRITE_JPEG_QUALITY, quality])[1]
    decoded = cv2.imdecode(encoded, cv2.IMREAD_UNCHANGED).astype(np.float32) / 255.0
    return decoded.reshape(image.shape)


def _photometric(rng: np.random.Generator, style: DomainStyle, left: np.ndarray, right: np.ndarray,
                 grayscale: bool) -> tuple[np.ndarray, np.ndarray]:
    gamma, exposure = rng.uniform(*style.gamma), rng.uniform(*style.exposure)
    blur, noise = rng.uniform(*style.blur_sigma), rng.uniform(*style.noise_sigma)
    vignette = _vignette(rng, style, *left.shape[:2])
    quality = None if style.jpeg_quality is None else int(rng.integers(*style.jpeg_quality, endpoint=True))
    views = []
    for image in (left, right):
        gain = exposure * (1.0 + rng.uniform(-style.stereo_exposure_jitter, style.stereo_exposure_jitter))
        image = np.clip(image * gain, 0.0, 1.0) ** gamma
        if vignette is not None:
            image = image * vignette
        if grayscale:
            image = np.repeat(cv2.cvtColor(image.astype(np.float32), cv2.COLOR_RGB2GRAY)[..., None], 3, axis=2)
        if blur > 0:
            image = cv2.GaussianBlur(image.astype(np.float32), (0, 0), blur)
        if noise > 0:
            # Signal-dependent (shot) plus constant (read) noise, shared across channels when gray.
            shape = image.shape[:2] + ((1,) if grayscale else (3,))
            sigma = noise * np.sqrt(0.25 + image)
            image = image + sigma * rng.normal(size=shape).astype(np.float32)
        image = np.clip(image, 0.0, 1.0).astype(np.float32)
        views.append(image if quality is None else _jpeg(image, quality))
    return views[0], views[1]


def _check_arguments(kind: str, min_disparity: float, max_disparity: float) -> None:
    if kind not in STYLES:
        raise DatasetError(f"synthetic domain kind {kind!r}: expected one of {', '.join(DOMAIN_KINDS)}")
    _check_range(min_disparity, max_disparity)


def _check_range(min_disparity: float, max_disparity: float) -> None:
    if not 0 < min_disparity < max_disparity:
        raise DatasetError(f"synthetic disparity range {min_disparity}…{max_disparity}: expected 0 < min < max")


def render_scene(rng: np.random.Generator, style: str | DomainStyle, height: int, width: int, min_disparity: float,
                 max_disparity: float, grayscale: bool = False) -> SyntheticScene:
    """Render one pair in memory (see the module docstring) in ``style``: a domain kind of
    :data:`STYLES` or a :class:`DomainStyle` of its own (the campaign's scenes)."""
    if isinstance(style, str):
        _check_arguments(style, min_disparity, max_disparity)
        style = STYLES[style]
    else:
        _check_range(min_disparity, max_disparity)
    layers = _scene_layers(rng, style, height, width, (min_disparity, max_disparity))
    left, disparity, visible_left = _render_view(layers, height, width, right=False)
    right, right_disparity, visible_right = _render_view(layers, height, width, right=True)
    left, right = _photometric(rng, style, left, right, grayscale)
    return SyntheticScene(left, right, disparity, right_disparity,
                          _nonoccluded(disparity, visible_left, visible_right))


def scene_rng(seed: int, kind: str, index: int, stream: int = 0) -> np.random.Generator:
    """The generator of pair ``index`` of a domain: independent of how many pairs are made.

    ``stream`` 0 is the written dataset; another stream gives scenes of the same domain that
    never coincide with it (the on-the-fly pre-training scenes use stream 1).
    """
    key = [seed, DOMAIN_KINDS.index(kind), index] + ([stream] if stream else [])
    return np.random.default_rng(key)


def _write_scene(scene_dir: Path, scene: SyntheticScene, calib: Calibration, grayscale: bool) -> None:
    scene_dir.mkdir(parents=True)
    for name, image in (("im0.png", scene.left), ("im1.png", scene.right)):
        write_image(scene_dir / name, image[..., 0] if grayscale else image)
    write_pfm(scene_dir / "disp0GT.pfm", scene.disparity)
    write_occlusion_mask(scene_dir / "mask0nocc.png", scene.nonoccluded)
    write_calib(scene_dir / "calib.txt", calib)


def generate_synthetic_domain(
    out_dir: str | os.PathLike[str], kind: str, n_pairs: int, height: int, width: int,
    max_disparity: float, seed: int, grayscale: bool = False, min_disparity: float = 1.0,
    focal: float | None = None, baseline_mm: float = 100.0,
) -> list[Path]:
    """Write ``n_pairs`` scenes of domain ``kind`` as Middlebury-layout folders under ``out_dir``.

    Each scene holds ``im0.png``, ``im1.png``, ``disp0GT.pfm`` (exact left-view disparity),
    ``mask0nocc.png`` (255 visible in both views, 128 occluded) and ``calib.txt`` (focal ``focal``
    px, default the width; baseline ``baseline_mm`` mm; doffs 0, so depth = f·B/d). ``out_dir`` is
    replaced as a whole, atomically. Returns the scene folders.
    """
    if n_pairs < 1 or height < 8 or width < 8:
        raise DatasetError(f"synthetic domain: n_pairs={n_pairs}, {height}x{width}; expected ≥ 1 pair of ≥ 8x8")
    _check_arguments(kind, min_disparity, max_disparity)
    out_dir = Path(out_dir)
    names = [f"{kind}_{index:05d}" for index in range(n_pairs)]
    with atomic_directory(out_dir) as tmp:
        for index, name in enumerate(tqdm(names, desc=f"synthetic {kind}", disable=None)):
            scene = render_scene(scene_rng(seed, kind, index), kind, height, width, min_disparity,
                                 max_disparity, grayscale)
            calib = Calibration(
                focal=float(focal if focal is not None else width), baseline=float(baseline_mm), doffs=0.0,
                width=width, height=height, ndisp=math.ceil(max_disparity),
                vmin=float(scene.disparity.min()), vmax=float(scene.disparity.max()),
                cx=(width - 1) / 2, cy=(height - 1) / 2,
            )
            _write_scene(tmp / name, scene, calib, grayscale)
    return [out_dir / name for name in names]


def generate_from_spec(out_dir: str | os.PathLike[str], kind: str, spec: SyntheticSpec) -> list[Path]:
    """:func:`generate_synthetic_domain` with the knobs of a :class:`SyntheticSpec`."""
    return generate_synthetic_domain(
        out_dir, kind, spec.n_pairs, spec.height, spec.width, spec.max_disparity, spec.seed,
        grayscale=spec.grayscale, min_disparity=spec.min_disparity, focal=spec.focal,
        baseline_mm=spec.baseline_mm,
    )
