"""Ray-cast a scene into true (noise-free) depth, object ids, materials and shading (numba).

    pixel (u, v) -> ray o + t d, o = C = (0, 0, h), d = A^-1 R_tilt^T ((u - cx)/fx, (v - cy)/fy, 1)
    t of the nearest hit = the depth along the optical axis (DATASET.md's depth image)

Primitives are binned to 16x16-pixel tiles by the projection of their bounding boxes, so a ray
tests only its tile's cones and blobs; the terrain is ray-marched last, up to the nearest
primitive hit. Rows run in parallel (prange); every pixel is independent, so the result does
not depend on the number of threads.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit, prange

from agopp.runtime.console import is_numba_cached
from agopp.runtime.pipeline.backproject import vehicle_from_optical_matrix
from agopp.runtime.geometry.frames import Intrinsics, Mount
from agopp.runtime.formats.kitti import Calib
from agopp.runtime.formats.kitti_labels import visible_corners_optical

from .noise import value_noise3
from .raycast import ellipsoid_normal, height_gradient, ray_blob, ray_cone, ray_terrain
from .shapes import FIRST_OBJECT_ID, ID_GROUND, MAT_GROUND, MAT_SKY, MAT_WATER, MATERIAL_BGR

CONE_FIELDS = 8  # p0 (3), p1 (3), r0, r1
BLOB_FIELDS = 11  # centre (3), semi-axes (3), cos yaw, sin yaw, threshold, noise scale, seed
TILE = 16
BLOCK = 4  # heightfield cells per coarse block side
SUPER_BLOCK = 8  # coarse blocks per super-block side
MAX_DEPTH_M = 9.0  # rays stop here by default; a frame stops them just past its camera's range
T_NEAR_M = 0.02


@dataclass(frozen=True)
class PackedScene:
    """A scene as the kernel reads it (vehicle frame)."""

    cones: np.ndarray  # (Nc, 8) float64
    cone_ids: np.ndarray  # (Nc,) int32 object id
    cone_materials: np.ndarray  # (Nc,) int32
    blobs: np.ndarray  # (Nb, 11) float64
    blob_ids: np.ndarray  # (Nb,) int32
    blob_materials: np.ndarray  # (Nb,) int32
    heights: np.ndarray  # (ny, nx) float32
    ground_ids: np.ndarray  # (ny, nx) int32: the id a ground hit at that vertex gets (a pothole's, or ground)
    is_water: np.ndarray  # (ny, nx) uint8
    albedo: np.ndarray  # (ny, nx, 3) uint8 BGR
    x0: float
    y0: float
    cell_m: float


@dataclass(frozen=True)
class Lighting:
    sun_dir: tuple[float, float, float]  # towards the sun, vehicle frame
    sun_strength: float  # 0 overcast .. 1


@dataclass(frozen=True)
class RenderResult:
    depth_m: np.ndarray  # (H, W) float32 optical z, 0 where the ray hit nothing
    object_id: np.ndarray  # (H, W) int32: 0 nothing, 1 ground, >= 2 the scene's objects
    material: np.ndarray  # (H, W) uint8 (shapes.MAT_*)
    shade: np.ndarray  # (H, W) float32 Lambert shading factor
    albedo: np.ndarray  # (H, W, 3) uint8 BGR reflectance


def pack_scene(scene) -> PackedScene:
    """scene.Scene -> the kernel's arrays; object i of scene.objects gets id FIRST_OBJECT_ID + i."""
    cones, cone_ids, cone_mats, blobs, blob_ids, blob_mats = [], [], [], [], [], []
    terrain = scene.terrain
    ground_ids = np.full(terrain.heights.shape, ID_GROUND, dtype=np.int32)
    for i, obj in enumerate(scene.objects):
        oid = FIRST_OBJECT_ID + i
        for c in obj.cones:
            cones.append(c.row())
            cone_ids.append(oid)
            cone_mats.append(obj.cone_material)
        for b in obj.blobs:
            blobs.append(b.row())
            blob_ids.append(oid)
            blob_mats.append(obj.blob_material)
        if obj.pothole_index >= 0:
            ground_ids[terrain.pothole_index == obj.pothole_index] = oid
    return PackedScene(
        np.array(cones, dtype=np.float64).reshape(-1, CONE_FIELDS), np.array(cone_ids, dtype=np.int32),
        np.array(cone_mats, dtype=np.int32), np.array(blobs, dtype=np.float64).reshape(-1, BLOB_FIELDS),
        np.array(blob_ids, dtype=np.int32), np.array(blob_mats, dtype=np.int32),
        np.ascontiguousarray(terrain.heights, dtype=np.float32), ground_ids,
        np.ascontiguousarray(terrain.is_water, dtype=np.uint8), np.ascontiguousarray(terrain.albedo),
        terrain.x0, terrain.y0, terrain.cell_m)


