"""The one model description: grid, classes, anchors, network widths, thresholds.

It is saved inside every checkpoint and in both ONNX files' metadata (key
`agopp.config`); everything that runs a model reads it from there and refuses a
mismatch. Derived numbers (grid shape, feature-map shape, anchors per cell) are
properties, never stored.
"""

from __future__ import annotations

import json
import math
import typing
from dataclasses import dataclass, field
from pathlib import Path

from .config_plain import apply_assignments, flatten_plain, from_plain, to_plain
from .errors import AgoppError, ConfigMismatch, DataError

FORMAT_VERSION = 1
CLASS_NAMES = ("Pothole", "Tree")
PILLAR_VARIANTS = ("pointpillars", "pointpillars+eca", "pointpillars+eucb", "ago")
# The paper's Table 1 baselines (trainer/voxel_model.py): PyTorch only, no ONNX export, no runtime path
VOXEL_VARIANTS = ("second", "voxelnet")
VARIANTS = PILLAR_VARIANTS + VOXEL_VARIANTS


@dataclass(frozen=True)
class GridConfig:
    """The pillar grid in the vehicle frame. Ranges are half-open: lo <= p < hi."""

    x_range_m: tuple[float, float] = (0.0, 6.4)
    y_range_m: tuple[float, float] = (-4.8, 4.8)
    z_range_m: tuple[float, float] = (-0.8, 3.2)
    pillar_size_m: float = 0.08
    max_points_per_pillar: int = 32
    max_pillars: int = 8000
    # Back-projection: every pixel_stride-th pixel in each direction, at most max_points in the
    # grid. 848x480 at stride 2 is 101760 pixels, so the default capacity never cuts a frame
    # (the back-projection fills rows top-down: a cut would drop the nearest ground first).
    max_points: int = 102400
    pixel_stride: int = 2

    @property
    def shape(self) -> tuple[int, int]:
        """(ny, nx) pillars."""
        ny = round((self.y_range_m[1] - self.y_range_m[0]) / self.pillar_size_m)
        nx = round((self.x_range_m[1] - self.x_range_m[0]) / self.pillar_size_m)
        return ny, nx

    def validate(self) -> None:
        for name in ("x_range_m", "y_range_m", "z_range_m"):
            lo, hi = getattr(self, name)
            if not lo < hi:
                raise AgoppError(f"grid.{name} must have lo < hi, got {(lo, hi)}")
        if self.pillar_size_m <= 0:
            raise AgoppError(f"grid.pillar_size_m must be > 0, got {self.pillar_size_m}")
        for name in ("x_range_m", "y_range_m"):
            lo, hi = getattr(self, name)
            n = (hi - lo) / self.pillar_size_m
            if abs(n - round(n)) > 1e-6:
                raise AgoppError(f"grid.{name} {(lo, hi)} is not a whole number of pillars of {self.pillar_size_m} m")
        for name in ("max_points_per_pillar", "max_pillars", "max_points", "pixel_stride"):
            if getattr(self, name) < 1:
                raise AgoppError(f"grid.{name} must be >= 1, got {getattr(self, name)}")


@dataclass(frozen=True)
class AnchorSpec:
    """Anchors of one class: one box size at each yaw, on every feature-map cell. A class may
    have several specs (several sizes, side by side in ModelConfig.anchors)."""

    class_name: str
    size_m: tuple[float, float, float]  # (dx, dy, dz) in the vehicle frame
    center_z_m: float  # anchor centre height in the vehicle frame
    yaws_rad: tuple[float, ...] = (0.0, math.pi / 2)
    matched_iou: float = 0.5  # BEV IoU at or above which an anchor is positive
    unmatched_iou: float = 0.35  # below which it is negative; between: ignored


