"""Whether a collection's photos are upright, learned from its own overlapping photos.

The query's rotation filter keeps a correspondence when the keypoint orientations differ
by at most 0.2 rad (:mod:`geolocate.query.match`): right for street-level photos, wrong
for nadir drone photos flown on alternating headings or phones held any way, whose true
matches it throws away. The database says which it is: a sample of photo pairs that
share a cell (each photo with its nearest cell mate) is matched with the filter relative
to each pair (``upright=False``) and verified with the query's own RANSAC; the dominant
relative rotation of every verified pair is measured. When a large share
(:data:`ROTATED_SHARE`) of them turn by more than the filter allows, the photos are not
upright.

A user's explicit choice (`collections set`, `ingest --upright/--no-upright`) is kept:
the evidence is stored beside it and one note says that the data disagrees. The
evidence is what ``collections list`` shows.
"""

import math
import random
from dataclasses import asdict, dataclass
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

from geolocate.catalogue import cellsets, collection_settings, collections
from geolocate.catalogue.sql import rows
from geolocate.features.store import open_shard
from geolocate.index.rows import ROW_DTYPE
from geolocate.progress import Progress, note, silent
from geolocate.query.match import MatchParams, candidates, correspondences, verify, wrap_angle
from geolocate.workspace import Workspace

SAMPLE = 40  # pairs matched (about 40 ms each at 1,000 features)
MIN_INLIERS = 30  # a verified pair: unrelated Lund pairs almost never reach 30
MIN_VERIFIED = 4  # fewer verified pairs decide nothing
ROTATED_SHARE = 0.25  # of verified pairs turned beyond the filter: not upright


@dataclass(frozen=True)
class Evidence:
    pairs_sampled: int
    pairs: int  # verified
    rotated: int  # of those, turned beyond the rotation filter
    rotated_share: float
    upright: bool | None  # what the data says (None: too few verified pairs to tell)
    disagrees: bool = False  # with the setting a user chose
    checked_at: str = ""


def settle(ws: Workspace, progress: Progress = silent, seed: int = 0) -> Evidence:
    """Measure the collection's pairs, store the evidence, and set ``upright`` from it
    unless a user chose it (then one note where they disagree)."""
    with ws.engine.connect() as conn:
        col = collections.require(conn, ws.collection)
    found = measure(ws, seed)
    disagrees = found.upright is not None and found.upright != col.upright
    user = col.upright_source == "user"
    evidence = Evidence(**{**asdict(found), "disagrees": disagrees and user})
    with ws.engine.begin() as conn:
        collection_settings.record_upright_evidence(conn, col, asdict(evidence))
        if disagrees and not user:
            assert found.upright is not None
            collection_settings.set_upright(conn, col, found.upright, source="data")
    share = f"{found.rotated} of {found.pairs} verified photo pairs"
    if disagrees and user:
        note(
            progress,
            f"collection {ws.collection!r} is set {'' if col.upright else 'not '}upright by "
            f"you, but {share} turn by more than the rotation filter allows: the data "
            f"disagrees (`geolocate collections set {ws.collection} "
            f"--{'no-' if col.upright else ''}upright` follows it)",
        )
    elif disagrees:
        note(
            progress,
            f"collection {ws.collection!r}: {share} turn by more than the rotation filter "
            f"allows: set {'' if found.upright else 'not '}upright (`geolocate collections "
            f"set {ws.collection} --{'' if col.upright else 'no-'}upright` overrides it)",
        )
    return evidence


def measure(ws: Workspace, seed: int = 0, sample: int = SAMPLE) -> Evidence:
    """Match a seeded sample of cell-mate pairs; how many verified pairs are rotated."""
    params = MatchParams(upright=False)
    pairs, where = _pairs(ws, seed, sample)
    verified = rotated = 0
    for a, b in pairs:
        turn = pair_rotation(_features(ws.data_dir, where[a]), _features(ws.data_dir, where[b]),
                             b, params)  # fmt: skip
        if turn is None:
            continue
        verified += 1
        rotated += abs(turn) > params.max_rotation
    share = rotated / verified if verified else 0.0
    decided = None if verified < MIN_VERIFIED else share < ROTATED_SHARE
    when = datetime.now(UTC).isoformat(timespec="seconds")
    return Evidence(len(pairs), verified, rotated, round(share, 3), decided, False, when)


def pair_rotation(
    query: np.ndarray, db: np.ndarray, db_id: int, params: MatchParams
) -> float | None:
    """The dominant rotation (radians) of ``query`` against ``db`` (FEATURE_DTYPE) when
    their correspondences verify with :data:`MIN_INLIERS` inliers; else None."""
    if len(query) < params.min_matches or len(db) < params.min_matches:
        return None
    q = query["desc"].astype(np.float32)
    d = db["desc"].astype(np.float32)
    dist = (q * q).sum(1)[:, None] + (d * d).sum(1)[None, :] - 2 * q @ d.T  # squared L2
    k = min(params.k, len(db))
    nn = np.argpartition(dist, k - 1, axis=1)[:, :k]
    rows_ = np.zeros(len(db), ROW_DTYPE)
    rows_["image_id"], rows_["x"], rows_["y"], rows_["angle"] = db_id, db["x"], db["y"], db["angle"]
    near = np.take_along_axis(dist, nn, axis=1)
    corr, _ = correspondences(query, rows_[nn], nn.astype(np.int64), near, params)
    chosen = candidates(corr, params)
    if not chosen:
        return None
    match = verify(query, corr, chosen, params)[0]
    if match.inliers < MIN_INLIERS:
        return None
    turn = wrap_angle(query["angle"][corr.q_idx] - corr.db["angle"])
    return math.atan2(float(np.sin(turn).mean()), float(np.cos(turn).mean()))


def _pairs(
    ws: Workspace, seed: int, sample: int
) -> tuple[list[tuple[int, int]], dict[int, tuple[str, int, int]]]:
    """Each photo of each current cell with its nearest cell mate (unique, seeded sample),
    and where each photo's features are (shard, offset, count)."""
    with ws.engine.connect() as conn:
        col = collections.require(conn, ws.collection)
        cell_set = cellsets.get(conn, col, None)
        members = cellsets.member_lists(conn, [c for c, _ in cellsets.cells(conn, cell_set.id)])
        found = rows(
            conn,
            "SELECT i.id, ST_X(i.geom) AS x, ST_Y(i.geom) AS y, s.path, i.shard_offset, "
            "i.n_features FROM images i JOIN feature_shards s ON s.id = i.shard_id "
            "WHERE i.collection_id = %(c)s AND i.n_features > 0 AND i.geom IS NOT NULL",
            {"c": col.id},
        )
    xy = {int(r.id): (float(r.x), float(r.y)) for r in found}
    where = {int(r.id): (str(r.path), int(r.shard_offset), int(r.n_features)) for r in found}
    pairs: set[tuple[int, int]] = set()
    for ids in members.values():
        ids = [i for i in ids if i in xy]
        for a in ids:
            others = [b for b in ids if b != a]
            if others:
                b = min(others, key=lambda o: math.dist(xy[a], xy[o]))
                pairs.add((min(a, b), max(a, b)))
    chosen = sorted(pairs)
    random.Random(seed).shuffle(chosen)
    return chosen[:sample], where


def _features(data_dir: Path, at: tuple[str, int, int]) -> np.ndarray:
    path, offset, n = at
    return np.array(open_shard(data_dir, path)[offset : offset + n])
