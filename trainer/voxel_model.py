"""SECOND and VoxelNet in PyTorch, the paper's Table 1 baselines. A voxel feature encoder (VFE)
and a 3D middle turn trainer/voxels.py's voxels into the bird's-eye map (B, C, ny, nx),
C = network.pfn_channels, that the pillar variants' BackboneHead takes; from there on (backbone,
SSD head, targets, losses, decode, scoring) a voxel model is a pillar model. Both use the
PointPillars backbone (transposed-conv up-sampling, no ECA), as the paper's baselines do.

    second    mean VFE (the mean x, y, z, r of a voxel's kept points: OpenPCDet's MeanVFE) ->
              sparse middle (trainer/sparse_conv.py, torch ops; why not spconv: there): submanifold
              convs, and strided sparse convs that halve z (SECOND's VoxelBackBone8x with its x-y
              strides left to the backbone, which has its own) -> z collapsed by a (D, 1, 1)
              sparse conv to C
    voxelnet  stacked VFE (VoxelNet's VFE-1, VFE-2: per point Linear-BN-ReLU beside the voxel's
              max of it; then Linear-BN-ReLU and the max, one vector per voxel) -> Conv3d
              middle, each stage after the first halving z: the first conv in scatter form from
              the voxels alone (its dense input grid is zero elsewhere), the others dense -> z
              collapsed by a (D, 1, 1) conv to C

Middle stage widths are network.voxel.middle_channels; stage 0 keeps z, each later one halves
it (stride 2, padding 1: nz -> ceil(nz / 2)). agopp-export refuses both (ONNX: docs/voxel-models.md).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import torch
from torch import nn

from agopp.runtime.arrays import HeadMaps
from agopp.runtime.config import ModelConfig

from .model import BN_EPS, BN_MOMENTUM, BackboneHead
from .sparse_conv import SparseConv3d, conv_rules, kernel_taps, strided_output_coords

if TYPE_CHECKING:
    from .data import Batch

# VoxelNet's per-point input: x, y, z, r and the offsets from the voxel's kept points' mean
N_VOXELNET_POINT_FEATURES = 7


def middle_depth(nz: int, n_stages: int) -> int:
    """z cells left after the middle's stages: stage 0 keeps z, each later one halves it (ceil)."""
    for _ in range(n_stages - 1):
        nz = (nz + 1) // 2
    return nz


def real_point_mask(n_points: torch.Tensor, T: int) -> torch.Tensor:
    """(V,) counts -> (V, T) bool, True at a voxel's kept points."""
    return torch.arange(T, device=n_points.device)[None, :] < n_points.to(torch.int64)[:, None]


def _norm_real(norm: nn.BatchNorm1d, x: torch.Tensor, is_real: torch.Tensor) -> torch.Tensor:
    """BatchNorm1d over (V, T, C) whose training statistics come from real points only (as PillarNet's)."""
    if norm.training:
        return x.new_zeros(x.shape).index_put((is_real,), norm(x[is_real]))
    return norm(x.reshape(-1, x.shape[-1])).reshape(x.shape)


class MeanVFE(nn.Module):
    """SECOND's encoder as OpenPCDet runs it: each voxel's mean x, y, z, r over its kept points."""

    n_channels = 4

    def forward(self, points: torch.Tensor, n_points: torch.Tensor) -> torch.Tensor:
        """points (V, T, 4) float32, n_points (V,) int -> (V, 4) float32; slots past n_points are ignored."""
        keep = real_point_mask(n_points, points.shape[1])[:, :, None].to(points.dtype)
        return (points * keep).sum(dim=1) / n_points.to(points.dtype)[:, None]


