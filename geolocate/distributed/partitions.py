"""IKdt/DKdt partition sets in the catalogue (``partition_sets``, ``partitions``; migration 0007).

A set is identified by what it was built from and how: the collection, the cell set whose
images it holds (or all of them: the ``single`` source), the placement, M, skip, split,
seed, FLANN parameters and the sha256 of its image ids. A build that finds a set with the
same identity resumes it (building only the partitions that are missing or damaged); other
images or parameters make a new set. A set is ``ready`` once every partition is in service.
S_t and B are query parameters and are not stored here.
"""

import hashlib
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from sqlalchemy import Connection, text

from geolocate.index.flann import PARTITION_TREES, IndexParams, Manifest

PLACEMENTS = ("cells", "ikdt", "dkdt")


@dataclass(frozen=True)
class PartitionSpec:
    """How to partition: the build parameters of a set."""

    placement: str  # ikdt | dkdt
    n_partitions: int  # M
    cell_set_id: int | None = None  # None: every image of the collection (single)
    skip: int = 10  # dkdt: the top tree learns from one feature in every skip
    split: str = "median"  # dkdt: median | mean
    seed: int = 1  # dkdt: split dimension draws
    # 4 trees, the kd-tree paper's forests (searched at B = 128 unless --budget says)
    index: IndexParams = field(default_factory=lambda: IndexParams(trees=PARTITION_TREES))

    @property
    def source(self) -> str:
        return "single" if self.cell_set_id is None else f"cell set {self.cell_set_id}"


@dataclass(frozen=True)
class PartitionSetRow:
    id: int
    collection_id: int
    cell_set_id: int | None
    placement: str
    n_partitions: int
    skip: int | None
    split: str | None
    seed: int
    params: dict[str, Any]
    members_sha256: str
    n_images: int
    n_features: int
    top_tree_path: str | None
    top_tree_sha256: str | None
    status: str


@dataclass(frozen=True)
class IndexRef:
    """Everything a worker needs to load and search one index: small and picklable.

    ``key`` names the index in a worker's cache; it includes the folder, so an index
    rebuilt into a new folder is a new key and the stale one ages out.
    """

    kind: str  # partition | cell
    owner_id: int  # partition set id, or cell id
    number: int  # partition number (0 for a cell)
    path: str | None  # folder relative to the data folder; None: holds no feature
    manifest: Manifest | None
    n_features: int
    # The command that rebuilds this index when it is found damaged (the default suits a
    # cell; a partition names its set's placement and M, which `index build` alone skips).
    remedy: str = "geolocate index build"

    @property
    def key(self) -> tuple[str, int, int, str | None]:
        return (self.kind, self.owner_id, self.number, self.path)

    @property
    def label(self) -> str:
        if self.kind == "cell":
            return f"cell {self.owner_id}"
        return f"partition set {self.owner_id} partition {self.number}"

    @property
    def placement_key(self) -> str:
        """What rendezvous hashing places on a worker."""
        return f"{self.kind}:{self.owner_id}:{self.number}"


def set_folder(data_dir: Path, collection_id: int, set_id: int) -> Path:
    return data_dir / "indexes" / f"collection-{collection_id}" / f"partitions-{set_id}"


def source_images(
    conn: Connection, collection_id: int, cell_set_id: int | None
) -> list[tuple[int, int]]:
    """(image id, feature count) of the images a set holds, by id: the order of its rows."""
    if cell_set_id is None:
        sql = (
            "SELECT id, n_features FROM images WHERE collection_id = :c AND status = 'ready' "
            "AND n_features > 0 ORDER BY id"
        )
    else:
        sql = (
            "SELECT i.id, i.n_features FROM images i WHERE i.collection_id = :c "
            "AND i.n_features > 0 AND i.id IN (SELECT unnest(m.image_ids) "
            "FROM cell_member_lists m JOIN cell_set_cells sc ON sc.cell_id = m.cell_id "
            "WHERE sc.set_id = :s) ORDER BY i.id"
        )
    rows = conn.execute(text(sql), {"c": collection_id, "s": cell_set_id})
    return [(int(r.id), int(r.n_features)) for r in rows]


