"""Depth image -> points (N, 4) in the vehicle frame, cropped to a range (numba).

    z = d * depth_scale;  X_optical = (z (u - cx) / fx, z (v - cy) / fy, z)
    X_vehicle = A^-1 . R_tilt^T . X_optical + C
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from ..console import is_numba_cached
from ..geometry.frames import A_RECT_FROM_VEHICLE, Intrinsics, Mount, R_tilt


@dataclass(frozen=True)
class CropRange:
    """Half-open box lo <= p < hi in the vehicle frame."""

    lo: tuple[float, float, float]
    hi: tuple[float, float, float]

    @classmethod
    def from_grid(cls, grid) -> "CropRange":
        return cls((grid.x_range_m[0], grid.y_range_m[0], grid.z_range_m[0]),
                   (grid.x_range_m[1], grid.y_range_m[1], grid.z_range_m[1]))

    @classmethod
    def unbounded(cls) -> "CropRange":
        inf = float("inf")
        return cls((-inf, -inf, -inf), (inf, inf, inf))


@dataclass(frozen=True)
class BackprojectResult:
    points: np.ndarray  # (N, 4) float32 x, y, z, r in the vehicle frame; a view into the buffer
    n_valid_pixels: int  # sampled pixels with depth > 0
    n_cropped: int  # valid pixels outside the crop range
    n_dropped_capacity: int  # inside the range but past the buffer's capacity
    stride: int = 1  # the pixel stride that was used


def vehicle_from_optical_matrix(mount: Mount) -> np.ndarray:
    """A^-1 . R_tilt^T, (3, 3) float64."""
    return A_RECT_FROM_VEHICLE.T @ R_tilt(mount).T


# nogil: Detector.front may run in a thread of its own beside the network (benchmarks/in_flight.py)
@njit(cache=True, nogil=True)
def _backproject_kernel(depth, stride, depth_scale, fx, fy, cx, cy, M, cz, gray, has_gray, lo, hi, out):
    H, W = depth.shape
    cap = out.shape[0]
    n = 0
    n_valid = 0
    n_cropped = 0
    n_over = 0
    inv_fx = 1.0 / fx
    inv_fy = 1.0 / fy
    for v in range(0, H, stride):
        yo_scale = (v - cy) * inv_fy
        for u in range(0, W, stride):
            d = depth[v, u]
            if d == 0:
                continue
            n_valid += 1
            z = d * depth_scale
            xo = z * (u - cx) * inv_fx
            yo = z * yo_scale
            x = M[0, 0] * xo + M[0, 1] * yo + M[0, 2] * z
            y = M[1, 0] * xo + M[1, 1] * yo + M[1, 2] * z
            zz = M[2, 0] * xo + M[2, 1] * yo + M[2, 2] * z + cz
            if not (lo[0] <= x < hi[0] and lo[1] <= y < hi[1] and lo[2] <= zz < hi[2]):
                n_cropped += 1
                continue
            if n >= cap:
                n_over += 1
                continue
            out[n, 0] = x
            out[n, 1] = y
            out[n, 2] = zz
            out[n, 3] = gray[v, u] / 255.0 if has_gray else 0.0
            n += 1
    return n, n_valid, n_cropped, n_over


def grey_from_bgr(image: np.ndarray) -> np.ndarray:
    """(H, W, 3) uint8 BGR -> (H, W) uint8 grey (ITU-R 601 weights, as OpenCV)."""
    import cv2

    return cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)


def backproject_depth(
    depth: np.ndarray,
    intrinsics: Intrinsics,
    depth_scale: float,
    mount: Mount,
    *,
    image: np.ndarray | None = None,
    stride: int = 1,
    crop: CropRange | None = None,
    out: np.ndarray | None = None,
) -> BackprojectResult:
    """Back-project every `stride`-th pixel of a uint16 depth image into the vehicle frame.

    Points come in row-major pixel order. `image` (H, W, 3) BGR or (H, W) grey uint8,
    registered to the depth, gives the intensity r in [0, 1]; without it r = 0.
    `out` is an (max_points, 4) float32 buffer (allocated for the whole image if None).
    """
    if depth.dtype != np.uint16 or depth.ndim != 2:
        raise ValueError(f"depth must be (H, W) uint16, got {depth.dtype} {depth.shape}")
    if stride < 1:
        raise ValueError(f"stride must be >= 1, got {stride}")
    depth = np.ascontiguousarray(depth)
    H, W = depth.shape
    if image is None:
        gray = np.zeros((1, 1), dtype=np.uint8)
        has_gray = False
    else:
        if image.dtype != np.uint8 or image.shape[:2] != (H, W) or image.ndim not in (2, 3):
            raise ValueError(f"image must be (H, W[, 3]) uint8 of the depth's size {(H, W)}, got {image.dtype} {image.shape}")
        gray = np.ascontiguousarray(image if image.ndim == 2 else grey_from_bgr(image))
        has_gray = True
    crop = crop or CropRange.unbounded()
    if out is None:
        out = np.empty((((H + stride - 1) // stride) * ((W + stride - 1) // stride), 4), dtype=np.float32)
    elif out.dtype != np.float32 or out.ndim != 2 or out.shape[1] != 4 or not out.flags.c_contiguous:
        raise ValueError(f"out must be a C-contiguous (max_points, 4) float32 buffer, got {out.dtype} {out.shape}")
    M = vehicle_from_optical_matrix(mount)
    n, n_valid, n_cropped, n_over = _backproject_kernel(
        depth, int(stride), float(depth_scale), float(intrinsics.fx), float(intrinsics.fy),
        float(intrinsics.cx), float(intrinsics.cy), M, float(mount.height_m), gray, has_gray,
        np.asarray(crop.lo, dtype=np.float64), np.asarray(crop.hi, dtype=np.float64), out,
    )
    return BackprojectResult(out[:n], int(n_valid), int(n_cropped), int(n_over), int(stride))


def backproject_within_capacity(depth: np.ndarray, intrinsics: Intrinsics, depth_scale: float, mount: Mount, *,
                                out: np.ndarray, stride: int, crop: CropRange,
                                image: np.ndarray | None = None) -> BackprojectResult:
    """backproject_depth at `stride`, or at the next coarser stride whose points all fit `out`.

    The buffer fills in row order, top row first, so an image larger than the model was trained
    on would lose its bottom rows: the nearest ground, where a pothole matters most. A coarser
    stride keeps the whole view instead, and for a similar field of view it also keeps the
    angular sampling near the training camera's (1280x720 lands at the density 848x480 has
    at stride 2).
    """
    while True:
        result = backproject_depth(depth, intrinsics, depth_scale, mount, image=image, stride=stride, crop=crop, out=out)
        if result.n_dropped_capacity == 0 or stride >= max(depth.shape):
            return result
        stride += 1



def kernel_is_cached() -> bool | None:
    """Whether numba's on-disk cache already holds the back-projection kernel (the first of the
    Detector's kernels to compile; all compile together in warm_up): console.is_numba_cached."""
    return is_numba_cached(_backproject_kernel)
