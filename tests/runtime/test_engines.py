"""The inference engines: OpenVINO runs the same ONNX files as onnxruntime to 1e-4 (fp32; int8 to the
step the two engines' rounding can differ by), the Detector gives the same boxes with either, and a
missing or unknown engine is one clear error. The OpenVINO tests are skipped where it is not installed."""

import os
import subprocess
import sys

import numpy as np
import pytest

from agopp.runtime.errors import AgoppError
from agopp.runtime.model_files import DEFAULT_MODEL_DIR, SAMPLE_DIR
from agopp.runtime.pipeline.detector import Detector
from agopp.runtime.pipeline.engines import ENGINES, is_engine_installed, require_engine
from agopp.runtime.pipeline.sessions import ModelSessions
from agopp.runtime.sources.replay import DatasetReplay


# OpenVINO stays out of the shared test process: with its runtime loaded there, a later in-process
# signal test (tests/runtime/test_stop_signals.py, os.kill of the test process itself) died of a
# segmentation fault. `agopp-run --engine openvino` itself stops on SIGTERM as it should (exit 143,
# outputs whole: checked by hand). Each OpenVINO test runs itself again in a child pytest.
IN_CHILD = os.environ.get("AGOPP_TEST_OPENVINO_CHILD") == "1"


def passes_in_a_child(request) -> None:
    pytest.importorskip("openvino")
    r = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", request.node.nodeid],
                       env={**os.environ, "AGOPP_TEST_OPENVINO_CHILD": "1"}, capture_output=True, text=True,
                       cwd=request.config.rootpath)
    assert r.returncode == 0, r.stdout[-4000:] + r.stderr[-2000:]
    assert "1 passed" in r.stdout


@pytest.fixture(scope="module")
def frames():
    return list(DatasetReplay.open(SAMPLE_DIR))


def graph_inputs(frames):
    """Each frame's PFN inputs and its (first, mirrored-in-y) pseudo-images, as the runtime makes them."""
    det = Detector(DEFAULT_MODEL_DIR, "fp32")
    out = []
    for f in frames:
        pillars = det.pillars_of(det.points_of(f))
        features, n_points = pillars.features.copy(), pillars.n_points.copy()
        pseudo = det.pseudo_image(det.pillar_vectors(pillars), pillars.cells).copy()
        out.append((features, n_points, np.concatenate([pseudo, pseudo[:, :, ::-1, :]])))
    return out


@pytest.mark.parametrize("precision", ["fp32", "int8"])
def test_openvino_runs_the_same_graphs_as_onnxruntime(precision, request):
    if not IN_CHILD:
        return passes_in_a_child(request)
    frames = request.getfixturevalue("frames")
    ort = ModelSessions.open(DEFAULT_MODEL_DIR, precision)
    ov = ModelSessions.open(DEFAULT_MODEL_DIR, precision, engine="openvino")
    assert (ort.engine, ov.engine, ov.max_batch) == ("onnxruntime", "openvino", 2)
    # int8: both engines run the same QDQ graph, but a requantized activation can round to the
    # neighbouring 8-bit step in one of them (measured: 0.023 on a cls logit of the sample)
    atol = 1e-4 if precision == "fp32" else 0.05
    for features, n_points, pseudo in graph_inputs(frames[:4]):
        np.testing.assert_allclose(ov.run_pfn(features, n_points), ort.run_pfn(features, n_points), rtol=0, atol=1e-4)
        for batch in (pseudo[:1], pseudo[1:], pseudo):
            for name, got, want in zip(("cls", "box", "dir"), ov.run_backbone_head(batch), ort.run_backbone_head(batch)):
                assert got.shape == want.shape and got.dtype == np.float32, name
                np.testing.assert_allclose(got, want, rtol=0, atol=atol, err_msg=name)


@pytest.mark.parametrize("precision", ["fp32", "int8"])
def test_the_detector_gives_the_same_boxes_with_openvino(precision, request):
    if not IN_CHILD:
        return passes_in_a_child(request)
    frames = request.getfixturevalue("frames")
    ort = Detector(DEFAULT_MODEL_DIR, precision)
    ov = Detector(DEFAULT_MODEL_DIR, precision, engine="openvino")
    assert ov.is_batched and ov.pfn_backend == "numba"  # the PFN's weights read back through OpenVINO
    # int8 boxes: the rounding steps above move a box residual by up to 2e-4 m on the sample
    atol = 1e-4 if precision == "fp32" else 1e-3
    n_boxes = 0
    for f in frames:
        got, want = ov.detect(f), ort.detect(f)
        np.testing.assert_array_equal(got.labels, want.labels)
        np.testing.assert_allclose(got.boxes, want.boxes, rtol=0, atol=atol)
        np.testing.assert_allclose(got.scores, want.scores, rtol=0, atol=atol)
        n_boxes += len(want)
    assert n_boxes > len(frames)


def test_an_unknown_engine_is_refused():
    assert ENGINES == ("onnxruntime", "openvino") and is_engine_installed("onnxruntime")
    with pytest.raises(AgoppError, match="engine must be one of"):
        require_engine("tensorrt")
    with pytest.raises(AgoppError, match="engine must be one of"):
        Detector(DEFAULT_MODEL_DIR, "fp32", engine="tensorrt")


# With openvino made unimportable (a None entry in sys.modules makes `import openvino` raise ImportError)
WITHOUT_OPENVINO = "import sys; sys.modules['openvino'] = None; "


def test_a_missing_openvino_is_one_error_line():
    code = WITHOUT_OPENVINO + ("from agopp.runtime.pipeline.engines import is_engine_installed, require_engine\n"
                               "assert not is_engine_installed('openvino')\n"
                               "require_engine('openvino')")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode == 1 and "AgoppError: --engine openvino: OpenVINO is not installed " \
                                   "(pip install 'agopp[openvino]')" in r.stderr


def test_agopp_run_engine_openvino_without_openvino_exits_2(tmp_path):
    code = WITHOUT_OPENVINO + ("from agopp.runtime.cli import entry\n"
                               f"sys.argv = ['agopp-run', '--replay', 'sample', '--engine', 'openvino', '--quiet', "
                               f"'--jsonl', {str(tmp_path / 'out.jsonl')!r}]\n"
                               "entry()")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode == 2, r.stderr
    assert r.stderr.strip().splitlines() == ["error: --engine openvino: OpenVINO is not installed "
                                             "(pip install 'agopp[openvino]')"]
    assert not (tmp_path / "out.jsonl").exists()  # refused before any output opened
