"""Argument types of the flows' command lines: a wrong value is one argparse error line, naming the
flag and what was expected, before any server starts or any file is created."""

from __future__ import annotations

import argparse
import math
from pathlib import Path


def existing_dir(value: str) -> str:
    """A folder that exists (``--root``): a flow must never create a project where there is none."""
    if not Path(value).is_dir():
        raise argparse.ArgumentTypeError(f"{value}: no such directory" if not Path(value).exists()
                                         else f"{value}: not a directory")
    return value


def dvc_project(value: str) -> str:
    """A folder holding a ``dvc.yaml`` (``--root`` of the pipeline flow)."""
    existing_dir(value)
    if not (Path(value) / "dvc.yaml").is_file():
        raise argparse.ArgumentTypeError(f"{value}: not a DVC project (no dvc.yaml there)")
    return value


def ingest_root(value: str) -> str:
    """A project to ingest into (``--root`` of the ingest flow): a folder with a ``dvc.yaml`` or an
    inbox (``data/inbox``), so a mistyped root never gets a lock file or an ingested folder."""
    existing_dir(value)
    if not (Path(value) / "dvc.yaml").is_file() and not (Path(value) / "data" / "inbox").is_dir():
        raise argparse.ArgumentTypeError(f"{value}: not a project to ingest into (no dvc.yaml and no data/inbox)")
    return value


def existing_file(value: str) -> Path:
    """A file that exists (``--spec``)."""
    if not Path(value).is_file():
        raise argparse.ArgumentTypeError(f"{value}: no such file" if not Path(value).exists()
                                         else f"{value}: not a file")
    return Path(value)


def positive_int(value: str) -> int:
    """An integer above 0 (``--max-pixels``)."""
    try:
        number = int(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{value!r} is not an integer") from None
    if number <= 0:
        raise argparse.ArgumentTypeError(f"{value} is not above 0")
    return number


def dataset_spec(value: str) -> str:
    """A dataset spec of the right form (``--dataset``, ``pairs:DIR`` or a built-in name); whether the
    folder holds pairs is the flow's to find out."""
    from ucfnet.data.specs import parse_spec
    from ucfnet.errors import DatasetError

    try:
        parse_spec(value)
    except DatasetError as error:
        raise argparse.ArgumentTypeError(str(error)) from None
    return value


def _finite(value: str) -> float:
    try:
        number = float(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{value!r} is not a number") from None
    if not math.isfinite(number):
        raise argparse.ArgumentTypeError(f"{value} is not a finite number")
    return number


def positive_float(value: str) -> float:
    """A finite number above 0 (``--interval``, seconds)."""
    number = _finite(value)
    if number <= 0:
        raise argparse.ArgumentTypeError(f"{value} is not a finite number above 0")
    return number


def non_negative_float(value: str) -> float:
    """A finite number of 0 or more (``--min-age``, seconds)."""
    number = _finite(value)
    if number < 0:
        raise argparse.ArgumentTypeError(f"{value} is below 0")
    return number


def cron(value: str) -> str:
    """A cron expression Prefect accepts (``--cron``)."""
    from prefect.client.schemas.schedules import CronSchedule

    try:
        CronSchedule(cron=value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{value!r} is not a cron expression (e.g. '*/15 * * * *')") from None
    return value
