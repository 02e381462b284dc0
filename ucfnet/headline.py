"""The headline metric each benchmark reports in the paper's tables (no torch: table writers use it too)."""

from __future__ import annotations

#: the headline metric of each benchmark kind, matched by prefix
HEADLINE_METRIC = {"kitti2015": "d1_all", "kitti2012": "d1_all", "middlebury": "bad2", "eth3d": "bad1"}


def headline_metric(dataset: str) -> str:
    """The headline metric of a dataset kind or spec (``middlebury:DIR``, ``eth3d``, ...).

    Kinds are matched by prefix, so built-in datasets such as ``middlebury-motorcycle`` take their
    benchmark's metric; anything else (synthetic domains, your own cameras) reports D1_all.
    """
    kind = dataset.split(":", 1)[0].lower()
    for name, metric in HEADLINE_METRIC.items():
        if kind.startswith(name):
            return metric
    return "d1_all"
