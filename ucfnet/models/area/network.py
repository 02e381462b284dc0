"""Area-level uncertainty network of UCFNet (section "Uncertainty estimation for pseudo-label generation").

Inputs: the left image, the predicted disparity and the pixel-level uncertainty σ = √U. Output:
U_area in (0, 1), the probability that the predicted disparity is wrong (|D_gt − D̂| > δ).

Scales are numbered as in the paper, i = 1..5 for 1/2 … 1/32 of the (padded) input; Python lists
below hold them at indices 0..4. Channel plan (c_i = the ResNet-34 stage widths, 64, 64, 128, 256,
512 at width 1.0):

* fusion      F^i   = δ(E_l^i ‖ E_U^i)                           2c_i → c_i
* transition  T^i   = δ(F^i)                                      c_i → c_i (shared by both decoders)
* gate        G^i   = AvgPool(S(δ(F^i ‖ Up(D_m^{i+1}))))         2c_i → 2 scalars, i = 1..4
              G^5   = AvgPool(S(δ(F^5 ‖ FASPP(F^5))))            2c_5 → 2 scalars
* main        D_m^i = δ(G_m^i·T^i + Up(D_m^{i+1}))               c_i → c_{i−1}, and D_m^1 → 1 channel
              D_m^5 = δ(G_m^5·FASPP(F^5))                         c_5 → c_4
* residual    D_r^i = G_r^i·T^i ‖ Up(D_r^{i+1}),  D_r^5 = G_r^5·T^5   (Σ_{j≥i} c_j channels)
* output      U_area = S(Up(δ(D_r^1 ‖ D_m^1) + D_m^1))           D_m^1 is 1 channel so "+ D_m^1" adds
"""

from __future__ import annotations

import torch
from torch import nn

from ucfnet.errors import ConfigError
from ucfnet.models.area.fold_aspp import FoldASPP
from ucfnet.models.area.gates import GateUnit
from ucfnet.models.conv_blocks import conv_bn_relu, resize_bilinear
from ucfnet.models.inputs import check_image_batch, check_map_batch, crop_to, imagenet_normalize, pad_to_multiple
from ucfnet.models.resnet import ResNet34Encoder, scaled_channels

#: the encoders downsample by 32; inputs are padded to a multiple of it and cropped back
INPUT_MULTIPLE = 32
#: hidden width of the gate units and of the output head, before ``width`` scaling
HIDDEN_CHANNELS = 64


