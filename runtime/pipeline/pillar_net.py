"""The pillar net (PFN) run in numba over a pillar's real points, with the weights read back from pfn.onnx.

pfn.onnx computes, for each pillar, the max over its real points k of relu(BN(f_k W)), the padding
slots masked out. BatchNorm at inference is a per-channel affine map, so the whole net is
relu(max_k (f_k W' + b')) with W' (F, C) and b' (C,). onnxruntime runs it over every slot, padding
included (on the sample frames a pillar holds 7.8 of its 16 slots), in six passes over (P, M, C);
the kernel here reads each real point once. It is the same net, not a copy of it:

- W' and b' are read back from the session itself (`read_pfn_affine`), never from torch or the
  ONNX file's initializers (the runtime installs without the onnx package): a one-point pillar
  x = t e_f gives relu(t W'_f + b'), and two values of t on the side where both are positive
  give W'_f and b'. A channel that is zero for every probe is dead (W'_f = 0, b' <= 0) and
  stays zero here too.
- `fast_pfn` then compares the kernel with the session on random pillars; a graph that is not
  this affine-relu-max (an int8 PFN, say) does not match and the detector keeps onnxruntime.

The mirror pass (runtime/post/mirror_pass.py) needs the vectors of the y-mirrored cloud. On a grid
symmetric in y the mirrored cloud has the same pillars, in the same order with the same points, at
cells iy -> ny - 1 - iy, and only the features that carry y change sign (pillars.Y_FEATURES).
So f W' splits into a part that keeps its sign and one that flips, and one loop gives both
passes' vectors: z = z_even + z_odd, z_mirrored = z_even - z_odd.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field

import numba
import numpy as np
from numba import njit, prange

from ..config import GridConfig
from .pillars import Y_FEATURES

# Probe magnitudes, smallest first: the first t at which both t and 2t give positive outputs is
# used, so t |W'| is at most about 16 |b'| there and float32 keeps both to ~1e-6. A weight still
# unlit at the last t is below |b'| / 2e6: it moves a vector by < 1e-5 at the grid's coordinates.
PROBE_T = tuple(8.0 ** k for k in range(8))
# Agreement with the session that makes the kernel the detector's PFN: float32 sums in another order.
MATCH_ATOL = 1e-4
MATCH_RTOL = 1e-4


@dataclass(frozen=True)
class PfnAffine:
    """The PFN with its BatchNorm folded in: vectors = relu(max over real points of f @ weight + bias)."""

    weight: np.ndarray  # (F, C) float32
    bias: np.ndarray  # (C,) float32
    # weight split by how its features behave under y -> -y (Y_FEATURES in weight_odd, the rest in
    # weight_even), for the mirrored vectors; made once here, not on every frame
    weight_even: np.ndarray = field(init=False, repr=False)
    weight_odd: np.ndarray = field(init=False, repr=False)

    def __post_init__(self):
        odd = (mirror_feature_signs(self.weight.shape[0]) < 0)[:, None]
        object.__setattr__(self, "weight_even", np.where(odd, 0.0, self.weight).astype(np.float32))
        object.__setattr__(self, "weight_odd", np.where(odd, self.weight, 0.0).astype(np.float32))


def read_pfn_affine(run_pfn, n_slots: int, n_features: int) -> PfnAffine:
    """W' and b' of a session's PFN from one-point pillars (module docstring).

    run_pfn(features (P, M, F) float32, n_points (P,) int32) -> (P, C) is the session's call.
    """
    F, T = n_features, len(PROBE_T)
    # pillars: for each t, for each f, for sign +/-: the point sign * t * e_f, then the same at 2t
    coeff = np.array([[s * t, s * 2 * t] for t in PROBE_T for s in (1.0, -1.0)], np.float64)  # (2T, 2)
    features = np.zeros((2 * T * 2 * F, n_slots, F), np.float32)
    for r, (a1, a2) in enumerate(coeff):
        for f in range(F):
            features[(r * 2 + 0) * F + f, 0, f] = a1
            features[(r * 2 + 1) * F + f, 0, f] = a2
    out = np.asarray(run_pfn(features, np.ones(len(features), np.int32)), np.float64)
    C = out.shape[1]
    out = out.reshape(2 * T, 2, F, C)
    weight = np.zeros((F, C))
    bias_votes = np.full((F, C), np.nan)
    for f in range(F):
        for c in range(C):
            for r, (a1, a2) in enumerate(coeff):
                v1, v2 = out[r, 0, f, c], out[r, 1, f, c]
                if v1 > 0 and v2 > 0:
                    # v = a W + b at a = a1 and a2 = 2 a1
                    weight[f, c] = (v2 - v1) / (a2 - a1)
                    bias_votes[f, c] = 2 * v1 - v2
                    break
    # b' is one number per channel: every f that saw it gives it; a channel no probe lit is dead,
    # and b' = 0 keeps it at 0 like the session (relu of a non-positive bias)
    bias = np.zeros(C)
    for c in range(C):
        votes = bias_votes[:, c][~np.isnan(bias_votes[:, c])]
        if len(votes):
            bias[c] = np.median(votes)
    return PfnAffine(weight.astype(np.float32), np.asarray(bias, np.float32))


# libgomp's defaults when neither is set: after each parallel loop its workers spin for about
# 300000 rounds (measured 4-7 ms of a core on the 2-core EPYC) before they sleep. The PFN's loop is
# followed at once by scatter and the backbone, whose onnxruntime threads then share the cores with
# the spinning workers. Asleep between loops, a worker wakes in microseconds.
OMP_SPIN_VARIABLES = ("OMP_WAIT_POLICY", "GOMP_SPINCOUNT")


def start_numba_threads() -> int:
    """Start numba's thread pool (once per process; later calls only return its size) with OpenMP's
    workers passive between loops, unless the environment says otherwise. libgomp reads the policy
    once, when numba loads it here; the variable is then put back, so an OpenMP library loaded
    later (torch's own libgomp) keeps its defaults."""
    if any(v in os.environ for v in OMP_SPIN_VARIABLES):
        return numba.get_num_threads()
    os.environ["OMP_WAIT_POLICY"] = "PASSIVE"
    try:
        return numba.get_num_threads()
    finally:
        del os.environ["OMP_WAIT_POLICY"]


# The pillars are split into one block per numba thread, each with its own scratch vector (an
# allocation per pillar would cost more than the pillar): on two cores the frame's PFN halves.
# A point's 9 or 10 features are read into scalars once, and each channel's sum runs over them in
# one expression, in feature order: the loop over channels then keeps no running sum in memory, so
# it vectorizes without the aliasing checks that cost more than its arithmetic at C = 32 (1.4x on
# the EPYC of issue 24). The sum is bias + x0 w0 + x1 w1 + ..., the order of the loop it replaced,
# so the vectors are that loop's bit for bit (tests/runtime/test_pillar_net.py). Only F = 9 or 10
# (runtime/pipeline/pillars.py's features) is taken; _check refuses another F.
@njit(cache=True, fastmath=True, parallel=True)
def _pillar_vectors_kernel(features, n_points, weight, bias, out, n_blocks):
    F, C = weight.shape
    P = n_points.shape[0]
    has_zp = F == 10
    for b in prange(n_blocks):
        best = np.empty(C, np.float32)
        for p in range(b * P // n_blocks, (b + 1) * P // n_blocks):
            best[:] = -np.inf
            for k in range(n_points[p]):
                x0, x1, x2, x3, x4 = features[p, k, 0], features[p, k, 1], features[p, k, 2], features[p, k, 3], \
                    features[p, k, 4]
                x5, x6, x7, x8 = features[p, k, 5], features[p, k, 6], features[p, k, 7], features[p, k, 8]
                x9 = features[p, k, 9] if has_zp else np.float32(0.0)
                for c in range(C):
                    z = bias[c]
                    z += x0 * weight[0, c]
                    z += x1 * weight[1, c]
                    z += x2 * weight[2, c]
                    z += x3 * weight[3, c]
                    z += x4 * weight[4, c]
                    z += x5 * weight[5, c]
                    z += x6 * weight[6, c]
                    z += x7 * weight[7, c]
                    z += x8 * weight[8, c]
                    if has_zp:
                        z += x9 * weight[9, c]
                    best[c] = max(best[c], z)
            for c in range(C):
                out[p, c] = max(best[c], np.float32(0.0))


# The same with the mirrored pass's vectors: the features that keep their sign under y -> -y (0, 2,
# 3, 4, 6, 7, 9) sum into z_even from the bias, those that flip (Y_FEATURES: 1, 5, 8) into z_odd from
# 0, each in feature order; the weights of the other group are zero in weight_even / weight_odd and
# are skipped (a zero term adds exactly nothing), so each pass reads 9 or 10 weights per channel,
# not twice that.
@njit(cache=True, fastmath=True, parallel=True)
def _pillar_vectors_mirrored_kernel(features, n_points, weight_even, weight_odd, bias, out, out_mirrored, n_blocks):
    F, C = weight_even.shape
    P = n_points.shape[0]
    has_zp = F == 10
    for b in prange(n_blocks):
        best = np.empty(C, np.float32)
        best_m = np.empty(C, np.float32)
        for p in range(b * P // n_blocks, (b + 1) * P // n_blocks):
            best[:] = -np.inf
            best_m[:] = -np.inf
            for k in range(n_points[p]):
                x0, x1, x2, x3, x4 = features[p, k, 0], features[p, k, 1], features[p, k, 2], features[p, k, 3], \
                    features[p, k, 4]
                x5, x6, x7, x8 = features[p, k, 5], features[p, k, 6], features[p, k, 7], features[p, k, 8]
                x9 = features[p, k, 9] if has_zp else np.float32(0.0)
                for c in range(C):
                    z_even = bias[c]
                    z_even += x0 * weight_even[0, c]
                    z_even += x2 * weight_even[2, c]
                    z_even += x3 * weight_even[3, c]
                    z_even += x4 * weight_even[4, c]
                    z_even += x6 * weight_even[6, c]
                    z_even += x7 * weight_even[7, c]
                    if has_zp:
                        z_even += x9 * weight_even[9, c]
                    z_odd = x1 * weight_odd[1, c]
                    z_odd += x5 * weight_odd[5, c]
                    z_odd += x8 * weight_odd[8, c]
                    best[c] = max(best[c], z_even + z_odd)
                    best_m[c] = max(best_m[c], z_even - z_odd)
            for c in range(C):
                out[p, c] = max(best[c], np.float32(0.0))
                out_mirrored[p, c] = max(best_m[c], np.float32(0.0))


def _n_blocks(n_pillars: int) -> int:
    return max(1, min(numba.get_num_threads(), n_pillars))


def _check(features: np.ndarray, n_points: np.ndarray, affine: PfnAffine, out: np.ndarray) -> None:
    P = len(n_points)
    if affine.weight.shape[0] not in (9, 10):
        raise ValueError(f"the kernels take 9 or 10 point features, the weights have {affine.weight.shape[0]}")
    if features.dtype != np.float32 or features.ndim != 3 or features.shape[0] != P \
            or features.shape[2] != affine.weight.shape[0]:
        raise ValueError(f"features must be ({P}, M, {affine.weight.shape[0]}) float32, got "
                         f"{features.dtype} {features.shape}")
    if n_points.dtype != np.int32 or (P and (n_points.min() < 1 or n_points.max() > features.shape[1])):
        raise ValueError(f"n_points must be int32 in 1..{features.shape[1]}")
    if out.dtype != np.float32 or out.shape[0] < P or out.shape[1:] != affine.bias.shape:
        raise ValueError(f"out must be a (>= {P}, {affine.bias.shape[0]}) float32 buffer, got {out.dtype} {out.shape}")


def pillar_vectors(features: np.ndarray, n_points: np.ndarray, affine: PfnAffine, out: np.ndarray) -> np.ndarray:
    """Pillars' features (P, M, F) float32 and n_points (P,) int32 -> out[:P], (P, C) float32."""
    _check(features, n_points, affine, out)
    P = len(n_points)
    _pillar_vectors_kernel(features, n_points, affine.weight, affine.bias, out, _n_blocks(P))
    return out[:P]


def mirror_feature_signs(n_features: int) -> np.ndarray:
    """(F,) float32: -1 for the features that change sign when the cloud is mirrored in y, else 1."""
    signs = np.ones(n_features, np.float32)
    signs[list(Y_FEATURES)] = -1.0
    return signs


def pillar_vectors_and_mirrored(features: np.ndarray, n_points: np.ndarray, affine: PfnAffine, out: np.ndarray,
                                out_mirrored: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The pillars' vectors and those of the same pillars in the y-mirrored cloud: (out[:P], out_mirrored[:P])."""
    _check(features, n_points, affine, out)
    _check(features, n_points, affine, out_mirrored)
    P = len(n_points)
    _pillar_vectors_mirrored_kernel(features, n_points, affine.weight_even, affine.weight_odd, affine.bias, out,
                                    out_mirrored, _n_blocks(P))
    return out[:P], out_mirrored[:P]


def is_y_symmetric(grid: GridConfig) -> bool:
    """True when y -> -y maps the grid's cells onto its cells: iy -> ny - 1 - iy."""
    lo, hi = grid.y_range_m
    return abs(lo + hi) <= 1e-9 * max(1.0, abs(hi))


def mirror_cells(cells: np.ndarray, ny: int, out: np.ndarray) -> np.ndarray:
    """(P, 2) int32 (iy, ix) -> out[:P], the cells of the same pillars in the y-mirrored cloud."""
    P = len(cells)
    m = out[:P]
    m[:, 0] = ny - 1 - cells[:, 0]
    m[:, 1] = cells[:, 1]
    return m


def fast_pfn(run_pfn, n_slots: int, n_features: int, seed: int = 0) -> tuple[PfnAffine | None, str]:
    """(affine, why): the session's PFN as an affine map when the kernel reproduces the session on
    random pillars, else (None, the reason); the detector then runs the session."""
    try:
        affine = read_pfn_affine(run_pfn, n_slots, n_features)
    except Exception as err:  # a graph of another shape: keep onnxruntime
        return None, f"the PFN's weights could not be read back: {err}"
    rng = np.random.default_rng(seed)
    P = 256
    n_points = rng.integers(1, n_slots + 1, size=P).astype(np.int32)
    features = rng.normal(0.0, 1.0, size=(P, n_slots, n_features)).astype(np.float32)
    features *= (np.arange(n_slots)[None, :] < n_points[:, None])[..., None]
    want = np.asarray(run_pfn(features, n_points), np.float32)
    if want.shape != (P, affine.bias.shape[0]):
        return None, f"the PFN gives {want.shape}, the read-back weights ({P}, {affine.bias.shape[0]})"
    got = pillar_vectors(features, n_points, affine, np.empty_like(want))
    err = np.abs(got - want) - (MATCH_ATOL + MATCH_RTOL * np.abs(want))
    if err.max() > 0:
        return None, f"the PFN is not an affine-relu-max net (off by {np.abs(got - want).max():.2g})"
    return affine, "numba"
