"""Sparse 3D convolution from torch's own ops (index grids, gathers, matmuls), for
SECOND's middle (trainer/voxel_model.py): a convolution computed only at active voxels.

Why not spconv: spconv 2.3.8 (CPU wheel, with cumm 0.7.11) runs forward on the CPU, but its
backward calls torch.cuda.current_stream() for CPU tensors too, which raises on a CPU-only torch
build; and with that call bypassed, its CPU scatter-add (GatherCPU::scatter_add, used by the CPU
backward) keeps its row pointers in variables shared by the threads of its parallel loop, so
input gradients come out wrong now and then once torch's OpenMP threads are running
(docs/voxel-models.md). This module is small and checked against dense Conv3d
(tests/trainer/test_voxel_model.py).

Coordinates are (N, 4) int64 (b, iz, iy, ix). An output at o takes, through kernel tap k (a
(kz, ky, kx) offset, z-major order), the input at o * stride - padding + k, as Conv3d does:

    submanifold   outputs exactly at the input sites (stride 1, padding kernel // 2)
    strided       outputs wherever some active input falls in the receptive field (the sparse
                  conv of SECOND: the active set grows by the kernel's reach)
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import nn

Shape3 = tuple[int, int, int]


def kernel_taps(kernel: Shape3) -> torch.Tensor:
    """(K, 3) int64 (kz, ky, kx) offsets, z-major: tap k is weight[k]."""
    grids = torch.meshgrid(*(torch.arange(k) for k in kernel), indexing="ij")
    return torch.stack(grids, dim=-1).reshape(-1, 3)


def _flat(coords: torch.Tensor, shape: Shape3) -> torch.Tensor:
    nz, ny, nx = shape
    return ((coords[:, 0] * nz + coords[:, 1]) * ny + coords[:, 2]) * nx + coords[:, 3]


def conv_output_shape(shape: Shape3, kernel: Shape3, stride: Shape3, padding: Shape3) -> Shape3:
    return tuple((s + 2 * p - k) // st + 1 for s, k, st, p in zip(shape, kernel, stride, padding))


@dataclass(frozen=True)
class Rules:
    """Which input row feeds which output row through which kernel tap (spconv's "indice pairs"),
    as two gather tables, one column per tap: out_table[o, k] is the input row that output o
    reads through tap k, and in_table[i, k] the output row that input i feeds through tap k. A
    missing neighbour reads row N (out_table) or M (in_table): a zero row past the end. A tap
    maps each input to at most one output (o = (i + padding - k) / stride), so in_table is the
    exact inverse of out_table, and the backward pass gathers too instead of scattering."""

    out_table: torch.Tensor  # (M, K) int64 in [0, N]
    in_table: torch.Tensor  # (N, K) int64 in [0, M]
    out_coords: torch.Tensor  # (M, 4) int64 (b, iz, iy, ix)
    out_shape: Shape3

    def pairs(self) -> torch.Tensor:
        """(n, 3) int64 (input row, tap, output row) of every pair that exists, by output row."""
        out_row, tap = (self.out_table < len(self.in_table)).nonzero(as_tuple=True)
        return torch.stack([self.out_table[out_row, tap], tap, out_row], dim=1)


def _unflat(flat: torch.Tensor, shape: Shape3) -> torch.Tensor:
    nz, ny, nx = shape
    ix, rest = flat % nx, flat // nx
    iy, rest = rest % ny, rest // ny
    return torch.stack([rest // nz, rest % nz, iy, ix], dim=1)


@torch.no_grad()
def strided_output_coords(coords: torch.Tensor, shape: Shape3, kernel: Shape3, stride: Shape3,
                          padding: Shape3) -> torch.Tensor:
    """(M, 4) int64 output sites in (b, iz, iy, ix) order: every o with o * stride - padding + k
    an input site for some tap k."""
    out_shape = conv_output_shape(shape, kernel, stride, padding)
    st, pad = torch.tensor(stride), torch.tensor(padding)
    num = coords[:, None, 1:] + pad - kernel_taps(kernel)[None]  # (N, K, 3) = o * stride
    o = torch.div(num, st, rounding_mode="floor")
    ok = ((num % st) == 0).all(2) & (num >= 0).all(2) & (o < torch.tensor(out_shape)).all(2)
    batch = coords[:, None, :1].expand(-1, o.shape[1], 1)
    found = torch.cat([batch, o], dim=2)[ok]
    # an occupancy grid read back in flat order: torch.unique's sorted sites without its sort
    n_frames = int(coords[:, 0].max()) + 1 if len(coords) else 0
    occupied = torch.zeros(n_frames * math.prod(out_shape), dtype=torch.bool)
    occupied[_flat(found, out_shape)] = True
    return _unflat(occupied.nonzero()[:, 0], out_shape)


@torch.no_grad()
def conv_rules(coords: torch.Tensor, shape: Shape3, batch_size: int, kernel: Shape3, stride: Shape3,
               padding: Shape3, out_coords: torch.Tensor | None = None) -> Rules:
    """The rules of a conv from input sites `coords` on a (nz, ny, nx) grid to out_coords (None:
    the input sites, a submanifold conv)."""
    out_shape = conv_output_shape(shape, kernel, stride, padding)
    if out_coords is None:
        out_coords = coords
    N, M = len(coords), len(out_coords)
    # a dense index grid (small at these grids) with one slot past the end for taps off the grid
    n_cells = batch_size * math.prod(shape)
    table = torch.full((n_cells + 1,), N, dtype=torch.int64)
    table[_flat(coords, shape)] = torch.arange(N)
    taps = kernel_taps(kernel)
    K = len(taps)
    at = out_coords[:, None, 1:] * torch.tensor(stride) - torch.tensor(padding) + taps[None]  # (M, K, 3)
    inside = ((at >= 0) & (at < torch.tensor(shape))).all(2)
    nz, ny, nx = shape
    flat = ((out_coords[:, None, 0] * nz + at[:, :, 0]) * ny + at[:, :, 1]) * nx + at[:, :, 2]
    out_table = table[torch.where(inside, flat, n_cells)]  # (M, K)
    # invert: row N collects the missing neighbours' writes and is dropped
    in_table = torch.full((N + 1, K), M, dtype=torch.int64)
    in_table[out_table, torch.arange(K)[None, :].expand(M, K)] = torch.arange(M)[:, None].expand(M, K)
    return Rules(out_table, in_table[:N].contiguous(), out_coords, out_shape)


CHUNK_VALUES = 1 << 20  # floats of one gathered block (4 MB in float32)


def gather_matmul(features: torch.Tensor, table: torch.Tensor, weight: torch.Tensor) -> torch.Tensor:
    """features (N, C) and a gather table (M, K) in [0, N] (N: a zero row) -> (M, c_out): row m
    is the concatenation of features[table[m, k]] over k, times weight (K * C, c_out). In chunks
    of rows, so the gathered (rows, K * C) block stays a few MB."""
    out = features.new_empty(len(table), weight.shape[1])
    for rows, block in gathered_blocks(features, table):
        torch.mm(block, weight, out=out[rows])
    return out


def gathered_blocks(features: torch.Tensor, table: torch.Tensor):
    """Yield (rows, block): block (n, K * C) holds features[table[rows]] rows concatenated over
    the K taps, table[m, k] = N reading a zero row. The block's buffer is reused: use it before
    the next one."""
    M, K = table.shape
    C = features.shape[1]
    padded = torch.cat([features, features.new_zeros(1, C)])
    step = max(1, CHUNK_VALUES // (K * C))
    buffer = features.new_empty(min(step, M) * K, C)
    for start in range(0, M, step):
        rows = slice(start, min(start + step, M))
        index = table[rows].reshape(-1)
        # index_select into a kept buffer: faster than advanced indexing, and allocates nothing
        block = torch.index_select(padded, 0, index, out=buffer[:len(index)])
        yield rows, block.view(-1, K * C)


class _SparseConvFunction(torch.autograd.Function):
    """y = gather(x, out_table) @ W; the backward gathers again rather than keeping the gathered
    block: dx = gather(dy, in_table) @ W^T per tap, dW = gather(x, out_table)^T @ dy."""

    @staticmethod
    def forward(ctx, features, weight, out_table, in_table):
        ctx.save_for_backward(features, weight, out_table, in_table)
        K, c_in, c_out = weight.shape
        return gather_matmul(features, out_table, weight.reshape(K * c_in, c_out))

    @staticmethod
    def backward(ctx, grad):
        features, weight, out_table, in_table = ctx.saved_tensors
        K, c_in, c_out = weight.shape
        grad = grad.contiguous()
        grad_features = grad_weight = None
        if ctx.needs_input_grad[0]:
            grad_features = gather_matmul(grad, in_table, weight.transpose(1, 2).reshape(K * c_out, c_in))
        if ctx.needs_input_grad[1]:
            grad_weight = features.new_zeros(K * c_in, c_out)
            for rows, block in gathered_blocks(features, out_table):
                grad_weight.addmm_(block.T, grad[rows])
            grad_weight = grad_weight.view(K, c_in, c_out)
        return grad_features, grad_weight, None, None


class SparseConv3d(nn.Module):
    """A 3D convolution over active sites, no bias: weight (K, c_in, c_out), K = kernel volume,
    initialised as nn.Conv3d's (uniform within 1 / sqrt(fan_in))."""

    def __init__(self, c_in: int, c_out: int, kernel: Shape3):
        super().__init__()
        self.kernel = kernel
        K = math.prod(kernel)
        bound = 1.0 / math.sqrt(c_in * K)
        self.weight = nn.Parameter(torch.empty(K, c_in, c_out).uniform_(-bound, bound))

    def forward(self, features: torch.Tensor, rules: Rules) -> torch.Tensor:
        """features (N, c_in) at the rules' input sites -> (M, c_out) at rules.out_coords."""
        # one gather and one matmul over all taps: a missing neighbour costs flops on a zero
        # row, but one large matmul beats K small ones plus their scatter-adds on a CPU
        return _SparseConvFunction.apply(features, self.weight, rules.out_table, rules.in_table)
