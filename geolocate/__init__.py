"""geolocate: where was this photo taken? Cell-based image localization over PostGIS and FLANN.

How the house is built, before you read the code: data flows through five stages —
**ingest** (``ingest/``: photos and positions into the catalogue, SIFT into feature shards)
→ **cells** (``cells/``: overlapping circles over the images) → **index** (``index/``: one
kd-tree forest per cell, on disk, verified before use) → **query** (``query/``: kNN votes,
filters, RANSAC, pooling) → **evaluate** (``evaluate/``: measures, runs, report). Every stage
is called the same way: a :class:`~geolocate.workspace.Workspace` (engine, data folder,
collection) and a frozen options object in, a report out, progress through one
:data:`~geolocate.progress.Progress` callback; each decides itself what is already done.
Every question the stages share — the collection and its feature settings, the current or
a named cell set, ``cells_for_prior``, advisory locks, evaluation runs — is asked through
one layer, ``catalogue/``, below the stages. The library never prints and never names a
command-line flag: ``cli/`` parses options, draws progress on stderr, maps library errors
to flags and exit codes, and prints results on stdout. Below everything: ``config``
(settings), ``database``/``embedded``/``schema`` (the PostGIS catalogue), ``features/``.
Scaling out plugs into two seams: batch stages map work over an executor
(``distributed/executor.py``: the local process pool, or a Dask cluster), and the query
asks a searcher (``query/searchers.py``: cells here, cells resident on Dask workers, or an
IKdt/DKdt partition set of ``distributed/``); verification and pooling stay in the query.
"""

from importlib.metadata import PackageNotFoundError, version
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from pathlib import Path

    from geolocate.api import Geolocate

try:
    __version__ = version("geolocate")
except PackageNotFoundError:  # running from a source tree that was never installed
    __version__ = "0.0.0+unknown"

__all__ = ["__version__", "open"]


def open(data_dir: "str | Path | None" = None, database_url: str | None = None) -> "Geolocate":
    """A handle on the catalogue with the flow's operations as methods (``.ingest``,
    ``.build_cells``, ``.build_indexes``, ``.localize``, ``.evaluate``, ``.collections``).

    ``database_url``: else ``GEOLOCATE_DATABASE_URL``, else the embedded PostGIS in the data
    folder (started and migrated on the spot). ``data_dir``: else ``GEOLOCATE_DATA_DIR``,
    else a per-user folder. Imported here only when called, so ``import geolocate`` stays
    cheap. See :mod:`geolocate.api`.
    """
    from geolocate.api import open_handle

    return open_handle(data_dir, database_url)
