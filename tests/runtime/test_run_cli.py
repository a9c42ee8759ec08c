"""agopp-run --replay as a user runs it: outputs per frame, and each bad input refused with
one line and exit 2 before any frame is processed."""

import dataclasses
import json
import shutil

import numpy as np
import pytest

pytest.importorskip("torch")

from agopp.export.onnx import export_fp32  # noqa: E402
from agopp.runtime.cli import main  # noqa: E402
from agopp.runtime.config import with_overrides  # noqa: E402
from agopp.runtime.pipeline.detector import synthetic_ground_frame  # noqa: E402
from agopp.runtime.formats.kitti import (  # noqa: E402
    Calib,
    DepthFolderInfo,
    read_labels,
    write_calib,
    write_depth_png,
    write_imageset,
    write_intrinsics_json,
)
from tiny_models import spread_model  # noqa: E402


@pytest.fixture
def model_dir(tmp_path, tiny_config):
    out = tmp_path / "model"
    export_fp32(spread_model(tiny_config), tiny_config, out)
    return out


@pytest.fixture
def dataset(tmp_path):
    frame = synthetic_ground_frame(96, 64)
    root = tmp_path / "data"
    ids = ["000000", "000001", "000002"]
    for i in ids:
        depth = frame.depth if i != "000001" else np.zeros_like(frame.depth)  # one frame with no valid depth
        write_depth_png(root / "training" / "depth" / f"{i}.png", depth)
        write_calib(root / "training" / "calib" / f"{i}.txt", Calib(frame.intrinsics, frame.mount, 0.001))
    write_imageset(root, "test", ids)
    return root


def run(*args):
    return main([*map(str, args), "--quiet"])


def test_replay_writes_jsonl_and_kitti_files(dataset, model_dir, tmp_path, capsys):
    assert run("--replay", dataset, "--split", "test", "--model", model_dir, "--precision", "fp32",
               "--jsonl", tmp_path / "out.jsonl", "--kitti-out", tmp_path / "pred") == 0
    lines = [json.loads(l) for l in (tmp_path / "out.jsonl").read_text().splitlines()]
    assert [l["frame"] for l in lines] == ["000000", "000001", "000002"]
    for l in lines:
        assert set(l) == {"schema", "frame", "pass", "index", "t", "elapsed_s", "unix_s", "detections", "timings_ms",
                          "rows", "potholes"}
        assert set(l["timings_ms"]) >= {"backproject", "pillarize", "pfn", "scatter", "backbone_head", "decode", "nms", "box_fusion", "pothole_heights"}
        for d in l["detections"]:
            assert d["class"] in ("Pothole", "Tree") and len(d["box"]) == 7 and 0 < d["score"] <= 1
    assert lines[0]["detections"] and lines[1]["detections"] == []  # the frame with no depth has no boxes
    assert sorted(p.name for p in (tmp_path / "pred").iterdir()) == ["000000.txt", "000001.txt", "000002.txt"]
    assert len(read_labels(tmp_path / "pred" / "000000.txt")) == len(lines[0]["detections"])
    assert (tmp_path / "pred" / "000001.txt").read_text() == ""
    captured = capsys.readouterr()  # the summary is on stderr: stdout carries only data (--jsonl -)
    assert captured.out == "" and "3 frames" in captured.err and "backbone_head" in captured.err


def test_jsonl_dash_in_process_writes_to_the_stdout_python_has(dataset, model_dir, tmp_path, capsys):
    # capsys's stdout has no file descriptor, as in a notebook: the lines go through sys.stdout
    assert run("--replay", dataset, "--split", "test", "--model", model_dir, "--precision", "fp32",
               "--jsonl", "-") == 0
    captured = capsys.readouterr()
    assert [json.loads(l)["frame"] for l in captured.out.splitlines()] == ["000000", "000001", "000002"]
    assert "3 frames" in captured.err


