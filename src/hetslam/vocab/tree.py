"""A vocabulary tree of binary words (DBoW2 TemplatedVocabulary for ORB, Galvez-Lopez & Tardos 2012).

Nodes are stored breadth-first in flat arrays: node 0 is the root (no descriptor), `children[n]` the
(up to k) children of node n padded with -1, `depth[n]` its level (root 0, leaves at most L). Leaves
are the words; `word_of_node[n]` is the word id of leaf n (-1 for inner nodes) and `idf[w]` its
weight, log(N / n_w) over the N training images, 0 for a word no training image held (DBoW2 then
leaves the word out of every bag of words).

transform() descends all descriptors of an image together, one level per step: at each step every
still-descending descriptor is compared with the <= k children of its current node (one gathered
XOR + popcount over (N*k, 4) 64-bit words) and moves to the nearest, the first on ties as DBoW2.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hetslam.vocab.errors import VocabularyError

_POPCOUNT8 = np.array([bin(i).count("1") for i in range(256)], dtype=np.uint8)


def _popcount64(x: np.ndarray) -> np.ndarray:
    """Bits set per uint64 element (same shape, uint8)."""
    if hasattr(np, "bitwise_count"):  # numpy >= 2: hardware popcount
        return np.bitwise_count(x)
    b = _POPCOUNT8[x.view(np.uint8)].reshape(*x.shape, 8)
    return b.sum(axis=-1, dtype=np.uint8)

DESCRIPTOR_BYTES = 32
# ORB-SLAM2 builds its direct index (FeatureVector) 4 levels above the words of its L=6 vocabulary,
# i.e. at level 2 (100 nodes for k=10). For any L the default here keeps that absolute level 2.
DIRECT_INDEX_LEVEL = 2


def default_levels_up(levels: int) -> int:
    return max(levels - DIRECT_INDEX_LEVEL, 0)


def check_descriptors(desc, what: str = "descriptors") -> np.ndarray:
    d = np.asarray(desc)
    if d.ndim != 2 or d.shape[1] != DESCRIPTOR_BYTES or d.dtype != np.uint8:
        raise VocabularyError(f"{what} must be (N,{DESCRIPTOR_BYTES}) uint8, got {d.shape} {d.dtype}")
    return np.ascontiguousarray(d)


def children_from_parents(parent: np.ndarray, k: int) -> np.ndarray:
    """(n_nodes, k) int32 children table (-1 padded) from a parent array in which children follow their
    parent and siblings are consecutive (breadth-first order); the root has parent -1."""
    n = len(parent)
    children = np.full((n, k), -1, np.int32)
    nodes = np.arange(1, n, dtype=np.int64)
    par = parent[1:].astype(np.int64)
    if len(nodes):
        # rank of each node among its siblings: position minus the position of the first sibling
        first = np.r_[True, par[1:] != par[:-1]]
        start = np.maximum.accumulate(np.where(first, np.arange(len(par)), 0))
        rank = np.arange(len(par)) - start
        if rank.max() >= k:
            raise VocabularyError(f"a node has more than k={k} children")
        children[par, rank] = nodes
    return children


@dataclass(frozen=True, eq=False)
class Vocabulary:
    """k: branching factor, levels: depth L; parent (n,) int32 (root -1), node_desc (n,32) uint8 (row 0
    unused), word_of_node (n,) int32, word_node (n_words,) int32 (leaf of each word), idf (n_words,)
    float64. Build with hetslam.vocab.train_vocabulary or hetslam.vocab.load_vocabulary."""

    k: int
    levels: int
    parent: np.ndarray
    node_desc: np.ndarray
    word_node: np.ndarray
    idf: np.ndarray

    def __post_init__(self) -> None:
        n = len(self.parent)
        if n < 2 or self.parent[0] != -1:
            raise VocabularyError(f"a vocabulary needs a root (parent -1) and at least one word, got {n} nodes")
        if self.node_desc.shape != (n, DESCRIPTOR_BYTES) or self.node_desc.dtype != np.uint8:
            raise VocabularyError(f"node_desc must be ({n},{DESCRIPTOR_BYTES}) uint8, got {self.node_desc.shape}")
        if np.any(self.parent[1:] < 0) or np.any(self.parent[1:] >= np.arange(1, n)) or np.any(np.diff(self.parent[1:]) < 0):
            raise VocabularyError("parent array is not in breadth-first order (each parent before its children, siblings together)")
        if self.idf.shape != self.word_node.shape:
            raise VocabularyError(f"idf {self.idf.shape} and word_node {self.word_node.shape} differ in length")
        children = children_from_parents(self.parent, self.k)
        depth = np.zeros(n, np.int32)  # by repeated parent lookup, at most L rounds
        cur = np.arange(n)
        for _ in range(self.levels + 1):
            up = cur > 0
            if not up.any():
                break
            depth += up
            cur = np.where(up, self.parent[np.maximum(cur, 0)], 0)
        if np.any(cur > 0):
            raise VocabularyError(f"the tree is deeper than its declared {self.levels} levels")
        leaves = np.flatnonzero(children[:, 0] < 0)
        leaves = leaves[leaves > 0]
        word_of_node = np.full(n, -1, np.int32)
        if not np.array_equal(np.sort(self.word_node), leaves):
            raise VocabularyError("word_node must list each leaf of the tree exactly once")
        word_of_node[self.word_node] = np.arange(len(self.word_node), dtype=np.int32)
        object.__setattr__(self, "children", children)
        object.__setattr__(self, "depth", depth)
        object.__setattr__(self, "word_of_node", word_of_node)

    @property
    def n_words(self) -> int:
        return len(self.word_node)

    @property
    def n_nodes(self) -> int:
        return len(self.parent)

    def descend(self, desc, levels_up: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(word ids (N,), direct-index node ids (N,)): the leaf each descriptor reaches and the node it
        passed at level L - levels_up (the root, 0, when that level is <= 0; its leaf when the leaf is
        shallower), as DBoW2 transform(feature, id, weight, &nid, levelsup). levels_up None: the
        direct index at level 2 as ORB-SLAM2's."""
        desc = check_descriptors(desc)
        if levels_up is None:
            levels_up = default_levels_up(self.levels)
        n = len(desc)
        node = np.zeros(n, np.int64)
        nid_level = self.levels - levels_up
        nid = np.zeros(n, np.int64)
        active = np.arange(n)
        level = 0
        # descriptors and node centres as 4 x uint64 words: one XOR + popcount per (descriptor, child)
        # pair over a broadcast (A, k, 4) block, without gathering a repeated copy of the descriptors
        d64 = np.ascontiguousarray(desc).view(np.uint64)
        node64 = np.ascontiguousarray(self.node_desc).view(np.uint64)
        big = np.iinfo(np.int32).max
        while len(active):
            level += 1
            cand = self.children[node[active]]  # (A, k)
            valid = cand >= 0
            bits = _popcount64(d64[active][:, None, :] ^ node64[np.where(valid, cand, 0)])  # (A, k, 4)
            d = bits[..., 0].astype(np.int32)
            d += bits[..., 1]
            d += bits[..., 2]
            d += bits[..., 3]
            d[~valid] = big
            best = cand[np.arange(len(active)), np.argmin(d, axis=1)]  # argmin: first minimum, as DBoW2
            node[active] = best
            if level == nid_level:
                nid[active] = best
            active = active[self.children[best, 0] >= 0]
        if nid_level > 0:
            shallow = self.depth[node] < nid_level  # a leaf above the direct-index level is its own node
            nid[shallow] = node[shallow]
        return self.word_of_node[node].astype(np.int64), nid

    def transform(self, desc, levels_up: int | None = None) -> tuple[dict[int, float], dict[int, list[int]]]:
        """(bow_vector, feature_vector) of one image's descriptors (N,32) uint8.

        bow_vector {word: weight}: TF-IDF, sum over the image's features of their word's idf, L1
        normalised (DBoW2 TF_IDF + L1 norm; the 1/N of tf cancels in the norm); words of idf 0 are left
        out. feature_vector {node at level L - levels_up: [feature indices, ascending]} (DBoW2
        FeatureVector, ORB-SLAM2's direct index), holding only features whose word has weight > 0.
        """
        words, nids = self.descend(desc, levels_up)
        return self.bow_from_words(words), _feature_vector(words, nids, self.idf)

    def bow_from_words(self, words: np.ndarray) -> dict[int, float]:
        if len(words) == 0:
            return {}
        w = self.idf[words]
        keep = w > 0
        ids, inv = np.unique(words[keep], return_inverse=True)
        acc = np.bincount(inv, weights=w[keep], minlength=len(ids))
        total = acc.sum()
        if total <= 0:
            return {}
        return dict(zip(ids.tolist(), (acc / total).tolist()))


def _feature_vector(words, nids, idf) -> dict[int, list[int]]:
    idx = np.flatnonzero(idf[words] > 0) if len(words) else np.zeros(0, np.int64)
    if len(idx) == 0:
        return {}
    order = idx[np.argsort(nids[idx], kind="stable")]
    keys, starts = np.unique(nids[order], return_index=True)
    groups = np.split(order, starts[1:])
    return {int(key): g.tolist() for key, g in zip(keys, groups)}
