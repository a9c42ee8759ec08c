"""The baseline a user of OpenPCDet would run on a CPU: numpy pre-processing, the eager
PyTorch network, numpy decode and a plain Python NMS (OpenCV's rotated-rectangle
intersection per pair). Same weights and the same formulas as the runtime, so the two
give the same boxes; only the machinery differs.
"""

from __future__ import annotations

import math
import time

import cv2
import numpy as np

from agopp.runtime.arrays import DepthFrame
from agopp.runtime.config import ModelConfig
from agopp.runtime.geometry.anchors import anchor_grid, decode_boxes, heading_from_bin
from agopp.runtime.geometry.frames import A_RECT_FROM_VEHICLE, R_tilt
from agopp.runtime.post import pothole_gate as gate
from agopp.runtime.post.pothole_heights import MAX_STEP_M, MIN_DEPTH_M, MIN_INSIDE_POINTS, MIN_RING_POINTS, pothole_label

STAGES = ("backproject", "pillarize", "network", "decode", "nms", "box_fusion", "pothole_heights")


def numpy_backproject(frame: DepthFrame, cfg: ModelConfig) -> np.ndarray:
    """The grid's points at grid.pixel_stride, or at the first coarser stride whose points fit
    grid.max_points (as runtime.backproject_within_capacity)."""
    stride = cfg.grid.pixel_stride
    while True:
        points = _numpy_backproject_at(frame, cfg, stride)
        if len(points) <= cfg.grid.max_points:
            return points
        stride += 1


def _numpy_backproject_at(frame: DepthFrame, cfg: ModelConfig, stride: int) -> np.ndarray:
    sampled = frame.depth[::stride, ::stride]
    v, u = np.nonzero(sampled)
    z = sampled[v, u].astype(np.float64) * frame.depth_scale
    v, u = v * stride, u * stride
    i = frame.intrinsics
    optical = np.stack([z * (u - i.cx) / i.fx, z * (v - i.cy) / i.fy, z], axis=1)
    pts = optical @ (A_RECT_FROM_VEHICLE.T @ R_tilt(frame.mount).T).T + [0.0, 0.0, frame.mount.height_m]
    if frame.image is not None and cfg.network.use_intensity:
        grey = cv2.cvtColor(frame.image, cv2.COLOR_BGR2GRAY)[v, u] / 255.0
    else:
        grey = np.zeros(len(pts))
    g = cfg.grid
    keep = ((pts[:, 0] >= g.x_range_m[0]) & (pts[:, 0] < g.x_range_m[1]) & (pts[:, 1] >= g.y_range_m[0])
            & (pts[:, 1] < g.y_range_m[1]) & (pts[:, 2] >= g.z_range_m[0]) & (pts[:, 2] < g.z_range_m[1]))
    return np.column_stack([pts[keep], grey[keep]]).astype(np.float32)


def numpy_pillarize(points: np.ndarray, cfg: ModelConfig):
    """Pillars in first-point order, the first M points of each, as runtime.pillarize."""
    g = cfg.grid
    ny, nx = g.shape
    s = g.pillar_size_m
    ix = np.minimum(np.floor((points[:, 0].astype(np.float64) - g.x_range_m[0]) / s).astype(np.int64), nx - 1)
    iy = np.minimum(np.floor((points[:, 1].astype(np.float64) - g.y_range_m[0]) / s).astype(np.int64), ny - 1)
    cell = iy * nx + ix
    _, first, inverse = np.unique(cell, return_index=True, return_inverse=True)
    order_of_pillar = np.argsort(np.argsort(first, kind="stable"), kind="stable")  # rank by first point
    pillar = order_of_pillar[inverse]
    keep_pillar = pillar < g.max_pillars
    # rank of each point within its pillar, in input order
    sort = np.argsort(pillar, kind="stable")
    counts = np.bincount(pillar, minlength=pillar.max() + 1 if len(pillar) else 0)
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    rank = np.empty(len(pillar), np.int64)
    rank[sort] = np.arange(len(pillar)) - np.repeat(starts, counts)
    keep = keep_pillar & (rank < g.max_points_per_pillar)
    P = min(len(first), g.max_pillars)
    M, F = g.max_points_per_pillar, cfg.network.n_point_features
    raw = np.zeros((P, M, 4), np.float32)
    raw[pillar[keep], rank[keep]] = points[keep]
    n_points = np.minimum(counts[:P], M).astype(np.int32)
    cells = np.zeros((P, 2), np.int32)
    cells[pillar[keep], 0] = iy[keep]
    cells[pillar[keep], 1] = ix[keep]
    is_real = np.arange(M)[None, :] < n_points[:, None]
    mean = raw[:, :, :3].sum(1) / np.maximum(n_points, 1)[:, None]
    feats = np.zeros((P, M, F), np.float32)
    feats[:, :, :4] = raw
    feats[:, :, 4:7] = raw[:, :, :3] - mean[:, None, :]
    feats[:, :, 7] = raw[:, :, 0] - (g.x_range_m[0] + (cells[:, 1:2] + 0.5) * s)
    feats[:, :, 8] = raw[:, :, 1] - (g.y_range_m[0] + (cells[:, 0:1] + 0.5) * s)
    if F == 10:
        feats[:, :, 9] = raw[:, :, 2] - (g.z_range_m[0] + g.z_range_m[1]) / 2
    feats *= is_real[:, :, None]
    return feats, cells, n_points


