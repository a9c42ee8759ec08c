"""agopp-dataset on small datasets written here: back-projection against the reference,
the SUSTechPOINTS round trip, and check's reports and exit codes."""

import json
import warnings

import cv2
import numpy as np
import pytest

from agopp.runtime.dataset.cli import main
from agopp.runtime.geometry.frames import A_RECT_FROM_VEHICLE, Intrinsics, Mount, R_tilt, vehicle_box_from_label, wrap_angle
from agopp.runtime.formats.kitti import (Calib, read_labels, read_velodyne, write_calib, write_depth_png, write_image,
                                    write_imageset, write_labels)
from agopp.runtime.formats.kitti_labels import label_from_box
from reference import backproject as ref

W, H = 64, 40
CALIB = Calib(Intrinsics(40.0, 40.0, 31.5, 19.5), Mount(1.2, 18.0, 1.0, 0.0), 0.001)


def ground_depth(calib=CALIB, w=W, h=H):
    """Depth of the flat ground z = 0 (vehicle frame) seen through each pixel; 0 above the horizon."""
    i = calib.intrinsics
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    rays = np.stack([(u - i.cx) / i.fx, (v - i.cy) / i.fy, np.ones_like(u)], axis=-1).reshape(-1, 3)
    down = (A_RECT_FROM_VEHICLE.T @ R_tilt(calib.mount).T @ rays.T)[2].reshape(h, w)
    z = np.where(down < -0.05, calib.mount.height_m / -np.where(down < -0.05, down, -1.0), 0.0)
    return np.where(z < 60, np.round(z / calib.depth_scale), 0).astype(np.uint16)


def make_dataset(root, ids=("000000", "000001", "000002"), with_image=True):
    tr = root / "training"
    rng = np.random.default_rng(0)
    for k, fid in enumerate(ids):
        write_depth_png(tr / "depth" / f"{fid}.png", ground_depth())
        write_calib(tr / "calib" / f"{fid}.txt", CALIB)
        if with_image:
            write_image(tr / "image_2" / f"{fid}.png", rng.integers(0, 256, (H, W, 3), dtype=np.uint8))
        boxes = [np.array([2.0 + k, 0.3, 0.0, 0.6, 0.5, 0.1, 0.2]), np.array([3.0, -1.0, 1.4, 1.2, 1.2, 2.8, 0.0])]
        write_labels(tr / "label_2" / f"{fid}.txt",
                     [label_from_box(b, t, CALIB, (W, H)) for b, t in zip(boxes, ["Pothole", "Tree"])])
    write_imageset(root, "train", list(ids[:-1]))
    write_imageset(root, "test", list(ids[-1:]))
    return tr


# ---------------------------------------------------------------- backproject


def test_backproject_dataset_matches_reference_with_intensity(tmp_path, capsys):
    tr = make_dataset(tmp_path)
    assert main(["backproject", str(tmp_path)]) == 0
    for fid in ("000000", "000001", "000002"):
        got = read_velodyne(tr / "velodyne" / f"{fid}.bin")
        image = cv2.imread(str(tr / "image_2" / f"{fid}.png"), cv2.IMREAD_COLOR)
        want = ref.backproject(ground_depth(), CALIB.intrinsics, CALIB.depth_scale, CALIB.mount,
                               grey=cv2.cvtColor(image, cv2.COLOR_BGR2GRAY))
        assert len(got) == len(want) > 100
        np.testing.assert_allclose(got, want, atol=1e-5)
        assert np.abs(got[:, 2]).max() < 0.02  # the ground, up to the depth's millimetre steps
    assert "wrote 3 point clouds" in capsys.readouterr().out


