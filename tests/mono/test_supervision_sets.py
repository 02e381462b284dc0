"""The mono net's pseudo-labels follow the final round's rule, a label density included."""

from __future__ import annotations

from pseudo_labels.test_label_store import EncodedStereo, H, W, _store

from ucfnet.data.formats import read_kitti_disparity
from ucfnet.io.checkpoints import Checkpoint
from ucfnet.mono.experiment import write_supervision_sets


def test_a_density_labels_that_share_of_the_mono_pairs_pixels(tmp_path) -> None:
    _, pairs, _ = _store(tmp_path)  # σ 0.4 on 42 of the 72 pixels, higher on the rest
    paths = write_supervision_sets(Checkpoint(stereo=EncodedStereo()), pairs, tmp_path / "supervision",
                                   method="pixel", threshold=10.0, device="cpu", density=42 / (len(pairs) * H * W))
    labelled = sum(int((read_kitti_disparity(path) > 0).sum()) for path in paths["pseudo_label"].values())
    assert labelled == 42 and set(paths["pseudo_label"]) == {"mixed", "nogt"}  # the tunnel keeps none
    assert len(paths["dense"]) == len(pairs)
