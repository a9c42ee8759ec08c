"""The inference engines that run a model's ONNX graphs, behind one call: `graph.run(feeds)` -> the
graph's outputs in order, as numpy float32 arrays the caller owns.

    onnxruntime   the default and the reference: every figure and test is against it
    openvino      optional (`pip install 'agopp[openvino]'`): the same ONNX files, read by OpenVINO's
                  CPU plugin; fp32 outputs equal onnxruntime's to 1e-4 (tests/runtime/test_engines.py)

Both are set up for latency on few cores: one request at a time, `threads` threads for one
operator, no inter-op parallelism. onnxruntime's threads do not spin between calls (they would
take the cores numba needs between the two graphs); OpenVINO gets its latency hint, one stream,
and float32 inference precision even where the CPU has bf16 (its default on AMX Xeons, which
would not give onnxruntime's outputs).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from ..errors import AgoppError

ENGINES = ("onnxruntime", "openvino")
DEFAULT_ENGINE = "onnxruntime"


def engine_threads(threads: int | None) -> int:
    """The thread count an engine gets: `threads`, else every core."""
    return threads or os.cpu_count() or 1


def session_options(threads: int | None):
    import onnxruntime as ort

    opts = ort.SessionOptions()
    opts.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    opts.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    # Latency on few cores: all of them for one op at a time, no inter-op pool, no spinning
    # threads stealing the cores numba needs between the two graphs.
    opts.intra_op_num_threads = engine_threads(threads)
    opts.inter_op_num_threads = 1
    opts.add_session_config_entry("session.intra_op.allow_spinning", "0")
    opts.log_severity_level = 3
    return opts


def open_onnxruntime(path: Path, threads: int | None):
    """An onnxruntime session of the file (also what reads the config metadata for every engine)."""
    import onnxruntime as ort

    if not path.is_file():
        raise AgoppError(f"{path}: model file is missing")
    try:
        return ort.InferenceSession(str(path), sess_options=session_options(threads),
                                    providers=["CPUExecutionProvider"])
    except Exception as e:  # onnxruntime raises its own types for truncated or invalid files
        first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise AgoppError(f"{path}: not a loadable ONNX model ({first[:200]})") from None


class OnnxruntimeGraph:
    engine = "onnxruntime"

    def __init__(self, session):
        self.session = session

    def run(self, feeds: dict[str, np.ndarray]) -> list[np.ndarray]:
        return self.session.run(None, feeds)


class OpenvinoGraph:
    """One ONNX graph compiled by OpenVINO, with one infer request per compiled shape (requests are
    not shared between threads). `static_shapes`, for a graph of one input: the input shapes it will
    be run at, each compiled as a static graph (OpenVINO's dynamic shapes cost time on every call);
    None compiles the graph as the file has it (the PFN, whose pillar axis changes every frame)."""

    engine = "openvino"

    def __init__(self, path: Path, threads: int | None, static_shapes: list[tuple[int, ...]] | None = None):
        ov = import_openvino()
        core = ov.Core()
        config = {"PERFORMANCE_HINT": "LATENCY", "NUM_STREAMS": 1, "INFERENCE_NUM_THREADS": engine_threads(threads),
                  "INFERENCE_PRECISION_HINT": "f32"}
        self.requests: dict[tuple[int, ...] | None, object] = {}
        try:
            for shape in static_shapes or [None]:
                model = core.read_model(str(path))
                if shape is not None:
                    model.reshape(list(shape))
                compiled = core.compile_model(model, "CPU", config)
                self.requests[shape] = compiled.create_infer_request()
        except Exception as e:  # OpenVINO raises RuntimeError with a long multi-line text
            first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
            raise AgoppError(f"{path}: OpenVINO cannot compile it ({first[:200]})") from None
        self.outputs = list(compiled.outputs)
        self.is_static = static_shapes is not None

    def run(self, feeds: dict[str, np.ndarray]) -> list[np.ndarray]:
        key = next(iter(feeds.values())).shape if self.is_static else None
        request = self.requests.get(key)
        if request is None:
            raise ValueError(f"input of shape {key}: compiled for {list(self.requests)}")
        # share_inputs: OpenVINO reads the caller's buffers in place (they are C-contiguous float32 /
        # int32, as the stages write them); the outputs are copied, as onnxruntime's are.
        result = request.infer(feeds, share_inputs=True)
        return [result[i] for i in range(len(self.outputs))]


def import_openvino():
    try:
        import openvino
    except ImportError:
        raise AgoppError("--engine openvino: OpenVINO is not installed (pip install 'agopp[openvino]')") from None
    return openvino


def require_engine(engine: str) -> None:
    """A known engine that is installed, else one AgoppError saying what to do."""
    if engine not in ENGINES:
        raise AgoppError(f"engine must be one of {ENGINES}, got {engine!r}")
    if engine == "openvino":
        import_openvino()


def is_engine_installed(engine: str) -> bool:
    try:
        require_engine(engine)
    except AgoppError:
        return False
    return True


def open_graph(path: Path, engine: str, threads: int | None, session=None,
               static_shapes: list[tuple[int, ...]] | None = None):
    """The graph at `path` run by `engine`; `session`, an onnxruntime session of the file already open
    (to read its metadata), is reused by the onnxruntime engine; `static_shapes`: OpenvinoGraph's."""
    require_engine(engine)
    if engine == "onnxruntime":
        return OnnxruntimeGraph(session if session is not None else open_onnxruntime(path, threads))
    return OpenvinoGraph(path, threads, static_shapes)
