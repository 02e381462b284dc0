"""Where every tensor of CFNet's state dict goes in UCFNet's, as explicit rules.

The rules pair *modules*: a CFNet module path (``feature_extraction.layer4.0.downsample.1``, a
batch norm) with the ucfnet module that plays its role (``features.encoder.2.shortcut.norm``);
the tensors inside (``weight``, ``bias``, ``running_mean``, ``running_var``,
``num_batches_tracked``) keep their leaf names. Each helper below rewrites one kind of block, so
the index arithmetic of CFNet's ``nn.Sequential`` layouts (a conv at 0, an activation at 1, the
next conv at 2, …) lives in one place per block. CFNet names are given without the ``module.``
prefix of its ``nn.DataParallel`` checkpoints. Names are those of CFNet's ``models/cfnet.py``
(and the identical ReLU variant ``models/relu/cfnet.py``), built with ``use_concat_volume=True``.
"""

from __future__ import annotations

from collections.abc import Iterable

ModulePairs = list[tuple[str, str]]

SCALES = (1, 2, 3, 4, 5)  # ucfnet's scale i is 1/2^i; CFNet's layer{i+1}, gw{i+1}, concat{i+1}
FE = "feature_extraction"

# CFNet's pyramid pooling derives its pool kernels from the map size and orders its paths from
# the finest grid to the coarsest (at its 256×512 training crop, 8×16 at 1/32: 8×8, 8×8, 4×4 and
# 2×2 bins); ucfnet's uses fixed 1×1, 2×2, 4×4, 8×8 bins. Paths are paired by bin grid at that
# crop: CFNet's 8×8, 4×4 and 2×2 paths (1, 2, 3) take ucfnet's 8×8, 4×4, 2×2 paths (3, 2, 1);
# CFNet's finest path (0) takes the one left, the global 1×1 average.
SPP_PATHS = {0: 0, 1: 3, 2: 2, 3: 1}

DENSE_REGULARISERS = {3: ("dres0", "dres1"), 4: ("dres0_5", "dres1_5"), 5: ("dres0_6", "dres1_6")}
CASCADE_STAGES = {"s3": ("stage2", 2), "s2": ("stage1", 1)}  # CFNet's suffix → ucfnet stage, its scale

# CFNet's γ, β of the search range d ± ((γ + 1)σ + β) are ucfnet's α, β of eq. 4.
LEARNED_SCALARS = {"gamma_s3": "stage2.alpha", "beta_s3": "stage2.beta", "gamma_s2": "stage1.alpha",
                   "beta_s2": "stage1.beta"}

# The convolutions that produce a cost volume read by a softmax: CFNet's softmax(+cost) becomes
# ucfnet's softmax(−cost) by negating them (both are bias-free; a bias would be negated too).
OUTPUT_CONVS = ("head.1", "stage2.head.1", "stage1.head.1")

# The first 3D convolution of every volume: CFNet concatenates [gwc, concat_l, concat_r(, d)],
# ucfnet [concat_l, concat_r, gwc(, d)], so their input channels are reordered. Value: the scale
# whose feature plan (groups, concat channels) the volume is built from.
VOLUME_ENTRY_CONVS = {
    "regularizers.3.enter.0.0.conv": 3,
    "regularizers.4.enter.0.0.conv": 4,
    "regularizers.5.enter.0.0.conv": 5,
    "stage2.regularizer.enter.0.0.conv": 2,
    "stage1.regularizer.enter.0.0.conv": 1,
}

_NEVER_RUN = "never run: built in CFNet's fusion hourglass (hourglassup), not called by its forward"
_TRAINING_HEAD = "CFNet's training-only intermediate head ({where}); ucfnet supervises its stage outputs instead"
UNUSED_CFNET_MODULES = {
    "combine1.combine3": _NEVER_RUN,
    "combine1.redir3": _NEVER_RUN,
    "classif0": _TRAINING_HEAD.format(where="1/8, after the regulariser"),
    "classif1": _TRAINING_HEAD.format(where="1/8, after the fusion"),
    "confidence_classif0_s3": _TRAINING_HEAD.format(where="1/4 stage, after the regulariser"),
    "confidence_classifmid_s3": _TRAINING_HEAD.format(where="1/4 stage, after hourglass 1"),
    "confidence_classif0_s2": _TRAINING_HEAD.format(where="1/2 stage, after the regulariser"),
    "confidence_classifmid_s2": _TRAINING_HEAD.format(where="1/2 stage, after hourglass 1"),
}

