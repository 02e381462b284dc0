"""Synthetic stereo domains with exact ground truth: a SceneFlow-like source and a shifted target.

A scene is a stack of planar layers (a slanted background plane, for the target a ground plane,
then textured polygons and ellipses, some slanted), painted far to near. A plane has disparity
``d(x, y) = a·x + b·y + c`` in the left view, which is affine, so the right view is rendered
exactly: right pixel ``x_r`` sees the left point ``x = (x_r + b·y + c) / (1 − a)`` of every layer,
and compositing the layers in the same painter's order gives the correct occlusions in both views.
Each layer's texture is attached to its surface (sampled at the left-view coordinate), so both
views show the same surface point. The left-view disparity is exact; a pixel is non-occluded
when the right view shows the same layer at its match (``mask0nocc.png``).

The domains differ on purpose (the domain gap UCFNet adapts across):

* **source** — colour photographs (astronaut, coffee, chelsea, rocket, …) and procedural noise,
  stripes and checkers; many objects; clean images; disparity ``min_disparity…max_disparity``.
* **target** — a different photo set (mostly grayscale photos, tinted), a different procedural
  family (fractal plasma, dots, interference waves), a ground plane, fewer and larger objects,
  sensor noise, blur, gamma and exposure changes (slightly different between left and right),
  optional grayscale output, and its own disparity range.

Everything is drawn from ``numpy.random.default_rng([seed, domain, index])``, so a pair depends
only on (seed, kind, index) and generation is reproducible bit for bit.
"""

from __future__ import annotations

import functools
import math
import os
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from skimage import data as skdata
from tqdm import tqdm

from ucfnet.io.atomic import atomic_directory
from ucfnet.data.formats import Calibration, write_calib, write_image, write_occlusion_mask, write_pfm
from ucfnet.errors import DatasetError

DOMAIN_KINDS = ("source", "target")

#: longest side photographs are resized to before use as textures
PHOTO_MAX_SIDE = 512
PROCEDURAL_SIZE = 256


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
    ground_plane: bool
    tint_photos: bool
    gamma: tuple[float, float]
    exposure: tuple[float, float]
    #: relative exposure difference between left and right
    stereo_exposure_jitter: float
    blur_sigma: tuple[float, float]
    noise_sigma: tuple[float, float]


