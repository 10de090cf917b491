"""``np.save`` that says why a write failed.

NumPy writes arrays to real files with ``fwrite`` and reports a short write as
``OSError("N requested and M written")``, with no errno: a full disk then reads as a
riddle (and escapes every handler that looks at errno). Here such a failure on a full
filesystem becomes ``ENOSPC`` naming the file, like any other write would report it.
"""

import errno
import os
from pathlib import Path
from typing import BinaryIO

import numpy as np


def save(target: Path | BinaryIO, array: np.ndarray, name: Path | None = None) -> None:
    """``np.save(target, array)`` without pickles; ``name``: the file, when ``target`` is
    an open handle."""
    try:
        np.save(target, array, allow_pickle=False)
    except OSError as exc:
        if exc.errno is not None:
            raise
        path = name if name is not None else target if isinstance(target, Path) else None
        if path is not None and _full(path.parent):
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(path)) from None
        raise


def _full(folder: Path) -> bool:
    try:
        stats = os.statvfs(folder)
    except OSError:
        return False
    return stats.f_bavail * stats.f_frsize < 1 << 20  # less than a MiB left: that was it