def test_backproject_dataset_stride_and_no_image(tmp_path):
    tr = make_dataset(tmp_path, ids=("000007",), with_image=False)
    assert main(["backproject", str(tmp_path), "--stride", "3"]) == 0
    got = read_velodyne(tr / "velodyne" / "000007.bin")
    want = ref.backproject(ground_depth(), CALIB.intrinsics, CALIB.depth_scale, CALIB.mount, stride=3)
    np.testing.assert_allclose(got, want, atol=1e-5)
    assert np.all(got[:, 3] == 0)


def test_backproject_single_image(tmp_path):
    depth = ground_depth()
    write_depth_png(tmp_path / "d.png", depth)
    grey = np.random.default_rng(1).integers(0, 256, (H, W), dtype=np.uint8)
    write_image(tmp_path / "i.png", np.dstack([grey] * 3))
    out = tmp_path / "out" / "pts.bin"
    rc = main(["backproject", "--depth", str(tmp_path / "d.png"), "--intrinsics", "40,40,31.5,19.5",
               "--depth-scale", "0.001", "--mount", "height=1.2,pitch=18,roll=1", "--out", str(out),
               "--image", str(tmp_path / "i.png")])
    assert rc == 0
    want = ref.backproject(depth, CALIB.intrinsics, 0.001, CALIB.mount, grey=grey)
    np.testing.assert_allclose(read_velodyne(out), want, atol=1e-5)


def test_backproject_bad_input_exits_2(tmp_path, capsys):
    assert main(["backproject", "--depth", str(tmp_path / "none.png")]) == 2
    assert "needs --depth, --intrinsics" in capsys.readouterr().err
    write_image(tmp_path / "d.png", np.zeros((4, 4, 3), np.uint8))  # 8-bit colour, not depth
    rc = main(["backproject", "--depth", str(tmp_path / "d.png"), "--intrinsics", "4,4,1.5,1.5",
               "--depth-scale", "0.001", "--mount", "height=1", "--out", str(tmp_path / "o.bin")])
    err = capsys.readouterr().err
    assert rc == 2 and err.startswith("error: ") and "d.png" in err and "16-bit" in err
    assert not (tmp_path / "o.bin").exists()


# ---------------------------------------------------------------- from-sustech


SUSTECH = [
    {"obj_id": "1", "obj_type": "pothole",
     "psr": {"position": {"x": 2.5, "y": 0.4, "z": -0.04}, "scale": {"x": 0.7, "y": 0.5, "z": 0.08},
             "rotation": {"x": 0, "y": 0, "z": 4.3}}},
    {"obj_id": "2", "obj_type": "TREE",
     "psr": {"position": {"x": 4.0, "y": -1.5, "z": 1.4}, "scale": {"x": 1.6, "y": 1.4, "z": 2.8},
             "rotation": {"x": 0.01, "y": -0.02, "z": -0.5}}},
    {"obj_id": "3", "obj_type": "Pole",
     "psr": {"position": {"x": 5.0, "y": 2.0, "z": 1.0}, "scale": {"x": 0.1, "y": 0.1, "z": 2.0},
             "rotation": {"x": 0, "y": 0, "z": 0}}},
]


def test_from_sustech_round_trip(tmp_path):
    tr = make_dataset(tmp_path, ids=("000004",))
    (tmp_path / "sus").mkdir()
    (tmp_path / "sus" / "000004.json").write_text(json.dumps(SUSTECH))
    rc = main(["from-sustech", "--labels", str(tmp_path / "sus"), "--calib", str(tr / "calib"),
               "--out", str(tr / "label_2")])
    assert rc == 0
    labels = read_labels(tr / "label_2" / "000004.txt")
    assert [l.type for l in labels] == ["Pothole", "Tree", "Pole"]
    for label, obj in zip(labels, SUSTECH):
        p, s, r = (obj["psr"][k] for k in ("position", "scale", "rotation"))
        back = vehicle_box_from_label(label.hwl_xyz_ry, CALIB.mount)[0]
        np.testing.assert_allclose(back[:6], [p["x"], p["y"], p["z"], s["x"], s["y"], s["z"]], atol=2e-4)
        assert abs(wrap_angle(back[6] - r["z"])) < 2e-4
        # The image side: as label_from_box gives it for the depth image's size (64x40, read beside).
        want = label_from_box(np.array([p["x"], p["y"], p["z"], s["x"], s["y"], s["z"], r["z"]]), label.type,
                              CALIB, (W, H))
        np.testing.assert_allclose(label.bbox, want.bbox, atol=0.006)
        assert label.truncated == pytest.approx(want.truncated, abs=0.006)
        assert label.alpha == pytest.approx(want.alpha, abs=1e-4)
        assert 0 <= label.bbox[0] <= label.bbox[2] <= W - 1 and 0 <= label.bbox[1] <= label.bbox[3] <= H - 1


