"""agopp-export: graph names and shapes, the config in the metadata, parity with PyTorch,
refusals at load, and the runtime's detections against the PyTorch model's."""

import dataclasses
import json

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from agopp.export.cli import main as export_main  # noqa: E402
from agopp.export.onnx import export_fp32, parity  # noqa: E402
from agopp.runtime.arrays import HeadMaps  # noqa: E402
from agopp.runtime.config import ModelConfig, with_overrides  # noqa: E402
from agopp.runtime.errors import AgoppError, ConfigMismatch  # noqa: E402
from agopp.runtime.pipeline.detector import Detector, synthetic_ground_frame  # noqa: E402
from agopp.runtime.pipeline.sessions import CONFIG_KEY, ModelSessions  # noqa: E402
from agopp.runtime.post.postprocess import detections_from_head_maps  # noqa: E402
from agopp.trainer.checkpoint import load_model  # noqa: E402
from benchmarks.baseline import numpy_pothole_heights  # noqa: E402
from tiny_models import spread_model, zero_frame_like  # noqa: E402


def save_checkpoint(path, model, cfg):
    torch.save({"model": model.state_dict(), "config": cfg.to_dict()}, path)


@pytest.fixture
def exported(tmp_path, tiny_config):
    model = spread_model(tiny_config)
    out = tmp_path / "model"
    export_fp32(model, tiny_config, out)
    return model, tiny_config, out


def test_graph_names_shapes_and_metadata(exported):
    model, cfg, out = exported
    import onnxruntime as ort

    pfn = ort.InferenceSession(str(out / "pfn.onnx"))
    bh = ort.InferenceSession(str(out / "backbone_head.onnx"))
    assert [i.name for i in pfn.get_inputs()] == ["features", "n_points"]
    assert pfn.get_inputs()[0].shape == ["P", cfg.grid.max_points_per_pillar, cfg.network.n_point_features]
    assert [o.name for o in bh.get_outputs()] == ["cls", "box", "dir"]
    ny, nx = cfg.grid.shape
    assert bh.get_inputs()[0].shape == ["B", cfg.network.pfn_channels, ny, nx]  # batch 2: the mirror pass
    fy, fx = cfg.feature_shape
    A, C = cfg.n_anchors_per_cell, len(cfg.classes)
    assert bh.get_outputs()[0].shape == ["B", A * C, fy, fx]
    for sess in (pfn, bh):
        assert ModelConfig.from_json(sess.get_modelmeta().custom_metadata_map[CONFIG_KEY]) == cfg
    assert ModelConfig.from_dict(json.loads((out / "model.json").read_text())) == cfg


def test_fp32_parity_with_pytorch(exported):
    model, cfg, out = exported
    diffs = parity(model, cfg, out)
    assert max(diffs.values()) < 1e-4, diffs


def test_a_batch_of_two_is_pytorchs_two_images(exported):
    from agopp.export.onnx import example_inputs, torch_outputs

    model, cfg, out = exported
    sessions = ModelSessions.open(out)
    assert sessions.max_batch == 2
    features, n_points, first = example_inputs(cfg, seed=2)
    second = example_inputs(cfg, seed=3)[2]
    got = sessions.run_backbone_head(np.concatenate([first, second]))
    for b, pseudo in enumerate((first, second)):
        want = torch_outputs(model, features, n_points, pseudo)[1]
        for g, w in zip(got, want):
            np.testing.assert_allclose(g[b:b + 1], w, rtol=0, atol=1e-4)


def test_mismatched_graphs_refused(tmp_path, tiny_config):
    a, b = tmp_path / "a", tmp_path / "b"
    export_fp32(spread_model(tiny_config), tiny_config, a)
    other = with_overrides(tiny_config, ["post.score_threshold=0.5"])
    export_fp32(spread_model(other), other, b)
    (a / "pfn.onnx").write_bytes((b / "pfn.onnx").read_bytes())
    with pytest.raises(ConfigMismatch, match=r"backbone_head.onnx has post.score_threshold=0.3, pfn.onnx has 0.5"):
        ModelSessions.open(a)