@dataclass(frozen=True)
class VoxelConfig:
    """The voxel variants' grid and encoder widths (network.variant second or voxelnet; the pillar
    variants ignore it). The voxel grid spans grid's x, y and z ranges; x and y sizes must equal
    grid.pillar_size_m, so the middle's bird's-eye map is the (ny, nx) the shared backbone takes."""

    size_m: tuple[float, float, float] = (0.08, 0.08, 0.2)  # (x, y, z)
    max_points_per_voxel: int = 16  # T: a voxel keeps its first T points
    max_voxels: int = 16000  # about twice the non-empty voxels of a shipped sample frame
    vfe_channels: tuple[int, ...] = (32, 64)  # voxelnet: the stacked VFE layers' output widths
    middle_channels: tuple[int, ...] = (16, 32, 64, 64)  # the 3D middle's stages; each after the first halves z

    def shape(self, grid: GridConfig) -> tuple[int, int, int]:
        """(nz, ny, nx) voxels over grid's ranges."""
        return tuple(round((hi - lo) / s) for (lo, hi), s in
                     zip((grid.z_range_m, grid.y_range_m, grid.x_range_m), self.size_m[::-1]))

    def validate(self, grid: GridConfig) -> None:
        if any(not s > 0 for s in self.size_m):
            raise AgoppError(f"network.voxel.size_m must be > 0, got {self.size_m}")
        if any(abs(s - grid.pillar_size_m) > 1e-9 for s in self.size_m[:2]):
            raise AgoppError(f"network.voxel.size_m x and y {self.size_m[:2]} must equal grid.pillar_size_m "
                             f"{grid.pillar_size_m}: the middle's bird's-eye map is the grid the backbone takes")
        lo, hi = grid.z_range_m
        n = (hi - lo) / self.size_m[2]
        if abs(n - round(n)) > 1e-6:
            raise AgoppError(f"grid.z_range_m {(lo, hi)} is not a whole number of voxels of {self.size_m[2]} m")
        for name in ("max_points_per_voxel", "max_voxels"):
            if getattr(self, name) < 1:
                raise AgoppError(f"network.voxel.{name} must be >= 1, got {getattr(self, name)}")
        if not self.vfe_channels or any(c < 2 or c % 2 for c in self.vfe_channels):
            # a VFE layer's output is its point-wise half beside the voxel's max of it
            raise AgoppError(f"network.voxel.vfe_channels must be one or more even widths, got {self.vfe_channels}")
        if not self.middle_channels or any(c < 1 for c in self.middle_channels):
            raise AgoppError(f"network.voxel.middle_channels must be one or more widths >= 1, got {self.middle_channels}")


@dataclass(frozen=True)
class NetworkConfig:
    variant: str = "ago"
    use_pillar_z_offset: bool = True  # 10 point features (OpenPCDet's zp) instead of the paper's 9
    # r, the registered image's grey value (DESIGN.md); False: r = 0 always, a geometry-only model
    # that does not learn one renderer's or one camera's colours
    use_intensity: bool = True
    pfn_channels: int = 64
    layer_nums: tuple[int, ...] = (3, 5, 5)
    layer_strides: tuple[int, ...] = (2, 2, 2)
    layer_channels: tuple[int, ...] = (64, 128, 256)
    up_strides: tuple[int, ...] = (1, 2, 4)
    up_channels: tuple[int, ...] = (128, 128, 128)
    eca_k: int | None = 5  # explicit kernel size; None: from gamma and b
    eca_gamma: float = 1.0
    eca_b: float = 2.0
    voxel: VoxelConfig = field(default_factory=VoxelConfig)

    # Added after format 1 files were written: a file without them means their default.
    ADDED_AFTER_FORMAT_1: typing.ClassVar[tuple[str, ...]] = ("use_intensity", "voxel")

    @property
    def is_voxel(self) -> bool:
        """SECOND or VoxelNet: voxels in, no pillar net, no ONNX export."""
        return self.variant in VOXEL_VARIANTS

    @property
    def has_eca(self) -> bool:
        return self.variant in ("pointpillars+eca", "ago")

    @property
    def has_eucb(self) -> bool:
        return self.variant in ("pointpillars+eucb", "ago")

    @property
    def n_point_features(self) -> int:
        return 10 if self.use_pillar_z_offset else 9

    @property
    def eca_kernel_size(self) -> int:
        return self.eca_k if self.eca_k is not None else eca_kernel_size(self.pfn_channels, self.eca_gamma, self.eca_b)

    @property
    def head_stride(self) -> int:
        """Pillars per feature-map cell: the first block's stride over the first up-sampling's."""
        return self.layer_strides[0] // self.up_strides[0]

    def validate(self) -> None:
        if self.variant not in VARIANTS:
            raise AgoppError(f"network.variant must be one of {VARIANTS}, got {self.variant!r}")
        n = len(self.layer_nums)
        for name in ("layer_strides", "layer_channels", "up_strides", "up_channels"):
            if len(getattr(self, name)) != n:
                raise AgoppError(f"network.{name} has {len(getattr(self, name))} entries, layer_nums has {n}")
        if self.eca_k is not None and (self.eca_k < 1 or self.eca_k % 2 == 0):
            raise AgoppError(f"network.eca_k must be odd and >= 1, got {self.eca_k}")


