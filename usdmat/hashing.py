"""Content hashes: the sha256 of a file's bytes, read in blocks.

One home for the hash that identifies a scan (batch job keys), a model file (provenance and the job key) and a
scanned TIFF (its sidecar), so all of them agree on what "the same file" means.
"""

from __future__ import annotations

import hashlib
import os

__all__ = ["file_sha256"]

_BLOCK = 1 << 20  # 1 MiB: a 200 MB scan is hashed without holding it in memory


def file_sha256(path: str | os.PathLike) -> str:
    """sha256 (hex) of the bytes of the file at `path`, read in 1 MiB blocks.

    Raises OSError (not found, unreadable) like `open`.
    """
    digest = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(_BLOCK), b""):
            digest.update(block)
    return digest.hexdigest()
