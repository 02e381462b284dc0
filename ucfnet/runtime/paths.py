"""Where the pipeline keeps its files: one home for every path a stage reads or writes."""

from __future__ import annotations

from pathlib import Path

DATA_ROOT = Path("data")
RUNS = Path("runs")
METRICS = Path("metrics")
#: one lock file per running stage (``runtime/lifetime.py``)
STAGE_LOCKS = RUNS / ".locks"

#: the pretrained stereo network, the same with the area net trained beside it, the final adapted model
PRETRAINED_MODEL = RUNS / "pretrain" / "model.pt"
AREA_MODEL = RUNS / "area_net" / "model.pt"
FINAL_MODEL = RUNS / "iterate" / "model.pt"


def round_dir(round_name: str) -> Path:
    """Folder of one adaptation round's outputs."""
    return RUNS / "rounds" / round_name
