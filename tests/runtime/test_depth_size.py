"""A depth image whose size does not fit its intrinsics is refused, naming the file: against a
stated size (intrinsics.json width/height, CameraInfo width/height) exactly, else against the
principal point (geometry.frames.MAX_PRINCIPAL_POINT_OFFSET, docs/runtime.md)."""

import shutil

import numpy as np
import pytest

from agopp.runtime.cli import main
from agopp.runtime.errors import DataError
from agopp.runtime.formats.kitti import DepthFolderInfo, read_calib, write_depth_png, write_intrinsics_json
from agopp.runtime.geometry.frames import Intrinsics, Mount, depth_size_misfit
from agopp.runtime.model_files import SAMPLE_DIR
from agopp.runtime.sources.replay import open_replay

GEMINI = Intrinsics(424.0, 424.0, 423.5, 239.5)  # the shipped sample's: 848x480


def test_principal_point_rule_at_its_edges():
    assert depth_size_misfit(GEMINI, 848, 480) is None
    # 640x400 (the flat wall): cx is (423.5 - 319.5) / 640 = 16.25 % of the width off centre
    msg = depth_size_misfit(GEMINI, 640, 400)
    assert msg.startswith("depth is 640x400, but the principal point of its intrinsics (cx 423.5, cy 239.5) "
                          "is that of a 848x480 image")
    assert "within 10% of the image size of the centre (319.5, 199.5)" in msg
    assert depth_size_misfit(GEMINI, 424, 240) is not None  # half resolution: 50 % off
    assert depth_size_misfit(GEMINI, 1696, 960) is not None  # double
    # exactly 10 % off passes, just over fails: 100 px wide, centre 49.5
    assert depth_size_misfit(Intrinsics(50, 50, 59.5, 49.5), 100, 100) is None
    assert depth_size_misfit(Intrinsics(50, 50, 59.51, 49.5), 100, 100) is not None
    assert depth_size_misfit(Intrinsics(50, 50, 49.5, 39.49), 100, 100) is not None  # cy likewise
    assert depth_size_misfit(Intrinsics(50, 50, -3.0, 49.5), 100, 100) is not None  # outside the image
    # a stated size wins over the principal point, both ways
    assert depth_size_misfit(GEMINI, 848, 480, (848, 480)) is None
    assert depth_size_misfit(GEMINI, 848, 480, (640, 480), "intrinsics.json") == \
        "depth is 848x480, intrinsics.json says 640x480"


def wall(width=640, height=400):
    return np.full((height, width), 2000, np.uint16)  # a flat wall 2 m ahead


def run_cli(args, capsys):
    code = main(args)
    err = capsys.readouterr().err.strip().splitlines()
    return code, err


def test_dataset_root_without_image_refuses_a_wrong_size_depth(tmp_path, capsys):
    root = tmp_path / "root"
    shutil.copytree(SAMPLE_DIR, root)
    shutil.rmtree(root / "training" / "image_2")  # nothing else states the size
    write_depth_png(root / "training" / "depth" / "000001.png", wall())
    code, err = run_cli(["--replay", str(root), "--quiet"], capsys)
    assert code == 2
    errors = [line for line in err if line.startswith("error:")]
    assert len(errors) == 1 and errors[0].startswith(f"error: {root / 'training' / 'depth' / '000001.png'}: "
                                                     "depth is 640x400, but the principal point of "
                                                     "calib/000001.txt (cx 423.5, cy 239.5)")


def test_depth_folder_without_size_refuses_by_the_principal_point(tmp_path, capsys):
    calib = read_calib(SAMPLE_DIR / "training" / "calib" / "000000.txt")
    folder = tmp_path / "folder"
    write_intrinsics_json(folder / "intrinsics.json", DepthFolderInfo(calib.intrinsics, 0.001, None, None,
                                                                      Mount(1.3, 30.0)))
    write_depth_png(folder / "000000.png", wall(848, 480))
    write_depth_png(folder / "000001.png", wall())
    assert len(list(open_replay(folder).files)) == 2
    it = iter(open_replay(folder))
    assert next(it).depth.shape == (480, 848)
    with pytest.raises(DataError, match=r"000001.png: depth is 640x400, but the principal point of intrinsics.json"):
        next(it)
    code, err = run_cli(["--replay", str(folder), "--quiet", "--jsonl", str(tmp_path / "o.jsonl")], capsys)
    assert code == 2 and [line for line in err if line.startswith("error:")] == [
        f"error: {folder / '000001.png'}: " + depth_size_misfit(calib.intrinsics, 640, 400, where="intrinsics.json")]
    assert len((tmp_path / "o.jsonl").read_text().splitlines()) == 1  # the frame before it, whole


@pytest.mark.parametrize("kind", ["ros1", "mcap"])
def test_bag_without_camera_info_size_refuses_by_the_principal_point(tmp_path, kind):
    pytest.importorskip("rosbags")
    from reference.bagwriter import DEPTH_TOPIC, BagFrame, _typestore, image_msg, write_bag

    from agopp.runtime.sources.bag import BagReplay

    ros = 1 if kind == "ros1" else 2
    ts = _typestore(ros)
    intr = Intrinsics(52.0, 51.5, 31.5, 23.25)
    frames = [BagFrame(np.full((48, 64), 1500, np.uint16), 1_700_000_000_000_000_000 + i * 33_333_333, None)
              for i in range(2)]
    half = image_msg(ts, ros, frames[1].stamp_ns, 1, "16UC1", np.full((24, 32), 1500, np.uint16))
    good = image_msg(ts, ros, frames[0].stamp_ns, 0, "16UC1", frames[0].depth_mm)
    path = write_bag(tmp_path / ("a.bag" if ros == 1 else "a"), kind, frames, intr, depth_msgs=[good, half],
                     info_size=(0, 0))
    it = iter(BagReplay.open(path, Mount(1.1, 15.0)))
    assert next(it).depth.shape == (48, 64)  # no stated size, the principal point fits
    with pytest.raises(DataError, match=rf"topic {DEPTH_TOPIC} message 1: depth is 32x24, but the principal point "
                                        r"of its CameraInfo \(cx 31.5, cy 23.25\) is that of a 64x48 image"):
        next(it)
    # a stated size is checked exactly
    path2 = write_bag(tmp_path / ("b.bag" if ros == 1 else "b"), kind, frames, intr, info_size=(66, 48))
    with pytest.raises(DataError, match=r"message 0: depth is 64x48, its CameraInfo says 66x48"):
        list(BagReplay.open(path2, Mount(1.1, 15.0)))