class VFELayer(nn.Module):
    """VoxelNet's VFE layer: per point Linear (no bias) -> BN -> ReLU to c_out / 2, then each
    point's vector beside its voxel's max of them (c_out); padded slots stay zero."""

    def __init__(self, c_in: int, c_out: int):
        super().__init__()
        self.linear = nn.Linear(c_in, c_out // 2, bias=False)
        self.norm = nn.BatchNorm1d(c_out // 2, eps=BN_EPS, momentum=BN_MOMENTUM)

    def forward(self, x: torch.Tensor, is_real: torch.Tensor) -> torch.Tensor:
        """x (V, T, c_in), is_real (V, T) -> (V, T, c_out)."""
        keep = is_real[:, :, None].to(x.dtype)
        h = torch.relu(_norm_real(self.norm, self.linear(x), is_real)) * keep  # (V, T, c/2), >= 0
        voxel_max = h.max(dim=1, keepdim=True).values  # a zeroed padded slot never beats a real one
        return torch.cat([h, voxel_max.expand_as(h)], dim=2) * keep


class StackedVFE(nn.Module):
    """VoxelNet's encoder: per point (x, y, z, r, x - mx, y - my, z - mz), m the mean of the
    voxel's kept points -> VFE layers of `widths` -> Linear-BN-ReLU -> max over the voxel."""

    def __init__(self, widths: tuple[int, ...]):
        super().__init__()
        c_in = [N_VOXELNET_POINT_FEATURES, *widths[:-1]]
        self.layers = nn.ModuleList(VFELayer(ci, co) for ci, co in zip(c_in, widths))
        self.linear = nn.Linear(widths[-1], widths[-1], bias=False)
        self.norm = nn.BatchNorm1d(widths[-1], eps=BN_EPS, momentum=BN_MOMENTUM)
        self.n_channels = widths[-1]

    def forward(self, points: torch.Tensor, n_points: torch.Tensor) -> torch.Tensor:
        """points (V, T, 4) float32, n_points (V,) int -> (V, C) float32; slots past n_points are ignored."""
        is_real = real_point_mask(n_points, points.shape[1])
        keep = is_real[:, :, None].to(points.dtype)
        points = points * keep
        # 1. Point features: the point and its offset from the voxel's mean.
        mean = points[:, :, :3].sum(dim=1, keepdim=True) / n_points.to(points.dtype)[:, None, None]
        x = torch.cat([points, points[:, :, :3] - mean], dim=2) * keep
        # 2. The VFE layers, then the last point-wise layer and the max over each voxel.
        for layer in self.layers:
            x = layer(x, is_real)
        x = torch.relu(_norm_real(self.norm, self.linear(x), is_real)) * keep
        return x.max(dim=1).values


def scatter_to_voxel_grid(vectors: torch.Tensor, coords: torch.Tensor, batch_index: torch.Tensor,
                          batch_size: int, shape: tuple[int, int, int]) -> torch.Tensor:
    """Voxel vectors (V, C) at coords (V, 3) (iz, iy, ix) of frames batch_index (V,) ->
    (B, C, nz, ny, nx) in channels-last memory (torch.channels_last_3d), zero where a cell has
    no voxel. VoxelNet's first conv reads this grid only when traced (ONNX); in training and eval
    it runs from the voxels themselves (scatter_conv3d), and the tests compare the two."""
    nz, ny, nx = shape
    C = vectors.shape[1]
    coords = coords.to(torch.int64)
    flat = ((batch_index.to(torch.int64) * nz + coords[:, 0]) * ny + coords[:, 1]) * nx + coords[:, 2]
    grid = vectors.new_zeros(batch_size * nz * ny * nx, C).index_put((flat,), vectors)
    # (B, nz, ny, nx, C) viewed as (B, C, nz, ny, nx) is channels-last already: no copy
    return grid.view(batch_size, nz, ny, nx, C).permute(0, 4, 1, 2, 3)


def _bn_relu_3d(c: int) -> list[nn.Module]:
    return [nn.BatchNorm3d(c, eps=BN_EPS, momentum=BN_MOMENTUM), nn.ReLU()]


@torch.no_grad()
def scatter_rows(coords: torch.Tensor, batch_index: torch.Tensor, batch_size: int,
                 shape: tuple[int, int, int]) -> torch.Tensor:
    """(V, 27) int64: the output cell that voxel v feeds through tap k of a 3x3x3 conv with
    padding 1 (kernel_taps order, z-major), the voxel's cell + 1 - k, as a row of the
    channels-last (B * nz * ny * nx, C) output; a cell off the grid (what zero padding drops)
    is row B * nz * ny * nx, one past the end."""
    nz, ny, nx = shape
    at = coords.to(torch.int64)[:, None, :] + 1 - kernel_taps((3, 3, 3))[None]  # (V, 27, 3)
    inside = ((at >= 0) & (at < torch.tensor(shape))).all(2)
    flat = ((batch_index.to(torch.int64)[:, None] * nz + at[:, :, 0]) * ny + at[:, :, 1]) * nx + at[:, :, 2]
    return torch.where(inside, flat, batch_size * nz * ny * nx)


class _ScatterConvFunction(torch.autograd.Function):
    """The 3x3x3 conv (padding 1, no bias) of a grid that is zero but at V voxels, in scatter
    form: y = x @ W, W (c_in, 27 * c_out), each tap's rows added into the output at their cells
    (rows: scatter_rows, a missing cell row n_cells, dropped). Backward gathers the output
    gradient at those cells: dx = G @ W^T, dW = x^T @ G, G (V, 27 * c_out)."""

    @staticmethod
    def forward(ctx, features, weight, rows, batch_size, shape):
        ctx.save_for_backward(features, weight, rows)
        c_out, c_in = weight.shape[:2]
        w = weight.reshape(c_out, c_in, 27).permute(1, 2, 0).reshape(c_in, 27 * c_out)
        n_cells = batch_size * math.prod(shape)
        out = features.new_zeros(n_cells + 1, c_out)
        out.index_add_(0, rows.reshape(-1), torch.mm(features, w).view(-1, c_out))
        ctx.dense = (batch_size, *shape)
        return out[:n_cells].view(batch_size, *shape, c_out).permute(0, 4, 1, 2, 3).contiguous()

    @staticmethod
    def backward(ctx, grad):
        features, weight, rows = ctx.saved_tensors
        c_out, c_in = weight.shape[:2]
        n_cells = math.prod(ctx.dense)
        # the output gradient channels last, with a zero row past the end for the dropped taps
        padded = grad.new_zeros(n_cells + 1, c_out)
        padded[:n_cells].view(*ctx.dense, c_out).copy_(grad.permute(0, 2, 3, 4, 1))
        gathered = torch.index_select(padded, 0, rows.reshape(-1)).view(len(rows), 27 * c_out)
        w = weight.reshape(c_out, c_in, 27).permute(1, 2, 0).reshape(c_in, 27 * c_out)
        grad_features = grad_weight = None
        if ctx.needs_input_grad[0]:
            grad_features = torch.mm(gathered, w.T)
        if ctx.needs_input_grad[1]:
            grad_weight = torch.mm(features.T, gathered).view(c_in, 27, c_out).permute(2, 0, 1).reshape(weight.shape)
        return grad_features, grad_weight, None, None, None


def scatter_conv3d(vectors: torch.Tensor, coords: torch.Tensor, batch_index: torch.Tensor, batch_size: int,
                   shape: tuple[int, int, int], weight: torch.Tensor) -> torch.Tensor:
    """conv3d(scatter_to_voxel_grid(vectors, coords, batch_index, batch_size, shape), weight,
    padding=1) for a (c_out, c_in, 3, 3, 3) weight, from the V voxels alone: (B, c_out, nz, ny,
    nx) contiguous, differentiable in vectors and weight."""
    # a custom Function rather than torch ops (mm, index_add, slice, permute) under autograd: the
    # same arithmetic, 0.41 s against 0.49 s forward and backward at batch 4 (docs/voxel-models.md)
    return _ScatterConvFunction.apply(vectors, weight, scatter_rows(coords, batch_index, batch_size, shape),
                                      batch_size, shape)


class DenseMiddle(nn.Module):
    """VoxelNet's middle: Conv3d 3x3x3 + BN + ReLU per stage (stride (2, 1, 1) after the first),
    then a (D, 1, 1) conv + BN + ReLU collapsing z: voxel vectors on a (nz, ny, nx) grid ->
    (B, c_out, ny, nx). The first conv reads a grid that is zero but at the voxels (about 4 %
    of the cells): it runs in scatter form from the voxels alone (scatter_conv3d, the same
    function as net[0] on the dense grid); the later stages are dense."""

    def __init__(self, c_in: int, widths: tuple[int, ...], shape: tuple[int, int, int], c_out: int):
        super().__init__()
        self.shape = shape
        layers: list[nn.Module] = []
        for i, c in enumerate(widths):
            layers += [nn.Conv3d(c_in if i == 0 else widths[i - 1], c, 3, stride=(1 if i == 0 else 2, 1, 1),
                                 padding=1, bias=False), *_bn_relu_3d(c)]
        D = middle_depth(shape[0], len(widths))
        layers += [nn.Conv3d(widths[-1], c_out, (D, 1, 1), bias=False), *_bn_relu_3d(c_out)]
        self.net = nn.Sequential(*layers)

    def forward(self, vectors: torch.Tensor, coords: torch.Tensor, batch_index: torch.Tensor,
                batch_size: int) -> torch.Tensor:
        """vectors (V, c_in) at coords (V, 3) int (iz, iy, ix) of frames batch_index (V,) ->
        (B, c_out, ny, nx)."""
        # traced (the ONNX exporter), the plain chain over the dense grid: the tracer would keep
        # a custom Function's output as a constant, and the exporter takes no memory formats
        traced = torch.jit.is_tracing() or torch.onnx.is_in_onnx_export()
        if traced:
            x = self.net[0](scatter_to_voxel_grid(vectors, coords, batch_index, batch_size, self.shape).contiguous())
        else:
            x = scatter_conv3d(vectors, coords, batch_index, batch_size, self.shape, self.net[0].weight)
        conv_format = torch.contiguous_format if traced else torch.channels_last_3d
        for layer in self.net[1:]:
            if isinstance(layer, nn.Conv3d):
                # oneDNN's Conv3d is about 1.6 times faster in channels-last memory on this CPU,
                # but BatchNorm3d's training statistics there lose accuracy (5e-3 off float64 at
                # 2 x 20 x 120 x 80 cells, 6e-7 in contiguous memory): convs in channels-last,
                # the rest contiguous
                x = layer(x.contiguous(memory_format=conv_format)).contiguous()
            else:
                x = layer(x)
        return x[:, :, 0]


class SparseMiddle(nn.Module):
    """SECOND's middle over active voxels only (trainer/sparse_conv.py): stage 0 two submanifold
    3x3x3 convs, each later stage a strided sparse conv (stride (2, 1, 1), which also grows the
    active set by one cell each way) and two submanifold convs, each + BN + ReLU; then a
    (D, 1, 1) sparse conv + BN + ReLU collapsing z, made dense: voxel vectors -> (B, c_out, ny, nx)."""

    def __init__(self, c_in: int, widths: tuple[int, ...], shape: tuple[int, int, int], c_out: int):
        super().__init__()
        self.shape = shape
        self.strided = nn.ModuleList(SparseConv3d(widths[i - 1], widths[i], (3, 3, 3)) for i in range(1, len(widths)))
        self.subm = nn.ModuleList(
            nn.ModuleList([SparseConv3d(c_in if i == 0 else c, c, (3, 3, 3)), SparseConv3d(c, c, (3, 3, 3))])
            for i, c in enumerate(widths))
        self.depth = middle_depth(shape[0], len(widths))
        self.collapse = SparseConv3d(widths[-1], c_out, (self.depth, 1, 1))
        # one BN per conv, in the order they run
        norm_widths = [widths[0], widths[0]] + [c for c in widths[1:] for _ in range(3)] + [c_out]
        self.norms = nn.ModuleList(nn.BatchNorm1d(c, eps=BN_EPS, momentum=BN_MOMENTUM) for c in norm_widths)

    def forward(self, vectors: torch.Tensor, coords: torch.Tensor, batch_index: torch.Tensor,
                batch_size: int) -> torch.Tensor:
        """vectors (V, c_in) float32 at coords (V, 3) int (iz, iy, ix) of frames batch_index (V,)
        -> (B, c_out, ny, nx) float32."""
        sites = torch.cat([batch_index[:, None].to(torch.int64), coords.to(torch.int64)], dim=1)
        shape, x = self.shape, vectors
        norms = iter(self.norms)

        def conv_bn_relu(conv, features, rules):
            return torch.relu(next(norms)(conv(features, rules)))

        # 1. Stages: [strided sparse conv], then two submanifold convs sharing one rule book.
        for i, (first, second) in enumerate(self.subm):
            if i > 0:
                out_sites = strided_output_coords(sites, shape, (3, 3, 3), (2, 1, 1), (1, 1, 1))
                rules = conv_rules(sites, shape, batch_size, (3, 3, 3), (2, 1, 1), (1, 1, 1), out_sites)
                x = conv_bn_relu(self.strided[i - 1], x, rules)
                sites, shape = out_sites, rules.out_shape
            rules = conv_rules(sites, shape, batch_size, (3, 3, 3), (1, 1, 1), (1, 1, 1))
            x = conv_bn_relu(second, conv_bn_relu(first, x, rules), rules)
        # 2. Collapse z (depth D, stride D: one output layer), then the dense bird's-eye map.
        kernel = (self.depth, 1, 1)
        out_sites = strided_output_coords(sites, shape, kernel, kernel, (0, 0, 0))
        rules = conv_rules(sites, shape, batch_size, kernel, kernel, (0, 0, 0), out_sites)
        x = conv_bn_relu(self.collapse, x, rules)
        _, ny, nx = rules.out_shape
        flat = (out_sites[:, 0] * ny + out_sites[:, 2]) * nx + out_sites[:, 3]
        bev = x.new_zeros(batch_size * ny * nx, x.shape[1]).index_put((flat,), x)
        return bev.view(batch_size, ny, nx, -1).permute(0, 3, 1, 2).contiguous()


class Second(nn.Module):
    """SECOND over a batch of voxelized frames: mean VFE -> sparse middle -> BackboneHead."""

    def __init__(self, cfg: ModelConfig):
        super().__init__()
        cfg.validate()
        self.cfg = cfg
        vox = cfg.network.voxel
        self.vfe = MeanVFE()
        self.middle = SparseMiddle(MeanVFE.n_channels, vox.middle_channels, vox.shape(cfg.grid),
                                   cfg.network.pfn_channels)
        self.backbone_head = BackboneHead(cfg)

    def forward(self, batch: "Batch") -> HeadMaps:
        """Batch of voxels (features (V, T, 4), n_points (V,), cells (V, 3) (iz, iy, ix), batch_index
        (V,), batch_size) -> HeadMaps of torch tensors, (B, ., fy, fx) each."""
        vectors = self.vfe(batch.features, batch.n_points)
        bev = self.middle(vectors, batch.cells, batch.batch_index, batch.batch_size)
        return HeadMaps(*self.backbone_head(bev))


class VoxelNet(nn.Module):
    """VoxelNet over a batch of voxelized frames: stacked VFE -> dense middle (its first conv from the
    voxels, scatter form) -> BackboneHead."""

    def __init__(self, cfg: ModelConfig):
        super().__init__()
        cfg.validate()
        self.cfg = cfg
        vox = cfg.network.voxel
        self.shape = vox.shape(cfg.grid)
        self.vfe = StackedVFE(vox.vfe_channels)
        self.middle = DenseMiddle(self.vfe.n_channels, vox.middle_channels, self.shape, cfg.network.pfn_channels)
        self.backbone_head = BackboneHead(cfg)

    def forward(self, batch: "Batch") -> HeadMaps:
        """As Second.forward."""
        vectors = self.vfe(batch.features, batch.n_points)
        bev = self.middle(vectors, batch.cells, batch.batch_index, batch.batch_size)
        return HeadMaps(*self.backbone_head(bev))


def dense_middle_macs(cfg: ModelConfig) -> int:
    """Multiply-accumulates of VoxelNet's dense middle (batch 1) on cfg's voxel grid: per Conv3d,
    output elements x input channels x kernel volume. (SECOND's sparse middle depends on the cloud.)"""
    vox = cfg.network.voxel
    nz, ny, nx = vox.shape(cfg.grid)
    total, c_in = 0, vox.vfe_channels[-1]
    for i, c in enumerate(vox.middle_channels):
        nz = nz if i == 0 else (nz + 1) // 2
        total += nz * ny * nx * c * c_in * 27
        c_in = c
    return total + ny * nx * cfg.network.pfn_channels * c_in * nz  # the collapse: kernel depth nz = D
