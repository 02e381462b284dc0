"""The UCFNet stereo network (paper §3.2): pyramid features, fused cost volume (1/8–1/32) →
initial disparity at 1/8, two uncertainty-based cascade stages (1/4 and 1/2), bilinear
upsampling to full resolution and the attention-based refinement."""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from typing import Any

import torch
import torch.nn.functional as F
from torch import nn

from ucfnet.errors import UCFNetError
from ucfnet.models.ops.cost_volume import dense_combined_volume
from ucfnet.models.stereo.aggregation import CostHead, CostVolumeFusion, Hourglass, VolumeRegularizer
from ucfnet.models.stereo.cascade import CascadeStage, upsample2
from ucfnet.models.stereo.extractor import PyramidFeatures
from ucfnet.models.stereo.layers import ACTIVATIONS, Activation, init_weights, scale
from ucfnet.models.stereo.refinement import AttentionRefinement
from ucfnet.models.stereo.uncertainty import PIXEL_UNCERTAINTIES, soft_argmin_and_uncertainty

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)
PAD_MULTIPLE = 32  # the coarsest scale is 1/32
FUSED_CHANNELS = {3: 32, 4: 64, 5: 64}  # 3D channels of the fused volumes at 1/8, 1/16, 1/32
CASCADE_CHANNELS = {2: 32, 1: 16}  # 3D channels of the cascade stages at 1/4, 1/2
#: what of the trunk a round may adapt alone (``rounds.rK.trunk``; :meth:`UCFNet.trunk_parameters`)
TRUNK_PARTS = ("all", "features", "volumes")


class StereoNetworkError(UCFNetError, ValueError):
    """A UCFNet constructor argument or a forward input is not what the network accepts."""


def _check_arguments(max_disp: Any, width: Any, activation: Any, cascade_planes: Any) -> tuple[int, int]:
    if isinstance(max_disp, bool) or not isinstance(max_disp, int) or max_disp <= 0 or max_disp % PAD_MULTIPLE:
        raise StereoNetworkError(f"max_disp must be a positive multiple of {PAD_MULTIPLE}, got {max_disp!r}")
    if isinstance(width, bool) or not isinstance(width, (int, float)) or not width > 0:
        raise StereoNetworkError(f"width must be a positive number, got {width!r}")
    if activation not in ACTIVATIONS:
        raise StereoNetworkError(f"activation must be one of {ACTIVATIONS}, got {activation!r}")
    planes = tuple(cascade_planes) if isinstance(cascade_planes, Sequence) else ()
    if len(planes) != 2 or not all(isinstance(n, int) and n >= 4 and n % 4 == 0 for n in planes):
        raise StereoNetworkError(
            "cascade_planes must be two plane counts (1/4 and 1/2 stages), each a multiple of 4 "
            f"(the hourglass halves the planes twice), got {cascade_planes!r}"
        )
    return planes[0], planes[1]


def _upsample_disparity(disparity: torch.Tensor, factor: int) -> torch.Tensor:
    """(B, h, w) disparity in pixels of its scale → (B, factor·h, factor·w) in full-resolution pixels."""
    up = F.interpolate(disparity.unsqueeze(1), scale_factor=factor, mode="bilinear", align_corners=False)
    return up.squeeze(1) * factor


