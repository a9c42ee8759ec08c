"""Detector: one depth frame in, boxes out. Config + buffers + sessions + timer.

    detector = Detector(model_dir)            # reads the config from the ONNX metadata
    detections = detector.detect(frame)       # DepthFrame -> Detections (a fresh copy)
    Detector(model_dir, post=post)            # post-processing other than the model's own
    detector.detect_pillars(frame, *detector.front(frame))   # detect() in its two halves

Stages, each timed under its fixed name: backproject -> pillarize -> pfn -> scatter ->
backbone_head -> decode, here, then nms -> box_fusion -> pothole_heights in the one post-processing
chain (runtime/post/postprocess.py). Buffers are allocated once here; a stage's output is a view into
them and lasts until the next frame. The PFN runs in numba with the weights read back from pfn.onnx
(runtime/pipeline/pillar_net.py) when that reproduces the session, else in onnxruntime (`pfn_backend`
says which). With the mirror pass (runtime/post/mirror_pass.py), scatter through decode run a second
time on the mirrored cloud, timed under the same names; on a grid symmetric in y its pillars are the
first pass's, and the numba PFN gives both passes' vectors in one loop. Otherwise the mirrored cloud
is pillarized and run through the PFN again. When backbone_head.onnx takes a batch (a dynamic first
axis, as agopp-export writes it), both pseudo-images go through it in one call of batch 2: its time
is the call's, once a frame, and its outputs are the two calls' (tests/runtime/test_batch_passes.py).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..arrays import Candidates, DepthFrame, Detections, HeadMaps, Pillars
from ..config import ModelConfig, PostprocessConfig
from ..errors import AgoppError
from ..geometry.anchors import anchor_grid
from ..geometry.frames import Intrinsics, Mount
from ..post.box_fusion import fuse_suppressed
from ..post.decode import DecodeBuffers, decode
from ..post.mirror_pass import mirror_points_y
from ..post.nms import rotated_nms
from ..post.postprocess import kept_boxes_and_scores, postprocess
from ..post.pothole_gate import DEPRESSION_PERCENTILE, RING_R, gate_potholes
from ..post.pothole_heights import allocate_around_buffers, pothole_heights_from_points, pothole_label
from ..timing import StageTimer
from .backproject import CropRange, backproject_depth, backproject_within_capacity
from .engines import DEFAULT_ENGINE
from .pillar_net import (fast_pfn, is_y_symmetric, mirror_cells, pillar_vectors, pillar_vectors_and_mirrored,
                         start_numba_threads)
from .pillars import PillarBuffers, pillarize, scatter, scatter_with_mirrored
from .sessions import ModelSessions


class Detector:
    def __init__(self, model_dir: str | Path, precision: str = "fp32", threads: int | None = None,
                 pixel_stride: int | None = None, post: PostprocessConfig | None = None, numba_pfn: bool = True,
                 engine: str = DEFAULT_ENGINE, batch_passes: bool = True):
        # engine: what runs the ONNX graphs (runtime/pipeline/engines.py); the numba PFN reads its weights
        # back through it, so with OpenVINO the kernel is checked against OpenVINO's outputs
        self.sessions = ModelSessions.open(model_dir, precision, threads, engine)
        self.engine = engine
        self.precision = precision
        self.config: ModelConfig = self.sessions.config
        # None: the stride the model was trained with (grid.pixel_stride), coarser for an image whose
        # points would overflow grid.max_points, as the trainer back-projects; an int forces it.
        self.pixel_stride = pixel_stride
        # The post-processing the caller built once (runtime.post_switches.post_from_flags); None: the model's own.
        self.post: PostprocessConfig = (self.config.post if post is None else post).validate()
        g, n = self.config.grid, self.config.network
        ny, nx = g.shape
        self._points = np.empty((g.max_points, 4), np.float32)
        self._pillars = PillarBuffers.allocate(g, n.n_point_features)
        # the mirror pass's two pseudo-images as one batch of 2 when the graph takes it; batch_passes=False
        # keeps two calls (the reference the batch is checked and timed against)
        self.is_batched = bool(batch_passes and self.mirror_pass and self.sessions.max_batch >= 2)
        self._pseudo_image = np.zeros((2 if self.is_batched else 1, n.pfn_channels, ny, nx), np.float32)
        start_numba_threads()  # before the first parallel loop: OpenMP's workers must not spin between frames
        # False runs the PFN in onnxruntime (the reference the numba kernel is checked against)
        self._pfn_affine, why = fast_pfn(self.sessions.run_pfn, g.max_points_per_pillar, n.n_point_features) \
            if numba_pfn else (None, "asked for")
        self.pfn_backend = "numba" if self._pfn_affine is not None else f"onnxruntime ({why})"
        self._vectors = np.empty((g.max_pillars, n.pfn_channels), np.float32)
        # the mirror pass reuses the first pass's pillars when the grid maps onto itself under y -> -y
        self._mirror_from_pillars = self._pfn_affine is not None and is_y_symmetric(g)
        self._crop = CropRange.from_grid(g)
        self.anchors = anchor_grid(self.config)
        n_anchors = int(np.prod(self.anchors.shape[:3]))
        self._decode = DecodeBuffers.allocate(n_anchors, self.post.max_candidates)
        # the mirrored pass's own points (or vectors and cells) and candidates: the first pass's must survive it
        self._points_mirrored = np.empty_like(self._points) if self.mirror_pass else None
        self._vectors_mirrored = np.empty_like(self._vectors) if self.mirror_pass else None
        self._cells_mirrored = np.empty((g.max_pillars, 2), np.int32) if self.mirror_pass else None
        self._decode_mirrored = DecodeBuffers.allocate(n_anchors, self.post.max_candidates) \
            if self.mirror_pass else None
        self._around = allocate_around_buffers(g.max_points)  # the pothole stages' scratch
        self._pothole_label = pothole_label(self.config.classes)
        self.timer = StageTimer()
        # The last frame's points (N, 4), a view into the buffer valid until the next frame: the overlay draws it.
        self.last_points = self._points[:0]

    # -- stages ------------------------------------------------------------------------------

    def points_of(self, frame: DepthFrame) -> np.ndarray:
        """(N, 4) float32 vehicle-frame points inside the grid."""
        args = (frame.depth, frame.intrinsics, frame.depth_scale, frame.mount)
        image = frame.image if self.config.network.use_intensity else None
        if self.pixel_stride is not None:
            return backproject_depth(*args, image=image, stride=self.pixel_stride, crop=self._crop,
                                     out=self._points).points
        return backproject_within_capacity(*args, image=image, stride=self.config.grid.pixel_stride,
                                           crop=self._crop, out=self._points).points

    def pillars_of(self, points: np.ndarray) -> Pillars:
        return pillarize(points, self.config.grid, self._pillars, self.config.network.use_pillar_z_offset)

    def pillar_vectors(self, pillars: Pillars) -> np.ndarray:
        """(P, C) float32; P must be > 0 (onnxruntime refuses an empty axis)."""
        if self._pfn_affine is not None:
            return pillar_vectors(pillars.features, pillars.n_points, self._pfn_affine, self._vectors)
        return self.sessions.run_pfn(pillars.features, pillars.n_points)

    def pseudo_image(self, vectors: np.ndarray, cells: np.ndarray, slot: int = 0) -> np.ndarray:
        """Pillar vectors (P, C) at their cells (P, 2) -> the (1, C, ny, nx) pseudo-image buffer: image
        `slot` of the batch (1: the mirrored pass's, when is_batched)."""
        return scatter(vectors, cells, self.config.grid, self._pseudo_image[slot:slot + 1])

    def head_maps(self, pseudo_image: np.ndarray) -> HeadMaps:
        return HeadMaps(*self.sessions.run_backbone_head(pseudo_image))

    # -- one frame ---------------------------------------------------------------------------

    @property
    def mirror_pass(self) -> bool:
        return self.post.mirror_pass

    def detect(self, frame: DepthFrame) -> Detections:
        return self.detect_pillars(frame, *self.front(frame))

    def front(self, frame: DepthFrame) -> tuple[np.ndarray, Pillars]:
        """The frame's first two stages: (points (N, 4), pillars), views into this Detector's buffers.
        Their kernels release the GIL: one Detector's front may run in another thread for the next
        frame while a second Detector (its own buffers) runs detect_pillars on this one
        (benchmarks/in_flight.py)."""
        check_frame(frame)
        t = self.timer
        with t("backproject"):
            points = self.points_of(frame)
        with t("pillarize"):
            pillars = self.pillars_of(points)
        return points, pillars

    def detect_pillars(self, frame: DepthFrame, points: np.ndarray, pillars: Pillars) -> Detections:
        """The rest of detect() after front(frame): PFN, scatter, backbone_head, decode, post-processing."""
        t = self.timer
        self.last_points = points
        if pillars.n_pillars == 0:
            # No valid depth inside the grid: no evidence, so no boxes (the network would
            # still score anchors on an all-zero pseudo-image).
            return Detections.empty(frame.frame_id, t.end_frame())
        # both passes' stages add into the same timers: a stage's time is what it costs the frame
        if self.mirror_pass and self._mirror_from_pillars:
            first, mirrored = self._both_passes_from_pillars(pillars)
        elif self.is_batched:
            first, mirrored = self._both_passes_from_points(pillars, points)
        else:
            first = self._candidates_of_pillars(pillars, self._decode)
            mirrored = self._mirrored_pass_of_points(points) if self.mirror_pass else None
        det = postprocess(first, mirrored, self.post, points, self._pothole_label, t, self._around)
        return Detections(det.boxes, det.labels, det.scores, frame.frame_id, t.end_frame())

    def _both_passes_from_pillars(self, pillars: Pillars) -> tuple[Candidates, Candidates]:
        """Both passes from the first pass's pillars (a grid symmetric in y): the numba PFN gives both
        passes' vectors in one loop, the mirrored cells are iy -> ny - 1 - iy (timed as scatter)."""
        t = self.timer
        with t("pfn"):
            vectors, vectors_mirrored = pillar_vectors_and_mirrored(
                pillars.features, pillars.n_points, self._pfn_affine, self._vectors, self._vectors_mirrored)
        if self.is_batched:
            with t("scatter"):
                scatter_with_mirrored(vectors, vectors_mirrored, pillars.cells, self.config.grid, self._pseudo_image)
            return self._candidates_of_batch(2)
        first = self._candidates(vectors, pillars.cells, self._decode)
        with t("scatter"):
            cells_mirrored = mirror_cells(pillars.cells, self.config.grid.shape[0], self._cells_mirrored)
        return first, self._candidates(vectors_mirrored, cells_mirrored, self._decode_mirrored)

    def _both_passes_from_points(self, pillars: Pillars, points: np.ndarray) -> tuple[Candidates, Candidates | None]:
        """Both passes in one batch, the mirrored cloud pillarized again (timed as pillarize): the first
        pass's pseudo-image is written before the mirrored pillars overwrite its pillars' buffers."""
        t = self.timer
        with t("pfn"):
            vectors = self.pillar_vectors(pillars)
        with t("scatter"):
            self.pseudo_image(vectors, pillars.cells, 0)
        with t("pillarize"):
            mirrored = self.pillars_of(mirror_points_y(points, self._points_mirrored))
        if mirrored.n_pillars == 0:
            return self._candidates_of_batch(1)
        with t("pfn"):
            vectors_mirrored = self.pillar_vectors(mirrored)
        with t("scatter"):
            self.pseudo_image(vectors_mirrored, mirrored.cells, 1)
        return self._candidates_of_batch(2)

    def _candidates_of_batch(self, n_images: int) -> tuple[Candidates, Candidates | None]:
        """The first n_images pseudo-images of the batch buffer through backbone_head in one call, each
        decoded into its own buffers: (first pass, mirrored pass or None)."""
        t, post, n_classes = self.timer, self.post, len(self.config.classes)
        with t("backbone_head"):
            maps = self.head_maps(self._pseudo_image[:n_images])

        def decoded(i: int, buffers: DecodeBuffers) -> Candidates:
            image = HeadMaps(maps.cls[i:i + 1], maps.box[i:i + 1], maps.dir[i:i + 1])  # views, no copy
            return decode(image, self.anchors, n_classes, post.score_threshold, post.max_candidates, buffers)

        with t("decode"):
            return decoded(0, self._decode), (decoded(1, self._decode_mirrored) if n_images == 2 else None)

    def _mirrored_pass_of_points(self, points: np.ndarray) -> Candidates | None:
        """The mirrored pass from the mirrored cloud, pillarized again (timed as pillarize); None when
        it has no pillars."""
        with self.timer("pillarize"):
            mirrored = self.pillars_of(mirror_points_y(points, self._points_mirrored))
        return self._candidates_of_pillars(mirrored, self._decode_mirrored) if mirrored.n_pillars else None

    def _candidates_of_pillars(self, pillars: Pillars, buffers: DecodeBuffers) -> Candidates:
        """One pass of the network over pillarized points, decoded into `buffers`."""
        with self.timer("pfn"):
            vectors = self.pillar_vectors(pillars)
        return self._candidates(vectors, pillars.cells, buffers)

    def _candidates(self, vectors: np.ndarray, cells: np.ndarray, buffers: DecodeBuffers) -> Candidates:
        """Pillar vectors at their cells -> the backbone's candidates, decoded into `buffers`."""
        t, post = self.timer, self.post
        with t("scatter"):
            pseudo = self.pseudo_image(vectors, cells)
        with t("backbone_head"):
            maps = self.head_maps(pseudo)
        with t("decode"):
            return decode(maps, self.anchors, len(self.config.classes), post.score_threshold, post.max_candidates,
                          buffers)

    def detect_depth(self, depth: np.ndarray, intrinsics: Intrinsics, mount: Mount, depth_scale: float = 0.001,
                     image: np.ndarray | None = None, frame_id: str = "") -> Detections:
        """The per-frame call for a vehicle program that holds plain arrays."""
        return self.detect(DepthFrame(depth, depth_scale, intrinsics, mount, image, frame_id))

    def warm_up(self, n_frames: int = 3) -> None:
        """Run a synthetic frame so numba compiles and onnxruntime allocates, then forget the times."""
        frame = synthetic_ground_frame()
        for _ in range(n_frames):
            self.detect(frame)
        # Flat ground may give no candidates, and numba compiles NMS at its first call: make
        # that call here, not on the first real frame with boxes.
        boxes = np.array([[2.0, 0.0, 0.5, 1.0, 1.0, 1.0, 0.0], [2.1, 0.0, 0.5, 1.0, 1.0, 1.0, 0.1]], np.float32)
        rotated_nms(boxes, np.array([0.9, 0.8], np.float32), np.zeros(2, np.int32), 0.5, 10, 10)
        fuse_suppressed(boxes, np.array([0.9, 0.8], np.float32), np.zeros(2, np.int32), np.zeros(1, np.int64), 0.5)
        pothole_heights_from_points(boxes, np.zeros(2, np.int32), np.zeros((8, 4), np.float32), 0,
                                    around=self._around)
        gate_potholes(np.zeros((8, 4), np.float32), boxes, np.ones(2, bool), RING_R, DEPRESSION_PERCENTILE, 0.03, 1.5,
                      self._around)
        if self.mirror_pass:
            kept_boxes_and_scores(boxes, np.array([0.9, 0.8], np.float32), np.zeros(2, np.int32), np.arange(2),
                                  np.zeros(1, np.int64), 0.5, self.post.box_fusion, self.post.fusion_agreement_exponent)
        self.timer.reset()


def check_frame(frame: DepthFrame) -> None:
    d = frame.depth
    if not isinstance(d, np.ndarray) or d.dtype != np.uint16 or d.ndim != 2:
        raise AgoppError(f"frame {frame.frame_id or '?'}: depth must be (H, W) uint16, got "
                         f"{getattr(d, 'dtype', type(d).__name__)} {getattr(d, 'shape', '')}")
    if d.shape[0] < 2 or d.shape[1] < 2:
        raise AgoppError(f"frame {frame.frame_id or '?'}: depth of {d.shape[1]}x{d.shape[0]} pixels is too small")
    if frame.image is not None and (frame.image.dtype != np.uint8 or frame.image.shape[:2] != d.shape):
        raise AgoppError(f"frame {frame.frame_id or '?'}: image {frame.image.dtype} {frame.image.shape} is not "
                         f"uint8 of the depth's size {d.shape}")
    if not frame.depth_scale > 0:
        raise AgoppError(f"frame {frame.frame_id or '?'}: depth_scale must be > 0, got {frame.depth_scale}")


def synthetic_ground_frame(width: int = 160, height: int = 100) -> DepthFrame:
    """Flat ground seen by a camera 1.2 m up, pitched 20 degrees down: a valid frame with points."""
    intr = Intrinsics(width * 0.5, width * 0.5, (width - 1) / 2, (height - 1) / 2)
    mount = Mount(1.2, 20.0)
    v = np.arange(height, dtype=np.float64)[:, None]
    angle = np.radians(20.0) + np.arctan((v - intr.cy) / intr.fy)  # below the horizon
    ray_z = np.cos(np.arctan((v - intr.cy) / intr.fy))
    with np.errstate(divide="ignore"):
        dist = np.where(angle > 0.05, 1.2 / np.sin(angle), 0.0)
    depth = np.clip(dist * ray_z * 1000, 0, 8000).astype(np.uint16)
    return DepthFrame(np.repeat(depth, width, axis=1), 0.001, intr, mount, None, "warm-up")
