"""sha256 of files, streamed: the one checksum of shards, index files, photos and db/ SQL."""

import hashlib
from pathlib import Path


def file_sha256(path: Path) -> "hashlib._Hash":
    with open(path, "rb") as handle:
        return hashlib.file_digest(handle, "sha256")


def sha256_hex(path: Path) -> str:
    return file_sha256(path).hexdigest()
