"""The mirror pass's two pseudo-images through backbone_head in one call of batch 2: the same head
maps as two calls of batch 1, the same detections on every shipped sample frame (fp32 to 1e-5,
int8 exactly), one backbone call per frame, and two calls for a graph whose batch is fixed at 1."""

import shutil

import numpy as np
import pytest

from agopp.runtime.model_files import DEFAULT_MODEL_DIR, SAMPLE_DIR, model_files
from agopp.runtime.pipeline.detector import Detector
from agopp.runtime.pipeline.sessions import ModelSessions
from agopp.runtime.sources.replay import DatasetReplay


@pytest.fixture(scope="module")
def frames():
    return list(DatasetReplay.open(SAMPLE_DIR))


def pseudo_images(detector, frames):
    """(first pass, mirrored) pseudo-images of each frame, copied: what the batch holds."""
    out = []
    for f in frames:
        pillars = detector.pillars_of(detector.points_of(f))
        vectors = detector.pillar_vectors(pillars).copy()
        first = detector.pseudo_image(vectors, pillars.cells).copy()
        out.append((first, first[:, :, ::-1, :].copy()))  # a second image unlike the first
    return out


@pytest.mark.parametrize("precision", ["fp32", "int8"])
def test_one_batch_of_two_gives_the_two_calls_maps(precision, frames):
    sessions = ModelSessions.open(DEFAULT_MODEL_DIR, precision)
    assert sessions.max_batch == 2
    detector = Detector(DEFAULT_MODEL_DIR, precision)
    for first, second in pseudo_images(detector, frames[:4]):
        one_each = [sessions.run_backbone_head(first), sessions.run_backbone_head(second)]
        both = sessions.run_backbone_head(np.concatenate([first, second]))
        for k, name in enumerate(("cls", "box", "dir")):
            for b in range(2):
                assert both[k][b:b + 1].shape == one_each[b][k].shape, name
                np.testing.assert_allclose(both[k][b:b + 1], one_each[b][k], rtol=0, atol=1e-5, err_msg=name)


def detections_of(detector, frames):
    return [detector.detect(f) for f in frames]


@pytest.mark.parametrize("precision", ["fp32", "int8"])
@pytest.mark.parametrize("numba_pfn", [True, False])  # False: the mirrored cloud pillarized again
def test_batched_mirror_pass_gives_the_two_calls_detections(precision, numba_pfn, frames):
    batched = Detector(DEFAULT_MODEL_DIR, precision, numba_pfn=numba_pfn)
    two_calls = Detector(DEFAULT_MODEL_DIR, precision, numba_pfn=numba_pfn, batch_passes=False)
    assert batched.mirror_pass and batched.is_batched and not two_calls.is_batched
    n_boxes = 0
    for got, want in zip(detections_of(batched, frames), detections_of(two_calls, frames)):
        np.testing.assert_array_equal(got.labels, want.labels)
        n_boxes += len(want)
        if precision == "int8":
            np.testing.assert_array_equal(got.boxes, want.boxes)
            np.testing.assert_array_equal(got.scores, want.scores)
        else:
            np.testing.assert_allclose(got.boxes, want.boxes, rtol=0, atol=1e-5)
            np.testing.assert_allclose(got.scores, want.scores, rtol=0, atol=1e-5)
    assert n_boxes > len(frames)  # frames with boxes, not empty lists compared


def test_the_batch_is_one_backbone_call_timed_once_a_frame(frames):
    detector = Detector(DEFAULT_MODEL_DIR, "int8")
    calls = []
    run = detector.sessions.run_backbone_head

    def counted(pseudo_image):
        calls.append(pseudo_image.shape[0])
        return run(pseudo_image)

    detector.sessions.run_backbone_head = counted
    times = [detector.detect(f).stage_ms for f in frames[:3]]
    assert calls == [2, 2, 2]
    for t in times:
        assert t["backbone_head"] > 0 and t["decode"] > 0
        assert t["total"] == pytest.approx(sum(v for k, v in t.items() if k != "total"))