def torch_network(model, cfg: ModelConfig, feats, cells, n_points):
    import torch

    ny, nx = cfg.grid.shape
    with torch.no_grad():
        vectors = model.pillar_net(torch.from_numpy(feats), torch.from_numpy(n_points))
        pseudo = torch.zeros(1, cfg.network.pfn_channels, ny, nx)
        c = torch.from_numpy(cells.astype(np.int64))
        pseudo[0, :, c[:, 0], c[:, 1]] = vectors.T
        maps = model.backbone_head(pseudo)
    return [m.numpy() for m in maps]


def numpy_decode(maps, anchors: np.ndarray, cfg: ModelConfig):
    cls_map, box_map, dir_map = maps
    fy, fx, A, _ = anchors.shape
    C = len(cfg.classes)
    logits = cls_map[0].reshape(A, C, fy, fx).transpose(2, 3, 0, 1).reshape(-1, C)
    label = logits.argmax(1)
    score = 1.0 / (1.0 + np.exp(-logits[np.arange(len(logits)), label]))
    res = box_map[0].reshape(A, 7, fy, fx).transpose(2, 3, 0, 1).reshape(-1, 7)
    dbin = dir_map[0].reshape(A, 2, fy, fx).transpose(2, 3, 0, 1).reshape(-1, 2).argmax(1)
    idx = np.nonzero(score > cfg.post.score_threshold)[0]
    idx = idx[np.argsort(-score[idx], kind="stable")][: cfg.post.max_candidates]
    boxes = decode_boxes(res[idx], anchors.reshape(-1, 7)[idx]).astype(np.float64)
    boxes[:, 6] = heading_from_bin(boxes[:, 6], dbin[idx])
    return boxes.astype(np.float32), score[idx].astype(np.float32), label[idx].astype(np.int32)


def _bev_intersection_cv2(a, b) -> float:
    ra = ((float(a[0]), float(a[1])), (float(a[3]), float(a[4])), math.degrees(float(a[6])))
    rb = ((float(b[0]), float(b[1])), (float(b[3]), float(b[4])), math.degrees(float(b[6])))
    kind, pts = cv2.rotatedRectangleIntersection(ra, rb)
    if kind == cv2.INTERSECT_NONE or pts is None:
        return 0.0
    return float(cv2.contourArea(cv2.convexHull(pts)))


def _bev_iou_cv2(a, b) -> float:
    inter = _bev_intersection_cv2(a, b)
    union = a[3] * a[4] + b[3] * b[4] - inter
    return float(inter / union) if union > 0 else 0.0


def _iou3d_cv2(a, b) -> float:
    overlap = max(0.0, min(a[2] + a[5] / 2, b[2] + b[5] / 2) - max(a[2] - a[5] / 2, b[2] - b[5] / 2))
    inter = _bev_intersection_cv2(a, b) * overlap
    union = a[3] * a[4] * a[5] + b[3] * b[4] * b[5] - inter
    return float(inter / union) if union > 0 else 0.0