def eca_kernel_size(channels: int, gamma: float, b: float) -> int:
    """ECA-Net's k = |log2(C)/gamma + b/gamma|_odd: the nearest odd integer, ties upward.

    At C = 64, gamma = 1, b = 2 this is |8|_odd, a tie between 7 and 9 resolved to 9
    (ECA-Net's code: t = int(|.|); k = t if t odd else t + 1).
    """
    t = int(abs(math.log2(channels) / gamma + b / gamma))
    return t if t % 2 == 1 else t + 1


@dataclass(frozen=True)
class PostprocessConfig:
    score_threshold: float = 0.3
    max_candidates: int = 1000  # top-K before NMS
    nms_iou: float = 0.2  # BEV IoU above which the lower-scored box of a class is suppressed
    max_detections: int = 64  # cap after NMS
    # Each kept box replaced by the score-weighted mean of the candidates of its class over
    # this BEV IoU with it, itself included (runtime/post/box_fusion.py)
    box_fusion: bool = True
    box_fusion_iou: float = 0.5
    # With box fusion, each kept box's score times (the score-weighted mean 3D IoU of its cluster's
    # members with the fused box) ** this: tight boxes rank above loose ones (box_fusion.py); 0: off
    fusion_agreement_exponent: float = 1.0
    # A second network pass over the cloud mirrored left-right, joined before NMS (runtime/post/mirror_pass.py)
    mirror_pass: bool = False
    # Pothole z and dz measured in the cloud around and inside the box (runtime/post/pothole_heights.py)
    pothole_heights_from_points: bool = True
    pothole_rim_ring: float = 1.2  # the ring 1 < r <= this, r in units of the box's half sizes
    pothole_rim_percentile: float = 95.0  # of the ring's z: the box's top
    # A Pothole box is kept only where the cloud shows a depression of at least this (m), and at least
    # noise_factor x the surrounding ground's rms, below the ground around it (runtime/post/pothole_gate.py);
    # 0 turns the gate off
    pothole_min_depression_m: float = 0.03
    pothole_depression_noise_factor: float = 1.5

    # Added after format 1 files were written: a file without them means their default.
    ADDED_AFTER_FORMAT_1: typing.ClassVar[tuple[str, ...]] = (
        "box_fusion", "box_fusion_iou", "mirror_pass", "pothole_heights_from_points", "pothole_rim_ring",
        "pothole_rim_percentile", "pothole_min_depression_m", "pothole_depression_noise_factor",
        "fusion_agreement_exponent")

    def validate(self) -> "PostprocessConfig":
        if not 0.0 <= self.box_fusion_iou < 1.0:
            raise AgoppError(f"post.box_fusion_iou must be in [0, 1), got {self.box_fusion_iou}")
        if not self.pothole_rim_ring > 1.0:
            raise AgoppError(f"post.pothole_rim_ring must be > 1 (a ring outside the box), got {self.pothole_rim_ring}")
        if not 0.0 <= self.pothole_rim_percentile <= 100.0:
            raise AgoppError(f"post.pothole_rim_percentile must be in [0, 100], got {self.pothole_rim_percentile}")
        for name in ("pothole_min_depression_m", "pothole_depression_noise_factor", "fusion_agreement_exponent"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise AgoppError(f"post.{name} must be a finite number >= 0, got {value}")
        return self


def default_anchors() -> tuple[AnchorSpec, ...]:
    # Sizes and centre heights are the mean ground-truth boxes of the simulator's shipped sample
    # (runtime/data/sample: 28 potholes, 60 trees), as OpenPCDet takes the mean box per class.
    return (
        AnchorSpec("Pothole", (0.65, 0.5, 0.2), 0.0, matched_iou=0.5, unmatched_iou=0.35),
        AnchorSpec("Tree", (1.3, 1.0, 2.5), 1.4, matched_iou=0.5, unmatched_iou=0.35),
    )


@dataclass(frozen=True)
class ModelConfig:
    format_version: int = FORMAT_VERSION
    classes: tuple[str, ...] = CLASS_NAMES
    grid: GridConfig = field(default_factory=GridConfig)
    anchors: tuple[AnchorSpec, ...] = field(default_factory=default_anchors)
    network: NetworkConfig = field(default_factory=NetworkConfig)
    post: PostprocessConfig = field(default_factory=PostprocessConfig)

    @property
    def n_anchors_per_cell(self) -> int:
        """A: anchors per feature-map cell, anchor specs (one or more per class) x their yaws."""
        return sum(len(a.yaws_rad) for a in self.anchors)

    @property
    def feature_shape(self) -> tuple[int, int]:
        """(fy, fx) of the head maps."""
        ny, nx = self.grid.shape
        s = self.network.head_stride
        return ny // s, nx // s

    def validate(self) -> "ModelConfig":
        if self.format_version != FORMAT_VERSION:
            raise AgoppError(f"config format_version {self.format_version} is not {FORMAT_VERSION}")
        self.grid.validate()
        self.network.validate()
        if self.network.is_voxel:
            self.network.voxel.validate(self.grid)
        self.post.validate()
        # One AnchorSpec or more per class (sizes of one class side by side), grouped in class order
        names = tuple(a.class_name for a in self.anchors)
        grouped = tuple(dict.fromkeys(names))
        unknown = [n for n in grouped if n not in self.classes]
        if unknown or grouped != self.classes or any(names[i] != names[i + 1] and names[i + 1] in names[:i + 1]
                                                     for i in range(len(names) - 1)):
            raise AgoppError(f"anchors are for classes {names}, config classes are {self.classes}: each class needs "
                             "one anchor spec or more, grouped in the classes' order")
        ny, nx = self.grid.shape
        total = math.prod(self.network.layer_strides)
        if ny % total or nx % total:
            raise AgoppError(f"grid shape {(ny, nx)} must be divisible by the backbone's total stride {total}")
        return self

    def to_dict(self) -> dict:
        return to_plain(self)

    @classmethod
    def from_dict(cls, d: dict, source: str = "config") -> "ModelConfig":
        return from_plain(cls, d, source).validate()

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), sort_keys=True)

    @classmethod
    def from_json(cls, text: str, source: str = "config") -> "ModelConfig":
        try:
            d = json.loads(text)
        except json.JSONDecodeError as e:
            raise DataError(source, f"not JSON: {e.msg}", line=e.lineno) from None
        return cls.from_dict(d, source)


