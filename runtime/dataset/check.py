"""agopp-dataset check: a dataset root validated against DATASET.md, file by file."""

from __future__ import annotations

import json
from collections import Counter
from pathlib import Path

from ..errors import AgoppError, DataError
from ..formats.kitti import Calib, parse_label_line, read_calib, read_depth_png, read_image
from ..geometry.frames import depth_size_misfit
from .folders import frame_ids, progress

SPLITS = ("train", "val", "test")


def _check_imageset(path: Path, problems: list[str]) -> list[str]:
    ids, seen = [], set()
    for lineno, line in enumerate(path.read_text().splitlines(), start=1):
        s = line.strip()
        if not s:
            continue
        if len(s) != 6 or not s.isdigit():
            problems.append(f"{path}:{lineno}: frame id {s!r} is not six digits")
        elif s in seen:
            problems.append(f"{path}:{lineno}: frame id {s} appears twice")
        else:
            seen.add(s)
            ids.append(s)
    return ids


def _check_labels(path: Path, problems: list[str], counts: Counter) -> None:
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as e:
        problems.append(f"{path}: cannot read: {e}")
        return
    for lineno, line in enumerate(text.splitlines(), start=1):
        if not line.strip():
            continue
        try:
            label = parse_label_line(line, path, lineno, allow_score=False)
        except DataError as e:
            problems.append(str(e))
            continue
        counts[label.type] += 1


def _check_depth(path: Path, calib: Calib | None, problems: list[str]) -> tuple[int, int] | None:
    try:
        depth = read_depth_png(path)
    except DataError as e:
        problems.append(str(e))
        return None
    H, W = depth.shape
    if calib is not None:
        # the rule agopp-run replays by (geometry.frames.depth_size_misfit, docs/contracts.md)
        misfit = depth_size_misfit(calib.intrinsics, W, H, where="its calib")
        if misfit:
            problems.append(f"{path}: {misfit}")
    return W, H


def _check_frame(training: Path, frame_id: str, problems: list[str], counts: Counter) -> None:
    calib_path = training / "calib" / f"{frame_id}.txt"
    calib = None
    try:
        calib = read_calib(calib_path)
    except DataError as e:
        problems.append(str(e))
    label_path = training / "label_2" / f"{frame_id}.txt"
    if label_path.is_file():
        _check_labels(label_path, problems, counts)
    else:
        problems.append(f"{label_path}: label file is missing")
    size = _check_depth(training / "depth" / f"{frame_id}.png", calib, problems)
    image_path = training / "image_2" / f"{frame_id}.png"
    if image_path.is_file() and size is not None:
        try:
            image = read_image(image_path)
            if (image.shape[1], image.shape[0]) != size:
                problems.append(f"{image_path}: image is {image.shape[1]}x{image.shape[0]}, its depth image "
                                f"{size[0]}x{size[1]}")
        except DataError as e:
            problems.append(str(e))
    velodyne = training / "velodyne" / f"{frame_id}.bin"
    if velodyne.is_file() and velodyne.stat().st_size % 16:
        problems.append(f"{velodyne}: {velodyne.stat().st_size} bytes is not a whole number of "
                        f"(x, y, z, intensity) float32 rows (16 bytes each)")
    scene = training / "scene" / f"{frame_id}.json"
    if scene.is_file():
        try:
            json.loads(scene.read_text())
        except json.JSONDecodeError as e:
            problems.append(f"{scene}:{e.lineno}: not JSON: {e.msg}")
        except (OSError, UnicodeDecodeError) as e:
            problems.append(f"{scene}: cannot read: {e}")


def check_dataset(root: Path, quiet: bool = False) -> tuple[list[str], dict]:
    """Every problem of a dataset as 'path:line: message' (or 'path: message'), and a summary
    {"frames": {split: n}, "objects": {type: n}} of what was checked."""
    problems: list[str] = []
    if not root.is_dir():
        raise AgoppError(f"dataset root {root} does not exist")
    splits = {}
    for split in SPLITS:
        path = root / "ImageSets" / f"{split}.txt"
        if path.is_file():
            splits[split] = _check_imageset(path, problems)
    if not splits:
        problems.append(f"{root / 'ImageSets'}: no {', '.join(s + '.txt' for s in SPLITS)}")
    owner: dict[str, str] = {}
    for split, ids in splits.items():
        for frame_id in ids:
            if frame_id in owner:
                problems.append(f"{root / 'ImageSets' / (split + '.txt')}: frame {frame_id} is also in {owner[frame_id]}")
            owner.setdefault(frame_id, split)
    # Frames no split names are checked too: every frame of the layout has depth, calib and label.
    training = root / "training"
    present = set()
    for folder, suffix in (("depth", ".png"), ("calib", ".txt"), ("label_2", ".txt")):
        present.update(frame_ids(training / folder, suffix))
    unlisted = present - set(owner)
    counts: Counter = Counter()
    for frame_id in progress(sorted(present | set(owner)), "check", quiet):
        _check_frame(training, frame_id, problems, counts)
    frames = {s: len(ids) for s, ids in splits.items()}
    if unlisted:
        frames["in no split"] = len(unlisted)
    return problems, {"frames": frames, "objects": dict(sorted(counts.items()))}
