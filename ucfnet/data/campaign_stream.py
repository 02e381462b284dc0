"""The pre-training campaign's sample stream: sample ``i`` is a pure function of (seed, i).

Every sample is a fresh scene of the ``campaign`` synthetic domain
(:data:`~ucfnet.data.synthetic.STYLES`), with its own disparity range: the upper end is drawn
from ``max_disp · U(0.3, 0.97)`` with a square-root bias toward large disparities, so labels cover
0…``max_disp`` and much of their mass lies where the real targets' near objects are. The scene is
rendered at the crop size divided by a random scale and stretch, resized to the crop (disparity
multiplied by the horizontal factor), then augmented (:class:`~ucfnet.data.campaign_augment.GeneralisingAugment`).

The stream position is the only data state a resumed campaign needs: step ``s`` of batch ``b``
takes samples ``s·b … s·b + b − 1``.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterable
from dataclasses import dataclass, field

import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset

from ucfnet.data.campaign_augment import GeneralisingAugment, generalising_augment, rescale_pair, scale_factors
from ucfnet.data.synthetic import STYLES, render_scene
from ucfnet.data.torch_datasets import to_chw

#: the key of the campaign's scenes in ``numpy.random.default_rng([seed, CAMPAIGN_DOMAIN, index,
#: CAMPAIGN_STREAM])``: after :data:`~ucfnet.data.synthetic.DOMAIN_KINDS`' three domains, on a stream
#: of its own (0 is a written dataset, 1 the on-the-fly pre-training pairs)
CAMPAIGN_DOMAIN = 3
CAMPAIGN_STREAM = 2

#: the campaign's scenes: the source's textures (and scikit-image's cat), 10-30 occluding objects,
#: more of them slanted, mild sensor effects and a left/right exposure difference
CAMPAIGN_STYLE = dataclasses.replace(
    STYLES["source"],
    photos=(*STYLES["source"].photos, "cat"), photo_probability=0.65, n_objects=(10, 30),
    object_radius=(0.04, 0.3), slanted_probability=0.7, max_slant=0.2, gamma=(0.85, 1.2),
    exposure=(0.75, 1.25), stereo_exposure_jitter=0.05, blur_sigma=(0.0, 0.6), noise_sigma=(0.0, 0.01),
)


@dataclass(frozen=True)
class CampaignStream:
    """Rendered, augmented training samples of the campaign."""

    crop_hw: tuple[int, int]
    max_disp: float
    seed: int = 0
    #: the fraction of ``max_disp`` a scene's largest disparity is drawn from
    top_fraction: tuple[float, float] = (0.3, 0.97)
    min_disparity: tuple[float, float] = (0.5, 4.0)
    augmentation: GeneralisingAugment = field(default_factory=GeneralisingAugment)

    def disparity_range(self, rng: np.random.Generator) -> tuple[float, float]:
        """One scene's (min, max) disparity, in crop pixels after the horizontal rescale."""
        lo_frac, hi_frac = self.top_fraction
        top = self.max_disp * (lo_frac + (hi_frac - lo_frac) * math.sqrt(rng.uniform()))
        return float(rng.uniform(*self.min_disparity)), float(top)

    def sample(self, index: int) -> dict[str, torch.Tensor]:
        """Sample ``index`` of the stream: ``left``/``right`` (3, h, w), ``disparity`` (h, w), 0 = invalid."""
        rng = np.random.default_rng([self.seed, CAMPAIGN_STREAM, int(index)])
        fx, fy = scale_factors(rng, self.augmentation)
        low, high = self.disparity_range(rng)
        height, width = self.crop_hw
        render_hw = (max(8, math.ceil(height / fy)), max(8, math.ceil(width / fx)))
        scene_key = [self.seed, CAMPAIGN_DOMAIN, int(index), CAMPAIGN_STREAM]
        scene = render_scene(np.random.default_rng(scene_key), CAMPAIGN_STYLE, *render_hw, low / fx,
                             max(high / fx, low / fx + 1.0))
        left, right, disparity = scene.left, scene.right, scene.disparity
        if render_hw != (height, width):
            left, right, disparity = rescale_pair(left, right, disparity, (height, width))
        left, right = generalising_augment(rng, left, right, self.augmentation)
        return {"left": to_chw(left), "right": to_chw(right), "disparity": torch.from_numpy(disparity)}

    def batch(self, first: int, size: int) -> dict[str, torch.Tensor]:
        """Samples ``first … first + size − 1`` stacked into a batch."""
        items = [self.sample(first + k) for k in range(size)]
        return {key: torch.stack([item[key] for item in items]) for key in items[0]}


class _StepBatches(Dataset):
    """Item ``k``: the batch of step ``first + k``."""

    def __init__(self, stream: CampaignStream, first: int, last: int, batch_size: int) -> None:
        self.stream, self.first, self.last, self.batch_size = stream, first, last, batch_size

    def __len__(self) -> int:
        return max(0, self.last - self.first)

    def __getitem__(self, k: int) -> dict[str, torch.Tensor]:
        return self.stream.batch((self.first + k) * self.batch_size, self.batch_size)


def step_batches(stream: CampaignStream, first: int, last: int, batch_size: int,
                 workers: int = 0) -> Iterable[dict[str, torch.Tensor]]:
    """The batches of steps ``first … last − 1``, in order, rendered here or by ``workers`` processes."""
    dataset = _StepBatches(stream, first, last, batch_size)
    if workers <= 0:
        return (dataset[k] for k in range(len(dataset)))
    return DataLoader(dataset, batch_size=None, shuffle=False, num_workers=workers, prefetch_factor=4,
                      pin_memory=torch.cuda.is_available())