REFINEMENT = "refinement"
REFINEMENT_RESIDUAL = "refinement.residual"
_RESIDUAL_REASON = "ucfnet's refinement (not in CFNet): its last conv, zero, so the refinement starts as the identity"
_REFINEMENT_REASON = "ucfnet's refinement (not in CFNet): seeded fresh init, no effect while its last conv is zero"


def _conv_bn(cfnet: str, ucfnet: str) -> ModulePairs:
    """CFNet's ``convbn``/``convbn_3d``/``cbr_unit`` (Sequential: 0 conv, 1 batch norm) → ``ConvNorm``."""
    return [(f"{cfnet}.0", f"{ucfnet}.conv"), (f"{cfnet}.1", f"{ucfnet}.norm")]


def _features() -> ModulePairs:
    """``feature_extraction`` → ``features`` (``PyramidFeatures``)."""
    pairs: ModulePairs = []
    for k, index in enumerate((0, 2, 4)):  # firstconv: convbn, act, convbn, act, convbn, act
        pairs += _conv_bn(f"{FE}.firstconv.{index}", f"features.stem.{k}.0")
    for scale in SCALES:  # one BasicBlock per layer: layer2 … layer6 are scales 1 … 5
        cfnet, ucfnet = f"{FE}.layer{scale + 1}.0", f"features.encoder.{scale - 1}"
        pairs += _conv_bn(f"{cfnet}.conv1.0", f"{ucfnet}.conv1.0")
        pairs += _conv_bn(f"{cfnet}.conv2", f"{ucfnet}.conv2")
        pairs += _conv_bn(f"{cfnet}.downsample", f"{ucfnet}.shortcut")
    for cfnet_path, ucfnet_path in SPP_PATHS.items():
        cfnet = f"{FE}.pyramid_pooling.path_module_list.{cfnet_path}.cbr_unit"
        pairs += _conv_bn(cfnet, f"features.spp.paths.{ucfnet_path}.0")
    for scale in SCALES[:-1]:  # decoder step to scale s: upconv{s+2} (upsample, convbn, act), iconv{s+1}
        pairs += _conv_bn(f"{FE}.upconv{scale + 2}.1", f"features.up.{scale}.1.0")
        pairs += _conv_bn(f"{FE}.iconv{scale + 1}.0", f"features.fuse.{scale}.0")
    for scale in SCALES:  # feature heads (convbn, act, 1×1 conv) at scale s: gw{s+1}, concat{s+1}
        for cfnet_head, ucfnet_head in (("gw", "gwc_heads"), ("concat", "concat_heads")):
            cfnet, ucfnet = f"{FE}.{cfnet_head}{scale + 1}", f"features.{ucfnet_head}.{scale}"
            pairs += [*_conv_bn(f"{cfnet}.0", f"{ucfnet}.0.0"), (f"{cfnet}.2", f"{ucfnet}.1")]
    return pairs


def _regulariser(enter: str, residual: str, ucfnet: str) -> ModulePairs:
    """CFNet's ``dres0``/``dres1`` pair (Sequential: convbn 0, act 1, convbn 2[, act 3]) → ``VolumeRegularizer``."""
    return [
        *_conv_bn(f"{enter}.0", f"{ucfnet}.enter.0.0"),
        *_conv_bn(f"{enter}.2", f"{ucfnet}.enter.1.0"),
        *_conv_bn(f"{residual}.0", f"{ucfnet}.residual.0.0"),
        *_conv_bn(f"{residual}.2", f"{ucfnet}.residual.1"),
    ]


def _hourglass(cfnet: str, ucfnet: str) -> ModulePairs:
    """CFNet's ``hourglass`` (conv1…conv4 down, conv5/conv6 up, redir2/redir1 skips) → ``Hourglass``."""
    return [
        *_conv_bn(f"{cfnet}.conv1.0", f"{ucfnet}.down1.0.0"),
        *_conv_bn(f"{cfnet}.conv2.0", f"{ucfnet}.down1.1.0"),
        *_conv_bn(f"{cfnet}.conv3.0", f"{ucfnet}.down2.0.0"),
        *_conv_bn(f"{cfnet}.conv4.0", f"{ucfnet}.down2.1.0"),
        *_conv_bn(f"{cfnet}.conv5", f"{ucfnet}.up2"),
        *_conv_bn(f"{cfnet}.conv6", f"{ucfnet}.up1"),
        *_conv_bn(f"{cfnet}.redir2", f"{ucfnet}.skip2"),
        *_conv_bn(f"{cfnet}.redir1", f"{ucfnet}.skip1"),
    ]


