"""What the evaluate stage is given: the models, targets and rounds to score, and the sparsification settings."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from ucfnet.errors import ConfigError
from ucfnet.models.stereo.uncertainty import PIXEL_UNCERTAINTIES


def readout_source(readout: str) -> str:
    """The sparsification source of a σ read-out other than the model's configured one (``u_pixel``)."""
    return f"u_pixel_{readout}"


#: sparsification sources: column key in the plots CSV → label in tables and legends. U_pixel is the
#: model's configured σ read-out (what its filters and area net use); :func:`readout_source` keys the
#: others, side by side
SOURCE_LABELS = {
    "u_pixel": "U_pixel",
    **{readout_source(readout): f"U_pixel ({readout})" for readout in PIXEL_UNCERTAINTIES},
    "u_area": "U_area",
    "lrc": "LRC",
    "sgbm_lrc": "SGBM+LRC",
    "oracle": "oracle",
}


@dataclass
class RoundInputs:
    """One adaptation round: its name, its ``labels.parquet``, its prediction store, its comparison
    of label sources (``label_sources.json`` of ``label_sources@rK``, :mod:`ucfnet.evaluation.label_sources`)
    and its ``predict.json`` (which lists every target's pairs and scale)."""

    name: str
    labels_path: Path
    predictions_dir: Path | None = None
    label_sources_path: Path | None = None
    predict_metrics_path: Path | None = None


@dataclass
class SparsificationSettings:
    """How the sparsification curves are drawn and for which model (default: the first one)."""

    step: float = 0.05
    model: str | None = None
    lrc: bool = True
    sgbm: bool = True
    sgbm_num_disparities: int = 64
    sgbm_block_size: int = 5


@dataclass
class EvaluationInputs:
    """Everything the evaluate stage evaluates.

    ``models`` is ordered (e.g. pretrained, round r1, round r2): the first is the "before
    adaptation" model and the last the "after" one in the figures; ``targets`` are (name, spec)
    pairs with ground truth; ``rounds`` feed the pseudo-label and round tables.
    """

    models: Mapping[str, Path]
    targets: Sequence[tuple[str, str]]
    data_root: Path
    device: str = "auto"
    rounds: Sequence[RoundInputs] = ()
    mono_metrics_path: Path | None = None
    sparsification: SparsificationSettings = field(default_factory=SparsificationSettings)
    non_occluded: bool = False
    exclude_beyond_max_disp: bool = False

    def __post_init__(self) -> None:
        self.models = {str(k): Path(v) for k, v in dict(self.models).items()}
        if not self.models:
            raise ConfigError("evaluate: no models given (expected at least one name → checkpoint path)")
        self.targets = [(str(name), str(spec)) for name, spec in self.targets]
        if not self.targets:
            raise ConfigError("evaluate: no targets given (expected at least one (name, dataset spec))")
        names = [name for name, _ in self.targets]
        if len(set(names)) != len(names):
            raise ConfigError(f"evaluate: target names {names} repeat (each must be unique)")
        self.rounds = [r if isinstance(r, RoundInputs) else RoundInputs(*r) for r in self.rounds]
        for entry in self.rounds:
            entry.labels_path = Path(entry.labels_path)
            if entry.predictions_dir is not None:
                entry.predictions_dir = Path(entry.predictions_dir)
        model = self.sparsification.model
        if model is not None and model not in self.models:
            raise ConfigError(f"evaluate.sparsification.model {model!r} is not one of {list(self.models)}")
        if not 0 < self.sparsification.step < 1:
            raise ConfigError(
                f"evaluate.sparsification_step {self.sparsification.step} must lie in (0, 1)"
            )
