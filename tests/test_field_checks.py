"""benchmarks.field_checks: the near-trunk frames it counts, written as a split, against an independent
count of the labels and the cloud."""

import json
import math
import shutil
from pathlib import Path

import numpy as np

import benchmarks.field_checks as fc
from agopp.runtime.formats.kitti import read_calib, read_depth_png, read_imageset, read_labels, write_imageset
from agopp.runtime.pipeline.backproject import backproject_depth

SAMPLE = Path(__file__).parents[1] / "runtime" / "data" / "sample"


def independent_nearest_tree_m(root: Path, frame_id: str) -> float:
    """Ground-plane range of the nearest Tree with 5 or more cloud points, centre at most 6 m ahead:
    DATASET.md's label-to-vehicle formula and a point-in-box count written out here."""
    calib = read_calib(root / "training" / "calib" / f"{frame_id}.txt")
    depth = read_depth_png(root / "training" / "depth" / f"{frame_id}.png")
    pts = backproject_depth(depth, calib.intrinsics, calib.depth_scale, calib.mount).points[:, :3].astype(np.float64)
    m = calib.mount
    # A maps vehicle axes to rect axes (x forward -> z, y left -> -x, z up -> -y); C = (0, 0, mount height)
    a = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])
    best = math.inf
    for lab in read_labels(root / "training" / "label_2" / f"{frame_id}.txt", allow_score=False):
        if lab.type != "Tree":
            continue
        h, w, l, x, y, z, ry = lab.hwl_xyz_ry
        centre = np.linalg.solve(a, np.array([x, y - h / 2, z])) + np.array([0.0, 0.0, m.height_m])
        heading = -(ry + math.pi / 2)
        d = pts - centre
        c, s = math.cos(heading), math.sin(heading)
        along, across = c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]
        inside = (np.abs(along) <= l / 2) & (np.abs(across) <= w / 2) & (np.abs(d[:, 2]) <= h / 2)
        if inside.sum() >= 5 and centre[0] <= 6.0:
            best = min(best, math.hypot(centre[0], centre[1]))
    return best


def test_near_trunk_split_holds_the_frames_the_check_counts(tmp_path, monkeypatch, capsys):
    root = tmp_path / "d"
    shutil.copytree(SAMPLE, root)
    ids = read_imageset(root, "train")
    ranges = {i: independent_nearest_tree_m(root, i) for i in ids}
    monkeypatch.setattr(fc, "NEAR_TREE_M", 2.0)  # the sample's cameras stand 1.6-2.8 m from their nearest tree
    want = [i for i in ids if ranges[i] <= 2.0]
    assert 0 < len(want) < len(ids)
    assert fc.main(["--data", str(root), "--split", "train", "--write-near-trunk-split", "near"]) == 0
    assert read_imageset(root, "near") == want
    assert f"{len(want)} of the {len(ids)} frames" in capsys.readouterr().out

    # the ground truth as predictions: the check counts those frames, and each near trunk is boxed
    pred = tmp_path / "pred"
    pred.mkdir()
    for i in ids:
        lines = (root / "training" / "label_2" / f"{i}.txt").read_text().splitlines()
        (pred / f"{i}.txt").write_text("".join(f"{line} 0.9\n" for line in lines if line.split()[0] in ("Tree", "Pothole")))
    for split, frames in (("near", want), ("rest", [i for i in ids if i not in want])):
        write_imageset(root, split, frames)
        assert fc.main(["--data", str(root), "--split", split, "--pred", str(pred), "--json", str(tmp_path / "f.json")]) == 0
        got = json.loads((tmp_path / "f.json").read_text())
        assert got["near_trunk_frames"] == (len(want) if split == "near" else 0)
        assert got["near_trunk_boxed"] == (1.0 if split == "near" else None)
        assert got["false_potholes_per_frame"] == 0.0


def test_near_trunk_split_refuses_a_bad_name_and_pred_is_needed_otherwise(tmp_path, capsys):
    root = tmp_path / "d"
    shutil.copytree(SAMPLE, root)
    before = sorted(p.name for p in (root / "ImageSets").iterdir())
    assert fc.main(["--data", str(root), "--split", "train", "--write-near-trunk-split", "train"]) == 2
    assert fc.main(["--data", str(root), "--split", "train", "--write-near-trunk-split", "a/b"]) == 2
    assert fc.main(["--data", str(root), "--split", "train"]) == 2
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 3 and all(line.startswith("error: ") for line in err) and "--pred is required" in err[2]
    assert sorted(p.name for p in (root / "ImageSets").iterdir()) == before