def test_from_sustech_image_size_option_and_errors(tmp_path, capsys):
    calib_dir = tmp_path / "calib"
    write_calib(calib_dir / "000001.txt", CALIB)
    (tmp_path / "sus").mkdir()
    far_right = json.loads(json.dumps(SUSTECH[:1]))
    far_right[0]["psr"]["position"]["y"] = -4.0  # u about 31.5 + 40 * 4 / 2.5 = 95: past a 64-wide image
    (tmp_path / "sus" / "000001.json").write_text(json.dumps(far_right))
    out = tmp_path / "labels"
    args = ["from-sustech", "--labels", str(tmp_path / "sus"), "--calib", str(calib_dir), "--out", str(out)]
    assert main(args + ["--image-size", "640x400"]) == 0
    label = read_labels(out / "000001.txt")[0]
    assert label.bbox[2] > W and label.truncated == 0.0  # the 640x400 image, not the 64x40 one
    assert main(args) == 2  # no --image-size and no depth image beside the output
    assert "depth image is missing" in capsys.readouterr().err
    (tmp_path / "sus" / "000001.json").write_text('[\n{"obj_type": "tree",\n "psr": {]\n')
    assert main(args + ["--image-size", "640x400"]) == 2
    assert "000001.json:3: not JSON" in capsys.readouterr().err
    bad = json.loads(json.dumps(SUSTECH[:2]))
    bad[1]["psr"]["scale"]["y"] = -1
    (tmp_path / "sus" / "000001.json").write_text(json.dumps(bad))
    assert main(args + ["--image-size", "640x400"]) == 2
    assert "000001.json: object 1: psr.scale must be > 0" in capsys.readouterr().err
    assert main(args + ["--image-size", "640by400"]) == 2



@pytest.mark.parametrize("key, axis", [("position", "x"), ("position", "y"), ("scale", "y")])
def test_from_sustech_refuses_a_finite_box_whose_arithmetic_overflows(tmp_path, capsys, key, axis):
    calib_dir = tmp_path / "calib"
    write_calib(calib_dir / "000001.txt", CALIB)
    (tmp_path / "sus").mkdir()
    huge = json.loads(json.dumps(SUSTECH[:2]))
    huge[1]["psr"][key][axis] = 1e308
    (tmp_path / "sus" / "000001.json").write_text(json.dumps(huge))
    out = tmp_path / "labels"
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no RuntimeWarning on the way
        rc = main(["from-sustech", "--labels", str(tmp_path / "sus"), "--calib", str(calib_dir), "--out", str(out),
                   "--image-size", "640x400"])
    stderr = capsys.readouterr().err
    err = [line for line in stderr.splitlines() if line.startswith("error: ")]  # beside the progress bar
    assert rc == 2 and len(err) == 1 and "Traceback" not in stderr and "Warning" not in stderr, stderr
    assert err[0].startswith(f"error: {tmp_path / 'sus' / '000001.json'}: object 1: the box ") and \
        err[0].endswith("gives KITTI fields that are not finite numbers (position or scale too large)")
    assert not (out / "000001.txt").exists()


# ---------------------------------------------------------------- check


