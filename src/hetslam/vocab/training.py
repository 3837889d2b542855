"""Vocabulary training: hierarchical k-majority clustering (DBoW2 HKmeansStep for binary descriptors)
and IDF word weights (DBoW2 setNodeWeights with TF_IDF).

k-majority is k-medians on bits: assign each descriptor to the nearest centre by Hamming distance,
then set each centre bit to the majority bit of its cluster (DBoW2 FORB::meanValue: a bit is set when
at least ceil(n/2) members have it). Centres are seeded as k-means++ (Arthur & Vassilvitskii 2007):
the first uniformly, each next with probability proportional to the squared distance to the nearest
chosen centre. A node holding at most k distinct descriptors gets one child per distinct descriptor,
and a child holding a single distinct descriptor is a leaf, as in DBoW2 (which keeps duplicates as
separate, unreachable twins; here they are merged). The tree is built breadth first.
"""

from __future__ import annotations

from collections import deque
from typing import Sequence

import numpy as np

from hetslam.vocab.errors import VocabularyError
from hetslam.vocab.tree import DESCRIPTOR_BYTES, Vocabulary, check_descriptors

_CHUNK = 16384


def hamming_to_centres(desc: np.ndarray, centres: np.ndarray) -> np.ndarray:
    """(N, C) int32 Hamming distances of N descriptors to C centres (both (.,32) uint8), chunked."""
    a = desc.view(np.uint64)
    b = centres.view(np.uint64)
    out = np.empty((len(a), len(b)), np.int32)
    for s in range(0, len(a), _CHUNK):
        x = a[s:s + _CHUNK, None, :] ^ b[None, :, :]
        out[s:s + _CHUNK] = np.bitwise_count(x).sum(axis=2, dtype=np.int32)
    return out