def test_a_graph_of_batch_one_keeps_two_calls(tmp_path, frames):
    onnx = pytest.importorskip("onnx")
    for f in DEFAULT_MODEL_DIR.iterdir():
        shutil.copy(f, tmp_path / f.name)
    _, bh = model_files(tmp_path, "fp32")
    model = onnx.load(str(bh))
    for v in list(model.graph.input) + list(model.graph.output):
        v.type.tensor_type.shape.dim[0].dim_value = 1  # as exported before the batch axis
    onnx.save(model, str(bh))
    assert ModelSessions.open(tmp_path, "fp32").max_batch == 1
    fixed = Detector(tmp_path, "fp32")
    assert fixed.mirror_pass and not fixed.is_batched
    batched = Detector(DEFAULT_MODEL_DIR, "fp32")
    for got, want in zip(detections_of(fixed, frames[:4]), detections_of(batched, frames[:4])):
        np.testing.assert_array_equal(got.labels, want.labels)
        np.testing.assert_allclose(got.boxes, want.boxes, rtol=0, atol=1e-5)


def test_with_batch_axis_keeps_batch_one_outputs(tmp_path, frames):
    """The edit the shipped files had: a batch-1 graph given the axis gives the same maps, bit for bit."""
    onnx = pytest.importorskip("onnx")
    from agopp.export.onnx import BATCH_AXIS, with_batch_axis

    for f in DEFAULT_MODEL_DIR.iterdir():
        shutil.copy(f, tmp_path / f.name)
    _, bh = model_files(tmp_path, "int8")
    model = onnx.load(str(bh))
    for v in list(model.graph.input) + list(model.graph.output):
        v.type.tensor_type.shape.dim[0].dim_value = 1
    onnx.save(model, str(bh))
    fixed = ModelSessions.open(tmp_path, "int8")
    with_batch_axis(bh, bh)
    edited = onnx.load(str(bh))
    assert [v.type.tensor_type.shape.dim[0].dim_param for v in edited.graph.output] == [BATCH_AXIS] * 3
    assert len(edited.graph.initializer) == len(model.graph.initializer)
    dynamic = ModelSessions.open(tmp_path, "int8")
    assert (fixed.max_batch, dynamic.max_batch) == (1, 2)
    for first, _ in pseudo_images(Detector(DEFAULT_MODEL_DIR, "fp32"), frames[:2]):
        for a, b in zip(fixed.run_backbone_head(first), dynamic.run_backbone_head(first)):
            np.testing.assert_array_equal(a, b)


def test_a_mirrored_cloud_outside_an_asymmetric_grid_runs_a_batch_of_one(tmp_path, tiny_config):
    """On a grid that is not symmetric in y the mirrored cloud is pillarized again; where it falls
    outside the grid the batch holds the first pass alone, as the two-call path runs only that."""
    pytest.importorskip("torch")
    from agopp.export.onnx import export_fp32
    from agopp.runtime.config import with_overrides
    from tiny_models import spread_model

    cfg = with_overrides(tiny_config, ["grid.y_range_m=[0.0, 2.56]", "post.mirror_pass=true",
                                       "post.score_threshold=0.01"])
    export_fp32(spread_model(cfg), cfg, tmp_path / "m")
    batched = Detector(tmp_path / "m", "fp32")
    two_calls = Detector(tmp_path / "m", "fp32", batch_passes=False)
    assert batched.is_batched
    calls = []
    run = batched.sessions.run_backbone_head
    batched.sessions.run_backbone_head = lambda pseudo: calls.append(pseudo.shape[0]) or run(pseudo)
    frame = DatasetReplay.open(SAMPLE_DIR).read("000000")
    points = batched.points_of(frame)
    assert len(points) > 0 and (points[:, 1] > 0).all()  # the grid's half of the cloud: y > 0
    got, want = batched.detect(frame), two_calls.detect(frame)
    assert calls == [1]  # mirrored, every point is at y < 0, outside the grid: no pillar, no second image
    assert len(want) > 0
    np.testing.assert_array_equal(got.labels, want.labels)
    np.testing.assert_allclose(got.boxes, want.boxes, rtol=0, atol=1e-5)
