"""The DKdt top tree (Algorithm 2 and 3 of the kd-tree paper): the root machine's part.

Built from a sample of the database (one feature in every ``skip``), breadth first: at each
node the split dimension is drawn at random (seeded) among the dimensions whose variance
is at least 80% of the largest, and the split value is the median (or, with
``split="mean"``, the mean) of that dimension over the node's sample points. Nodes are
split until the tree has ``n_leaves`` leaves, i.e. ⌈log₂ M⌉ levels (complete when M is a
power of two; otherwise the last level is partly split, left first).

Descriptors are uint8, so split values are put on half-integers (the median or mean
rounded down, + 0.5): no descriptor value ever sits on a split, a database feature
descends to exactly one leaf, and a query feature with S_t < 0.5 visits exactly one.

Routing (:func:`route`): at a node a feature goes to the side of the split, and also to the
other side when ``|x[dim] - val| <= S_t`` — no backtracking in the top tree; each leaf
then searches with its own FLANN forest. S_t is in descriptor units (0-255).

The tree is one ``.npy`` array of nodes (deterministic bytes: the same sample, seed and
split give the same file and sha256 on any machine).
"""

import os
import uuid
from collections import deque
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from geolocate import npyfile
from geolocate.hashing import sha256_hex
from geolocate.index.flann import CorruptIndex

# child >= 0: an internal node's index; child < 0: leaf number -(child + 1)
NODE_DTYPE = np.dtype([("dim", "<i2"), ("val", "<f4"), ("left", "<i4"), ("right", "<i4")])
SPLITS = ("median", "mean")
VARIANCE_SHARE = 0.8  # Algorithm 2 (b): dimensions within 80% of the maximum variance


@dataclass(frozen=True)
class TopTree:
    nodes: np.ndarray  # NODE_DTYPE; node 0 is the root; empty for a single leaf

    @property
    def n_leaves(self) -> int:
        return len(self.nodes) + 1  # a binary tree: one more leaf than internal nodes

    @property
    def depth(self) -> int:
        return int(np.ceil(np.log2(self.n_leaves))) if self.n_leaves > 1 else 0


def levels_for(n_leaves: int) -> int:
    """⌈log₂ M⌉: the levels of a top tree with at least M leaves."""
    return int(np.ceil(np.log2(n_leaves))) if n_leaves > 1 else 0


def _split(points: np.ndarray, how: str, rng: np.random.Generator) -> tuple[int, float]:
    if len(points) < 2:  # nothing to learn from: any valid split keeps the leaf count
        return int(rng.integers(points.shape[1] if points.ndim == 2 else 128)), 127.5
    var = points.var(axis=0, dtype=np.float64)
    best = var.max()
    choices = np.flatnonzero(var >= VARIANCE_SHARE * best) if best > 0 else np.arange(len(var))
    dim = int(choices[rng.integers(len(choices))])
    column = points[:, dim].astype(np.float64)
    centre = float(np.median(column)) if how == "median" else float(column.mean())
    return dim, float(np.clip(np.floor(centre) + 0.5, -0.5, 255.5))


def build_top_tree(
    sample: np.ndarray, n_leaves: int, split: str = "median", seed: int = 1
) -> TopTree:
    """A top tree with ``n_leaves`` leaves over ``sample`` ((n, 128) uint8 descriptors)."""
    if split not in SPLITS:
        raise ValueError(f"split must be one of {SPLITS}, not {split!r}")
    if n_leaves < 1:
        raise ValueError("a top tree needs at least one leaf")
    rng = np.random.default_rng(seed)
    nodes: list[list[float]] = []  # [dim, val, left, right]; children -1 until linked
    pending: deque[tuple[np.ndarray, tuple[int, int] | None]] = deque([(sample, None)])
    leaves = 1
    while pending and leaves < n_leaves:
        points, parent = pending.popleft()
        dim, val = _split(points, split, rng)
        here = len(nodes)
        nodes.append([dim, val, -1, -1])
        if parent is not None:
            nodes[parent[0]][2 + parent[1]] = here
        left = points[:, dim] <= val if len(points) else np.zeros(0, bool)
        pending.append((points[left], (here, 0)))
        pending.append((points[~left], (here, 1)))
        leaves += 1
    table = np.zeros(len(nodes), NODE_DTYPE)
    for i, node in enumerate(nodes):
        table[i] = tuple(node)
    _number_leaves(table)
    return TopTree(table)