def majority_centres(bits: np.ndarray, labels: np.ndarray, n_clusters: int) -> np.ndarray:
    """(n_clusters, 32) uint8 centres from the members' unpacked bits (n, 256) uint8 and labels (n,) in
    [0, n_clusters), every cluster non-empty: a bit is set when at least ceil(n_c / 2) members of
    cluster c have it (DBoW2 FORB::meanValue)."""
    sizes = np.bincount(labels, minlength=n_clusters)
    # a boolean-mask sum per cluster: on this kind of machine several times faster than a one-hot
    # matrix product, np.add.reduceat or a cumulative sum over label-sorted rows
    counts = np.stack([bits[labels == c].sum(axis=0, dtype=np.int32) for c in range(n_clusters)])
    return np.packbits(counts >= ((sizes + 1) // 2)[:, None], axis=1)


def seed_kmeanspp(desc: np.ndarray, k: int, rng: np.random.Generator) -> np.ndarray:
    """Indices of up to k distinct seed descriptors (fewer when fewer distinct ones exist)."""
    chosen = [int(rng.integers(len(desc)))]
    d_min = hamming_to_centres(desc, desc[chosen]).ravel().astype(np.float64)
    while len(chosen) < k:
        w = d_min * d_min
        total = w.sum()
        if total <= 0:
            break  # every descriptor equals a chosen seed
        i = int(rng.choice(len(desc), p=w / total))
        chosen.append(i)
        d_min = np.minimum(d_min, hamming_to_centres(desc, desc[i:i + 1]).ravel())
    return np.asarray(chosen)


def kmajority(desc: np.ndarray, k: int, rng: np.random.Generator, max_iterations: int = 15
              ) -> tuple[np.ndarray, np.ndarray]:
    """(centres (C,32) uint8, labels (N,) int) with C <= k non-empty clusters of (N,32) descriptors;
    C < k only when fewer than k distinct descriptors exist."""
    if len(desc) <= k:
        distinct, inverse = np.unique(desc, axis=0, return_inverse=True)
        return distinct, inverse.reshape(-1)
    centres = desc[seed_kmeanspp(desc, k, rng)]
    bits = np.unpackbits(desc, axis=1)
    labels = None
    for _ in range(max_iterations):
        new = np.argmin(hamming_to_centres(desc, centres), axis=1)  # first nearest on ties
        if labels is not None and np.array_equal(new, labels):
            break
        labels, n_used = _compact(new, len(centres))  # drop clusters that lost every member
        centres = majority_centres(bits, labels, n_used)
    labels = np.argmin(hamming_to_centres(desc, centres), axis=1)
    sizes = np.bincount(labels, minlength=len(centres))
    labels, _ = _compact(labels, len(centres))
    return centres[sizes > 0], labels


def _compact(labels: np.ndarray, n: int) -> tuple[np.ndarray, int]:
    """Labels renumbered 0.. over the non-empty clusters (order kept), and their number."""
    used = np.bincount(labels, minlength=n) > 0
    remap = np.cumsum(used) - 1
    return remap[labels], int(used.sum())


def build_tree(desc: np.ndarray, k: int, levels: int, seed: int = 0, max_iterations: int = 15
               ) -> tuple[np.ndarray, np.ndarray]:
    """(parent (n,) int32, node_desc (n,32) uint8) of the hierarchical k-majority tree, breadth first."""
    rng = np.random.default_rng(seed)
    parent = [-1]
    node_desc = [np.zeros(DESCRIPTOR_BYTES, np.uint8)]
    queue = deque([(0, np.arange(len(desc)), 0)])  # (node, member rows, depth)
    while queue:
        node, rows, depth = queue.popleft()
        centres, labels = kmajority(desc[rows], k, rng, max_iterations)
        if len(centres) < 2 and node != 0:
            continue  # one distinct descriptor: the node is a leaf
        for c in range(len(centres)):
            child = len(parent)
            parent.append(node)
            node_desc.append(centres[c])
            members = rows[labels == c]
            if depth + 1 < levels and len(members) > 1:
                queue.append((child, members, depth + 1))
    return np.asarray(parent, np.int32), np.stack(node_desc)


def idf_weights(vocab_words_per_image: Sequence[np.ndarray], n_words: int) -> np.ndarray:
    """idf[w] = log(N / n_w), n_w the number of the N images holding word w; 0 where n_w = 0."""
    n_images = len(vocab_words_per_image)
    holders = np.zeros(n_words, np.int64)
    for words in vocab_words_per_image:
        holders[np.unique(words)] += 1
    with np.errstate(divide="ignore"):
        return np.where(holders > 0, np.log(n_images / np.maximum(holders, 1)), 0.0)


def train_vocabulary(descriptors_per_image: Sequence[np.ndarray], k: int = 10, levels: int = 5, seed: int = 0,
                     max_iterations: int = 15) -> Vocabulary:
    """A vocabulary of branching k and depth `levels` from the ORB descriptors of training images
    (a list of (Ni,32) uint8, one entry per image: the images count for the IDF weights)."""
    if not 2 <= k <= 64:
        raise VocabularyError(f"branching factor k must be in [2, 64], got {k}")
    if not 1 <= levels <= 12:
        raise VocabularyError(f"levels L must be in [1, 12], got {levels}")
    if max_iterations < 1:
        raise VocabularyError(f"max_iterations must be >= 1, got {max_iterations}")
    per_image = [check_descriptors(d, f"descriptors of training image {i}") for i, d in enumerate(descriptors_per_image)]
    if len(per_image) < 2:
        raise VocabularyError(f"training needs at least 2 images (IDF weights count images), got {len(per_image)}")
    desc = np.concatenate(per_image)
    if len(np.unique(desc, axis=0)) < 2:
        raise VocabularyError(f"training needs at least 2 distinct descriptors, got {len(desc)} descriptors")
    parent, node_desc = build_tree(desc, k, levels, seed, max_iterations)
    leaves = np.flatnonzero(np.bincount(parent[1:], minlength=len(parent)) == 0)
    word_node = leaves[leaves > 0].astype(np.int32)
    vocab = Vocabulary(k, levels, parent, node_desc, word_node, np.zeros(len(word_node)))
    idf = idf_weights([vocab.descend(d)[0] for d in per_image], vocab.n_words)
    return Vocabulary(k, levels, parent, node_desc, word_node, idf)