def plain_nms(boxes, scores, labels, cfg: ModelConfig) -> np.ndarray:
    keep = []
    for c in np.unique(labels):
        order = [i for i in np.argsort(-scores, kind="stable") if labels[i] == c][: cfg.post.max_candidates]
        kept_c = []
        for i in order:
            if all(_bev_iou_cv2(boxes[j], boxes[i]) <= cfg.post.nms_iou for j in kept_c):
                kept_c.append(i)
        keep += kept_c
    keep = sorted(keep, key=lambda i: (-scores[i], i))[: cfg.post.max_detections]
    return np.array(keep, np.int64)


def numpy_fuse_boxes(boxes, scores, labels, keep, cfg: ModelConfig) -> tuple[np.ndarray, np.ndarray]:
    """runtime.post.box_fusion in numpy: per kept box, the score-weighted mean of the members
    (same class, BEV IoU by OpenCV above post.box_fusion_iou), headings folded, sides swapped, and
    the members' score-weighted mean 3D IoU with it (the agreement). -> (boxes, agreement)."""
    b = np.asarray(boxes, np.float64)
    out = b[keep].copy()
    agreement = np.ones(len(keep))
    for r, k in enumerate(keep):
        reach = np.hypot(b[:, 3], b[:, 4]) / 2 + math.hypot(b[k, 3], b[k, 4]) / 2
        near = np.flatnonzero((labels == labels[k]) & (np.hypot(b[:, 0] - b[k, 0], b[:, 1] - b[k, 1]) <= reach))
        m = np.array([j for j in near if j == k or _bev_iou_cv2(b[k], b[j]) > cfg.post.box_fusion_iou])
        members, w = b[m].copy(), np.asarray(scores, np.float64)[m]
        d = (members[:, 6] - b[k, 6] + math.pi / 2) % math.pi - math.pi / 2
        quarter = np.abs(d) >= math.pi / 4
        members[quarter, 3], members[quarter, 4] = members[quarter, 4], members[quarter, 3].copy()
        d[quarter] = (d[quarter] + math.pi) % math.pi - math.pi / 2
        if w.sum() > 0:
            out[r, :6] = (w[:, None] * members[:, :6]).sum(0) / w.sum()
            out[r, 6] = (b[k, 6] + (w * d).sum() / w.sum() + math.pi) % (2 * math.pi) - math.pi
            agreement[r] = sum(wj * _iou3d_cv2(out[r], b[j]) for wj, j in zip(w, m)) / w.sum()
    return out.astype(np.float32), agreement


def numpy_pothole_heights(boxes: np.ndarray, labels: np.ndarray, points: np.ndarray, pothole_label: int,
                          cfg: ModelConfig) -> np.ndarray:
    """runtime.post.pothole_heights in numpy, box by box over the whole cloud."""
    out = np.array(boxes, np.float64).reshape(-1, 7)
    p = np.asarray(points, np.float64)
    for i in np.flatnonzero(np.asarray(labels) == pothole_label):
        x, y, z, dx, dy, dz, heading = out[i]
        ox, oy = p[:, 0] - x, p[:, 1] - y
        u = np.abs(np.cos(heading) * ox + np.sin(heading) * oy) / (dx / 2)
        v = np.abs(-np.sin(heading) * ox + np.cos(heading) * oy) / (dy / 2)
        r = np.maximum(u, v)
        kept = (p[:, 2] <= z + dz / 2 + MAX_STEP_M) & (p[:, 2] >= z - dz / 2 - MAX_STEP_M)
        inside = kept & (r <= 1.0)
        ring = kept & (r > 1.0) & (r <= cfg.post.pothole_rim_ring)
        if ring.sum() < MIN_RING_POINTS or inside.sum() < MIN_INSIDE_POINTS:
            continue
        top = np.percentile(p[ring, 2], cfg.post.pothole_rim_percentile)
        bottom = min(z - dz / 2, p[inside, 2].min())
        if top - bottom >= MIN_DEPTH_M:
            out[i, 2], out[i, 5] = (top + bottom) / 2, top - bottom
    return out.astype(np.float32)


