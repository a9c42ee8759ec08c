"""agopp-dataset backproject: training/velodyne/ from the depth images, or one depth PNG to a .bin."""

from __future__ import annotations

from pathlib import Path

from ..errors import AgoppError, DataError
from ..formats.kitti import read_calib, read_depth_png, read_image, write_velodyne
from ..geometry.frames import Intrinsics, Mount
from ..pipeline.backproject import backproject_depth
from .folders import frame_ids, progress


def backproject_file(depth_path: Path, intrinsics: Intrinsics, depth_scale: float, mount: Mount,
                     out_path: Path, image_path: Path | None = None, stride: int = 1) -> int:
    """One depth PNG -> out_path (float32 rows x, y, z, intensity; vehicle frame). -> rows written."""
    depth = read_depth_png(depth_path)
    image = None
    if image_path is not None:
        image = read_image(image_path)
        if image.shape[:2] != depth.shape:
            raise DataError(image_path, f"image is {image.shape[1]}x{image.shape[0]}, its depth image "
                                        f"{depth_path} is {depth.shape[1]}x{depth.shape[0]}")
    result = backproject_depth(depth, intrinsics, depth_scale, mount, image=image, stride=stride)
    write_velodyne(out_path, result.points)
    return len(result.points)


def backproject_dataset(root: Path, stride: int = 1, quiet: bool = False) -> int:
    """Fill training/velodyne/ID.bin for every training/depth/ID.png. -> frames written."""
    training = root / "training"
    ids = frame_ids(training / "depth", ".png")
    if not ids:
        raise AgoppError(f"{training / 'depth'} holds no NNNNNN.png depth images")
    for frame_id in progress(ids, "backproject", quiet):
        calib = read_calib(training / "calib" / f"{frame_id}.txt")
        image = training / "image_2" / f"{frame_id}.png"
        backproject_file(training / "depth" / f"{frame_id}.png", calib.intrinsics, calib.depth_scale, calib.mount,
                         training / "velodyne" / f"{frame_id}.bin", image if image.is_file() else None, stride)
    return len(ids)