def _fusion() -> ModulePairs:
    """CFNet's ``combine1`` (``hourglassup``) → ``fusion`` (``CostVolumeFusion``)."""
    return [
        ("combine1.conv1", "fusion.down1"),
        *_conv_bn("combine1.combine1.0", "fusion.merge1.0.0"),
        *_conv_bn("combine1.conv2.0", "fusion.merge1.1.0"),
        ("combine1.conv3", "fusion.down2"),
        *_conv_bn("combine1.combine2.0", "fusion.merge2.0.0"),
        *_conv_bn("combine1.conv4.0", "fusion.merge2.1.0"),
        *_conv_bn("combine1.conv8", "fusion.up2"),
        *_conv_bn("combine1.conv9", "fusion.up1"),
        *_conv_bn("combine1.redir2", "fusion.skip2"),
        *_conv_bn("combine1.redir1", "fusion.skip1"),
    ]


def _output_head(cfnet: str, ucfnet: str) -> ModulePairs:
    """CFNet's classifier (Sequential: convbn 0, act 1, conv 2) → ``CostHead`` (ConvNormAct 0, conv 1)."""
    return [*_conv_bn(f"{cfnet}.0", f"{ucfnet}.0.0"), (f"{cfnet}.2", f"{ucfnet}.1")]


def module_pairs() -> ModulePairs:
    """Every (CFNet module, ucfnet module) pair whose tensors transfer, in ucfnet's order."""
    pairs = _features()
    for scale, (enter, residual) in DENSE_REGULARISERS.items():
        pairs += _regulariser(enter, residual, f"regularizers.{scale}")
    pairs += _fusion() + _hourglass("dres3", "hourglass") + _output_head("classif2", "head")
    for suffix, (stage, _) in CASCADE_STAGES.items():
        pairs += _regulariser(f"confidence0_{suffix}", f"confidence1_{suffix}", f"{stage}.regularizer")
        pairs += _hourglass(f"confidence2_{suffix}", f"{stage}.hourglasses.0")
        pairs += _hourglass(f"confidence3_{suffix}", f"{stage}.hourglasses.1")
        pairs += _output_head(f"confidence_classif1_{suffix}", f"{stage}.head")
    return pairs


def tensor_names(ucfnet_names: Iterable[str]) -> dict[str, str]:
    """CFNet tensor name → ucfnet tensor name, for every ucfnet tensor the rules give a source.

    The leaves come from ucfnet's state dict (``ucfnet_names``): a module's tensors are the names
    one level below it (``conv.weight``; ``norm.weight`` … ``norm.num_batches_tracked``).
    """
    leaves: dict[str, list[str]] = {}
    for name in ucfnet_names:
        module, _, leaf = name.rpartition(".")
        leaves.setdefault(module, []).append(leaf)
    names = {cfnet: ucfnet for cfnet, ucfnet in LEARNED_SCALARS.items()}
    for cfnet_module, ucfnet_module in module_pairs():
        if ucfnet_module not in leaves:
            raise LookupError(f"rule {cfnet_module} → {ucfnet_module}: ucfnet has no such module")
        for leaf in leaves[ucfnet_module]:
            names[f"{cfnet_module}.{leaf}"] = f"{ucfnet_module}.{leaf}"
    return names


def unused_reason(cfnet_name: str) -> str | None:
    """Why a CFNet tensor has no ucfnet counterpart, or ``None`` when it should have one."""
    for module, reason in UNUSED_CFNET_MODULES.items():
        if cfnet_name.startswith(f"{module}."):
            return reason
    return None


def left_at_init_reason(ucfnet_name: str) -> str | None:
    """Why a ucfnet tensor takes no CFNet tensor, or ``None`` when it should take one."""
    if ucfnet_name.startswith(f"{REFINEMENT_RESIDUAL}."):
        return _RESIDUAL_REASON
    if ucfnet_name.startswith(f"{REFINEMENT}."):
        return _REFINEMENT_REASON
    return None
