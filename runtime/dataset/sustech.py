"""agopp-dataset from-sustech: SUSTechPOINTS JSON labels -> KITTI label_2 files."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from ..errors import AgoppError, DataError
from ..formats.kitti import read_calib, read_depth_png, write_labels
from ..formats.kitti_labels import label_from_box
from .folders import progress


def _map_type(name: str) -> str:
    return {"pothole": "Pothole", "tree": "Tree"}.get(name.lower(), name)


def _xyz(psr: dict, key: str, path: Path, where: str) -> np.ndarray:
    v = psr.get(key)
    if not isinstance(v, dict) or any(k not in v for k in "xyz"):
        raise DataError(path, f"{where}: psr.{key} must be an object with x, y, z")
    out = []
    for k in "xyz":
        n = v[k]
        if isinstance(n, bool) or not isinstance(n, (int, float)) or not math.isfinite(n):
            raise DataError(path, f"{where}: psr.{key}.{k} must be a finite number, got {n!r}")
        out.append(float(n))
    return np.array(out)


def read_sustech_labels(path: Path) -> list[tuple[str, np.ndarray]]:
    """A SUSTechPOINTS label file -> [(type, vehicle box (7,))]. The file is a list of objects
    {"obj_type", "obj_id", "psr": {"position", "scale", "rotation"}} in the point cloud's frame
    (here the vehicle frame): position the box centre, scale (x, y, z) = (dx, dy, dz),
    rotation.z the heading. Roll and pitch (rotation.x, .y) have no place in a KITTI box and
    are dropped. A {"objs": [...]} wrapper is accepted too."""
    try:
        data = json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise DataError(path, f"not JSON: {e.msg}", e.lineno) from None
    except (OSError, UnicodeDecodeError) as e:
        raise DataError(path, f"cannot read: {e}") from None
    if isinstance(data, dict) and isinstance(data.get("objs"), list):
        data = data["objs"]
    if not isinstance(data, list):
        raise DataError(path, "expected a list of labelled objects")
    out = []
    for k, obj in enumerate(data):
        where = f"object {k}"
        if not isinstance(obj, dict) or not isinstance(obj.get("psr"), dict):
            raise DataError(path, f"{where}: expected an object with obj_type and psr")
        obj_type = obj.get("obj_type")
        if not isinstance(obj_type, str) or not obj_type or any(c.isspace() for c in obj_type):
            raise DataError(path, f"{where}: obj_type must be a name without spaces, got {obj_type!r}")
        position, scale, rotation = (_xyz(obj["psr"], key, path, where) for key in ("position", "scale", "rotation"))
        if np.any(scale <= 0):
            raise DataError(path, f"{where}: psr.scale must be > 0, got {scale.tolist()}")
        out.append((_map_type(obj_type), np.array([*position, *scale, rotation[2]])))
    return out


def parse_image_size(text: str) -> tuple[int, int]:
    w, sep, h = text.lower().partition("x")
    if not sep or not w.isdigit() or not h.isdigit() or int(w) == 0 or int(h) == 0:
        raise AgoppError(f"image size {text!r}: expected WxH, e.g. 848x480")
    return int(w), int(h)


def label_of(box: np.ndarray, obj_type: str, calib, size: tuple[int, int], path: Path, where: str):
    """label_from_box, refusing a box whose arithmetic overflows: finite but huge inputs (1e308)
    would give nan or inf fields, a label file that agopp-dataset check then refuses."""
    try:
        with np.errstate(over="ignore", invalid="ignore"):  # the result is checked here instead
            label = label_from_box(box, obj_type, calib, size)
    except OverflowError:
        label = None
    fields = () if label is None else (label.truncated, label.alpha, *label.bbox, label.h, label.w, label.l,
                                       label.x, label.y, label.z, label.rotation_y)
    if label is None or not all(math.isfinite(v) for v in fields):
        raise DataError(path, f"{where}: the box {box.tolist()} gives KITTI fields that are not finite numbers "
                              f"(position or scale too large)")
    return label


def convert_sustech(labels_dir: Path, calib_dir: Path, out_dir: Path, image_size: tuple[int, int] | None,
                    quiet: bool = False) -> int:
    """Every labels_dir/ID.json -> out_dir/ID.txt (KITTI label lines). -> files written.
    Without image_size, each frame's size is read from the depth PNG beside out_dir."""
    paths = sorted(p for p in labels_dir.glob("*.json") if len(p.stem) == 6 and p.stem.isdigit())
    if not paths:
        raise AgoppError(f"{labels_dir} holds no NNNNNN.json label files")
    for path in progress(paths, "from-sustech", quiet):
        calib = read_calib(calib_dir / f"{path.stem}.txt")
        size = image_size
        if size is None:
            depth = read_depth_png(out_dir.parent / "depth" / f"{path.stem}.png")
            size = (depth.shape[1], depth.shape[0])
        labels = [label_of(box, obj_type, calib, size, path, f"object {k}")
                  for k, (obj_type, box) in enumerate(read_sustech_labels(path))]
        write_labels(out_dir / f"{path.stem}.txt", labels)
    return len(paths)