def test_check_passes_a_good_dataset(tmp_path, capsys):
    make_dataset(tmp_path)
    (tmp_path / "training" / "scene").mkdir()
    (tmp_path / "training" / "scene" / "000000.json").write_text('{"rows": []}')
    main(["backproject", str(tmp_path)])
    capsys.readouterr()
    assert main(["check", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "ok: 3 frames (train 2, test 1); objects: Pothole 3, Tree 3" in out
    write_calib(tmp_path / "training" / "calib" / "000010.txt", CALIB)  # a frame of no split, without the rest
    assert main(["check", str(tmp_path)]) == 1
    out = capsys.readouterr().out
    assert "000010.txt: label file is missing" in out and "000010.png: depth image is missing" in out


def test_check_reports_every_broken_file_with_its_line(tmp_path, capsys):
    tr = make_dataset(tmp_path, ids=("000000", "000001", "000002", "000003", "000004", "000005"))
    main(["backproject", str(tmp_path)])
    lines = (tr / "label_2" / "000000.txt").read_text().splitlines()
    (tr / "label_2" / "000000.txt").write_text(lines[0] + "\n" + " ".join(lines[1].split()[:14]) + "\n")
    calib = (tr / "calib" / "000001.txt").read_text().splitlines()
    calib[4] = "R0_rect: 1 0 0 0 1 0 0 0"
    (tr / "calib" / "000001.txt").write_text("\n".join(calib) + "\n")
    write_image(tr / "depth" / "000002.png", np.zeros((H, W), np.uint8))  # 8-bit
    (tr / "velodyne" / "000003.bin").write_bytes(b"\0" * 17)
    write_image(tr / "image_2" / "000003.png", np.zeros((H + 1, W, 3), np.uint8))
    (tr / "scene").mkdir()
    (tr / "scene" / "000004.json").write_text('{\n"rows": [\n  1,,\n]}')
    write_depth_png(tr / "depth" / "000005.png", np.zeros((2 * H, 2 * W), np.uint16))  # calib says 64x40
    (tmp_path / "ImageSets" / "val.txt").write_text("000001\n12345\n000009\n")
    capsys.readouterr()
    assert main(["check", str(tmp_path)]) == 1
    out = capsys.readouterr().out.splitlines()
    expect = [
        f"{tr / 'label_2' / '000000.txt'}:2: expected 15 fields, got 14",
        f"{tr / 'calib' / '000001.txt'}:5: R0_rect: expected 9 numbers, got 8",
        f"{tr / 'depth' / '000002.png'}: depth must be a 16-bit single-channel PNG",
        f"{tr / 'velodyne' / '000003.bin'}: 17 bytes is not a whole number",
        f"{tr / 'image_2' / '000003.png'}: image is 64x41, its depth image 64x40",
        f"{tr / 'scene' / '000004.json'}:3: not JSON",
        f"{tr / 'depth' / '000005.png'}: depth is 128x80, but the principal point of its calib (cx 31.5, cy 19.5) "
        "is that of a 64x40 image",
        f"{tr / 'image_2' / '000005.png'}: image is 64x40, its depth image 128x80",
        f"{tmp_path / 'ImageSets' / 'val.txt'}:2: frame id '12345' is not six digits",
        f"{tmp_path / 'ImageSets' / 'val.txt'}: frame 000001 is also in train",
        f"{tr / 'label_2' / '000009.txt'}: label file is missing",
        f"{tr / 'calib' / '000009.txt'}: calib file is missing",
        f"{tr / 'depth' / '000009.png'}: depth image is missing",
    ]
    for e in expect:
        assert any(line.startswith(e) for line in out), (e, out)
    assert len(out) == len(expect), out


def test_check_without_imagesets_or_root(tmp_path, capsys):
    (tmp_path / "training").mkdir()
    assert main(["check", str(tmp_path)]) == 1
    assert "no train.txt, val.txt, test.txt" in capsys.readouterr().out
    assert main(["check", str(tmp_path / "nope")]) == 2