def _number_leaves(table: np.ndarray) -> None:
    """Number the unlinked children (the leaves) left to right, depth first."""
    if len(table) == 0:
        return
    counter = 0
    stack: list[tuple[int, str]] = [(0, "right"), (0, "left")]
    while stack:
        node, side = stack.pop()
        child = int(table[node][side])
        if child == -1:
            table[node][side] = -(counter + 1)
            counter += 1
        else:
            stack.extend([(child, "right"), (child, "left")])


def route(tree: TopTree, desc: np.ndarray, st: float) -> tuple[np.ndarray, np.ndarray]:
    """Every (query feature, leaf) pair the top tree sends on, sorted by feature then leaf.

    A feature goes to the side of each split and also to the other side when it lies within
    ``st`` of the split value; ``st < 0`` is plain descent (one leaf per feature).
    """
    n = len(desc)
    if len(tree.nodes) == 0:
        return np.arange(n, dtype=np.int64), np.zeros(n, dtype=np.int32)
    q = np.arange(n, dtype=np.int64)
    node = np.zeros(n, dtype=np.int32)
    found_q: list[np.ndarray] = []
    found_leaf: list[np.ndarray] = []
    while len(q):
        at = tree.nodes[node]
        diff = desc[q, at["dim"].astype(np.intp)].astype(np.float32) - at["val"]
        left = diff <= 0
        near = np.abs(diff) <= st
        to_left, to_right = left | near, ~left | near
        q = np.concatenate([q[to_left], q[to_right]])
        node = np.concatenate([at["left"][to_left], at["right"][to_right]])
        done = node < 0
        found_q.append(q[done])
        found_leaf.append(-(node[done] + 1))
        q, node = q[~done], node[~done]
    qs, leaves = np.concatenate(found_q), np.concatenate(found_leaf).astype(np.int32)
    order = np.lexsort((leaves, qs))
    return qs[order], leaves[order]


def leaf_of(tree: TopTree, desc: np.ndarray) -> np.ndarray:
    """The one leaf each database feature descends to (Algorithm 3's Index Map)."""
    q, leaves = route(tree, desc, -1.0)
    out = np.empty(len(desc), dtype=np.int32)
    out[q] = leaves
    return out


def save(tree: TopTree, folder: Path) -> tuple[Path, str]:
    """Write the tree durably as ``folder/toptree.<sha12>.npy``; returns the path, sha256."""
    folder.mkdir(parents=True, exist_ok=True)
    tmp = folder / f"toptree.{uuid.uuid4().hex[:8]}.tmp"
    with open(tmp, "wb") as handle:
        npyfile.save(handle, tree.nodes, tmp)
        handle.flush()
        os.fsync(handle.fileno())
    digest = sha256_hex(tmp)
    final = folder / f"toptree.{digest[:12]}.npy"
    os.replace(tmp, final)
    return final, digest


def load(path: Path, sha256: str) -> TopTree:
    """The tree in ``path``, after checking its sha256 against the catalogue's."""
    if not path.is_file():
        raise CorruptIndex(f"top tree {path} is missing: rebuild it with `geolocate index build`")
    if sha256_hex(path) != sha256:
        raise CorruptIndex(
            f"top tree {path} does not match its checksum: it is damaged; "
            "`geolocate index build --placement dkdt` rebuilds it"
        )
    nodes = np.load(path, allow_pickle=False)
    if nodes.dtype != NODE_DTYPE:
        raise CorruptIndex(f"top tree {path} is not a top tree file")
    return TopTree(nodes)
