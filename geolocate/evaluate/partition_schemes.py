"""The kd-tree paper's schemes beside the cell schemes: ``ikdt:M`` and ``dkdt:M``.

``evaluate --schemes dynamic,single,ikdt:8,dkdt:8`` runs the same queries on one index per
cell, one index over everything, and that everything split over M kd-trees — by image id
(IKdt) or by a top tree (DKdt) — with the budget B per query feature shared by the trees
a feature visits. A partition set is built once (on the evaluation's engine) and reused.
"""

import re
from dataclasses import replace

from geolocate.distributed import partitions as parts
from geolocate.distributed.build import build_partition_set
from geolocate.distributed.executor import open_executor
from geolocate.distributed.site import make_site
from geolocate.evaluate.baselines import SchemeSet
from geolocate.evaluate.runner import EvalOptions
from geolocate.progress import Progress, note
from geolocate.workspace import Workspace

PATTERN = re.compile(r"^(ikdt|dkdt):([1-9][0-9]*)$")


def parse(scheme: str) -> tuple[str, int] | None:
    """("ikdt", 8) for "ikdt:8"; None for a cell scheme."""
    found = PATTERN.match(scheme)
    return (found.group(1), int(found.group(2))) if found else None


def prepare(ws: Workspace, scheme: str, options: EvalOptions, progress: Progress) -> SchemeSet:
    """The ready partition set of ``scheme`` over the whole collection, built if missing."""
    parsed = parse(scheme)
    assert parsed is not None
    placement, m = parsed
    site = make_site(ws.data_dir, ws.url)
    spec = parts.PartitionSpec(placement, m)
    search = options.query.search
    with open_executor(
        search.scheduler, options.workers, site, need_database=True, insecure=search.insecure
    ) as executor:
        report = build_partition_set(ws, site, spec, executor, progress)
    note(progress, f"{scheme}: partition set {report.set_id}")
    with ws.engine.connect() as conn:
        row = parts.get_set(conn, report.set_id)
        refs = parts.partition_refs(conn, report.set_id)
    index_bytes = sum(
        f["bytes"] for r in refs.values() if r.manifest for f in r.manifest.files.values()
    )
    stats = {
        "set_label": f"partition set {row.id} ({placement}, {m} trees)",
        "cell_set_id": None,
        "purpose": "partitions",
        "n_cells": m,
        "min_radius_m": None,
        "max_radius_m": None,
        "total_features": row.n_features,
        "indexed_features": row.n_features,
        "index_bytes": index_bytes,
        "features_per_image": 1.0,  # each feature in exactly one partition: no overlap
        "set_params": {"placement": placement, "n_partitions": m, "partition_set_id": row.id},
    }
    return SchemeSet(scheme, row.id, not report.built, stats)


def options_for(scheme: str, options: EvalOptions) -> EvalOptions:
    """The evaluation options of a partition scheme: its placement and M, the same B."""
    parsed = parse(scheme)
    assert parsed is not None
    placement, m = parsed
    search = replace(options.query.search, placement=placement, leaves=m)
    return replace(options, query=replace(options.query, search=search))