class UCFNet(nn.Module):
    """Uncertainty-based cascade and fused cost volume stereo network.

    Args:
        max_disp: disparity range in full-resolution pixels (a positive multiple of 32).
        width: channel multiplier; 1.0 is the paper-size network, smaller for CPU-sized runs.
        activation: ``"relu"`` or ``"mish"``; switchable later with :meth:`set_activation`.
        cascade_planes: hypothesis planes of the 1/4 and 1/2 cascade stages (paper: 16, 12).
        refinement: whether the attention-based refinement module exists.
        pixel_uncertainty: which σ read-out is the ``"uncertainty"`` output (the pseudo-label filters'
            and the area net's input): ``"final_stage"`` or ``"cascade"``
            (:mod:`ucfnet.models.stereo.uncertainty`); :meth:`set_pixel_uncertainty` changes it.
    """

    def __init__(
        self,
        max_disp: int = 256,
        width: float = 1.0,
        activation: str = "mish",
        cascade_planes: Sequence[int] = (16, 12),
        refinement: bool = True,
        pixel_uncertainty: str = "final_stage",
    ) -> None:
        super().__init__()
        planes_quarter, planes_half = _check_arguments(max_disp, width, activation, cascade_planes)
        self.max_disp = max_disp
        self.config: dict[str, Any] = {
            "max_disp": max_disp,
            "width": float(width),
            "activation": activation,
            "cascade_planes": [planes_quarter, planes_half],
            "refinement": bool(refinement),
        }
        self.set_pixel_uncertainty(pixel_uncertainty)
        self.register_buffer("mean", torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(IMAGENET_STD).view(1, 3, 1, 1), persistent=False)

        self.features = PyramidFeatures(width)
        plan = self.features.plan
        fused = {i: scale(c, width) for i, c in FUSED_CHANNELS.items()}
        self.regularizers = nn.ModuleDict(
            {str(i): VolumeRegularizer(plan[i].groups + 2 * plan[i].concat_channels, fused[i]) for i in (3, 4, 5)}
        )
        self.fusion = CostVolumeFusion(fused[3], fused[4])
        self.hourglass = Hourglass(fused[3])
        self.head = CostHead(fused[3])
        self.stage2 = CascadeStage(
            plan[2].groups, plan[2].concat_channels, scale(CASCADE_CHANNELS[2], width), planes_quarter, max_disp / 4
        )
        self.stage1 = CascadeStage(
            plan[1].groups, plan[1].concat_channels, scale(CASCADE_CHANNELS[1], width), planes_half, max_disp / 2
        )
        self.refinement = AttentionRefinement(max_disp, width) if refinement else None
        init_weights(self)
        if self.refinement is not None:
            self.refinement.reset_residual()
        self.set_activation(activation)

    def set_activation(self, kind: str) -> None:
        """Switch every activation to ``"relu"`` or ``"mish"`` (weights untouched). ``config`` follows,
        so a checkpoint taken mid-switch-training rebuilds with the activation it was using."""
        if kind not in ACTIVATIONS:
            raise StereoNetworkError(f"activation must be one of {ACTIVATIONS}, got {kind!r}")
        for module in self.modules():
            if isinstance(module, Activation):
                module.kind = kind
        self.config["activation"] = kind

    def set_pixel_uncertainty(self, kind: str) -> None:
        """Pick the σ read-out that ``forward`` returns as ``"uncertainty"`` (weights untouched; ``config``
        follows, so a checkpoint rebuilds with it)."""
        if kind not in PIXEL_UNCERTAINTIES:
            raise StereoNetworkError(f"pixel_uncertainty must be one of {PIXEL_UNCERTAINTIES}, got {kind!r}")
        self.config["pixel_uncertainty"] = kind

    def refinement_parameters(self) -> Iterator[nn.Parameter]:
        """Parameters of the attention refinement module (none when it is absent)."""
        if self.refinement is not None:
            yield from self.refinement.parameters()

    def trunk_parameters(self, part: str = "all") -> Iterator[nn.Parameter]:
        """Every parameter except the refinement module's: features, volumes, cascade (α, β included).
        ``part`` (one of :data:`TRUNK_PARTS`) takes ``features``, the 2-D feature extractor alone, or
        ``volumes``, everything after it (cost-volume fusion, aggregation, cascade stages, head)."""
        if part not in TRUNK_PARTS:
            raise StereoNetworkError(f"trunk part must be one of {TRUNK_PARTS}, got {part!r}")
        for name, parameter in self.named_parameters():
            if name.startswith("refinement."):
                continue
            if part == "all" or name.startswith("features.") == (part == "features"):
                yield parameter

    def _check_inputs(self, left: Any, right: Any) -> None:
        for name, image in (("left", left), ("right", right)):
            if not isinstance(image, torch.Tensor):
                raise StereoNetworkError(f"{name} image must be a torch.Tensor, got {type(image).__name__}")
            if image.dim() != 4 or image.shape[1] != 3 or min(image.shape) < 1:
                raise StereoNetworkError(f"{name} image must be (B, 3, H, W), got shape {tuple(image.shape)}")
            if not image.is_floating_point():
                raise StereoNetworkError(f"{name} image must be a float tensor in [0, 1], got dtype {image.dtype}")
        if left.shape != right.shape:
            raise StereoNetworkError(
                f"left and right images must have the same shape, got {tuple(left.shape)} and {tuple(right.shape)}"
            )

    def forward(self, left: torch.Tensor, right: torch.Tensor) -> dict[str, Any]:
        """Disparity, its uncertainty σ (the configured read-out; every read-out under
        ``"uncertainties"``) and (in training) every stage's output, at input resolution."""
        self._check_inputs(left, right)
        batch, _, height, width = left.shape
        pad_top, pad_right = -height % PAD_MULTIPLE, -width % PAD_MULTIPLE
        # Both views in one batch through the shared extractor; zero padding after normalisation
        # (the mean colour) on top and right, cropped away at the end.
        images = (torch.cat((left, right), dim=0).to(self.mean.dtype) - self.mean) / self.std
        # channels-last: oneDNN's 2D convolutions run faster on it (the features stay in it).
        images = F.pad(images, (0, pad_right, pad_top, 0)).contiguous(memory_format=torch.channels_last)
        pyramid = self.features(images)
        left_features = {i: (gwc[:batch], concat[:batch]) for i, (gwc, concat) in pyramid.items()}
        right_features = {i: (gwc[batch:], concat[batch:]) for i, (gwc, concat) in pyramid.items()}

        volumes = []
        for i in (3, 4, 5):
            (left_gwc, left_concat), (right_gwc, right_concat) = left_features[i], right_features[i]
            volume = dense_combined_volume(
                left_gwc, right_gwc, left_concat, right_concat, self.max_disp >> i, self.features.plan[i].groups
            )
            volumes.append(self.regularizers[str(i)](volume))
        cost = self.head(self.hourglass(self.fusion(*volumes)))
        hypotheses = torch.arange(cost.shape[1], device=cost.device, dtype=cost.dtype).view(1, -1, 1, 1)
        disparity3, uncertainty3 = soft_argmin_and_uncertainty(cost, hypotheses)
        disparity2, uncertainty2, _ = self.stage2(left_features[2], right_features[2], disparity3, uncertainty3)
        disparity1, uncertainty1, _ = self.stage1(left_features[1], right_features[1], disparity2, uncertainty2)

        def crop(x: torch.Tensor) -> torch.Tensor:
            return x[:, pad_top:, :width]

        unrefined = crop(_upsample_disparity(disparity1, 2))
        # σ is a read-out for pseudo-labels, not trained through (√ has an infinite slope at 0).
        final_stage = crop(upsample2(uncertainty1.detach().sqrt()) * 2.0)
        quarter = crop(_upsample_disparity(uncertainty2.detach().sqrt(), 4))
        eighth = crop(_upsample_disparity(uncertainty3.detach().sqrt(), 8))
        sigmas = {"final_stage": final_stage, "cascade": final_stage + quarter + eighth}
        refined = self.refinement(unrefined) if self.refinement is not None else None
        outputs: dict[str, Any] = {
            "disparity": refined if refined is not None else unrefined,
            "disparity_unrefined": unrefined,
            "uncertainty": sigmas[self.config["pixel_uncertainty"]],
            "uncertainties": sigmas,
        }
        if self.training:
            stages = {
                "stage3": crop(_upsample_disparity(disparity3, 8)),
                "stage2": crop(_upsample_disparity(disparity2, 4)),
                "stage1": unrefined,
            }
            if refined is not None:
                stages["refined"] = refined
            outputs["stages"] = stages
        return outputs