def super_min_max(cmin: np.ndarray, cmax: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Min and max over n x n blocks of coarse_min_max's grids."""
    nby, nbx = cmax.shape
    sy, sx = math.ceil(nby / n), math.ceil(nbx / n)
    lo = np.pad(cmin, ((0, sy * n - nby), (0, sx * n - nbx)), mode="edge").reshape(sy, n, sx, n).min(axis=(1, 3))
    hi = np.pad(cmax, ((0, sy * n - nby), (0, sx * n - nbx)), mode="edge").reshape(sy, n, sx, n).max(axis=(1, 3))
    return np.ascontiguousarray(lo), np.ascontiguousarray(hi)


def coarse_min_max(heights: np.ndarray, block: int) -> tuple[np.ndarray, np.ndarray]:
    """(nby, nbx) min and max over each block's vertices, its far edge included (shared with the
    next block): the bilinear surface inside a block lies between them."""
    ny, nx = heights.shape
    nby, nbx = max(1, math.ceil((ny - 1) / block)), max(1, math.ceil((nx - 1) / block))
    padded = np.pad(heights, ((0, nby * block + 1 - ny), (0, nbx * block + 1 - nx)), mode="edge")
    views = [padded[dy:dy + nby * block:block, dx:dx + nbx * block:block]
             for dy in range(block + 1) for dx in range(block + 1)]
    return np.min(views, axis=0).astype(np.float32), np.max(views, axis=0).astype(np.float32)


def bin_to_tiles(lo: np.ndarray, hi: np.ndarray, intrinsics: Intrinsics, mount: Mount,
                 width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
    """Primitives' vehicle-frame bounding boxes (N, 3) -> CSR tile lists (offsets (T+1,), indices):
    primitive i is in every tile its box's projection (cut at the near plane) touches."""
    tiles_x, tiles_y = math.ceil(width / TILE), math.ceil(height / TILE)
    calib = Calib(intrinsics, mount, 0.001)
    tile_of, prim_of = [], []
    for i in range(len(lo)):
        box = np.concatenate([(lo[i] + hi[i]) / 2, hi[i] - lo[i], [0.0]])
        pts = visible_corners_optical(box, calib)
        if len(pts) == 0:
            continue
        u = intrinsics.fx * pts[:, 0] / pts[:, 2] + intrinsics.cx
        v = intrinsics.fy * pts[:, 1] / pts[:, 2] + intrinsics.cy
        u0, u1 = max(int(math.floor(u.min())) - 1, 0), min(int(math.ceil(u.max())) + 1, width - 1)
        v0, v1 = max(int(math.floor(v.min())) - 1, 0), min(int(math.ceil(v.max())) + 1, height - 1)
        if u0 > u1 or v0 > v1:
            continue
        ty, tx = np.meshgrid(np.arange(v0 // TILE, v1 // TILE + 1), np.arange(u0 // TILE, u1 // TILE + 1),
                             indexing="ij")
        t = (ty * tiles_x + tx).ravel()
        tile_of.append(t)
        prim_of.append(np.full(len(t), i, dtype=np.int32))
    n_tiles = tiles_x * tiles_y
    if not tile_of:
        return np.zeros(n_tiles + 1, dtype=np.int64), np.zeros(0, dtype=np.int32)
    tiles = np.concatenate(tile_of)
    prims = np.concatenate(prim_of)
    order = np.lexsort((prims, tiles))
    counts = np.bincount(tiles, minlength=n_tiles)
    offsets = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
    return offsets, np.ascontiguousarray(prims[order])


@njit(cache=True)
def _albedo_at(albedo_map, x0, y0, cell, x, y):
    """Bilinear ground reflectance at (x, y): no blocky cells up close."""
    ny, nx = albedo_map.shape[0], albedo_map.shape[1]
    fx = min(max((x - x0) / cell, 0.0), nx - 1.000001)
    fy = min(max((y - y0) / cell, 0.0), ny - 1.000001)
    ix, iy = int(fx), int(fy)
    tx, ty = fx - ix, fy - iy
    a = albedo_map
    w00, w01, w10, w11 = (1 - tx) * (1 - ty), tx * (1 - ty), (1 - tx) * ty, tx * ty
    b0 = w00 * a[iy, ix, 0] + w01 * a[iy, ix + 1, 0] + w10 * a[iy + 1, ix, 0] + w11 * a[iy + 1, ix + 1, 0]
    b1 = w00 * a[iy, ix, 1] + w01 * a[iy, ix + 1, 1] + w10 * a[iy + 1, ix, 1] + w11 * a[iy + 1, ix + 1, 1]
    b2 = w00 * a[iy, ix, 2] + w01 * a[iy, ix + 1, 2] + w10 * a[iy + 1, ix, 2] + w11 * a[iy + 1, ix + 1, 2]
    return b0, b1, b2


@njit(cache=True)
def _texture(px, py, pz, material):
    return 0.75 + 0.5 * value_noise3(px * 25.0, py * 25.0, pz * 25.0, material * 7919 + 13)


@njit(parallel=True, cache=True)
def _render_kernel(fx, fy, cx, cy, M, oz, t_max,
                   cones, cone_ids, cone_mats, cone_off, cone_idx,
                   blobs, blob_ids, blob_mats, blob_off, blob_idx,
                   heights, cmax, cmin, block, smax, smin, super_block, x0, y0, cell, ground_ids, is_water, albedo_map,
                   mat_bgr, sun, sun_strength, tile_px,
                   out_depth, out_id, out_mat, out_shade, out_albedo):
    H, W = out_depth.shape
    tiles_x = (W + tile_px - 1) // tile_px
    ny_h, nx_h = heights.shape
    for v in prange(H):
        yn = (v - cy) / fy
        for u in range(W):
            xn = (u - cx) / fx
            dx = M[0, 0] * xn + M[0, 1] * yn + M[0, 2]
            dy = M[1, 0] * xn + M[1, 1] * yn + M[1, 2]
            dz = M[2, 0] * xn + M[2, 1] * yn + M[2, 2]
            tile = (v // tile_px) * tiles_x + (u // tile_px)
            best = t_max
            kind = 0  # 0 none, 1 cone, 2 blob, 3 ground
            hit_i = -1
            nx, ny, nz = 0.0, 0.0, 1.0
            for j in range(cone_off[tile], cone_off[tile + 1]):
                i = cone_idx[j]
                t, ax, ay, az = ray_cone(0.0, 0.0, oz, dx, dy, dz, cones[i], T_NEAR_M, best)
                if t > 0.0:
                    best, kind, hit_i, nx, ny, nz = t, 1, i, ax, ay, az
            for j in range(blob_off[tile], blob_off[tile + 1]):
                i = blob_idx[j]
                t = ray_blob(0.0, 0.0, oz, dx, dy, dz, blobs[i], T_NEAR_M, best)
                if t > 0.0:
                    best, kind, hit_i = t, 2, i
            t = ray_terrain(0.0, 0.0, oz, dx, dy, dz, T_NEAR_M, best, heights, cmax, cmin, block, smax, smin,
                             super_block, x0, y0, cell)
            if t > 0.0:
                best, kind = t, 3
            px, py, pz = best * dx, best * dy, oz + best * dz
            b0, b1, b2 = mat_bgr[0, 0], mat_bgr[0, 1], mat_bgr[0, 2]
            if kind == 0:
                out_depth[v, u] = 0.0
                out_id[v, u] = 0
                out_mat[v, u] = 0
                out_shade[v, u] = 1.0
                if dz < 0.0:  # ground past the heightfield: a hazy far field
                    b0, b1, b2 = 120.0, 135.0, 140.0
                out_albedo[v, u, 0] = np.uint8(b0)
                out_albedo[v, u, 1] = np.uint8(b1)
                out_albedo[v, u, 2] = np.uint8(b2)
                continue
            tex = 1.0
            if kind == 1:
                out_id[v, u] = cone_ids[hit_i]
                mat = cone_mats[hit_i]
                tex = _texture(px, py, pz, mat)
            elif kind == 2:
                out_id[v, u] = blob_ids[hit_i]
                mat = blob_mats[hit_i]
                nx, ny, nz = ellipsoid_normal(px, py, pz, blobs[hit_i])
                tex = _texture(px, py, pz, mat)
                if blobs[hit_i, 8] > 0.0:  # leaves face every way: blend the blob's normal with noise
                    nz = nz + 0.8 * (value_noise3(px * 40.0, py * 40.0, pz * 40.0, 5) - 0.5)
            else:
                gx, gy = height_gradient(heights, x0, y0, cell, px, py)
                nx, ny, nz = -gx, -gy, 1.0
                ix = min(max(int(round((px - x0) / cell)), 0), nx_h - 1)
                iy = min(max(int(round((py - y0) / cell)), 0), ny_h - 1)
                out_id[v, u] = ground_ids[iy, ix]
                mat = MAT_WATER if is_water[iy, ix] else MAT_GROUND
            out_depth[v, u] = best
            out_mat[v, u] = mat
            n = math.sqrt(nx * nx + ny * ny + nz * nz)
            nx, ny, nz = nx / n, ny / n, nz / n
            if nx * dx + ny * dy + nz * dz > 0.0:  # face the camera
                nx, ny, nz = -nx, -ny, -nz
            diffuse = max(nx * sun[0] + ny * sun[1] + nz * sun[2], 0.0)
            out_shade[v, u] = (1.0 - sun_strength) * 0.85 + sun_strength * (0.35 + 0.95 * diffuse)
            if kind == 3:
                if mat == MAT_WATER:  # a mirror: the sky's brightness
                    b0, b1, b2 = mat_bgr[MAT_SKY, 0] * 0.8, mat_bgr[MAT_SKY, 1] * 0.8, mat_bgr[MAT_SKY, 2] * 0.8
                    out_shade[v, u] = 1.0
                else:
                    b0, b1, b2 = _albedo_at(albedo_map, x0, y0, cell, px, py)
            else:
                b0, b1, b2 = mat_bgr[mat, 0] * tex, mat_bgr[mat, 1] * tex, mat_bgr[mat, 2] * tex
            out_albedo[v, u, 0] = np.uint8(min(max(b0, 0.0), 255.0))
            out_albedo[v, u, 1] = np.uint8(min(max(b1, 0.0), 255.0))
            out_albedo[v, u, 2] = np.uint8(min(max(b2, 0.0), 255.0))


def render(packed: PackedScene, intrinsics: Intrinsics, mount: Mount, width: int, height: int,
           lighting: Lighting = Lighting((0.0, 0.0, 1.0), 0.0), max_depth_m: float = MAX_DEPTH_M) -> RenderResult:
    """Cast one ray per pixel of a (height, width) image; see the module docstring."""
    def aabbs(rows, radius_of):
        if len(rows) == 0:
            return np.zeros((0, 3)), np.zeros((0, 3))
        return radius_of(rows)

    def cone_box(c):
        r = np.maximum(c[:, 6], c[:, 7])[:, None]
        return np.minimum(c[:, 0:3], c[:, 3:6]) - r, np.maximum(c[:, 0:3], c[:, 3:6]) + r

    def blob_box(b):
        ex = np.hypot(b[:, 3] * b[:, 6], b[:, 4] * b[:, 7])
        ey = np.hypot(b[:, 3] * b[:, 7], b[:, 4] * b[:, 6])
        e = np.stack([ex, ey, b[:, 5]], axis=1)
        return b[:, 0:3] - e, b[:, 0:3] + e

    cone_off, cone_idx = bin_to_tiles(*aabbs(packed.cones, cone_box), intrinsics, mount, width, height)
    blob_off, blob_idx = bin_to_tiles(*aabbs(packed.blobs, blob_box), intrinsics, mount, width, height)
    cmin, cmax = coarse_min_max(packed.heights, BLOCK)
    smin, smax = super_min_max(cmin, cmax, SUPER_BLOCK)
    out = RenderResult(np.zeros((height, width), np.float32), np.zeros((height, width), np.int32),
                       np.zeros((height, width), np.uint8), np.zeros((height, width), np.float32),
                       np.zeros((height, width, 3), np.uint8))
    M = np.ascontiguousarray(vehicle_from_optical_matrix(mount))
    _render_kernel(float(intrinsics.fx), float(intrinsics.fy), float(intrinsics.cx), float(intrinsics.cy), M,
                   float(mount.height_m), float(max_depth_m),
                   packed.cones, packed.cone_ids, packed.cone_materials, cone_off, cone_idx,
                   packed.blobs, packed.blob_ids, packed.blob_materials, blob_off, blob_idx,
                   packed.heights, cmax, cmin, BLOCK, smax, smin, SUPER_BLOCK, float(packed.x0), float(packed.y0),
                   float(packed.cell_m), packed.ground_ids, packed.is_water,
                   packed.albedo, MATERIAL_BGR, np.asarray(lighting.sun_dir, dtype=np.float64),
                   float(lighting.sun_strength), TILE, out.depth_m, out.object_id, out.material, out.shade, out.albedo)
    return out


def kernel_is_cached() -> bool | None:
    """Whether numba's on-disk cache already holds the render kernel (agopp-synth says so before a
    cold first run compiles it, about 15 s): console.is_numba_cached."""
    return is_numba_cached(_render_kernel)
