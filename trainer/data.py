"""The training data: frames of the DATASET.md layout -> pillarized, target-assigned samples,
built with the runtime's own back-projection and pillarization (one preprocessing for both).

Per frame: calib + depth (+ image_2 for the intensity r when present and network.use_intensity)
back-projected by runtime.pipeline.backproject.backproject_within_capacity at grid.pixel_stride (coarser only for an
image whose points would overflow grid.max_points, as the runtime does), cropped to the grid (or
velodyne/ID.bin, the cache, when use_velodyne and the file exists, cropped the same way; its r
zeroed without network.use_intensity); label_2 converted to
vehicle boxes, Pothole and Tree kept (other types only block ground-truth sampling). Then
augmentation (training only), boxes whose centre left the grid dropped, runtime.pillarize
(for the voxel variants, SECOND and VoxelNet, trainer/voxels.voxelize instead), and anchor
assignment (trainer/targets.py).

A batch keeps every frame's pillars in one list with a batch-index column, and the ground
truth as per-frame arrays: no zero padding.
"""

from __future__ import annotations

import copy
import dataclasses
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import Dataset

from agopp.runtime.geometry.anchors import anchor_classes, anchor_grid
from agopp.runtime.pipeline.backproject import CropRange, backproject_within_capacity
from agopp.runtime.config import ModelConfig
from agopp.runtime.errors import DataError
from agopp.runtime.geometry.frames import Mount, vehicle_box_from_label
from agopp.runtime.formats.kitti import read_calib, read_depth_png, read_image, read_imageset, read_labels, read_velodyne
from agopp.runtime.pipeline.pillars import PillarBuffers, pillarize

from .augment import AugmentConfig, GTDatabase, augment_frame, flip_y
from .targets import Targets, assign_targets
from .voxels import VoxelBuffers, voxelize


@dataclass(frozen=True)
class Frame:
    """One frame as read, vehicle frame: points (N, 4) float32 inside the grid; gt_boxes
    (G, 7) float32 and gt_labels (G,) int64 of the model's classes; other_boxes (K, 7) of
    other types (posts, poles)."""

    frame_id: str
    points: np.ndarray
    gt_boxes: np.ndarray
    gt_labels: np.ndarray
    other_boxes: np.ndarray
    mount: Mount | None = None  # the calib's, for the sensor augmentation


@dataclass(frozen=True)
class Sample:
    """One frame ready for the model: its Pillars, or for a voxel variant its Voxels (copied out
    of the buffers), and Targets."""

    frame_id: str
    features: np.ndarray  # (P, M, F) float32; voxels: (V, T, 4) points
    cells: np.ndarray  # (P, 2) int32 (iy, ix); voxels: (V, 3) int32 (iz, iy, ix)
    n_points: np.ndarray  # (P,) int32; voxels: (V,)
    gt_boxes: np.ndarray  # (G, 7) float32, after augmentation
    gt_labels: np.ndarray  # (G,) int64
    targets: Targets  # numpy, per anchor


@dataclass(frozen=True)
class Batch:
    """B samples for the model: pillars (or voxels) concatenated with their frame's index, targets stacked."""

    features: torch.Tensor  # (sum P, M, F) float32; voxels: (sum V, T, 4)
    n_points: torch.Tensor  # (sum P,) int32
    cells: torch.Tensor  # (sum P, 2) int32 (iy, ix); voxels: (sum V, 3) (iz, iy, ix)
    batch_index: torch.Tensor  # (sum P,) int64
    batch_size: int
    targets: Targets  # torch: labels (B, N), residuals (B, N, 7), ...
    gt_boxes: tuple[np.ndarray, ...]  # per frame (G_b, 7)
    gt_labels: tuple[np.ndarray, ...]
    frame_ids: tuple[str, ...]

    def to(self, device: torch.device | str) -> "Batch":
        t = self.targets
        return Batch(self.features.to(device), self.n_points.to(device), self.cells.to(device),
                     self.batch_index.to(device), self.batch_size,
                     Targets(*(v.to(device) for v in (t.labels, t.residuals, t.dir_bins, t.cls_weights, t.reg_weights))),
                     self.gt_boxes, self.gt_labels, self.frame_ids)


