"""params.yaml → validated, typed configuration.

Every stage calls :func:`load_params` first. An unknown key, a wrong type or an out-of-range
value is one :class:`~ucfnet.errors.ConfigError` naming the key (``pretrain.lr``), before any
work starts.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
from pathlib import Path
from typing import Annotated, Any, Literal, get_args

import yaml
from pydantic import AfterValidator, BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from ucfnet.errors import ConfigError, DatasetError
from ucfnet.io.pixel_limit import DEFAULT_MAX_PIXELS
from ucfnet.spec_options import split_options

PositiveInt = Annotated[int, Field(gt=0)]
NonNegativeInt = Annotated[int, Field(ge=0)]
PositiveFloat = Annotated[float, Field(gt=0)]
Fraction = Annotated[float, Field(gt=0, lt=1)]
CropSize = tuple[PositiveInt, PositiveInt]


def _target_spec_valid(spec: str) -> str:
    """A dataset spec whose ``?`` options (scale, unrectified) parse; the spec itself, unchanged."""
    try:
        split_options(spec)
    except DatasetError as error:
        raise ValueError(str(error)) from None
    return spec


def _spec_options_valid(spec: str) -> str:
    """:func:`_target_spec_valid`, less ``scale=auto`` (resolved for the adaptation targets only)."""
    if split_options(_target_spec_valid(spec))[1].scale is None:
        raise ValueError(f"dataset spec {spec!r}: scale=auto is chosen for params.yaml's targets only (by the"
                         " target_manifests stage); give this one a number, e.g. ?scale=0.5")
    return spec


#: a dataset spec (``pairs:DIR?scale=0.5``); its options are checked here, its folder by the stages
DatasetSpec = Annotated[str, AfterValidator(_spec_options_valid)]
#: an adaptation target's spec: a :data:`DatasetSpec` that may also say ``?scale=auto``
TargetSpec = Annotated[str, AfterValidator(_target_spec_valid)]


def _increasing(value: tuple[float, ...]) -> tuple[float, ...]:
    if list(value) != sorted(value):
        raise ValueError(f"milestones must increase (got {list(value)})")
    return value


#: learning-rate decay points, increasing fractions of a phase
Milestones = Annotated[tuple[Fraction, ...], AfterValidator(_increasing)]

ROUND_NAME = re.compile(r"^r[1-9][0-9]*$")
STAGE_NAMES = ("stage3", "stage2", "stage1", "refined")


class Section(BaseModel):
    """Base of every params section: unknown keys and silent type coercions are errors."""

    model_config = ConfigDict(extra="forbid", strict=True, frozen=True)


class CommonParams(Section):
    device: str = "auto"
    seed: NonNegativeInt = 0
    num_threads: NonNegativeInt = 2
    mixed_precision: bool = False
    max_pixels: PositiveInt = DEFAULT_MAX_PIXELS  # an image above it is refused from its header

    @field_validator("device")
    @classmethod
    def _device(cls, value: str) -> str:
        if value not in ("auto", "cpu", "cuda") and not re.fullmatch(r"cuda:\d+", value):
            raise ValueError("must be 'auto', 'cpu', 'cuda' or 'cuda:N'")
        return value


class SyntheticDomainParams(Section):
    n_pairs: PositiveInt
    height: Annotated[int, Field(ge=32)]
    width: Annotated[int, Field(ge=32)]
    min_disparity: Annotated[float, Field(ge=0)] = 0.0
    max_disparity: PositiveFloat
    seed: NonNegativeInt = 0
    grayscale: bool = False

    @model_validator(mode="after")
    def _range(self) -> SyntheticDomainParams:
        if self.min_disparity >= self.max_disparity:
            raise ValueError("min_disparity must be below max_disparity")
        return self


class PrepareParams(Section):
    source: SyntheticDomainParams
    target: SyntheticDomainParams
    #: the held-out evaluation domain (synthetic-holdout); None = not generated
    holdout: SyntheticDomainParams | None = None


class ModelParams(Section):
    max_disp: PositiveInt = 256
    width: PositiveFloat = 1.0
    cascade_planes: tuple[PositiveInt, PositiveInt] = (16, 12)
    refinement: bool = True
    #: fast = the CPU kernels of ucfnet/models/ops where they apply (CPU float32); reference = stock PyTorch ops
    kernels: Literal["fast", "reference"] = "fast"
    #: the σ read-out the filters and the area net use (ucfnet.models.stereo.uncertainty): final_stage =
    #: the 1/2 stage's (this project's reading of the paper), cascade = the three stages' σ summed.
    #: Applied by the area_net stage to the pre-trained network, so changing it re-runs area_net onward
    pixel_uncertainty: Literal["final_stage", "cascade"] = "final_stage"

    @field_validator("max_disp")
    @classmethod
    def _multiple_of_32(cls, value: int) -> int:
        if value % 32:
            raise ValueError(f"must be a positive multiple of 32 (got {value})")
        return value


class AreaModelParams(Section):
    width: PositiveFloat = 1.0


class PretrainParams(Section):
    dataset: DatasetSpec = "synthetic-source"
    #: fixed = the pairs of `dataset`; generated = a fresh scene of prepare.source's domain for every
    #: sample, rendered at the crop size (an epoch is as long as `dataset`)
    scenes: Literal["fixed", "generated"] = "fixed"
    crop: CropSize = (256, 512)
    batch_size: PositiveInt = 16
    lr: PositiveFloat = 1e-3
    relu_epochs: NonNegativeInt = 20
    mish_epochs: NonNegativeInt = 15
    refine_epochs: NonNegativeInt = 20
    refine_lr: PositiveFloat = 1e-4
    # lr halved at these fractions of the Mish phase (paper: after epochs 10, 12, 14 of its 15)
    mish_milestones: Milestones = (10 / 15, 12 / 15, 14 / 15)
    loss_weights: dict[str, Annotated[float, Field(ge=0)]] = Field(
        default_factory=lambda: {"stage3": 0.5, "stage2": 0.7, "stage1": 1.0, "refined": 1.0}
    )
    checkpoint_every: PositiveInt = 200
    num_workers: NonNegativeInt = 0
    # where pre-training starts: a ucfnet checkpoint, a checkpoint of CFNet's published code (converted
    # in the stage, as `ucfnet import-cfnet` does), or a seeded network (scratch, the paper's; also
    # whenever init_checkpoint is null). With every *_epochs 0 the start is the pre-trained model as
    # it is (not in the paper). dvc.yaml tracks init_checkpoint as a dep, so a DVC profile names a file
    # even from scratch (params/from-scratch.txt, read by nothing)
    init_format: Literal["ucfnet", "cfnet", "scratch"] = "ucfnet"
    init_checkpoint: str | None = None

    @property
    def init_path(self) -> str | None:
        """The checkpoint pre-training starts from; None from scratch."""
        return None if self.init_format == "scratch" else self.init_checkpoint

    @field_validator("loss_weights")
    @classmethod
    def _stage_names(cls, value: dict[str, float]) -> dict[str, float]:
        unknown = sorted(set(value) - set(STAGE_NAMES))
        if unknown:
            raise ValueError(f"unknown stage(s) {unknown}; expected some of {list(STAGE_NAMES)}")
        if not value:
            raise ValueError(f"expected a weight for at least one of {list(STAGE_NAMES)}")
        return value

    @model_validator(mode="after")
    def _some_training(self) -> PretrainParams:
        if self.init_format == "cfnet" and self.init_checkpoint is None:
            raise ValueError("init_format cfnet: set init_checkpoint to the CFNet checkpoint (e.g. sceneflow.ckpt)")
        if self.relu_epochs + self.mish_epochs + self.refine_epochs == 0 and self.init_path is None:
            raise ValueError("relu_epochs + mish_epochs + refine_epochs must be positive (or set init_checkpoint"
                             " and an init_format other than scratch)")
        return self


class AreaNetParams(Section):
    dataset: DatasetSpec = "synthetic-source"
    crop: CropSize = (256, 512)
    batch_size: PositiveInt = 16  # global (all processes together under torchrun)
    epochs: PositiveInt = 15
    lr: PositiveFloat = 1e-3
    milestones: Milestones = (10 / 15, 12 / 15, 14 / 15)
    delta: PositiveFloat = 1.0
    checkpoint_every: PositiveInt = 200


#: label sources a round can filter with: the paper's two, the classical proxy beside them, and a
#: teacher's precomputed maps (``rounds.rK.teacher``)
Filter = Literal["pixel", "area", "sgbm", "sgbm_area", "teacher"]
FILTERS: tuple[str, ...] = get_args(Filter)
#: the filters whose threshold ``rounds.rK.density`` may choose: one uncertainty map of the network's own
DENSITY_FILTERS = ("pixel", "area")
#: how an epoch's crops are spread over the pairs (ucfnet.data.sampling)
Sampling = Literal["pair", "pixels", "dataset"]
SAMPLINGS: tuple[str, ...] = get_args(Sampling)
#: batch norm while a round adapts: ``train`` (statistics follow the target's batches) or ``frozen`` (eval mode)
BatchNormMode = Literal["train", "frozen"]
#: a round's augmentation of the student's view: the paper's, or the campaign's stronger one (``strong``)
RoundAugment = Literal["paper", "strong"]
#: what of the trunk a round adapts: all of it (the paper), the 2-D feature extractor alone, or all after it
#: (the network's TRUNK_PARTS, typed here without importing torch)
TrunkPart = Literal["all", "features", "volumes"]
#: the most of a round's epoch that source crops may take (``rounds.rK.source_fraction``)
MAX_SOURCE_FRACTION = 0.9


def _check_threshold(label_filter: str, threshold: float) -> None:
    if label_filter in ("area", "sgbm_area") and not threshold < 1:
        raise ValueError(f"an area threshold must lie in (0, 1) (got {threshold})")


#: a round's teacher folder unless it names one: a committed folder without maps (``data/teachers/NAME``
#: beside it holds each teacher), so every filter stage can depend on its round's folder and a new teacher
#: re-runs only the rounds that name it
TEACHERS_DIR = "data/teachers/none"


class TeacherParams(Section):
    """``filter: teacher``: a folder of a teacher's maps (:mod:`ucfnet.pseudo_labels.teacher_maps`) and the
    tests its pixels must pass, each off when null/false; all that are on must pass."""

    maps: str = TEACHERS_DIR  # the teacher's left-view maps (a right/ subfolder: its right-view maps)
    lrc_px: PositiveFloat | None = None  # its own left-right check within this many px (needs right/)
    agreement_px: PositiveFloat | None = None  # the predicting model agrees with it within this many px
    area: bool = False  # the predicting model's U_area below the round's threshold


class RoundParams(Section):
    predict_model: str  # predicts this round's pseudo-labels
    init_model: str  # the weights this round's training starts from (paper: the pre-trained model)
    filter: Filter = "area"
    threshold: PositiveFloat = 0.2
    # pixel or area only: the threshold is instead the one that labels this share of the round's pixels
    # (the quantile of σ or U_area pooled over its pairs): label sources compared at equal density (not the paper)
    density: Annotated[float, Field(gt=0, lt=1)] | None = None
    epochs: NonNegativeInt = 50
    lr: PositiveFloat = 1e-3
    refine_epochs: NonNegativeInt = 50
    refine_lr: PositiveFloat = 1e-4
    area_epochs: NonNegativeInt = 15
    area_lr: PositiveFloat = 1e-3
    crop: CropSize = (256, 512)
    batch_size: PositiveInt = 16  # global (all processes together under torchrun)
    sampling: Sampling = "pair"
    batch_norm: BatchNormMode = "train"
    augment: RoundAugment = "paper"  # strong: the campaign's augmentation of the student's view (labels: clean pairs)
    trunk: TrunkPart = "all"  # the part of the trunk its trunk phase trains; the rest stays the start model's
    source_fraction: Annotated[float, Field(ge=0, le=MAX_SOURCE_FRACTION)] = 0.0  # of an epoch: source crops, GT
    l2sp: Annotated[float, Field(ge=0)] = 0.0  # weight of sum ||w - w_start||^2 over the phase's parameters
    ema_agreement_px: PositiveFloat | None = None  # DKT's EMA teacher: drop labels it disagrees with by more
    ema_decay: Annotated[float, Field(gt=0, lt=1)] = 0.99  # the EMA teacher's decay per step
    teacher: TeacherParams = Field(default_factory=TeacherParams)  # read with filter: teacher

    @model_validator(mode="after")
    def _threshold_range(self) -> RoundParams:
        _check_threshold(self.filter, self.threshold)
        if self.density is not None and self.filter not in DENSITY_FILTERS:
            raise ValueError(f"density chooses the threshold of filter {' or '.join(DENSITY_FILTERS)}"
                             f" (one uncertainty map), not of {self.filter!r}")
        if self.filter == "teacher" and self.teacher.area and not self.threshold < 1:
            raise ValueError(f"teacher.area cuts U_area at the round's threshold, which must lie in (0, 1)"
                             f" (got {self.threshold})")
        if self.epochs + self.refine_epochs + self.area_epochs == 0:
            raise ValueError("epochs + refine_epochs + area_epochs must be positive")
        return self


class IterateParams(Section):
    final_round: str | None = None


class MonoParams(Section):
    dataset: DatasetSpec = "synthetic-target"  # trained on its pseudo-labels; needs calib.txt (focal, baseline)
    test_pairs: NonNegativeInt = 10  # the dataset's last pairs, held out for the evaluation (need ground truth)
    width: PositiveFloat = 1.0
    max_depth: PositiveFloat = 80.0
    crop: CropSize = (256, 512)
    batch_size: PositiveInt = 8
    epochs: PositiveInt = 20
    lr: PositiveFloat = 1e-4
    silog_lambda: Annotated[float, Field(ge=0, le=1)] = 0.85
    compare: bool = True
    transductive: bool = True  # also the paper's "_full" sets: labels of the held-out images too (no ground truth)
    filter: Filter | None = None  # the pseudo-labels' filter; null = the final round's (the paper's reading)
    threshold: PositiveFloat | None = None  # with ``filter``; null with it

    @model_validator(mode="after")
    def _filter_with_threshold(self) -> MonoParams:
        if (self.filter is None) != (self.threshold is None):
            raise ValueError("mono.filter and mono.threshold go together: both set, or both null (the final "
                             f"round's labels); got filter {self.filter!r}, threshold {self.threshold!r}")
        if self.filter is not None:
            _check_threshold(self.filter, self.threshold)
        return self

    def label_source(self, final_round: RoundParams) -> tuple[str, float, float | None]:
        """(filter, threshold, density) of the pseudo-labels mono trains on: the final round's rule, its
        density too (then the threshold is the one that labels that share of the mono pairs' pixels)."""
        if self.filter is None:
            return final_round.filter, final_round.threshold, final_round.density
        return self.filter, self.threshold, None


class SgbmParams(Section):
    """OpenCV SGBM with a left-right check: the classical baseline, and the ``sgbm*`` filters' proxy."""

    num_disparities: PositiveInt = 64
    block_size: PositiveInt = 5

    @model_validator(mode="after")
    def _opencv_limits(self) -> SgbmParams:
        if self.num_disparities % 16:
            raise ValueError(f"num_disparities must be a multiple of 16 (got {self.num_disparities})")
        if self.block_size % 2 == 0:
            raise ValueError(f"block_size must be odd (got {self.block_size})")
        return self


class EvaluateParams(Section):
    targets: list[DatasetSpec] = Field(default_factory=lambda: ["synthetic-target", "middlebury-motorcycle"])
    sparsification_step: Fraction = 0.05
    # Benchmarks count every valid ground-truth pixel; true restricts scoring to d < model.max_disp.
    exclude_beyond_max_disp: bool = False


class InferenceParams(Section):
    # Arithmetic of prediction (predict and evaluate stages): fp32, or bf16 autocast (CPU and CUDA).
    precision: Literal["fp32", "bf16"] = "fp32"


class Params(Section):
    """The whole params.yaml, one attribute per section (grouped by stage)."""

    common: CommonParams = Field(default_factory=CommonParams)
    prepare: PrepareParams
    model: ModelParams = Field(default_factory=ModelParams)
    area_model: AreaModelParams = Field(default_factory=AreaModelParams)
    pretrain: PretrainParams = Field(default_factory=PretrainParams)
    area_net: AreaNetParams = Field(default_factory=AreaNetParams)
    targets: list[TargetSpec] = Field(default_factory=lambda: ["synthetic-target", "middlebury-motorcycle"])
    rounds: dict[str, RoundParams]
    iterate: IterateParams = Field(default_factory=IterateParams)
    mono: MonoParams = Field(default_factory=MonoParams)
    evaluate: EvaluateParams = Field(default_factory=EvaluateParams)
    inference: InferenceParams = Field(default_factory=InferenceParams)
    sgbm: SgbmParams = Field(default_factory=SgbmParams)

    @field_validator("rounds")
    @classmethod
    def _round_names(cls, value: dict[str, RoundParams]) -> dict[str, RoundParams]:
        if not value:
            raise ValueError("at least one round is required")
        bad = [name for name in value if not ROUND_NAME.match(name)]
        if bad:
            raise ValueError(f"round names must be r1, r2, … (got {bad})")
        expected = [f"r{i}" for i in range(1, len(value) + 1)]
        if sorted(value, key=lambda n: int(n[1:])) != expected:
            raise ValueError(f"rounds must be numbered consecutively {expected} (got {list(value)})")
        return value

    @model_validator(mode="after")
    def _final_round(self) -> Params:
        final = self.iterate.final_round
        if final is not None and final not in self.rounds:
            raise ValueError(f"iterate.final_round {final!r} is not one of the rounds {list(self.rounds)}")
        if self.mono.label_source(self.rounds[self.final_round])[0] == "teacher":
            raise ValueError(f"mono.filter: the monocular experiment labels its pairs itself and cannot take a"
                             f" teacher's maps (round {self.final_round} labels with filter: teacher); set"
                             " mono.filter and mono.threshold, e.g. area and 0.2")
        return self

    @property
    def round_names(self) -> list[str]:
        """Rounds in order r1, r2, …."""
        return sorted(self.rounds, key=lambda name: int(name[1:]))

    @property
    def final_round(self) -> str:
        return self.iterate.final_round or self.round_names[-1]


def _key_path(location: tuple[Any, ...]) -> str:
    return ".".join(str(part) for part in location) or "<root>"


def _format_errors(error: ValidationError, source: str) -> str:
    lines = []
    for item in error.errors():
        key = _key_path(item["loc"])
        if item["type"] == "extra_forbidden":
            lines.append(f"{source}: unknown key '{key}'")
        elif item["type"] == "missing":
            lines.append(f"{source}: missing key '{key}'")
        else:
            lines.append(f"{source}: key '{key}': {item['msg']} (got {item.get('input')!r})")
    return "\n".join(lines)


def parse_params(data: Any, source: str = "params.yaml") -> Params:
    """Validate an already-parsed params mapping."""
    if not isinstance(data, dict):
        raise ConfigError(f"{source}: expected a mapping of sections at the top level")
    try:
        # JSON mode: YAML lists may fill tuple fields, ints may fill float fields, nothing else
        # is coerced (a quoted "0.1" or a 1.5 where an int is due is an error).
        return Params.model_validate_json(json.dumps(data))
    except ValidationError as exc:
        raise ConfigError(_format_errors(exc, source)) from None
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{source}: values must be plain YAML scalars, lists and mappings ({exc})") from None


class _ParamsLoader(yaml.SafeLoader):
    """Safe YAML loader that reads ``1e-3`` as a float, as YAML 1.2 (and DVC) do."""


_ParamsLoader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?(?:[0-9][0-9_]*)(?:\.[0-9_]*)?[eE][-+]?[0-9]+$"),
    list("-+0123456789"),
)


def load_params(path: str | os.PathLike[str] = "params.yaml") -> Params:
    """Read and validate params.yaml; one ConfigError naming the key on any problem."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"params file {path} does not exist")
    try:
        data = yaml.load(path.read_text(encoding="utf-8"), Loader=_ParamsLoader)
    except yaml.YAMLError as exc:
        raise ConfigError(f"{path}: not valid YAML ({exc})") from None
    return parse_params(data, str(path))


def params_hash(section: BaseModel | dict[str, Any]) -> str:
    """Short stable hash of a params section (recorded beside every pseudo-label)."""
    payload = section.model_dump(mode="json") if isinstance(section, BaseModel) else section
    blob = json.dumps(payload, sort_keys=True, separators=(",", ":")).encode("utf-8")
    return hashlib.sha256(blob).hexdigest()[:16]