def numpy_depression_kept(boxes: np.ndarray, labels: np.ndarray, points: np.ndarray, pothole_label: int,
                          cfg: ModelConfig) -> np.ndarray:
    """runtime.post.pothole_gate in numpy, box by box over the whole cloud: (D,) bool, the boxes kept."""
    kept = np.ones(len(boxes), bool)
    p = np.asarray(points, np.float64)
    for i in np.flatnonzero(np.asarray(labels) == pothole_label):
        x, y, z, dx, dy, dz, heading = np.asarray(boxes[i], np.float64)
        ox, oy = p[:, 0] - x, p[:, 1] - y
        u = (np.cos(heading) * ox + np.sin(heading) * oy) / (dx / 2)
        v = (-np.sin(heading) * ox + np.cos(heading) * oy) / (dy / 2)
        r = np.maximum(np.abs(u), np.abs(v))
        near = (p[:, 2] <= z + dz / 2 + MAX_STEP_M) & (p[:, 2] >= z - dz / 2 - MAX_STEP_M)
        inside, ring = near & (r <= 1.0), near & (r > 1.0) & (r <= gate.RING_R)
        n_ring, n_inside = int(ring.sum()), int(inside.sum())
        if n_ring < gate.MIN_RING_POINTS or n_inside < gate.MIN_INSIDE_POINTS or \
                n_inside < gate.MIN_INSIDE_DENSITY * n_ring / (gate.RING_R ** 2 - 1.0):
            continue
        share = min(min(k, n_ring - k) for k in (int((u[ring] > 0).sum()), int((v[ring] > 0).sum())))
        if share < gate.MIN_SIDE_SHARE * n_ring:
            coef = np.array([np.median(p[ring, 2]), 0.0, 0.0])
        else:
            a = np.stack([np.ones(n_ring), ox[ring], oy[ring]], 1)
            coef = np.linalg.lstsq(a, p[ring, 2], rcond=None)[0]
        rms = np.sqrt(np.mean((p[ring, 2] - (coef[0] + coef[1] * ox[ring] + coef[2] * oy[ring])) ** 2))
        depth = np.percentile(coef[0] + coef[1] * ox[inside] + coef[2] * oy[inside] - p[inside, 2],
                              gate.DEPRESSION_PERCENTILE)
        kept[i] = gate.is_kept_by_depression(depth, rms, cfg.post.pothole_min_depression_m,
                                             cfg.post.pothole_depression_noise_factor)
    return kept


class BaselineDetector:
    """The same weights, the way an OpenPCDet user would run them on a CPU."""

    def __init__(self, checkpoint, threads: int | None = None):
        import torch

        from agopp.trainer.checkpoint import load_model

        if threads:
            torch.set_num_threads(threads)
        self.model, self.config = load_model(checkpoint)
        self.anchors = anchor_grid(self.config)

    def detect(self, frame: DepthFrame):
        times = {}
        t = time.perf_counter()

        def lap(name):
            nonlocal t
            now = time.perf_counter()
            times[name] = (now - t) * 1e3
            t = now

        points = numpy_backproject(frame, self.config)
        lap("backproject")
        feats, cells, n_points = numpy_pillarize(points, self.config)
        lap("pillarize")
        if len(cells) == 0:
            return np.zeros((0, 7), np.float32), np.zeros(0, np.float32), np.zeros(0, np.int32), times
        maps = torch_network(self.model, self.config, feats, cells, n_points)
        lap("network")
        boxes, scores, labels = numpy_decode(maps, self.anchors, self.config)
        lap("decode")
        keep = plain_nms(boxes, scores, labels, self.config)
        lap("nms")
        if self.config.post.box_fusion:
            fused, agreement = numpy_fuse_boxes(boxes, scores, labels, keep, self.config)
            kept_scores = scores[keep] * agreement ** self.config.post.fusion_agreement_exponent
        else:
            fused, kept_scores = boxes[keep], scores[keep]
        order = np.argsort(-kept_scores, kind="stable")
        boxes, scores, labels = fused[order], kept_scores[order].astype(np.float32), labels[keep][order]
        lap("box_fusion")
        if self.config.post.pothole_heights_from_points:
            boxes = numpy_pothole_heights(boxes, labels, points, pothole_label(self.config.classes), self.config)
        if self.config.post.pothole_min_depression_m > 0.0:
            kept = numpy_depression_kept(boxes, labels, points, pothole_label(self.config.classes), self.config)
            boxes, scores, labels = boxes[kept], scores[kept], labels[kept]
        lap("pothole_heights")
        return boxes, scores, labels, times