def members_sha256(image_ids: list[int]) -> str:
    return hashlib.sha256(",".join(map(str, image_ids)).encode()).hexdigest()


_SET_COLUMNS = (
    "id, collection_id, cell_set_id, placement, n_partitions, skip, split, seed, params, "
    "members_sha256, n_images, n_features, top_tree_path, top_tree_sha256, status"
)


def _row(r: Any) -> PartitionSetRow:
    return PartitionSetRow(**{k: r._mapping[k] for k in _SET_COLUMNS.split(", ")})


def get_set(conn: Connection, set_id: int) -> PartitionSetRow:
    r = conn.execute(
        text(f"SELECT {_SET_COLUMNS} FROM partition_sets WHERE id = :s"), {"s": set_id}
    ).one()
    return _row(r)


def find_set(
    conn: Connection, collection_id: int, spec: PartitionSpec, members: str
) -> PartitionSetRow | None:
    """The newest set built (or being built) with exactly this identity."""
    r = conn.execute(
        text(
            f"SELECT {_SET_COLUMNS} FROM partition_sets WHERE collection_id = :c "
            "AND cell_set_id IS NOT DISTINCT FROM CAST(:cs AS int) AND placement = :pl "
            "AND n_partitions = :m AND skip IS NOT DISTINCT FROM CAST(:skip AS int) "
            "AND split IS NOT DISTINCT FROM CAST(:split AS varchar) AND seed = :seed "
            "AND params = CAST(:params AS jsonb) AND members_sha256 = :h "
            "ORDER BY id DESC LIMIT 1"
        ),
        _identity(collection_id, spec, members),
    ).one_or_none()
    return None if r is None else _row(r)


def _identity(collection_id: int, spec: PartitionSpec, members: str) -> dict[str, Any]:
    dkdt = spec.placement == "dkdt"
    return {
        "c": collection_id,
        "cs": spec.cell_set_id,
        "pl": spec.placement,
        "m": spec.n_partitions,
        "skip": spec.skip if dkdt else None,
        "split": spec.split if dkdt else None,
        "seed": spec.seed if dkdt else 0,
        "params": json.dumps(spec.index.as_dict(), sort_keys=True),
        "h": members,
    }


def create_set(
    conn: Connection,
    collection_id: int,
    spec: PartitionSpec,
    members: str,
    n_images: int,
    n_features: int,
) -> PartitionSetRow:
    new_id = conn.execute(
        text(
            "INSERT INTO partition_sets (collection_id, cell_set_id, placement, n_partitions, "
            "skip, split, seed, params, members_sha256, n_images, n_features) VALUES "
            "(:c, :cs, :pl, :m, :skip, :split, :seed, CAST(:params AS jsonb), :h, :ni, :nf) "
            "RETURNING id"
        ),
        {**_identity(collection_id, spec, members), "ni": n_images, "nf": n_features},
    ).scalar_one()
    return get_set(conn, int(new_id))


def set_top_tree(conn: Connection, set_id: int, path: str, sha256: str) -> None:
    conn.execute(
        text("UPDATE partition_sets SET top_tree_path = :p, top_tree_sha256 = :h WHERE id = :s"),
        {"p": path, "h": sha256, "s": set_id},
    )


def mark_ready(conn: Connection, set_id: int) -> None:
    conn.execute(
        text(
            "UPDATE partition_sets SET status = 'ready', completed_at = now() WHERE id = :s "
            "AND status <> 'ready'"
        ),
        {"s": set_id},
    )


