"""ORB-SLAM2's ORBextractor::DistributeOctTree, vectorized.

ORB-SLAM2 keeps a list of nodes (boxes): it starts with vertical strips about as wide as the region is
high, splits every node holding more than one corner into four (ExtractorNode::DivideNode, halves
rounded up), drops empty children, and repeats until there are at least as many nodes as wanted
features; when one more full round would overshoot, it splits the most populated nodes first and
stops as soon as the count is reached. Then it keeps the corner with the highest response per node.

Every node a corner passes through is fixed by the corner's position alone, so we compute each corner's
path down the tree once (two bits per depth) and sort corners by path: the nodes at depth r are then
runs of equal path prefixes, and how many nodes ORB-SLAM2 would hold after any round follows from the
depth at which neighbouring corners part ways. No node list is ever built.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np


@lru_cache(maxsize=64)
def _path_tables(width: int, height: int) -> tuple[np.ndarray, np.ndarray, int]:
    """Lookup tables for the quadtree path of a corner at (x, y): code = x_part[x] + y_part[y], where
    code = strip * 4**depth + the path (at each level 1 if right half, +2 if lower half; top level in
    the most significant bits). The x and y splits are independent, so a table per axis suffices."""
    n_ini = max(int(np.floor(width / height + 0.5)), 1)  # round(), as ORB-SLAM2
    h_x = width / n_ini
    depth = int(np.ceil(np.log2(max(h_x, height, 2)))) + 1  # every box is 1 px wide by then

    def halving(v, lo, hi):
        part = np.zeros_like(v)
        for _ in range(depth):
            mid = lo + (hi - lo + 1) // 2  # the first half gets ceil(size/2), as DivideNode
            upper = v >= mid
            part = part * 4 + upper
            lo = np.where(upper, mid, lo)
            hi = np.where(upper, hi, mid)
        return part

    xs = np.arange(width, dtype=np.int64)
    strip = np.minimum((xs / h_x).astype(np.int64), n_ini - 1)  # ORB-SLAM2: vpIniNodes[kp.pt.x / hX]
    x_part = halving(xs, (h_x * strip).astype(np.int64), (h_x * (strip + 1)).astype(np.int64))
    x_part += strip * 4**depth
    ys = np.arange(height, dtype=np.int64)
    y_part = 2 * halving(ys, np.zeros_like(ys), np.full_like(ys, height))
    x_part.setflags(write=False)
    y_part.setflags(write=False)
    return x_part, y_part, depth


@lru_cache(maxsize=16)
def _level_tables(sizes: tuple[tuple[int, int], ...]):
    """_path_tables of every level laid end to end (x tables, their offsets, y tables, offsets),
    each level's depth, and the bit at which the level goes above the path code in one sort key
    (codes are < n_ini * 4**depth)."""
    tables = [_path_tables(w, h) for w, h in sizes]
    depths = np.array([t[2] for t in tables], np.int64)
    shift = max(((w // max(h, 1) + 1) * 4 ** int(t[2])).bit_length() for (w, h), t in zip(sizes, tables))
    x_off = np.concatenate(([0], np.cumsum([len(t[0]) for t in tables]))).astype(np.int64)
    y_off = np.concatenate(([0], np.cumsum([len(t[1]) for t in tables]))).astype(np.int64)
    out = (np.concatenate([t[0] for t in tables]), x_off, np.concatenate([t[1] for t in tables]), y_off, depths, shift)
    for a in out[:5]:
        a.setflags(write=False)
    return out


def _runs(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """[start, stop) of the runs of True in a 1-D bool array."""
    edges = np.diff(np.concatenate(([0], mask.view(np.int8), [0])))
    return np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)


def distribute_quadtree(x: np.ndarray, y: np.ndarray, response: np.ndarray, width: int, height: int,
                        n_wanted: int) -> np.ndarray:
    """Indices of the corners to keep: one per final quadtree node, the one with the highest response.

    x, y: integer corner positions in [0,width) x [0,height), all distinct. The result may hold a few
    more than n_wanted (ORB-SLAM2 stops splitting once it has n_wanted nodes) or fewer when there are
    not enough corners."""
    x = np.asarray(x, np.int64)
    return distribute_quadtree_levels(np.zeros(len(x), np.int64), x, y, response, [(int(width), int(height))], [n_wanted])


def distribute_quadtree_levels(level: np.ndarray, x: np.ndarray, y: np.ndarray, response: np.ndarray,
                               sizes, n_wanted) -> np.ndarray:
    """distribute_quadtree of every pyramid level in one pass: corner i lies on level[i], whose
    region is sizes[level] = (width, height) and whose budget is n_wanted[level]. Returns the kept
    indices level by level (each level's in the order distribute_quadtree gives them).

    Why one pass: the per-corner work (path codes, the sort, where neighbours part, the strongest
    corner per node) is the same array code for all levels at once, with level boundaries acting as
    boundaries between strips; only ORB-SLAM2's round loop (a few scalar tests per depth, and the
    biggest-first splitting of the last round) runs per level, on that level's slice."""
    n_wanted = np.asarray(n_wanted, np.int64)
    level = np.asarray(level, np.int64)
    n = len(level)
    if n == 0:
        return np.zeros(0, np.int64)
    x_all, x_off, y_all, y_off, depths, shift = _level_tables(tuple((int(w), int(h)) for w, h in sizes))
    code = x_all[x_off[level] + np.asarray(x, np.int64)] + y_all[y_off[level] + np.asarray(y, np.int64)]
    code += level << shift
    response = np.asarray(response, np.float64)
    order = np.argsort(code)  # corners by level, then path: every node is a run (codes are distinct: any sort)
    code = code[order]
    lv = level[order]
    bounds = np.searchsorted(lv, np.arange(len(sizes) + 1))
    # shared[i]: deepest depth at which sorted corners i and i+1 are still in one node (-1: two
    # strips or two levels).
    diff = code[1:] ^ code[:-1]
    bits = np.frexp(diff.astype(np.float64))[1]  # bit length of the xor (exact, codes are < 2**53)
    d = depths[lv[:-1]]
    shared = np.maximum(np.where(diff == 0, d, d - (bits + 1) // 2), -1)
    cross = lv[1:] != lv[:-1]
    shared[cross] = -1

    # Over all depths r at once, per level: nodes[l, r] = number of nodes at depth r; multi[l, r] = how
    # many of them hold more than one corner (runs of shared >= r, counted at the corner where each
    # run starts).
    width = int(depths.max()) + 2
    n_lv = len(sizes)
    inside = ~cross
    pair_lv = lv[:-1]
    nodes = 1 + np.cumsum(np.bincount(pair_lv[inside] * width + shared[inside] + 1, minlength=n_lv * width)
                          .reshape(n_lv, width), axis=1)  # fmt: skip
    prev = np.concatenate(([-1], shared[:-1]))
    lo, hi = prev + 1, shared + 1  # a run of shared >= r starts at i for r in [lo, hi)
    run_start = lo < hi
    base = pair_lv[run_start] * width
    multi = np.cumsum((np.bincount(base + lo[run_start], minlength=n_lv * width)
                       - np.bincount(base + hi[run_start], minlength=n_lv * width)).reshape(n_lv, width), axis=1)  # fmt: skip

    final_depth = np.zeros(n, np.int64)  # per sorted corner: depth of the node it ends in
    for l in range(n_lv):
        a, b = int(bounds[l]), int(bounds[l + 1])
        if b - a > 1 and n_wanted[l] > 0:
            _final_depths(shared[a : b - 1], nodes[l].tolist(), multi[l].tolist(), int(n_wanted[l]), final_depth[a:b])

    # Node boundaries between neighbours in path order, then the strongest corner of every node
    # (the first one on ties, as ORB-SLAM2's strict '>').
    first = np.ones(n, bool)
    first[1:] = shared < np.minimum(final_depth[1:], final_depth[:-1])
    r_sorted = response[order]
    if r_sorted.min() >= 0 and r_sorted.max() < 256 and np.array_equal(r_sorted, np.floor(r_sorted)):
        # FAST scores are small integers: per node the largest (score, -position) in one reduction
        idx = np.arange(n, dtype=np.int64)
        key = r_sorted.astype(np.int64) * n + (n - 1 - idx)
        best = n - 1 - np.maximum.reduceat(key, np.flatnonzero(first)) % n
    else:
        node = np.cumsum(first) - 1
        best = np.lexsort((-r_sorted, node))
        head = np.ones(n, bool)
        head[1:] = node[best][1:] != node[best][:-1]
        best = best[head]
    if (n_wanted <= 0).any():  # a level without budget keeps nothing
        best = best[n_wanted[lv[best]] > 0]
    return order[best]


def _final_depths(shared: np.ndarray, nodes: list, multi: list, n_wanted: int, final_depth: np.ndarray) -> None:
    """ORB-SLAM2's rounds for one level: writes into final_depth (its n corners, in path order) the
    depth of the node each corner ends in. shared: the level's n - 1 neighbour depths; nodes, multi:
    node counts per depth, all and with more than one corner."""
    n = len(final_depth)

    def groups(r: int) -> tuple[np.ndarray, np.ndarray]:
        """Nodes at depth r with more than one corner, as [start, stop) into the sorted corners."""
        start, stop = _runs(shared >= r)
        return start, stop + 1

    r = 0
    while multi[r] > 0:
        r += 1
        final_depth[:] = r
        n_now = int(nodes[r])
        if n_now >= n_wanted or n_now == nodes[r - 1]:
            break
        if n_now + 3 * int(multi[r]) > n_wanted:
            # Split the most populated nodes first (ORB-SLAM2 sorts them by size) until enough.
            start, stop = groups(r)
            while len(start):
                pick = np.argsort(start - stop, kind="stable")  # biggest first
                start, stop = start[pick], stop[pick]
                splits = np.concatenate(([0], np.cumsum(shared == r)))
                gain = splits[stop - 1] - splits[start]  # children - 1 per node
                total = n_now + np.cumsum(gain)
                reached = np.flatnonzero(total >= n_wanted)
                k = reached[0] + 1 if len(reached) else len(start)
                inside = np.cumsum(np.bincount(start[:k], minlength=n + 1) - np.bincount(stop[:k], minlength=n + 1))
                final_depth[inside[:n] > 0] = r + 1
                if len(reached) or total[-1] == n_now:
                    break
                n_now = int(total[-1])
                r += 1
                start, stop = groups(r)
            break
