"""The generated tables of the pre-training campaign and of the training-step profile.

``release_table`` is the model card's release: ``weights/release.json``, written by
``ucfnet campaign --release``. ``campaign_curve_table`` is a campaign's learning curve: the
EMA's zero-shot metrics at every checkpoint of its ``log.jsonl`` (thinned to at most
:data:`CURVE_ROWS` rows, first and last always kept): the model card's, and the narrower
student's in ``docs/teacher.md``. ``train_profile_table`` is
``benchmarks/train_profile.py``'s JSON.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

from ucfnet.evaluation.markdown import markdown_table

#: the most rows the learning curve shows
CURVE_ROWS = 16
#: the curve's columns: (log key of the dataset, metric, header)
CURVE_COLUMNS = (
    ("middlebury-motorcycle", "bad2", "motorcycle bad-2"),
    ("middlebury-motorcycle", "epe", "motorcycle EPE"),
    ("synthetic-target", "d1_all", "synthetic target D1"),
    ("synthetic-holdout", "d1_all", "holdout D1"),
)


def thinned(lines: Sequence[Mapping[str, Any]], most: int = CURVE_ROWS) -> list[Mapping[str, Any]]:
    """At most ``most`` evenly spaced lines, the first and the last among them."""
    if len(lines) <= most:
        return list(lines)
    picks = sorted({round(k * (len(lines) - 1) / (most - 1)) for k in range(most)})
    return [lines[k] for k in picks]


def _figure(line: Mapping[str, Any], dataset: str, metric: str) -> str:
    value = (line.get("ema") or {}).get(dataset, {}).get(metric)
    if value is None:
        return "—"
    return f"{value:.2f} px" if metric == "epe" else f"{value:.2f} %"


def campaign_curve_table(log: Sequence[Mapping[str, Any]] | None, path: str) -> str:
    """A campaign's learning curve (its log at ``path``): step, hours, piece, loss and the EMA's
    zero-shot metrics."""
    if not log:
        return f"No `{path}` committed yet."
    rows = [[str(line["step"]), f"{line['wall_s'] / 3600:.2f}", str(line["piece"]),
             "—" if line.get("loss") is None else f"{line['loss']:.3f}",
             *(_figure(line, dataset, metric) for dataset, metric, _ in CURVE_COLUMNS)]
            for line in thinned(log)]
    header = ["step", "hours", "piece", "training loss", *(name for _, _, name in CURVE_COLUMNS)]
    last = log[-1]
    machines = sorted({line["machine"] for line in log if line.get("machine")})
    summary = (f"\n\n{last['step']} steps in {last['piece']} piece(s), {last['wall_s'] / 3600:.2f} h of training "
               f"wall time, on: {'; '.join(machines)}.")
    return markdown_table(header, rows) + summary


def release_table(release: Mapping[str, Any] | None) -> str:
    """The shipped release: file, SHA-256, how and why it was cut, and its step's zero-shot metrics."""
    if not release:
        return "No `weights/release.json` committed yet: the campaign has not been released."
    scores = release["zero_shot"]
    metrics = "; ".join(f"{name} {_figure({'ema': scores}, dataset, metric)}"
                        for dataset, metric, name in CURVE_COLUMNS)
    rows = [
        ["file", f"`{release['file']}`, SHA-256 `{release['sha256']}`, {release['size_bytes']:,} bytes"],
        ["command", f"`{release['command']}`"],
        ["step", f"{release['step']:,} of the campaign's {release['total_steps']:,} (after the "
                 f"{release['steps_before_campaign']:,} steps of `{release['started_from']}`, which it started from)"],
        ["why this step", release["reason"]],
        ["pieces, wall time", f"{release['pieces']} pieces, {release['wall_s'] / 3600:.2f} h of training"],
        ["machines", "; ".join(release["machines"])],
        ["code", ", ".join(f"`{commit}`" for commit in release["commits"]) + " (the commits the pieces ran)"],
        ["zero-shot at that step (its log line, the EMA)", metrics],
    ]
    return markdown_table(["", ""], rows)


def train_profile_table(profile: Mapping[str, Any] | None) -> str:
    """Seconds a training step spends in each phase and each kind of operator, per setting."""
    if not profile:
        return "No `benchmarks/results/train_profile.json` committed yet."
    settings = profile["settings"]
    names = list(settings)
    header = ["", *(f"{name}: {s['crop'][0]}×{s['crop'][1]}, batch {s['batch']}, {s['threads']} thread(s)"
                    for name, s in settings.items())]
    rows = [["step (median)", *(f"{settings[n]['step_s']:.3f} s ({settings[n]['samples_per_s']:.2f} samples/s)"
                               for n in names)]]
    for phase in settings[names[0]]["median_s"]:
        rows.append([f"phase: {phase}", *(f"{settings[n]['median_s'][phase]:.3f} s" for n in names)])
    kinds = list(dict.fromkeys(kind for n in names for kind in settings[n]["by_kind_s"]))
    for kind in kinds:
        rows.append([f"profiled: {kind}", *(f"{settings[n]['by_kind_s'].get(kind, 0.0):.3f} s" for n in names)])
    return (markdown_table(header, rows) + f"\n\nMachine: {profile['machine']}, torch {profile['torch']}; "
            f"`{profile['command']}`.")
