"""The options after ``?`` in a dataset spec (``pairs:DIR?scale=0.5&unrectified=keep``).

A low room apart from :mod:`ucfnet.data.specs`, so params validation (:mod:`ucfnet.config`) can check every
spec's options before any stage works, without importing the scanners. What they mean is in
:mod:`ucfnet.data.specs`.
"""

from __future__ import annotations

from dataclasses import dataclass

from ucfnet.errors import DatasetError

#: ``unrectified=`` values: leave flagged pairs out of training, or keep them
UNRECTIFIED_CHOICES = ("reject", "keep")
#: ``scale=auto``: the pipeline's target_manifests stage picks the scale from the dataset's disparity range
AUTO_SCALE = "auto"


@dataclass(frozen=True)
class SpecOptions:
    """What follows ``?`` in a spec: the scale the network sees it at (None for ``scale=auto``,
    resolved per dataset by the target_manifests stage), and whether to train on pairs the
    rectification check flags."""

    scale: float | None = 1.0
    keep_unrectified: bool = False


def split_options(spec: str) -> tuple[str, SpecOptions]:
    """``KIND:DIR?key=value&…`` → (``KIND:DIR``, :class:`SpecOptions`); a bad option is one
    :class:`DatasetError` naming it."""
    base, _, text = spec.strip().partition("?")
    values: dict[str, str] = {}
    for item in filter(None, text.split("&")):
        key, sep, value = item.partition("=")
        if not sep or key not in ("scale", "unrectified") or key in values:
            raise DatasetError(f"dataset spec {spec!r}: option {item!r} is unknown or repeated (expected"
                               " scale=S with 0 < S <= 1 or scale=auto, or unrectified=reject|keep)")
        values[key] = value
    scale = None if values.get("scale") == AUTO_SCALE else _number(values.get("scale", "1"))
    if scale is not None and not 0 < scale <= 1:
        raise DatasetError(f"dataset spec {spec!r}: scale={values['scale']} (expected a number with 0 < S <= 1,"
                           " or auto; the network sees the images resized by S)")
    unrectified = values.get("unrectified", "reject")
    if unrectified not in UNRECTIFIED_CHOICES:
        raise DatasetError(f"dataset spec {spec!r}: unrectified={unrectified} (expected reject or keep)")
    return base.strip(), SpecOptions(scale=scale, keep_unrectified=unrectified == "keep")


def _number(text: str) -> float:
    try:
        return float(text)
    except ValueError:
        return float("nan")
