"""Names of the monocular experiment's supervision sets and of its constant reference (no imports,
so that readers of the metrics, such as ``ucfnet seeds``, do not load torch for them)."""

SUPERVISIONS = ("pseudo_label", "ground_truth", "dense")
#: the paper's "_full" sets (``mono.transductive``): a set of :data:`SUPERVISIONS` over the held-out
#: images too. No ground truth is used, but the network sees the images it is scored on.
TRANSDUCTIVE = {"pseudo_label_full": "pseudo_label", "dense_full": "dense"}
CONSTANT = "constant"
#: every kind ``metrics/mono.json`` may hold, in the order the tables list them
MONO_KINDS = ("pseudo_label", "dense", "ground_truth", *TRANSDUCTIVE, CONSTANT)
