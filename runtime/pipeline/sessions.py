"""The two graphs of a model directory, run by the engine asked for (runtime/pipeline/engines.py),
with their config read and compared.

    MODEL_DIR/pfn.onnx              features (P, M, F), n_points (P,) -> pillar_vectors (P, C)
    MODEL_DIR/backbone_head.onnx    pseudo_image (B, C, ny, nx) -> cls, box, dir maps, B = 1, or a
                                    dynamic axis: then the mirror pass runs both passes as B = 2
    MODEL_DIR/*.int8.onnx           the statically quantized pair (runtime/model_files.py)
    MODEL_DIR/model.json            the same config, for people and tools

Both graphs carry the model config as JSON under the metadata key `agopp.config`; they must
agree with each other, and their input shapes with the config, before any frame is run.
onnxruntime reads the metadata and checks the inputs whatever the engine.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..config import ModelConfig, require_same_config
from ..errors import AgoppError, ConfigMismatch
from ..model_files import model_files
from .engines import DEFAULT_ENGINE, open_graph, open_onnxruntime, require_engine

CONFIG_KEY = "agopp.config"
PFN_INPUTS = ("features", "n_points")
PFN_OUTPUTS = ("pillar_vectors",)
BACKBONE_INPUTS = ("pseudo_image",)
BACKBONE_OUTPUTS = ("cls", "box", "dir")


def _session_config(sess, path: Path) -> ModelConfig:
    meta = sess.get_modelmeta().custom_metadata_map
    if CONFIG_KEY not in meta:
        raise AgoppError(f"{path}: no '{CONFIG_KEY}' metadata: not exported by agopp-export")
    return ModelConfig.from_json(meta[CONFIG_KEY], f"{path} metadata")


def _check_io(sess, path: Path, inputs: tuple[str, ...], outputs: tuple[str, ...]) -> None:
    got_in = tuple(i.name for i in sess.get_inputs())
    got_out = tuple(o.name for o in sess.get_outputs())
    if got_in != inputs or got_out != outputs:
        raise AgoppError(f"{path}: inputs {got_in} / outputs {got_out}, expected {inputs} / {outputs}")


def _check_dims(path: Path, name: str, got: list, want: tuple) -> None:
    for g, w in zip(got, want):
        if w is not None and isinstance(g, int) and g != w:
            raise ConfigMismatch(f"{path}: input {name} has shape {got}, the config says {list(want)}")


def read_model_config(model_dir: str | Path, precision: str = "fp32") -> ModelConfig:
    """The config in the PFN graph's metadata (a few kB), for a caller that builds its post-processing
    before the Detector opens both sessions (and checks that the two agree)."""
    if not Path(model_dir).is_dir():
        raise AgoppError(f"{model_dir}: model directory does not exist")
    pfn_path, _ = model_files(model_dir, precision)
    return _session_config(open_onnxruntime(pfn_path, 1), pfn_path)


@dataclass
class ModelSessions:
    config: ModelConfig
    pfn: object  # engines.OnnxruntimeGraph or OpenvinoGraph
    backbone_head: object
    pfn_path: Path
    backbone_head_path: Path
    engine: str = DEFAULT_ENGINE
    # the most pseudo-images backbone_head takes in one call: 2 when its batch axis is dynamic, else 1
    max_batch: int = 1

    @classmethod
    def open(cls, model_dir: str | Path, precision: str = "fp32", threads: int | None = None,
             engine: str = DEFAULT_ENGINE) -> "ModelSessions":
        model_dir = Path(model_dir)
        if not model_dir.is_dir():
            raise AgoppError(f"{model_dir}: model directory does not exist")
        require_engine(engine)  # before anything loads: a missing OpenVINO is one error line
        pfn_path, bh_path = model_files(model_dir, precision)
        # onnxruntime sessions read the metadata and inputs; for another engine they go after the checks
        checks_threads = threads if engine == "onnxruntime" else 1
        pfn = open_onnxruntime(pfn_path, checks_threads)
        bh = open_onnxruntime(bh_path, checks_threads)
        cfg_pfn = _session_config(pfn, pfn_path)
        cfg_bh = _session_config(bh, bh_path)
        require_same_config(cfg_bh, cfg_pfn, bh_path.name, pfn_path.name)
        _check_io(pfn, pfn_path, PFN_INPUTS, PFN_OUTPUTS)
        _check_io(bh, bh_path, BACKBONE_INPUTS, BACKBONE_OUTPUTS)
        g, n = cfg_pfn.grid, cfg_pfn.network
        _check_dims(pfn_path, "features", pfn.get_inputs()[0].shape, (None, g.max_points_per_pillar, n.n_point_features))
        ny, nx = g.shape
        bh_shape = bh.get_inputs()[0].shape
        _check_dims(bh_path, "pseudo_image", bh_shape, (1, n.pfn_channels, ny, nx))
        # a named (or unnamed) first axis takes any batch; the runtime needs at most the mirror pass's 2
        max_batch = 1 if isinstance(bh_shape[0], int) else 2
        bh_shapes = [(b, n.pfn_channels, ny, nx) for b in range(1, max_batch + 1)]
        return cls(cfg_pfn, open_graph(pfn_path, engine, threads, pfn),
                   open_graph(bh_path, engine, threads, bh, static_shapes=bh_shapes), pfn_path, bh_path, engine,
                   max_batch)

    def run_pfn(self, features: np.ndarray, n_points: np.ndarray) -> np.ndarray:
        return self.pfn.run({"features": features, "n_points": n_points})[0]

    def run_backbone_head(self, pseudo_image: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        cls_map, box_map, dir_map = self.backbone_head.run({"pseudo_image": pseudo_image})
        return cls_map, box_map, dir_map