def load_config(path: str | Path) -> ModelConfig:
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as e:
        raise DataError(path, f"cannot read config: {e.strerror}") from None
    return ModelConfig.from_json(text, str(path))


def apply_train_sets(d: dict, assignments: list[str]) -> dict:
    """`--train-set field=value` assignments applied to a TrainConfig's plain dict (agopp-train)."""
    return apply_assignments(d, assignments, "--train-set", "training", "field=value")


def with_overrides(cfg: ModelConfig, assignments: list[str]) -> ModelConfig:
    """Apply `--set section.field=value` overrides (values parsed as JSON, else as strings)."""
    return ModelConfig.from_dict(apply_assignments(cfg.to_dict(), assignments), "--set")


def with_post_overrides(cfg: ModelConfig, assignments: list[str], where: str) -> ModelConfig:
    """with_overrides for post.* fields only: a trained model's other sections are fixed by its
    weights, so a tool that writes a model (agopp-export, agopp-average) may change only these."""
    not_post = [a for a in assignments if not a.startswith("post.")]
    if not_post:
        raise AgoppError(f"--set {not_post[0]!r}: only post.* fields can change in {where} "
                         "(the other sections must match the weights)")
    return with_overrides(cfg, assignments)


def require_same_config(a: ModelConfig, b: ModelConfig, name_a: str, name_b: str) -> None:
    """Raise ConfigMismatch naming the first field where a and b differ, with both values."""
    fa, fb = flatten_plain(a.to_dict()), flatten_plain(b.to_dict())
    for key in sorted(set(fa) | set(fb)):
        va, vb = fa.get(key, "<missing>"), fb.get(key, "<missing>")
        if va != vb:
            raise ConfigMismatch(f"{name_a} has {key}={va}, {name_b} has {vb}")
