"""The vectorized quadtree against a literal port of ORB-SLAM2's DistributeOctTree (node list)."""

import math

import numpy as np
import pytest

from hetslam.features.quadtree import distribute_quadtree, distribute_quadtree_levels


def _divide(node, x, y):
    ul_x, ur_x, ul_y, bl_y, keys, path = node
    half_x = math.ceil((ur_x - ul_x) / 2)
    half_y = math.ceil((bl_y - ul_y) / 2)
    mx, my = ul_x + half_x, ul_y + half_y
    boxes = [(ul_x, mx, ul_y, my), (mx, ur_x, ul_y, my), (ul_x, mx, my, bl_y), (mx, ur_x, my, bl_y)]
    kids = [[], [], [], []]
    for k in keys:
        if x[k] < mx:
            kids[0 if y[k] < my else 2].append(k)
        else:
            kids[1 if y[k] < my else 3].append(k)
    return [(*boxes[c], kids[c], path + (c,)) for c in range(4) if kids[c]]


def reference_octtree(x, y, response, width, height, n_wanted):
    """Straight port of the C++ (nodes as tuples; ties in the last phase broken by path order)."""
    n_ini = max(int(math.floor(width / height + 0.5)), 1)
    h_x = width / n_ini
    nodes = [[int(h_x * i), int(h_x * (i + 1)), 0, height, [], (i,)] for i in range(n_ini)]
    for k in range(len(x)):
        nodes[min(int(x[k] / h_x), n_ini - 1)][4].append(k)
    nodes = [tuple(nd) for nd in nodes if nd[4]]
    while True:
        prev = len(nodes)
        new, to_expand = [], 0
        for nd in nodes:
            if len(nd[4]) == 1:
                new.append(nd)
                continue
            kids = _divide(nd, x, y)
            new.extend(kids)
            to_expand += sum(len(c[4]) > 1 for c in kids)
        nodes = new
        if len(nodes) >= n_wanted or len(nodes) == prev:
            break
        if len(nodes) + 3 * to_expand > n_wanted:
            cand = [nd for nd in nodes if len(nd[4]) > 1]
            done = False
            while not done:
                prev = len(nodes)
                cand.sort(key=lambda nd: (-len(nd[4]), nd[5]))
                next_cand = []
                for nd in cand:
                    kids = _divide(nd, x, y)
                    nodes.remove(nd)
                    nodes.extend(kids)
                    next_cand.extend(c for c in kids if len(c[4]) > 1)
                    if len(nodes) >= n_wanted:
                        break
                if len(nodes) >= n_wanted or len(nodes) == prev:
                    done = True
                cand = next_cand
            break
    return sorted(max(nd[4], key=lambda k: (response[k], -k)) for nd in nodes)


@pytest.mark.parametrize("seed, n, width, height, wanted", [
    (0, 3000, 1194, 338, 434), (1, 800, 990, 276, 362), (2, 300, 310, 71, 122),
    (3, 120, 500, 200, 300), (4, 2000, 400, 400, 50), (5, 50, 1194, 338, 434), (6, 5000, 1194, 338, 1000),
    (9, 1500, 2000, 300, 500), (10, 1500, 1500, 300, 200),  # 7 and 5 strips (strip codes 3, 4 xor to 3 bits)
])
def test_matches_literal_distribute_octtree(seed, n, width, height, wanted):
    rng = np.random.default_rng(seed)
    flat = rng.choice(width * height, size=n, replace=False)
    x, y = flat % width, flat // width
    # clustered corners too: half of them in a small patch
    if n > 100:
        m = min(n // 2, 600)
        pw, ph = min(60, width - 100), min(40, height - 20)
        patch = rng.choice(pw * ph, size=min(m, pw * ph // 2), replace=False)
        m = len(patch)
        x[:m], y[:m] = 100 + patch % pw, 20 + patch // pw
        _, keep = np.unique(y * width + x, return_index=True)
        x, y = x[np.sort(keep)], y[np.sort(keep)]
    response = rng.permutation(len(x)).astype(np.float64) + 0.5  # distinct, not integer
    got = np.sort(distribute_quadtree(x, y, response, width, height, wanted))
    assert got.tolist() == reference_octtree(x, y, response, width, height, wanted)


def test_counts_near_budget_and_strongest_kept():
    rng = np.random.default_rng(7)
    width, height = 1194, 338
    flat = rng.choice(width * height, size=6000, replace=False)
    x, y = flat % width, flat // width
    response = rng.integers(7, 120, len(x)).astype(np.float32)  # FAST-like integer scores, with ties
    keep = distribute_quadtree(x, y, response, width, height, 434)
    assert 434 <= len(keep) <= 434 + 3
    assert response[keep].mean() > response.mean() + 10
    counts, _, _ = np.histogram2d(x[keep], y[keep], bins=(8, 2), range=((0, width), (0, height)))
    assert counts.min() > 0.5 * counts.mean()


def test_integer_fast_path_equals_general_path():
    rng = np.random.default_rng(8)
    flat = rng.choice(300 * 100, size=200, replace=False)
    x, y = flat % 300, flat // 300
    response = rng.permutation(200).astype(np.float32)  # integers 0..199, all distinct
    a = np.sort(distribute_quadtree(x, y, response, 300, 100, 60))
    b = np.sort(distribute_quadtree(x, y, response + 0.25, 300, 100, 60))  # forces the lexsort path
    assert np.array_equal(a, b)


def test_fewer_corners_than_wanted_keeps_all_and_empty_input():
    x, y = np.array([5, 50, 100]), np.array([5, 20, 30])
    assert sorted(distribute_quadtree(x, y, np.ones(3), 200, 50, 10).tolist()) == [0, 1, 2]
    assert len(distribute_quadtree(np.zeros(0, int), np.zeros(0, int), np.zeros(0), 200, 50, 10)) == 0
    assert len(distribute_quadtree(x, y, np.ones(3), 200, 50, 0)) == 0


def test_all_levels_in_one_call_equal_one_call_per_level():
    """distribute_quadtree_levels: each level's kept corners and their order as distribute_quadtree
    gives them, whatever the input order; a level without budget, one with one corner, one empty."""
    rng = np.random.default_rng(11)
    sizes = [(1194, 338), (994, 281), (828, 234), (690, 195), (575, 162)]
    budgets = [434, 362, 0, 251, 209]
    counts = [3000, 1500, 400, 1, 0]
    parts, expect, start = [], [], 0
    for l, ((w, h), want, n) in enumerate(zip(sizes, budgets, counts)):
        flat = rng.choice(w * h, size=n, replace=False)
        x, y = flat % w, flat // w
        r = rng.integers(7, 120, n).astype(np.float32)  # FAST-like integer scores, with ties
        parts.append((np.full(n, l), x, y, r))
        expect.append(distribute_quadtree(x, y, r, w, h, want) + start)
        start += n
    level, x, y, r = (np.concatenate(c) for c in zip(*parts))
    expect = np.concatenate(expect)
    assert np.array_equal(distribute_quadtree_levels(level, x, y, r, sizes, budgets), expect)
    perm = rng.permutation(len(level))
    got = perm[distribute_quadtree_levels(level[perm], x[perm], y[perm], r[perm], sizes, budgets)]
    assert np.array_equal(np.sort(got), np.sort(expect))
    assert len(distribute_quadtree_levels(level[:0], x[:0], y[:0], r[:0], sizes, budgets)) == 0
