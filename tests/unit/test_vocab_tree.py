"""Vocabulary tree: k-majority clustering, tree structure, vectorized descent against a per-descriptor
reference, TF-IDF bags of words, direct index, L1 score."""

import numpy as np
import pytest

from hetslam.vocab import Vocabulary, VocabularyError, kmajority, l1_score, train_vocabulary
from hetslam.vocab.training import majority_centres


def clustered_descriptors(rng, n_clusters=12, per=60, flips=12):
    """Descriptors around random centres, each with `flips` random bits flipped (ground-truth labels)."""
    centres = rng.integers(0, 256, (n_clusters, 32), dtype=np.uint8)
    bits = np.unpackbits(np.repeat(centres, per, axis=0), axis=1)
    for row in bits:
        row[rng.choice(256, flips, replace=False)] ^= 1
    return np.packbits(bits, axis=1), np.repeat(np.arange(n_clusters), per), centres


def images_of(desc, n_images, rng):
    order = rng.permutation(len(desc))
    return [desc[part] for part in np.array_split(order, n_images)]


def reference_descend(vocab, d):
    """DBoW2 transform for one descriptor: nearest child by Hamming distance, first on ties."""
    node, path = 0, [0]
    while vocab.children[node, 0] >= 0:
        kids = [c for c in vocab.children[node] if c >= 0]
        dist = [int(np.unpackbits(d ^ vocab.node_desc[c]).sum()) for c in kids]
        node = kids[int(np.argmin(dist))]
        path.append(node)
    return node, path


def test_kmajority_recovers_planted_clusters():
    rng = np.random.default_rng(0)
    desc, labels, centres = clustered_descriptors(rng, n_clusters=5, per=80, flips=10)
    found, assign = kmajority(desc, 5, np.random.default_rng(1))
    assert len(found) == 5
    # every found cluster is one planted cluster, and the majority centre is the planted centre
    for c in range(5):
        members = labels[assign == c]
        assert len(np.unique(members)) == 1
        planted = centres[members[0]]
        assert np.unpackbits(found[c] ^ planted).sum() <= 2


def test_majority_rule_sets_bit_at_half_or_more():
    bits = np.zeros((4, 256), np.uint8)
    bits[:2, 0] = 1   # 2 of 4: set (ceil(4/2) = 2, DBoW2 FORB::meanValue)
    bits[:1, 1] = 1   # 1 of 4: not set
    c = majority_centres(bits, np.zeros(4, np.int64), 1)
    out = np.unpackbits(c[0])
    assert out[0] == 1 and out[1] == 0 and out[2:].sum() == 0


def test_tree_structure_and_descent_match_reference():
    rng = np.random.default_rng(2)
    desc, _, _ = clustered_descriptors(rng, n_clusters=30, per=40, flips=30)
    vocab = train_vocabulary(images_of(desc, 20, rng), k=4, levels=4, seed=3)
    assert vocab.depth.max() <= 4 and vocab.children.shape[1] == 4
    assert np.all(vocab.parent[1:] < np.arange(1, vocab.n_nodes))
    assert np.all(vocab.children[vocab.word_node, 0] < 0)  # words are leaves
    queries = rng.integers(0, 256, (50, 32), dtype=np.uint8)
    queries = np.vstack([queries, desc[::37]])
    words, nids = vocab.descend(queries, levels_up=2)
    for q, w, nid in zip(queries, words, nids):
        leaf, path = reference_descend(vocab, q)
        assert vocab.word_of_node[leaf] == w
        assert nid == (path[2] if len(path) > 2 else leaf)


def test_transform_is_l1_normalised_tf_idf():
    rng = np.random.default_rng(4)
    desc, _, _ = clustered_descriptors(rng)
    imgs = images_of(desc, 10, rng)
    vocab = train_vocabulary(imgs, k=6, levels=3)
    bow, fv = vocab.transform(imgs[0])
    assert abs(sum(bow.values()) - 1.0) < 1e-12
    words, nids = vocab.descend(imgs[0])
    raw = {}
    for w in words:
        if vocab.idf[w] > 0:
            raw[int(w)] = raw.get(int(w), 0.0) + vocab.idf[w]
    total = sum(raw.values())
    assert bow.keys() == raw.keys()
    assert all(abs(bow[w] - raw[w] / total) < 1e-12 for w in raw)
    # the direct index files every weighted feature once, under the node it passed
    listed = sorted(i for idx in fv.values() for i in idx)
    assert listed == sorted(np.flatnonzero(vocab.idf[words] > 0).tolist())
    for node, idx in fv.items():
        assert np.all(nids[idx] == node)


