"""New map points by triangulating a keyframe with its neighbours (LocalMapping::CreateNewMapPoints)."""

from __future__ import annotations

import numpy as np

from hetslam.camera import PinholeCamera
from hetslam.errors import DegenerateGeometryError
from hetslam.features.triangulation_search import search_for_triangulation
from hetslam.geometry import fundamental_from_poses, triangulate
from hetslam.map import IdAllocator, KeyFrame, Map, MapPoint
from hetslam.map.entities import KeypointsView

# ORB-SLAM2 triangulates against 20 neighbours in monocular mode. With the vocabulary-node search 20
# cost ~1.7x the time of 10 for ~9 % more points and the same KITTI accuracy (ATE 0.310 % vs 0.320 %,
# docs/architecture.md), so 10 stay, for local mapping's time budget.
N_NEIGHBOURS = 10
MAX_COS_PARALLAX = 0.9998
NN_RATIO = 0.6  # only without a vocabulary: candidates are then every keypoint in the band


def median_depth(kf: KeyFrame, the_map: Map) -> float:
    points = the_map.points
    pos = [p.pos for i in kf.tracked_points().tolist() if (p := points.get(i)) is not None]
    if not pos:
        return 0.0
    pos = np.array(pos)
    return float(np.median(pos @ kf.T_cw[2, :3] + kf.T_cw[2, 3]))


def direct_index_nodes(kf: KeyFrame, vocab) -> np.ndarray:
    """Each keypoint's node of the vocabulary's direct index (ORB-SLAM2's FeatureVector), -1 where its
    word has weight 0 (the FeatureVector leaves those out); computed once per keyframe and vocabulary."""
    cached = kf.__dict__.get("_direct_index")
    if cached is None or cached[0] != id(vocab):
        words, nodes = vocab.descend(kf.desc)
        cached = (id(vocab), np.where(vocab.idf[words] > 0, nodes, -1))
        kf.__dict__["_direct_index"] = cached
    return cached[1]


def create_new_points(the_map: Map, kf: KeyFrame, camera: PinholeCamera, point_ids: IdAllocator,
                      vocab=None) -> list[int]:
    """Triangulate free keypoints of kf against its best covisible keyframes; returns the new point ids.

    vocab: compare only keypoints under the same vocabulary node, as ORB-SLAM2 (no ratio test then);
    None: every keypoint in the epipolar band, with a 0.6 ratio test."""
    pyr = the_map.pyramid
    nodes1 = direct_index_nodes(kf, vocab) if vocab is not None else None
    K = camera.K
    created: list[int] = []
    for k2 in the_map.best_covisibles(kf.id, N_NEIGHBOURS):
        kf2 = the_map.keyframes[k2]
        baseline = np.linalg.norm(kf2.center - kf.center)
        depth2 = median_depth(kf2, the_map)
        if depth2 <= 0 or baseline / depth2 < 0.01:
            continue  # too little baseline for a useful point
        try:
            F12 = fundamental_from_poses(kf.T_cw, kf2.T_cw, K)
        except DegenerateGeometryError:
            continue
        ep = K @ (kf2.T_cw[:3, :3] @ kf.center + kf2.T_cw[:3, 3])
        if abs(ep[2]) < 1e-12:
            continue
        epipole = ep[:2] / ep[2]
        pairs = search_for_triangulation(KeypointsView(kf), KeypointsView(kf2), F12, epipole, pyr.level_sigma2,
                                         pyr.scale_factors, kf.point_ids < 0, kf2.point_ids < 0,
                                         nn_ratio=NN_RATIO if vocab is None else None, nodes1=nodes1,
                                         nodes2=direct_index_nodes(kf2, vocab) if vocab is not None else None)
        if len(pairs) == 0:
            continue
        i1, i2 = pairs[:, 0], pairs[:, 1]
        ok, X = _triangulate_checked(kf, kf2, i1, i2, camera, pyr)
        for a, b, x in zip(i1[ok], i2[ok], X[ok]):
            if kf.point_ids[a] >= 0 or kf2.point_ids[b] >= 0:
                continue
            pid = point_ids.next()
            the_map.add_point(MapPoint(pid, x, kf.desc[a].copy(), kf.id, kf.id))
            the_map.add_observation(pid, kf.id, int(a))
            the_map.add_observation(pid, kf2.id, int(b))
            created.append(pid)
    # descriptor and normal of the new points in one batch: nothing above reads them (median_depth
    # reads positions only), so the results are those of updating each point as it is created
    the_map.update_points(created)
    return created


def _triangulate_checked(kf1, kf2, i1, i2, camera, pyr):
    """Triangulate pairs and apply ORB-SLAM2's parallax, depth, reprojection and scale-consistency checks."""
    K, Kinv = camera.K, np.linalg.inv(camera.K)
    x1, x2 = kf1.uvu[i1], kf2.uvu[i2]
    R1w, R2w = kf1.T_cw[:3, :3], kf2.T_cw[:3, :3]
    ray1 = (np.column_stack([x1, np.ones(len(x1))]) @ Kinv.T) @ R1w
    ray2 = (np.column_stack([x2, np.ones(len(x2))]) @ Kinv.T) @ R2w
    cos_par = np.einsum("ij,ij->i", ray1, ray2) / (np.linalg.norm(ray1, axis=1) * np.linalg.norm(ray2, axis=1))
    ok = (cos_par > 0) & (cos_par < MAX_COS_PARALLAX)
    X = triangulate(K @ kf1.T_cw[:3], K @ kf2.T_cw[:3], x1, x2)
    ok &= np.all(np.isfinite(X), axis=1)
    X = np.where(np.isfinite(X), X, 0.0)
    for kf, x, idx in ((kf1, x1, i1), (kf2, x2, i2)):
        pc = X @ kf.T_cw[:3, :3].T + kf.T_cw[:3, 3]
        z = pc[:, 2]
        ok &= z > 0
        zs = np.where(z > 0, z, 1.0)
        u = camera.fx * pc[:, 0] / zs + camera.cx
        v = camera.fy * pc[:, 1] / zs + camera.cy
        err2 = (u - x[:, 0]) ** 2 + (v - x[:, 1]) ** 2
        ok &= err2 <= 5.991 * pyr.level_sigma2[kf.octave[idx]]
    d1 = np.linalg.norm(X - kf1.center, axis=1)
    d2 = np.linalg.norm(X - kf2.center, axis=1)
    ok &= (d1 > 0) & (d2 > 0)
    ratio_dist = d2 / np.maximum(d1, 1e-12)
    ratio_octave = pyr.scale_factors[kf1.octave[i1]] / pyr.scale_factors[kf2.octave[i2]]
    factor = 1.5 * pyr.scale_factor
    ok &= ~((ratio_dist * factor < ratio_octave) | (ratio_dist > ratio_octave * factor))
    return ok, X