def crop_to_grid(points: np.ndarray, cfg: ModelConfig) -> np.ndarray:
    g = cfg.grid
    lo = np.array([g.x_range_m[0], g.y_range_m[0], g.z_range_m[0]])
    hi = np.array([g.x_range_m[1], g.y_range_m[1], g.z_range_m[1]])
    p = points[:, :3].astype(np.float64)
    return np.ascontiguousarray(points[np.all((p >= lo) & (p < hi), axis=1)], np.float32)


def load_frame(root: str | Path, frame_id: str, cfg: ModelConfig, use_velodyne: bool = False) -> Frame:
    training = Path(root) / "training"
    calib = read_calib(training / "calib" / f"{frame_id}.txt")
    velodyne = training / "velodyne" / f"{frame_id}.bin"
    if use_velodyne and velodyne.is_file():
        points = crop_to_grid(read_velodyne(velodyne), cfg)
        if not cfg.network.use_intensity:
            points[:, 3] = 0.0
    else:
        depth = read_depth_png(training / "depth" / f"{frame_id}.png")
        image_path = training / "image_2" / f"{frame_id}.png"
        image = read_image(image_path) if image_path.is_file() and cfg.network.use_intensity else None
        if image is not None and image.shape[:2] != depth.shape:
            raise DataError(image_path, f"image of {image.shape[1]}x{image.shape[0]} is not registered to the "
                            f"{depth.shape[1]}x{depth.shape[0]} depth image")
        out = np.empty((cfg.grid.max_points, 4), np.float32)
        points = backproject_within_capacity(depth, calib.intrinsics, calib.depth_scale, calib.mount, image=image,
                                             stride=cfg.grid.pixel_stride, crop=CropRange.from_grid(cfg.grid),
                                             out=out).points.copy()
    labels = read_labels(training / "label_2" / f"{frame_id}.txt", allow_score=False)
    boxes = (vehicle_box_from_label(np.stack([l.hwl_xyz_ry for l in labels]), calib.mount).astype(np.float32)
             if labels else np.zeros((0, 7), np.float32))
    is_ours = np.array([l.type in cfg.classes for l in labels], bool)
    gt_labels = np.array([cfg.classes.index(l.type) for l in labels if l.type in cfg.classes], np.int64)
    return Frame(frame_id, points, boxes[is_ours], gt_labels, boxes[~is_ours], calib.mount)


def boxes_in_grid(boxes: np.ndarray, cfg: ModelConfig) -> np.ndarray:
    """(G,) bool: the box centre lies inside the grid's x and y range."""
    g = cfg.grid
    return ((boxes[:, 0] >= g.x_range_m[0]) & (boxes[:, 0] < g.x_range_m[1]) &
            (boxes[:, 1] >= g.y_range_m[0]) & (boxes[:, 1] < g.y_range_m[1]))