def test_truncated_or_missing_model_refused(exported, tmp_path):
    _, _, out = exported
    data = (out / "backbone_head.onnx").read_bytes()
    (out / "backbone_head.onnx").write_bytes(data[: len(data) // 2])
    with pytest.raises(AgoppError, match="backbone_head.onnx: not a loadable ONNX model"):
        ModelSessions.open(out)
    with pytest.raises(AgoppError, match="model directory does not exist"):
        ModelSessions.open(tmp_path / "nowhere")
    (out / "pfn.onnx").unlink()
    with pytest.raises(AgoppError, match="pfn.onnx: model file is missing"):
        ModelSessions.open(out)


def torch_head_maps(model, cfg, detector, points):
    pillars = detector.pillars_of(points)
    with torch.no_grad():
        vectors = model.pillar_net(torch.from_numpy(pillars.features.copy()), torch.from_numpy(pillars.n_points.copy()))
        ny, nx = cfg.grid.shape
        pseudo = torch.zeros(1, cfg.network.pfn_channels, ny, nx)
        cells = torch.from_numpy(pillars.cells.astype(np.int64))
        pseudo[0, :, cells[:, 0], cells[:, 1]] = vectors.T
        maps = model.backbone_head(pseudo)
    return HeadMaps(*(m.numpy() for m in maps))


def torch_detections(model, cfg, detector, frame, mirror_pass=False):
    """The PyTorch model on the same pillars (and, for the mirror pass, on the pillars of the cloud
    with y negated), decoded by the runtime's postprocess, Pothole heights measured by the numpy
    twin of the baseline."""
    points = detector.points_of(frame).copy()
    head = torch_head_maps(model, cfg, detector, points)
    mirrored = torch_head_maps(model, cfg, detector, points * np.float32([1, -1, 1, 1])) if mirror_pass else None
    # heights off here: the numpy twin measures them below (and no depression gate, as in the detector)
    post = dataclasses.replace(cfg.post, pothole_heights_from_points=False, pothole_min_depression_m=0.0)
    det = detections_from_head_maps(head, detector.anchors, post, mirrored)
    boxes = numpy_pothole_heights(det.boxes, det.labels, points, cfg.classes.index("Pothole"), cfg)
    return dataclasses.replace(det, boxes=boxes)


@pytest.mark.parametrize("seed,mirror_pass,numba_pfn", [(0, False, True), (1, False, True), (2, False, True),
                                                         (0, True, True), (1, True, True), (0, False, False),
                                                         (1, True, False)])
def test_runtime_detections_match_pytorch(tmp_path, tiny_config, seed, mirror_pass, numba_pfn):
    model = spread_model(tiny_config, seed)
    export_fp32(model, tiny_config, tmp_path / "m")
    # the depression gate (tested in tests/runtime/test_pothole_gate.py) off: the numpy twin has none
    no_gate = dataclasses.replace(tiny_config.post, pothole_min_depression_m=0.0)
    detector = Detector(tmp_path / "m", post=dataclasses.replace(no_gate, mirror_pass=mirror_pass), numba_pfn=numba_pfn)
    # numba: the PFN's weights read back from pfn.onnx; the mirror pass then reuses the first pass's
    # pillars (the tiny grid is symmetric in y), where onnxruntime's path pillarizes the mirrored cloud
    assert detector.pfn_backend == ("numba" if numba_pfn else "onnxruntime (asked for)")
    frame = synthetic_ground_frame(96, 64)
    got = detector.detect(frame)
    want = torch_detections(model, tiny_config, detector, frame, mirror_pass)
    assert len(want) > 3, "the test model must produce detections"
    np.testing.assert_array_equal(got.labels, want.labels)
    np.testing.assert_allclose(got.boxes, want.boxes, atol=1e-3)
    np.testing.assert_allclose(got.scores, want.scores, atol=1e-4)
    assert set(got.stage_ms) == {"backproject", "pillarize", "pfn", "scatter", "backbone_head", "decode", "nms", "box_fusion", "pothole_heights", "total"}
    if mirror_pass:
        # the mirror pass changes the scores: each is the mean of both passes' best for its box
        single = Detector(tmp_path / "m", post=no_gate).detect(frame)
        assert len(single) != len(got) or not np.allclose(single.scores, got.scores, atol=1e-4)


def test_empty_frame_gives_no_detections(exported):
    _, _, out = exported
    detector = Detector(out)
    frame = synthetic_ground_frame(96, 64)
    empty = zero_frame_like(frame)
    det = detector.detect(empty)
    assert len(det) == 0 and det.boxes.shape == (0, 7)
    assert len(detector.detect(frame)) > 0  # the same model does find boxes on a frame with points


def test_bad_depth_refused(exported):
    _, _, out = exported
    detector = Detector(out)
    frame = synthetic_ground_frame(96, 64)
    bad = type(frame)(frame.depth.astype(np.float32), frame.depth_scale, frame.intrinsics, frame.mount)
    with pytest.raises(AgoppError, match="depth must be \\(H, W\\) uint16"):
        detector.detect(bad)


def test_export_cli_round_trip(tmp_path, tiny_config, capsys):
    model = spread_model(tiny_config)
    save_checkpoint(tmp_path / "model.pth", model, tiny_config)
    assert export_main([str(tmp_path / "model.pth"), "--out", str(tmp_path / "out")]) == 0
    assert "fp32 parity" in capsys.readouterr().out
    loaded, cfg = load_model(tmp_path / "model.pth")
    assert cfg == tiny_config
    # --set changes post-processing defaults in the exported config only
    assert export_main([str(tmp_path / "model.pth"), "--out", str(tmp_path / "mirror"), "--set", "post.mirror_pass=true",
                        "--set", "post.score_threshold=0.25"]) == 0
    exported = ModelSessions.open(tmp_path / "mirror").config
    assert exported == with_overrides(tiny_config, ["post.mirror_pass=true", "post.score_threshold=0.25"])
    assert Detector(tmp_path / "mirror").mirror_pass and not Detector(tmp_path / "out").mirror_pass
    capsys.readouterr()
    assert export_main([str(tmp_path / "model.pth"), "--out", str(tmp_path / "o4"), "--set", "grid.pillar_size_m=0.1"]) == 2
    assert "only post.* fields can change in an export" in capsys.readouterr().err and not (tmp_path / "o4").exists()
    assert export_main([str(tmp_path / "missing.pth"), "--out", str(tmp_path / "o2")]) == 2
    assert "checkpoint does not exist" in capsys.readouterr().err
    (tmp_path / "bad.pth").write_bytes(b"not a checkpoint")
    assert export_main([str(tmp_path / "bad.pth"), "--out", str(tmp_path / "o3")]) == 2
    assert "not a loadable checkpoint" in capsys.readouterr().err


def test_pickle_with_code_refused(tmp_path):
    class Evil:
        def __reduce__(self):
            return (print, ("pwned",))

    torch.save({"model": Evil(), "config": {}}, tmp_path / "evil.pth")
    with pytest.raises(AgoppError, match="not a loadable checkpoint"):
        load_model(tmp_path / "evil.pth")


def test_truncated_or_foreign_checkpoint_refused(tmp_path, tiny_config):
    model = spread_model(tiny_config)
    save_checkpoint(tmp_path / "model.pth", model, tiny_config)
    data = (tmp_path / "model.pth").read_bytes()
    (tmp_path / "cut.pth").write_bytes(data[: len(data) // 2])
    with pytest.raises(AgoppError, match="cut.pth: not a loadable checkpoint"):
        load_model(tmp_path / "cut.pth")
    # weights of another architecture under this config: refused, naming the mismatch
    other = with_overrides(tiny_config, ["network.pfn_channels=8"])
    torch.save({"model": spread_model(other).state_dict(), "config": tiny_config.to_dict()}, tmp_path / "swap.pth")
    with pytest.raises(AgoppError, match="swap.pth: weights do not fit its config"):
        load_model(tmp_path / "swap.pth")
