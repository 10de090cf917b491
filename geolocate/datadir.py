"""The data folder's permissions: private to the user who runs geolocate.

It holds the embedded database, the feature store, the indexes and evaluation CSVs that
list photo paths, so nobody else should read it. A data folder geolocate creates is 0700;
as root with the embedded database it is 0750 with the ``postgres`` group, because the
server then runs as that account and must reach ``pg/`` inside. A folder that already
exists is left as it is (it may be a shared mount someone chose), but the tool's own
folders in it are made 0700 whatever their mode, so their files are private either way.
"""

import os
import shutil
import tempfile
from pathlib import Path

from geolocate.errors import DataDirError

PRIVATE = 0o700
SHARED_WITH_SERVER = 0o750
TOOL_FOLDERS = ("features", "indexes", "evaluations")


def prepare(data_dir: Path, *, server_group: str | None = None) -> None:
    """Create the data folder (and the tool's folders in it) with private modes.

    ``server_group``: the group of the account that runs the embedded server when it is
    not the user (root), which needs to enter the data folder; None: nobody else does.
    """
    try:
        data_dir.parent.mkdir(parents=True, exist_ok=True)
        try:
            data_dir.mkdir(mode=PRIVATE)
            created = True
        except FileExistsError:
            created = False
        if created:  # mkdir's mode is masked by the umask: set it exactly
            if server_group is not None:
                shutil.chown(data_dir, group=server_group)
            data_dir.chmod(SHARED_WITH_SERVER if server_group is not None else PRIVATE)
        for name in TOOL_FOLDERS:
            folder = data_dir / name
            folder.mkdir(mode=PRIVATE, exist_ok=True)
            if folder.stat().st_uid == os.geteuid() and folder.stat().st_mode & 0o777 != PRIVATE:
                folder.chmod(PRIVATE)
    except OSError as exc:
        raise DataDirError(
            f"data dir {data_dir} is not writable ({exc.strerror or exc}): choose another "
            "with --data-dir or GEOLOCATE_DATA_DIR"
        ) from None


def check_writable(folder: Path) -> None:
    """DataDirError unless a file can be made in ``folder`` (created if missing): a job that
    writes finds out before it stores anything (a read-only data folder left an empty
    collection behind)."""
    try:
        folder.mkdir(parents=True, exist_ok=True)
        handle, probe = tempfile.mkstemp(dir=folder, prefix=".write-probe-")
        os.close(handle)
        os.unlink(probe)
    except OSError as exc:
        raise DataDirError(
            f"{folder} is not writable ({exc.strerror or exc}): make room or make it writable, "
            "or choose another data folder with --data-dir or GEOLOCATE_DATA_DIR"
        ) from None
