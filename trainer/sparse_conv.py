"""Sparse 3D convolution from torch's own ops (index lookup, gather, matmul, index_add), for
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
    one entry per (input, tap, output) triple, grouped by tap, ascending output rows within a tap."""

    in_index: torch.Tensor  # (n,) int64 rows of the input features
    tap: torch.Tensor  # (n,) int64 kernel taps, z-major, ascending
    out_index: torch.Tensor  # (n,) int64 rows of the output
    tap_counts: tuple[int, ...]  # entries of each tap, K of them
    out_coords: torch.Tensor  # (M, 4) int64 (b, iz, iy, ix)
    out_shape: Shape3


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
    return _unflat(torch.unique(_flat(found, out_shape)), out_shape)


@torch.no_grad()
def conv_rules(coords: torch.Tensor, shape: Shape3, batch_size: int, kernel: Shape3, stride: Shape3,
               padding: Shape3, out_coords: torch.Tensor | None = None) -> Rules:
    """The rules of a conv from input sites `coords` on a (nz, ny, nx) grid to out_coords (None:
    the input sites, a submanifold conv)."""
    out_shape = conv_output_shape(shape, kernel, stride, padding)
    if out_coords is None:
        out_coords = coords
    table = torch.full((batch_size * math.prod(shape),), -1, dtype=torch.int64)
    table[_flat(coords, shape)] = torch.arange(len(coords))
    st, pad = torch.tensor(stride), torch.tensor(padding)
    taps = kernel_taps(kernel)
    at = out_coords[:, None, 1:] * st - pad + taps[None]  # (M, K, 3) input cell of each tap
    inside = ((at >= 0) & (at < torch.tensor(shape))).all(2)
    out_row, tap = inside.nonzero(as_tuple=True)
    source = table[_flat(torch.cat([out_coords[out_row, :1], at[out_row, tap]], dim=1), shape)]
    hit = source >= 0
    source, tap, out_row = source[hit], tap[hit], out_row[hit]
    # by tap, and within a tap by output row: index_add_ into ascending rows is many times faster
    # on a CPU than into scattered ones (and a tap meets each output row at most once)
    order = torch.argsort(tap * len(out_coords) + out_row)
    counts = torch.bincount(tap, minlength=len(taps)).tolist()
    return Rules(source[order], tap[order], out_row[order], tuple(counts), out_coords, out_shape)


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
        out = features.new_zeros(len(rules.out_coords), self.weight.shape[2])
        start = 0
        # gather, matmul, scatter-add tap by tap: only the pairs that exist cost flops
        for k, n in enumerate(rules.tap_counts):
            if n:
                rows = slice(start, start + n)
                out.index_add_(0, rules.out_index[rows], features[rules.in_index[rows]] @ self.weight[k])
            start += n
        return out
