"""Essential-graph optimization of a loop closure on GTSAM Similarity3 (ORB-SLAM2
Optimizer::OptimizeEssentialGraph) and the map-point correction that follows it.

Sim(3) values here are 4x4 float64 matrices [[s R, t], [0, 1]] acting as p -> s R p + t (ORB-SLAM2's
g2o::Sim3); a rigid T_cw is the Sim(3) with s = 1. Keyframe k's vertex is its S_kw (world -> camera),
held in GTSAM as X_k = S_wk = S_kw^-1 (camera -> world, as bundle.py holds T_wc), so that a
BetweenFactorSimilarity3(i, j) measures X_i^-1 X_j = S_iw S_wj = S_ji^-1, the relative Sim(3) of the
two keyframes, independent of the world frame. GTSAM's Similarity3(R, t, s) maps p -> s (R p + t),
so an ORB-SLAM2 (s, R, t) becomes Similarity3(R, t / s, s); the GTSAM 4.3 Python build has working
Similarity3, BetweenFactorSimilarity3 and NonlinearEqualitySimilarity3 (checked when this was written).

As in ORB-SLAM2: vertices start at the loop-corrected Sim(3) where one is given, else at the current
pose (scale 1); ordinary edges (spanning tree, earlier loop edges, strong covisibility) measure the
relative Sim(3) of the poses before correction, loop edges (the new connections of the loop) that of
the corrected starting values; every edge has identity information (times its weight); the fixed
keyframes (the loop keyframe) anchor the gauge; 20 Levenberg-Marquardt iterations. Corrected poses are
[R, t / s] (ORB-SLAM2: eigt *= 1/s).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Iterable, Mapping

import gtsam
import numpy as np

from hetslam.errors import OptimizationError

ESSENTIAL_GRAPH_ITERATIONS = 20
COVISIBILITY_EDGE_MIN_WEIGHT = 100  # ORB-SLAM2 adds covisibility edges of weight >= 100


def sim3_matrix(s: float, R: np.ndarray, t: np.ndarray) -> np.ndarray:
    S = np.eye(4)
    S[:3, :3] = s * np.asarray(R, np.float64)
    S[:3, 3] = np.asarray(t, np.float64).reshape(3)
    return S


def sim3_parts(S: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """(s, R, t) of a Sim(3) matrix (s from the cube root of det(sR))."""
    S = np.asarray(S, np.float64)
    s = float(np.cbrt(np.linalg.det(S[:3, :3])))
    return s, S[:3, :3] / s, S[:3, 3].copy()


def sim3_inverse(S: np.ndarray) -> np.ndarray:
    s, R, t = sim3_parts(S)
    return sim3_matrix(1.0 / s, R.T, -(R.T @ t) / s)


def sim3_to_pose(S: np.ndarray) -> np.ndarray:
    """The rigid T_cw of a world -> camera Sim(3): [R, t / s] (same camera centre)."""
    s, R, t = sim3_parts(S)
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = t / s
    return T


def _check_sim3(S, what: str) -> np.ndarray:
    S = np.asarray(S, np.float64)
    if S.shape != (4, 4) or not np.all(np.isfinite(S)):
        raise OptimizationError(f"optimize_essential_graph: {what} must be a finite 4x4 matrix, got shape {S.shape}")
    d = np.linalg.det(S[:3, :3])
    if not d > 0:
        raise OptimizationError(f"optimize_essential_graph: {what} is not a similarity (det(sR) = {d:.3g})")
    s = np.cbrt(d)
    R = S[:3, :3] / s
    if np.abs(R @ R.T - np.eye(3)).max() > 1e-6 or np.abs(S[3] - [0, 0, 0, 1]).max() > 1e-12:
        raise OptimizationError(f"optimize_essential_graph: {what} is not of the form [[sR, t], [0, 1]] with R a rotation")
    return S


def _to_gtsam(S: np.ndarray) -> gtsam.Similarity3:
    s, R, t = sim3_parts(S)
    return gtsam.Similarity3(gtsam.Rot3(R), t / s, s)


def _from_gtsam(X: gtsam.Similarity3) -> np.ndarray:
    s = X.scale()
    return sim3_matrix(s, X.rotation().matrix(), s * np.asarray(X.translation()))


@dataclass(frozen=True)
class EssentialGraphResult:
    """poses {kf: T_cw} corrected rigid poses; sim3 {kf: S_cw} corrected Sim(3); scales {kf: s};
    initial {kf: S_cw} the starting values (the `before` of correct_points); initial_error /
    final_error: the graph's total squared error (GTSAM's 2 x error) before and after."""

    poses: dict
    sim3: dict
    scales: dict
    initial: dict
    initial_error: float
    final_error: float


def _edge(e, what: str):
    if len(e) == 2:
        (i, j), S, w = e, None, 1.0
    elif len(e) == 3:
        (i, j, S), w = e, 1.0
    elif len(e) == 4:
        i, j, S, w = e
    else:
        raise OptimizationError(f"optimize_essential_graph: {what} {e!r} must be (i, j), (i, j, S_ji) or (i, j, S_ji, weight)")
    if not w > 0:
        raise OptimizationError(f"optimize_essential_graph: {what} ({i}, {j}) has weight {w}; weights must be positive")
    return int(i), int(j), S, float(w)


def optimize_essential_graph(poses: Mapping[int, np.ndarray], edges: Iterable, fixed: Iterable[int],
                             corrected: Mapping[int, np.ndarray] | None = None, loop_edges: Iterable = (),
                             iterations: int = ESSENTIAL_GRAPH_ITERATIONS) -> EssentialGraphResult:
    """Optimize every keyframe's Sim(3) over the essential graph.

    poses {kf: T_cw (or S_cw)} before the loop correction, every keyframe of the graph; corrected
    {kf: S_cw} the Sim(3) of the keyframes corrected around the current keyframe (ORB-SLAM2
    CorrectedSim3); fixed: keyframes held at their starting value (ORB-SLAM2: the loop keyframe).
    edges / loop_edges: (i, j), (i, j, S_ji) or (i, j, S_ji, weight), S_ji the relative Sim(3) taking
    camera i to camera j (S_jw S_wi); without S_ji an edge measures the poses before correction and a
    loop edge the corrected starting values. Duplicate pairs are the caller's choice (see
    essential_graph_edges).
    """
    if not poses:
        raise OptimizationError("optimize_essential_graph: no keyframe poses given")
    corrected = {} if corrected is None else dict(corrected)
    before = {int(k): _check_sim3(T, f"pose of keyframe {k}") for k, T in poses.items()}
    unknown = set(corrected) - set(before)
    if unknown:
        raise OptimizationError(f"optimize_essential_graph: corrected keyframes {sorted(unknown)[:5]} are not among the poses")
    start = {k: _check_sim3(corrected[k], f"corrected Sim3 of keyframe {k}") if k in corrected else before[k]
             for k in before}
    fixed = {int(k) for k in fixed}
    if not fixed:
        raise OptimizationError("optimize_essential_graph: no keyframe is fixed; the graph needs one for its gauge")
    if fixed - set(before):
        raise OptimizationError(f"optimize_essential_graph: fixed keyframes {sorted(fixed - set(before))[:5]} are not among the poses")
    if iterations < 1:
        raise OptimizationError(f"optimize_essential_graph: iterations must be >= 1, got {iterations}")

    graph = gtsam.NonlinearFactorGraph()
    values = gtsam.Values()
    for k, S in start.items():
        X = _to_gtsam(sim3_inverse(S))
        values.insert(k, X)
        if k in fixed:
            graph.add(gtsam.NonlinearEqualitySimilarity3(k, X))
    n_edges = 0
    for kind, edge_list, reference in (("edge", edges, before), ("loop edge", loop_edges, start)):
        for e in edge_list:
            i, j, S_ji, w = _edge(e, kind)
            if i not in before or j not in before:
                raise OptimizationError(f"optimize_essential_graph: {kind} ({i}, {j}) refers to a keyframe without a pose")
            if i == j:
                raise OptimizationError(f"optimize_essential_graph: {kind} ({i}, {j}) joins a keyframe to itself")
            if S_ji is None:
                S_ji = reference[j] @ sim3_inverse(reference[i])
            else:
                S_ji = _check_sim3(S_ji, f"measurement of {kind} ({i}, {j})")
            noise = gtsam.noiseModel.Isotropic.Sigma(7, 1.0 / np.sqrt(w))
            graph.add(gtsam.BetweenFactorSimilarity3(i, j, _to_gtsam(sim3_inverse(S_ji)), noise))
            n_edges += 1
    if n_edges == 0:
        raise OptimizationError("optimize_essential_graph: no edges; nothing constrains the keyframes")

    params = gtsam.LevenbergMarquardtParams()
    params.setMaxIterations(int(iterations))
    initial_error = 2.0 * graph.error(values)
    result = gtsam.LevenbergMarquardtOptimizer(graph, values, params).optimize()
    final_error = 2.0 * graph.error(result)
    sim3 = {k: sim3_inverse(_from_gtsam(result.atSimilarity3(k))) for k in before}
    return EssentialGraphResult(
        poses={k: sim3_to_pose(S) for k, S in sim3.items()},
        sim3=sim3,
        scales={k: sim3_parts(S)[0] for k, S in sim3.items()},
        initial=start,
        initial_error=float(initial_error),
        final_error=float(final_error),
    )


def essential_graph_edges(parents: Mapping[int, int | None], covisibility: Mapping[int, Mapping[int, int]] = {},
                          loop_edges: Iterable[tuple[int, int]] = (), skip: Iterable[tuple[int, int]] = (),
                          min_weight: int = COVISIBILITY_EDGE_MIN_WEIGHT) -> list[tuple[int, int]]:
    """The ordinary edges of ORB-SLAM2's essential graph, each unordered pair once: the spanning tree
    (kf, parent), earlier loop edges, and covisibility links of weight >= min_weight; pairs in `skip`
    (the new loop connections, passed as loop_edges of optimize_essential_graph) are left out."""
    seen = {frozenset(p) for p in skip}
    out: list[tuple[int, int]] = []

    def add(i, j):
        key = frozenset((i, j))
        if i != j and key not in seen:
            seen.add(key)
            out.append((i, j))

    for kf, parent in parents.items():
        if parent is not None and parent >= 0:
            add(kf, parent)
    for i, j in loop_edges:
        add(i, j)
    for i, links in covisibility.items():
        for j, w in links.items():
            if w >= min_weight:
                add(i, j)
    return out


def correct_points(points_w: np.ndarray, ref_kf: np.ndarray, before: Mapping[int, np.ndarray],
                   after: Mapping[int, np.ndarray]) -> np.ndarray:
    """Move each map point with its reference keyframe (ORB-SLAM2, end of OptimizeEssentialGraph):
    x' = S_wr(after) S_rw(before) x, with before/after {kf: S_cw} (e.g. result.initial, result.sim3).
    points_w (M,3), ref_kf (M,) int -> (M,3)."""
    P = np.asarray(points_w, np.float64)
    ref = np.asarray(ref_kf).reshape(-1)
    if P.ndim != 2 or P.shape[1] != 3 or ref.shape != (len(P),):
        raise OptimizationError(f"correct_points: need points (M,3) and ref_kf (M,), got {P.shape} and {ref.shape}")
    out = np.empty_like(P)
    for r in np.unique(ref):
        if r not in before or r not in after:
            raise OptimizationError(f"correct_points: reference keyframe {r} has no before/after Sim3")
        M = sim3_inverse(np.asarray(after[r], np.float64)) @ np.asarray(before[r], np.float64)
        sel = ref == r
        out[sel] = P[sel] @ M[:3, :3].T + M[:3, 3]
    return out