STYLES = {
    "source": DomainStyle(
        photos=("astronaut", "coffee", "chelsea", "rocket", "immunohistochemistry", "hubble_deep_field"),
        procedural=("noise", "stripes", "checker"), photo_probability=0.6, n_objects=(10, 20),
        object_radius=(0.06, 0.28), slanted_probability=0.5, max_slant=0.12, ground_plane=False,
        tint_photos=False, gamma=(1.0, 1.0), exposure=(1.0, 1.0), stereo_exposure_jitter=0.0,
        blur_sigma=(0.0, 0.0), noise_sigma=(0.0, 0.0),
    ),
    "target": DomainStyle(
        photos=("camera", "coins", "moon", "brick", "grass", "gravel", "page", "clock", "cell", "retina"),
        procedural=("plasma", "dots", "waves"), photo_probability=0.5, n_objects=(4, 10),
        object_radius=(0.12, 0.4), slanted_probability=0.7, max_slant=0.2, ground_plane=True,
        tint_photos=True, gamma=(0.6, 1.6), exposure=(0.6, 1.4), stereo_exposure_jitter=0.06,
        blur_sigma=(0.3, 1.2), noise_sigma=(0.008, 0.03),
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


# ------------------------------------------------------------------------------- textures


@functools.cache
def _photo(name: str) -> np.ndarray:
    image = getattr(skdata, name)()
    if image.dtype == bool:
        image = image.astype(np.uint8) * 255
    image = image.astype(np.float32) / (255.0 if image.max() > 1 else 1.0)
    if image.ndim == 2:
        image = np.repeat(image[..., None], 3, axis=2)
    image = np.ascontiguousarray(image[..., :3])
    scale = PHOTO_MAX_SIDE / max(image.shape[:2])
    if scale < 1:
        image = cv2.resize(image, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
    return image


def _colours(rng: np.random.Generator, n: int) -> np.ndarray:
    return rng.uniform(0.0, 1.0, size=(n, 3)).astype(np.float32)


def _blend(weight: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return (weight[..., None] * a + (1.0 - weight[..., None]) * b).astype(np.float32)


def _normalise(x: np.ndarray) -> np.ndarray:
    lo, hi = float(x.min()), float(x.max())
    return ((x - lo) / max(hi - lo, 1e-6)).astype(np.float32)


def _procedural(rng: np.random.Generator, family: str) -> np.ndarray:
    n = PROCEDURAL_SIZE
    ys, xs = np.mgrid[0:n, 0:n].astype(np.float32)
    c0, c1 = _colours(rng, 2)
    if family == "noise":
        noise = rng.normal(size=(n, n, 3)).astype(np.float32)
        sigma = float(rng.uniform(0.6, 3.0))
        texture = _normalise(cv2.GaussianBlur(noise, (0, 0), sigma))
        return (0.5 * texture + 0.5 * _blend(_normalise(noise[..., 0]), c0, c1)).astype(np.float32)
    if family == "stripes":
        angle, period = rng.uniform(0, math.pi), rng.uniform(4, 24)
        phase = (xs * math.cos(angle) + ys * math.sin(angle)) * (2 * math.pi / period)
        weight = 0.5 + 0.5 * np.sin(phase)
        return _blend(weight, c0, c1) + rng.normal(0, 0.03, (n, n, 3)).astype(np.float32)
    if family == "checker":
        cell = int(rng.integers(4, 24))
        weight = (((xs // cell) + (ys // cell)) % 2).astype(np.float32)
        return _blend(weight, c0, c1) + rng.normal(0, 0.03, (n, n, 3)).astype(np.float32)
    if family == "plasma":
        # 1/f fractal noise: octaves of upsampled random grids, amplitude halving per octave.
        plasma = np.zeros((n, n, 3), np.float32)
        for octave in range(1, 7):
            grid = rng.normal(size=(2 ** octave, 2 ** octave, 3)).astype(np.float32)
            plasma += cv2.resize(grid, (n, n), interpolation=cv2.INTER_CUBIC) / 2 ** octave
        return _normalise(plasma)
    if family == "dots":
        texture = np.empty((n, n, 3), np.float32)
        texture[:] = c0
        count = int(rng.integers(40, 160))
        centres = rng.integers(0, n, size=(count, 2))
        radii = rng.integers(2, 14, size=count)
        for (cx, cy), radius, colour in zip(centres, radii, _colours(rng, count)):
            cv2.circle(texture, (int(cx), int(cy)), int(radius), colour.tolist(), -1, cv2.LINE_AA)
        return texture
    if family == "waves":
        field = np.zeros((n, n), np.float32)
        for _ in range(3):
            angle, period = rng.uniform(0, math.pi), rng.uniform(6, 40)
            field += np.sin((xs * math.cos(angle) + ys * math.sin(angle)) * (2 * math.pi / period))
        return _blend(_normalise(field), c0, c1)
    raise ValueError(f"unknown procedural texture family {family!r}")


def _texture(rng: np.random.Generator, style: DomainStyle) -> np.ndarray:
    if rng.uniform() < style.photo_probability:
        photo = _photo(str(rng.choice(style.photos)))
        if style.tint_photos:
            photo = photo * rng.uniform(0.4, 1.0, size=3).astype(np.float32)
        return photo
    return np.clip(_procedural(rng, str(rng.choice(style.procedural))), 0.0, 1.0)


def _texture_affine(rng: np.random.Generator, texture: np.ndarray) -> np.ndarray:
    """Random rotation, scale and offset from image coordinates into a texture."""
    angle, scale = rng.uniform(-math.pi, math.pi), math.exp(rng.uniform(math.log(0.5), math.log(2.0)))
    cos, sin = math.cos(angle) * scale, math.sin(angle) * scale
    offset = rng.uniform(0, 1, size=2) * np.array(texture.shape[1::-1])
    return np.array([[cos, -sin, offset[0]], [sin, cos, offset[1]]], dtype=np.float64)


# ------------------------------------------------------------------------------- geometry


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
    layers.append(_Layer(texture, _texture_affine(rng, texture),
                         _fit_plane(rng, background_d, 0.02, full_box, (lo, lo + 0.35 * (hi - lo))), None))
    ground: tuple[float, float, float] | None = None
    if style.ground_plane:
        horizon = rng.uniform(0.35, 0.6) * height
        bottom_d = rng.uniform(lo + 0.45 * (hi - lo), lo + 0.8 * (hi - lo))
        b = (bottom_d - background_d) / max(height - 1 - horizon, 1.0)
        ground = (0.0, float(b), float(background_d - b * horizon))
        mask = np.zeros((height, canvas_width), np.float32)
        mask[math.ceil(horizon):] = 1.0
        texture = _texture(rng, style)
        layers.append(_Layer(texture, _texture_affine(rng, texture), ground, mask))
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
        objects.append(_Layer(texture, _texture_affine(rng, texture),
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


def _photometric(rng: np.random.Generator, style: DomainStyle, left: np.ndarray, right: np.ndarray,
                 grayscale: bool) -> tuple[np.ndarray, np.ndarray]:
    gamma, exposure = rng.uniform(*style.gamma), rng.uniform(*style.exposure)
    blur, noise = rng.uniform(*style.blur_sigma), rng.uniform(*style.noise_sigma)
    views = []
    for image in (left, right):
        gain = exposure * (1.0 + rng.uniform(-style.stereo_exposure_jitter, style.stereo_exposure_jitter))
        image = np.clip(image * gain, 0.0, 1.0) ** gamma
        if grayscale:
            image = np.repeat(cv2.cvtColor(image.astype(np.float32), cv2.COLOR_RGB2GRAY)[..., None], 3, axis=2)
        if blur > 0:
            image = cv2.GaussianBlur(image.astype(np.float32), (0, 0), blur)
        if noise > 0:
            # Signal-dependent (shot) plus constant (read) noise, shared across channels when gray.
            shape = image.shape[:2] + ((1,) if grayscale else (3,))
            sigma = noise * np.sqrt(0.25 + image)
            image = image + sigma * rng.normal(size=shape).astype(np.float32)
        views.append(np.clip(image, 0.0, 1.0).astype(np.float32))
    return views[0], views[1]


def _check_arguments(kind: str, min_disparity: float, max_disparity: float) -> None:
    if kind not in STYLES:
        raise DatasetError(f"synthetic domain kind {kind!r}: expected one of {', '.join(DOMAIN_KINDS)}")
    if not 0 < min_disparity < max_disparity:
        raise DatasetError(f"synthetic disparity range {min_disparity}…{max_disparity}: expected 0 < min < max")


def render_scene(rng: np.random.Generator, kind: str, height: int, width: int, min_disparity: float,
                 max_disparity: float, grayscale: bool = False) -> SyntheticScene:
    """Render one pair of domain ``kind`` in memory (see the module docstring)."""
    _check_arguments(kind, min_disparity, max_disparity)
    style = STYLES[kind]
    layers = _scene_layers(rng, style, height, width, (min_disparity, max_disparity))
    left, disparity, visible_left = _render_view(layers, height, width, right=False)
    right, right_disparity, visible_right = _render_view(layers, height, width, right=True)
    left, right = _photometric(rng, style, left, right, grayscale)
    return SyntheticScene(left, right, disparity, right_disparity,
                          _nonoccluded(disparity, visible_left, visible_right))


def scene_rng(seed: int, kind: str, index: int) -> np.random.Generator:
    """The generator of pair ``index`` of a domain: independent of how many pairs are made."""
    return np.random.default_rng([seed, DOMAIN_KINDS.index(kind), index])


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
