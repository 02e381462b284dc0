"""Names of the monocular experiment's supervision sets and of its constant reference (no imports,
so that readers of the metrics, such as ``ucfnet seeds``, do not load torch for them)."""

SUPERVISIONS = ("pseudo_label", "ground_truth", "dense")
CONSTANT = "constant"
