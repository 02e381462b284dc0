"""Content checksums of files (the "model that produced it" in pseudo-label metadata, resume keys)."""

from __future__ import annotations

import hashlib
import os


def file_checksum(path: str | os.PathLike[str]) -> str:
    """SHA-256 of a file (the "checksum of the model that produced it" in label metadata)."""
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()