class AreaUncertaintyNet(nn.Module):
    """Two ResNet-34 encoders (image; σ and disparity), fusion blocks, gated main + residual decoders.

    ``disparity_scale`` divides the disparity input (set it to the stereo network's ``max_disp``);
    σ enters as ``log1p(σ / uncertainty_scale)`` (σ is heavy-tailed: mostly below a pixel, tens of
    pixels on multi-modal cost volumes). ``forward`` returns pre-sigmoid logits (B,H,W) for a
    numerically stable BCE; :meth:`probability` returns U_area in (0, 1).
    """

    def __init__(
        self, width: float = 1.0, disparity_scale: float = 192.0, uncertainty_scale: float = 1.0
    ) -> None:
        super().__init__()
        for name, value in (("width", width), ("disparity_scale", disparity_scale),
                            ("uncertainty_scale", uncertainty_scale)):
            if not value > 0:
                raise ConfigError(f"AreaUncertaintyNet {name} must be > 0, got {value!r}")
        self.config = {
            "width": float(width),
            "disparity_scale": float(disparity_scale),
            "uncertainty_scale": float(uncertainty_scale),
        }
        self.disparity_scale = float(disparity_scale)
        self.uncertainty_scale = float(uncertainty_scale)
        self.image_encoder = ResNet34Encoder(in_channels=3, width=width)  # E_l
        self.uncertainty_encoder = ResNet34Encoder(in_channels=2, width=width)  # E_U: [σ, disparity]
        channels = self.image_encoder.channels
        hidden = scaled_channels(HIDDEN_CHANNELS, width)
        self.fusion = nn.ModuleList(conv_bn_relu(2 * c, c) for c in channels)
        self.transition = nn.ModuleList(conv_bn_relu(c, c) for c in channels)
        self.fold_aspp = FoldASPP(channels[-1], channels[-1])
        # every gate sees F^i (c_i) beside a c_i-channel map: Up(D_m^{i+1}), or FASPP(F^5) at i = 5
        self.gates = nn.ModuleList(GateUnit(2 * c, hidden) for c in channels)
        self.main_decoder = nn.ModuleList(
            [nn.Conv2d(channels[0], 1, 3, padding=1)]
            + [conv_bn_relu(channels[i], channels[i - 1]) for i in range(1, len(channels))]
        )
        self.head = nn.Sequential(conv_bn_relu(sum(channels) + 1, hidden), nn.Conv2d(hidden, 1, 3, padding=1))

    def _prepare(
        self, left: torch.Tensor, disparity: torch.Tensor, sigma: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        check_image_batch(left, "left")
        batch, _, height, width = left.shape
        check_map_batch(disparity, "disparity", batch, height, width)
        check_map_batch(sigma, "sigma", batch, height, width)
        image = imagenet_normalize(left)
        # E_U sees [σ, disparity] in that order ("pixel-level uncertainty and predicted disparity")
        sigma_cue = torch.log1p(sigma.clamp_min(0) / self.uncertainty_scale)
        cues = torch.stack([sigma_cue, disparity / self.disparity_scale], dim=1)
        return image, cues.to(image.dtype)

    def forward_with_gates(
        self, left: torch.Tensor, disparity: torch.Tensor, sigma: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Logits (B,H,W) and the gate values (B,5,2): [:, i−1] = (G_m^i, G_r^i) for scales i = 1..5."""
        image, cues = self._prepare(left, disparity, sigma)
        image, size = pad_to_multiple(image, INPUT_MULTIPLE)
        cues, _ = pad_to_multiple(cues, INPUT_MULTIPLE)
        fused = [
            fuse(torch.cat([e_l, e_u], dim=1))
            for fuse, e_l, e_u in zip(self.fusion, self.image_encoder(image), self.uncertainty_encoder(cues))
        ]
        transitions = [transition(f) for transition, f in zip(self.transition, fused)]

        context = self.fold_aspp(fused[-1])
        gate = self.gates[-1](torch.cat([fused[-1], context], dim=1))
        main = self.main_decoder[-1](gate[:, :1] * context)
        residual = gate[:, 1:] * transitions[-1]
        gates = [gate]
        for i in range(len(fused) - 2, -1, -1):
            size_i = fused[i].shape[-2:]
            main_up = resize_bilinear(main, size_i)
            gate = self.gates[i](torch.cat([fused[i], main_up], dim=1))
            main = self.main_decoder[i](gate[:, :1] * transitions[i] + main_up)
            residual = torch.cat([gate[:, 1:] * transitions[i], resize_bilinear(residual, size_i)], dim=1)
            gates.append(gate)

        logits = self.head(torch.cat([residual, main], dim=1)) + main
        logits = resize_bilinear(logits, image.shape[-2:])
        gate_values = torch.stack(gates[::-1], dim=1).flatten(2)
        return crop_to(logits, size)[:, 0], gate_values

    def forward(self, left: torch.Tensor, disparity: torch.Tensor, sigma: torch.Tensor) -> torch.Tensor:
        """Pre-sigmoid area-level uncertainty (B,H,W) at input resolution."""
        return self.forward_with_gates(left, disparity, sigma)[0]

    def probability(self, left: torch.Tensor, disparity: torch.Tensor, sigma: torch.Tensor) -> torch.Tensor:
        """U_area (B,H,W) in (0, 1): the probability that the predicted disparity is wrong."""
        return torch.sigmoid(self.forward(left, disparity, sigma))