def partition_refs(conn: Connection, set_id: int) -> dict[int, IndexRef]:
    """The partitions in service of a set, by number."""
    rows = conn.execute(
        text(
            "SELECT p.partition, p.path, p.manifest, p.n_features, s.placement, s.n_partitions, "
            "s.split, s.skip, s.seed, s.cell_set_id, c.name AS collection "
            "FROM partitions p JOIN partition_sets s ON s.id = p.set_id "
            "JOIN collections c ON c.id = s.collection_id WHERE p.set_id = :s "
            "ORDER BY p.partition"
        ),
        {"s": set_id},
    )
    return {
        int(r.partition): IndexRef(
            "partition",
            set_id,
            int(r.partition),
            r.path,
            Manifest(**r.manifest) if r.manifest is not None else None,
            int(r.n_features),
            _rebuild_command(r),
        )
        for r in rows
    }


def _rebuild_command(r: Any) -> str:
    """The `index build` that finds this set again (its identity) and repairs its damage."""
    words = [f"geolocate index build -c {r.collection} --placement {r.placement}"]
    words.append(f"--leaves {r.n_partitions}")
    if r.placement == "dkdt":
        words.append(f"--split {r.split} --skip {r.skip} --seed {r.seed}")
    if r.cell_set_id is not None:
        words.append(f"--cell-set {r.cell_set_id}")
    return " ".join(words)


def data_sha256(files: dict[str, dict[str, Any]] | None) -> str:
    """The identity of a partition's content: its descriptors and rows (not FLANN's trees,
    whose saved bytes differ from build to build)."""
    if not files:
        return hashlib.sha256(b"").hexdigest()
    return hashlib.sha256(
        (files["desc.npy"]["sha256"] + files["rows.npy"]["sha256"]).encode()
    ).hexdigest()


def record_partition(
    conn: Connection,
    set_id: int,
    partition: int,
    path: str | None,
    manifest: Manifest | None,
    n_features: int,
    n_images: int,
) -> str | None:
    """Put a partition's index in service; returns the folder it replaced (to remove)."""
    old = conn.execute(
        text("SELECT path FROM partitions WHERE set_id = :s AND partition = :p FOR UPDATE"),
        {"s": set_id, "p": partition},
    ).scalar_one_or_none()
    conn.execute(
        text(
            "INSERT INTO partitions (set_id, partition, path, manifest, n_features, n_images, "
            "data_sha256, built_at) VALUES (:s, :p, :path, CAST(:m AS jsonb), :nf, :ni, :h, "
            "now()) ON CONFLICT (set_id, partition) DO UPDATE SET path = EXCLUDED.path, "
            "manifest = EXCLUDED.manifest, n_features = EXCLUDED.n_features, "
            "n_images = EXCLUDED.n_images, data_sha256 = EXCLUDED.data_sha256, built_at = now()"
        ),
        {
            "s": set_id,
            "p": partition,
            "path": path,
            "m": manifest.to_json() if manifest is not None else None,
            "nf": n_features,
            "ni": n_images,
            "h": data_sha256(manifest.files if manifest is not None else None),
        },
    )
    return str(old) if old and old != path else None


def latest_ready(
    conn: Connection,
    collection_id: int,
    placement: str,
    n_partitions: int | None = None,
    cell_set_id: int | None = None,
) -> PartitionSetRow | None:
    """The newest ready set of a placement (and M, and source): what a query would use."""
    r = conn.execute(
        text(
            f"SELECT {_SET_COLUMNS} FROM partition_sets WHERE collection_id = :c "
            "AND placement = :pl AND status = 'ready' "
            "AND (CAST(:m AS int) IS NULL OR n_partitions = :m) "
            "AND cell_set_id IS NOT DISTINCT FROM CAST(:cs AS int) ORDER BY id DESC LIMIT 1"
        ),
        {"c": collection_id, "pl": placement, "m": n_partitions, "cs": cell_set_id},
    ).one_or_none()
    return None if r is None else _row(r)
