"""Replay recorded frames: a dataset root (DATASET.md layout) or a depth folder.

Frames are read lazily, one at a time, in a fixed order: the split's ids for a dataset,
file names sorted for a depth folder (never directory order).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

from ..arrays import DepthFrame
from ..errors import AgoppError, DataError
from ..formats.kitti import read_calib, read_depth_png, read_image, read_imageset, read_intrinsics_json
from ..geometry.frames import Mount, depth_size_misfit


def is_dataset_root(path: Path) -> bool:
    return (path / "training" / "depth").is_dir()


def is_depth_folder(path: Path) -> bool:
    return (path / "intrinsics.json").is_file()


@dataclass
class DatasetReplay:
    """Frames of a dataset split; each frame's calib gives its intrinsics, depth scale and mount."""

    root: Path
    frame_ids: list[str]
    use_image: bool = True
    mount_override: Mount | None = None

    kind = "dataset"

    @classmethod
    def open(cls, root: str | Path, split: str | None = None, use_image: bool = True,
             mount: Mount | None = None) -> "DatasetReplay":
        root = Path(root)
        if split is not None:
            ids = read_imageset(root, split)
        else:
            ids = sorted(p.stem for p in (root / "training" / "depth").glob("*.png"))
        if not ids:
            raise AgoppError(f"{root}: no frames to replay" + (f" in split {split!r}" if split else ""))
        return cls(root, ids, use_image, mount)

    def __len__(self) -> int:
        return len(self.frame_ids)

    def read(self, frame_id: str) -> DepthFrame:
        t = self.root / "training"
        calib = read_calib(t / "calib" / f"{frame_id}.txt")
        depth = read_depth_png(t / "depth" / f"{frame_id}.png")
        misfit = depth_size_misfit(calib.intrinsics, depth.shape[1], depth.shape[0], where=f"calib/{frame_id}.txt")
        if misfit:
            raise DataError(t / "depth" / f"{frame_id}.png", misfit)
        image = None
        image_path = t / "image_2" / f"{frame_id}.png"
        if self.use_image and image_path.is_file():
            image = read_image(image_path)
            if image.shape[:2] != depth.shape:
                raise DataError(image_path, f"image is {image.shape[1]}x{image.shape[0]}, depth is "
                                            f"{depth.shape[1]}x{depth.shape[0]}: not registered")
        return DepthFrame(depth, calib.depth_scale, calib.intrinsics, self.mount_override or calib.mount,
                          image, frame_id, 0.0)

    def __iter__(self) -> Iterator[DepthFrame]:
        for frame_id in self.frame_ids:
            yield self.read(frame_id)


@dataclass
class DepthFolderReplay:
    """16-bit depth PNGs whose names sort in time order, with intrinsics.json beside them."""

    folder: Path
    files: list[Path]
    mount: Mount
    fps: float | None = None

    kind = "depth-folder"

    @classmethod
    def open(cls, folder: str | Path, mount: Mount | None = None, fps: float | None = None) -> "DepthFolderReplay":
        folder = Path(folder)
        info = read_intrinsics_json(folder / "intrinsics.json")
        mount = mount or info.mount
        if mount is None:
            raise AgoppError(f"{folder / 'intrinsics.json'} has no mount: give --mount height=...,pitch=...,roll=...")
        files = sorted(folder.glob("*.png"))
        if not files:
            raise AgoppError(f"{folder}: no depth PNGs beside intrinsics.json")
        replay = cls(folder, files, mount, fps)
        replay._info = info
        return replay

    @property
    def frame_ids(self) -> list[str]:
        return [p.stem for p in self.files]

    def __len__(self) -> int:
        return len(self.files)

    def read(self, index: int) -> DepthFrame:
        path = self.files[index]
        depth = read_depth_png(path)
        info = self._info
        stated = (info.width, info.height) if info.width is not None and info.height is not None else None
        misfit = depth_size_misfit(info.intrinsics, depth.shape[1], depth.shape[0], stated, "intrinsics.json")
        if misfit:
            raise DataError(path, misfit)
        stamp = index / self.fps if self.fps else 0.0
        return DepthFrame(depth, info.depth_scale, info.intrinsics, self.mount, None, path.stem, stamp)

    def __iter__(self) -> Iterator[DepthFrame]:
        for i in range(len(self.files)):
            yield self.read(i)


def open_replay(path: str | Path, split: str | None = None, mount: Mount | None = None):
    """A dataset root or a depth folder, told apart by their layout."""
    path = Path(path)
    if not path.exists():
        raise AgoppError(f"{path}: no such file or folder to replay")
    if is_dataset_root(path):
        return DatasetReplay.open(path, split, mount=mount)
    if is_depth_folder(path):
        if split is not None:
            raise AgoppError(f"{path} is a depth folder: --split applies to dataset roots only")
        return DepthFolderReplay.open(path, mount)
    raise AgoppError(f"{path}: neither a dataset root (training/depth/) nor a depth folder (intrinsics.json)")