def test_pixel_stride_forces_the_back_projection_stride(dataset, model_dir, tmp_path, capsys):
    from agopp.runtime.pipeline.detector import Detector
    from agopp.runtime.sources.replay import open_replay

    assert run("--replay", dataset, "--split", "test", "--model", model_dir, "--precision", "fp32", "--pixel-stride", "3",
               "--jsonl", tmp_path / "s3.jsonl") == 0
    got = json.loads((tmp_path / "s3.jsonl").read_text().splitlines()[0])["detections"]
    frame = next(iter(open_replay(dataset, "test")))
    want = Detector(model_dir, "fp32", pixel_stride=3).detect(frame)
    assert len(got) == len(want) > 0
    np.testing.assert_allclose([d["box"] for d in got], want.boxes, atol=1e-4)
    default = Detector(model_dir, "fp32").detect(frame)
    assert len(default) != len(want) or not np.allclose(default.boxes, want.boxes, atol=1e-4)
    capsys.readouterr()
    assert run("--replay", dataset, "--model", model_dir, "--pixel-stride", "0") == 2
    assert "--pixel-stride must be >= 1" in capsys.readouterr().err


def stage_off_and_on(dataset, model_dir, tmp_path, flag, on_changes=None, **stage_off):
    """The first test frame through `agopp-run ... flag --no-pothole-gate --jsonl`, checked against a
    Detector built with stage_off, then (stage off, stage on) Detections of that frame, both without
    the depression gate (which drops boxes: tested on its own below), the second also with
    on_changes."""
    from agopp.runtime.pipeline.detector import Detector
    from agopp.runtime.pipeline.sessions import read_model_config
    from agopp.runtime.sources.replay import open_replay

    flags = (flag, "--no-pothole-gate") if flag != "--no-pothole-gate" else (flag,)
    assert run("--replay", dataset, "--split", "test", "--model", model_dir, "--precision", "fp32", *flags,
               "--jsonl", tmp_path / "off.jsonl") == 0
    got = json.loads((tmp_path / "off.jsonl").read_text().splitlines()[0])["detections"]
    frame = next(iter(open_replay(dataset, "test")))
    no_gate = dataclasses.replace(read_model_config(model_dir).post, pothole_min_depression_m=0.0)
    off = Detector(model_dir, "fp32", post=dataclasses.replace(no_gate, **stage_off)).detect(frame)
    on = Detector(model_dir, "fp32", post=dataclasses.replace(no_gate, **(on_changes or {}))).detect(frame)
    np.testing.assert_allclose([d["box"] for d in got], off.boxes, atol=1e-4)
    # neither stage changes the number of boxes, their labels or scores
    np.testing.assert_array_equal(off.labels, on.labels)
    np.testing.assert_array_equal(off.scores, on.scores)
    return off, on


def test_raw_heights_keeps_the_networks_pothole_z_and_depth(dataset, model_dir, tmp_path):
    raw, measured = stage_off_and_on(dataset, model_dir, tmp_path, "--raw-heights", pothole_heights_from_points=False)
    # the stage moves only the potholes' z and dz, and on this ground it moves some of them
    pothole = raw.labels == 0
    assert pothole.any()
    np.testing.assert_array_equal(raw.boxes[~pothole], measured.boxes[~pothole])
    np.testing.assert_array_equal(raw.boxes[:, [0, 1, 3, 4, 6]], measured.boxes[:, [0, 1, 3, 4, 6]])
    assert not np.allclose(raw.boxes[pothole][:, [2, 5]], measured.boxes[pothole][:, [2, 5]])


def test_no_pothole_gate_keeps_the_boxes_the_gate_drops(dataset, model_dir, tmp_path):
    from agopp.runtime.pipeline.detector import Detector
    from agopp.runtime.sources.replay import open_replay

    assert run("--replay", dataset, "--split", "test", "--model", model_dir, "--precision", "fp32", "--no-pothole-gate",
               "--jsonl", tmp_path / "off.jsonl") == 0
    assert run("--replay", dataset, "--split", "test", "--model", model_dir, "--precision", "fp32",
               "--jsonl", tmp_path / "on.jsonl") == 0
    off = [json.loads(line)["detections"] for line in (tmp_path / "off.jsonl").read_text().splitlines()]
    on = [json.loads(line)["detections"] for line in (tmp_path / "on.jsonl").read_text().splitlines()]
    n_dropped = 0
    for a, b in zip(off, on):
        # the gate only removes Pothole boxes; every box it keeps is the ungated box, in order
        kept = [d for d in a if d in b]
        assert kept == b and all(d["class"] == "Pothole" for d in a if d not in b)
        n_dropped += len(a) - len(b)
    frame = next(iter(open_replay(dataset, "test")))
    gated = Detector(model_dir, "fp32").detect(frame)
    np.testing.assert_allclose([d["box"] for d in on[0]], gated.boxes, atol=1e-4)
    assert n_dropped > 0  # the test frames hold Pothole boxes on flat ground