class FrameDataset(Dataset):
    """ImageSets/<split>.txt of ROOT as Samples. With `augment`, each (epoch, index) draws its
    own augmentation from np.random.default_rng((seed, epoch, index)): call set_epoch()."""

    def __init__(self, root: str | Path, split: str, cfg: ModelConfig, *, augment: AugmentConfig | None = None,
                 database: GTDatabase | None = None, use_velodyne: bool = False, max_frames: int | None = None,
                 assigner: str = "nearest", seed: int = 0, cache_frames: bool = False, mirror_y: bool = False,
                 sensor_frame_ids: frozenset[str] | None = None):
        self.root = Path(root)
        self.cfg = cfg
        ids = read_imageset(root, split)
        self.frame_ids = ids[:max_frames] if max_frames else ids
        self.augment = augment
        # frames outside this set get `augment` without its sensor part (TrainConfig.sensor_augment_split)
        self.sensor_frame_ids = sensor_frame_ids
        self._augment_without_sensor = None if augment is None else dataclasses.replace(augment, sensor=None)
        self.database = database
        self.use_velodyne = use_velodyne
        self.assigner = assigner
        self.seed = seed
        self.epoch = 0
        self.cache_frames = cache_frames
        # every frame left-right mirrored, for the mirror pass of prediction (runtime/post/mirror_pass.py)
        self.mirror_y = mirror_y
        self._cache: dict[int, Frame] = {}
        self._anchors = anchor_grid(cfg).reshape(-1, 7)
        self._anchor_labels = np.tile(anchor_classes(cfg), len(self._anchors) // cfg.n_anchors_per_cell)
        self._buffers: PillarBuffers | VoxelBuffers | None = None  # allocated in the worker that uses it

    def __len__(self) -> int:
        return len(self.frame_ids)

    def mirrored(self) -> "FrameDataset":
        """The same frames, left-right mirrored (y -> -y), unaugmented, for prediction."""
        m = copy.copy(self)
        m.mirror_y, m.augment, m._buffers = True, None, None
        return m

    def set_epoch(self, epoch: int) -> None:
        self.epoch = epoch

    def frame(self, i: int) -> Frame:
        if i in self._cache:
            return self._cache[i]
        f = load_frame(self.root, self.frame_ids[i], self.cfg, self.use_velodyne)
        if self.cache_frames:
            self._cache[i] = f
        return f

    def __getitem__(self, i: int) -> Sample:
        f = self.frame(i)
        points, boxes, labels = f.points, f.gt_boxes, f.gt_labels
        if self.mirror_y:
            points, boxes = flip_y(points, boxes)
        if self.augment is not None:
            rng = np.random.default_rng((self.seed, self.epoch, i))
            aug = self.augment
            if self.sensor_frame_ids is not None and f.frame_id not in self.sensor_frame_ids:
                aug = self._augment_without_sensor
            points, boxes, labels = augment_frame(points, boxes, labels, f.other_boxes, aug, rng,
                                                  self.database, f.frame_id, f.mount)
        inside = boxes_in_grid(boxes, self.cfg)
        boxes, labels = boxes[inside], labels[inside]
        points = np.ascontiguousarray(points, np.float32)
        net = self.cfg.network
        if net.is_voxel:
            if self._buffers is None:
                self._buffers = VoxelBuffers.allocate(self.cfg.grid, net.voxel)
            vox = voxelize(points, self.cfg.grid, net.voxel, self._buffers)
            features, cells, n_points = vox.points, vox.coords, vox.n_points
        else:
            if self._buffers is None:
                self._buffers = PillarBuffers.allocate(self.cfg.grid, net.n_point_features)
            pil = pillarize(points, self.cfg.grid, self._buffers, net.use_pillar_z_offset)
            features, cells, n_points = pil.features, pil.cells, pil.n_points
        targets = assign_targets(self._anchors, self._anchor_labels, boxes, labels, self.cfg, self.assigner)
        return Sample(f.frame_id, features.copy(), cells.copy(), n_points.copy(), boxes, labels, targets)


def collate(samples: list[Sample]) -> Batch:
    features = np.concatenate([s.features for s in samples])
    cells = np.concatenate([s.cells for s in samples])
    n_points = np.concatenate([s.n_points for s in samples])
    batch_index = np.concatenate([np.full(len(s.cells), b, np.int64) for b, s in enumerate(samples)])
    t = [s.targets for s in samples]
    targets = Targets(*(torch.from_numpy(np.stack([getattr(x, name) for x in t]))
                        for name in ("labels", "residuals", "dir_bins", "cls_weights", "reg_weights")))
    return Batch(torch.from_numpy(features), torch.from_numpy(n_points), torch.from_numpy(cells),
                 torch.from_numpy(batch_index), len(samples), targets,
                 tuple(s.gt_boxes for s in samples), tuple(s.gt_labels for s in samples),
                 tuple(s.frame_id for s in samples))


def build_gt_database(root: str | Path, split: str, cfg: ModelConfig, use_velodyne: bool = False,
                      max_frames: int | None = None, progress: bool = True) -> GTDatabase:
    """Objects of the classes cut from every frame of a split (the training split)."""
    from agopp.runtime.console import progress as progress_bar

    ids = read_imageset(root, split)[:max_frames] if max_frames else read_imageset(root, split)

    def frames():
        for frame_id in progress_bar(ids, desc="ground-truth database", unit="frame", disable=not progress):
            f = load_frame(root, frame_id, cfg, use_velodyne)
            yield f.frame_id, f.points, f.gt_boxes, f.gt_labels

    return GTDatabase.build(frames(), len(cfg.classes))