def test_idf_counts_images():
    # a word held by every training image has idf log(1) = 0 and is left out of bags of words
    rng = np.random.default_rng(5)
    common = rng.integers(0, 256, (1, 32), dtype=np.uint8)
    others = rng.integers(0, 256, (40, 32), dtype=np.uint8)
    imgs = [np.vstack([common, others[i * 10:(i + 1) * 10]]) for i in range(4)]
    vocab = train_vocabulary(imgs, k=8, levels=3)
    w_common = vocab.descend(common)[0][0]
    assert vocab.idf[w_common] == 0.0
    assert w_common not in vocab.transform(imgs[0])[0]
    w_single = vocab.descend(others[:1])[0][0]
    assert vocab.idf[w_single] == pytest.approx(np.log(4.0))


def test_l1_score_matches_dense_formula():
    rng = np.random.default_rng(6)
    for _ in range(20):
        a = {int(w): float(x) for w, x in zip(rng.choice(50, 15, replace=False), rng.random(15))}
        b = {int(w): float(x) for w, x in zip(rng.choice(50, 20, replace=False), rng.random(20))}
        sa, sb = sum(a.values()), sum(b.values())
        a = {w: x / sa for w, x in a.items()}
        b = {w: x / sb for w, x in b.items()}
        va, vb = np.zeros(50), np.zeros(50)
        va[list(a)] = list(a.values())
        vb[list(b)] = list(b.values())
        expected = 1 - 0.5 * np.abs(va - vb).sum()
        assert l1_score(a, b) == pytest.approx(expected, abs=1e-12)
        assert l1_score(b, a) == pytest.approx(expected, abs=1e-12)
    assert l1_score(a, a) == pytest.approx(1.0)
    assert l1_score({1: 1.0}, {2: 1.0}) == 0.0


@pytest.mark.parametrize("kwargs, match", [
    (dict(k=1), "branching factor"), (dict(levels=0), "levels"), (dict(max_iterations=0), "max_iterations"),
])
def test_bad_training_parameters(kwargs, match):
    rng = np.random.default_rng(7)
    imgs = [rng.integers(0, 256, (20, 32), dtype=np.uint8) for _ in range(3)]
    with pytest.raises(VocabularyError, match=match):
        train_vocabulary(imgs, **kwargs)


def test_bad_descriptors():
    rng = np.random.default_rng(8)
    with pytest.raises(VocabularyError, match="at least 2 images"):
        train_vocabulary([rng.integers(0, 256, (20, 32), dtype=np.uint8)])
    with pytest.raises(VocabularyError, match="training image 1"):
        train_vocabulary([np.zeros((3, 32), np.uint8), np.zeros((3, 16), np.uint8)])
    with pytest.raises(VocabularyError, match="distinct"):
        train_vocabulary([np.zeros((3, 32), np.uint8), np.zeros((3, 32), np.uint8)])
    vocab = train_vocabulary([rng.integers(0, 256, (30, 32), dtype=np.uint8) for _ in range(3)], k=4, levels=2)
    with pytest.raises(VocabularyError, match="uint8"):
        vocab.transform(np.zeros((3, 32), np.float32))
    assert vocab.transform(np.zeros((0, 32), np.uint8)) == ({}, {})


def test_inconsistent_tree_is_rejected():
    with pytest.raises(VocabularyError, match="breadth-first"):
        Vocabulary(2, 2, np.array([-1, 0, 2], np.int32), np.zeros((3, 32), np.uint8), np.array([1, 2], np.int32),
                   np.ones(2))
    with pytest.raises(VocabularyError, match="each leaf"):
        Vocabulary(2, 2, np.array([-1, 0, 0], np.int32), np.zeros((3, 32), np.uint8), np.array([1], np.int32),
                   np.ones(1))