def test_no_box_fusion_keeps_the_boxes_nms_kept(dataset, model_dir, tmp_path):
    # without fusion there is no cluster agreement either, so the scores are compared without it
    kept, fused = stage_off_and_on(dataset, model_dir, tmp_path, "--no-box-fusion",
                                   on_changes={"fusion_agreement_exponent": 0.0}, box_fusion=False)
    assert len(kept) and not np.allclose(kept.boxes, fused.boxes, atol=1e-4)


def test_no_fusion_agreement_keeps_the_scores_and_the_same_boxes(dataset, model_dir, tmp_path):
    from agopp.runtime.pipeline.detector import Detector
    from agopp.runtime.sources.replay import open_replay

    assert run("--replay", dataset, "--split", "test", "--model", model_dir, "--precision", "fp32",
               "--no-fusion-agreement", "--jsonl", tmp_path / "off.jsonl") == 0
    got = json.loads((tmp_path / "off.jsonl").read_text().splitlines()[0])["detections"]
    frame = next(iter(open_replay(dataset, "test")))
    post = Detector(model_dir, "fp32").post
    assert post.fusion_agreement_exponent == 1.0
    off = Detector(model_dir, "fp32", post=dataclasses.replace(post, fusion_agreement_exponent=0.0)).detect(frame)
    on = Detector(model_dir, "fp32").detect(frame)
    np.testing.assert_allclose([d["box"] for d in got], off.boxes, atol=1e-4)
    np.testing.assert_allclose([d["score"] for d in got], off.scores, atol=5e-5)  # JSONL keeps 4 decimals
    # the same boxes, each scored at most as before, some lower, and ranked by the new scores
    assert len(on.boxes) == len(off.boxes) > 1
    lower = 0
    for box, label, score in zip(on.boxes, on.labels, on.scores):
        j = int(np.argmin(np.abs(off.boxes - box).max(axis=1)))
        np.testing.assert_allclose(off.boxes[j], box, atol=1e-6)
        assert off.labels[j] == label and 0 < score <= off.scores[j] + 1e-7
        lower += score < off.scores[j] - 1e-4
    assert lower > 0
    assert (np.diff(on.scores) <= 0).all() and (np.diff(off.scores) <= 0).all()


def test_mirror_pass_runs_the_detector_with_its_second_pass(dataset, model_dir, tmp_path):
    from agopp.runtime.pipeline.detector import Detector
    from agopp.runtime.pipeline.sessions import read_model_config
    from agopp.runtime.sources.replay import open_replay

    assert run("--replay", dataset, "--split", "test", "--model", model_dir, "--precision", "fp32", "--mirror-pass",
               "--jsonl", tmp_path / "m.jsonl") == 0
    got = json.loads((tmp_path / "m.jsonl").read_text().splitlines()[0])["detections"]
    frame = next(iter(open_replay(dataset, "test")))
    want = Detector(model_dir, "fp32", post=dataclasses.replace(read_model_config(model_dir).post, mirror_pass=True)).detect(frame)
    assert len(got) == len(want) > 0
    np.testing.assert_allclose([d["box"] for d in got], want.boxes, atol=1e-4)
    np.testing.assert_allclose([d["score"] for d in got], want.scores, atol=1e-4)
    # --no-mirror-pass is the model's default here (post.mirror_pass is off)
    assert run("--replay", dataset, "--split", "test", "--model", model_dir, "--precision", "fp32", "--no-mirror-pass",
               "--jsonl", tmp_path / "s.jsonl") == 0
    single = json.loads((tmp_path / "s.jsonl").read_text().splitlines()[0])["detections"]
    np.testing.assert_allclose([d["score"] for d in single], Detector(model_dir, "fp32").detect(frame).scores, atol=1e-4)
    assert [d["score"] for d in single] != [d["score"] for d in got]


def test_depth_folder_replay_with_mount(tmp_path, model_dir, capsys):
    frame = synthetic_ground_frame(96, 64)
    folder = tmp_path / "rec"
    for k in range(2):
        write_depth_png(folder / f"{k:04d}.png", frame.depth)
    write_intrinsics_json(folder / "intrinsics.json", DepthFolderInfo(frame.intrinsics, 0.001, 96, 64))
    assert run("--replay", folder, "--model", model_dir, "--mount", "height=1.2,pitch=20",
               "--jsonl", tmp_path / "o.jsonl") == 0
    assert len((tmp_path / "o.jsonl").read_text().splitlines()) == 2


def expect_error(capsys, args, *fragments):
    assert run(*args) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: "), err
    for f in fragments:
        assert f in err[0], err[0]
    return err[0]


def test_unreadable_png(dataset, model_dir, capsys, tmp_path):
    (dataset / "training" / "depth" / "000002.png").write_bytes(b"\x89PNG\r\n\x1a\n" + b"\0" * 40)
    expect_error(capsys, ["--replay", dataset, "--model", model_dir, "--jsonl", tmp_path / "o.jsonl"],
                 "000002.png", "corrupt PNG")
    # the frames before the bad one are kept, whole
    assert len((tmp_path / "o.jsonl").read_text().splitlines()) == 2


def test_depth_of_wrong_type(dataset, model_dir, capsys):
    import cv2

    cv2.imwrite(str(dataset / "training" / "depth" / "000000.png"), np.zeros((64, 96), np.uint8))
    expect_error(capsys, ["--replay", dataset, "--model", model_dir], "000000.png", "16-bit single-channel")


def test_depth_of_wrong_size(tmp_path, model_dir, capsys):
    frame = synthetic_ground_frame(96, 64)
    folder = tmp_path / "rec"
    write_depth_png(folder / "0000.png", frame.depth[:32])
    write_intrinsics_json(folder / "intrinsics.json", DepthFolderInfo(frame.intrinsics, 0.001, 96, 64))
    expect_error(capsys, ["--replay", folder, "--model", model_dir, "--mount", "height=1.2,pitch=20"],
                 "0000.png", "96x64")


def test_missing_intrinsics(tmp_path, model_dir, capsys):
    folder = tmp_path / "rec"
    write_depth_png(folder / "0000.png", np.zeros((4, 4), np.uint16))
    expect_error(capsys, ["--replay", folder, "--model", model_dir, "--mount", "height=1"], "neither a dataset root")
    (folder / "intrinsics.json").write_text('{"fx": 1}')
    expect_error(capsys, ["--replay", folder, "--model", model_dir, "--mount", "height=1"],
                 "intrinsics.json", "missing key")


def test_missing_calib(dataset, model_dir, capsys):
    (dataset / "training" / "calib" / "000000.txt").unlink()
    expect_error(capsys, ["--replay", dataset, "--model", model_dir], "calib/000000.txt", "missing")


def test_mismatched_onnx_pair(dataset, model_dir, tiny_config, tmp_path, capsys):
    other = with_overrides(tiny_config, ["grid.max_pillars=300"])
    export_fp32(spread_model(other), other, tmp_path / "other")
    shutil.copy(tmp_path / "other" / "pfn.onnx", model_dir / "pfn.onnx")
    expect_error(capsys, ["--replay", dataset, "--model", model_dir],
                 "backbone_head.onnx has grid.max_pillars=600, pfn.onnx has 300")


def test_missing_model_dir(dataset, tmp_path, capsys):
    expect_error(capsys, ["--replay", dataset, "--model", tmp_path / "nope"], "model directory does not exist")


def test_bad_vehicle_and_mount_strings(dataset, model_dir, capsys):
    expect_error(capsys, ["--replay", dataset, "--model", model_dir, "--vehicle", "track=abc"], "track")
    expect_error(capsys, ["--replay", dataset, "--model", model_dir, "--mount", "pitch=3"], "height")


def test_files_vanishing_mid_replay_end_the_run_with_outputs_whole(dataset, model_dir, capsys, tmp_path):
    import cv2

    (dataset / "training" / "depth" / "000002.png").unlink()  # listed by the split, gone when its turn comes
    err = expect_error(capsys, ["--replay", dataset, "--split", "test", "--model", model_dir,
                                "--jsonl", tmp_path / "o.jsonl", "--video", tmp_path / "o.mp4"],
                       "000002.png", "missing")
    assert [json.loads(l)["frame"] for l in (tmp_path / "o.jsonl").read_text().splitlines()] == ["000000", "000001"]
    cap = cv2.VideoCapture(str(tmp_path / "o.mp4"))
    assert int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) == 2 and cap.read()[0]
    assert err.startswith("error: ")
