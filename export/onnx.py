"""A checkpoint's model -> pfn.onnx + backbone_head.onnx, the config in both, and the parity of
onnxruntime against PyTorch (agopp-export is export/cli.py).

The two submodules are exported as they are, no graph surgery: `model.pillar_net`
(features (P, M, F), n_points (P,) -> pillar_vectors (P, C), P the only dynamic axis) and
`model.backbone_head` (pseudo_image (B, C, ny, nx) -> cls, box, dir; B dynamic, so that the mirror
pass runs both passes in one call). The exporter is
torch's TorchScript-based one (dynamo=False): it needs no onnxscript, gives plain opset-17
graphs that onnxruntime's static quantizer handles, and is deterministic. A backbone_head file
exported before its batch axis gets one from `with_batch_axis`, which edits the axis's dims and
nothing else (how the shipped int8 file got it without a second calibration).
"""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import numpy as np

from agopp.runtime.config import ModelConfig
from agopp.runtime.errors import AgoppError
from agopp.runtime.formats.atomic import atomic_path, write_text_atomic
from agopp.runtime.model_files import model_files
from agopp.runtime.pipeline.sessions import (
    BACKBONE_INPUTS,
    BACKBONE_OUTPUTS,
    CONFIG_KEY,
    PFN_INPUTS,
    PFN_OUTPUTS,
)

OPSET = 17
BATCH_AXIS = "B"  # backbone_head's first axis: 1, or 2 with the mirror pass


def example_inputs(cfg: ModelConfig, n_pillars: int = 64, seed: int = 0):
    """Inputs of the right shapes and plausible values, for tracing and parity."""
    rng = np.random.default_rng(seed)
    g, n = cfg.grid, cfg.network
    M, F = g.max_points_per_pillar, n.n_point_features
    n_points = rng.integers(1, M + 1, size=n_pillars).astype(np.int32)
    features = rng.normal(0, 0.5, size=(n_pillars, M, F)).astype(np.float32)
    features *= (np.arange(M)[None, :] < n_points[:, None])[..., None]
    ny, nx = g.shape
    pseudo = np.zeros((1, n.pfn_channels, ny, nx), np.float32)
    cells = rng.choice(ny * nx, size=min(4 * n_pillars, ny * nx), replace=False)
    pseudo[0, :, cells // nx, cells % nx] = np.abs(rng.normal(0, 1, size=(len(cells), n.pfn_channels)))
    return features, n_points, pseudo


def add_config_metadata(path: Path, cfg: ModelConfig) -> None:
    import onnx

    model = onnx.load(str(path))
    del model.metadata_props[:]
    entry = model.metadata_props.add()
    entry.key = CONFIG_KEY
    entry.value = cfg.to_json()
    onnx.save(model, str(path))


def export_fp32(model, cfg: ModelConfig, out_dir: Path) -> tuple[Path, Path]:
    import torch

    out_dir.mkdir(parents=True, exist_ok=True)
    pfn_path, bh_path = model_files(out_dir, "fp32")
    features, n_points, pseudo = example_inputs(cfg)
    with torch.no_grad(), warnings.catch_warnings():
        warnings.simplefilter("ignore")
        with atomic_path(pfn_path) as tmp:
            torch.onnx.export(
                model.pillar_net, (torch.from_numpy(features), torch.from_numpy(n_points)), str(tmp),
                input_names=list(PFN_INPUTS), output_names=list(PFN_OUTPUTS), opset_version=OPSET,
                dynamic_axes={"features": {0: "P"}, "n_points": {0: "P"}, "pillar_vectors": {0: "P"}},
                dynamo=False,
            )
            add_config_metadata(tmp, cfg)
        with atomic_path(bh_path) as tmp:
            torch.onnx.export(
                model.backbone_head, (torch.from_numpy(pseudo),), str(tmp),
                input_names=list(BACKBONE_INPUTS), output_names=list(BACKBONE_OUTPUTS), opset_version=OPSET,
                dynamic_axes={name: {0: BATCH_AXIS} for name in BACKBONE_INPUTS + BACKBONE_OUTPUTS}, dynamo=False,
            )
            add_config_metadata(tmp, cfg)
    write_text_atomic(out_dir / "model.json", json.dumps(cfg.to_dict(), indent=2) + "\n")
    return pfn_path, bh_path


def with_batch_axis(src: Path, dst: Path) -> None:
    """A backbone_head graph exported with batch 1 (before BATCH_AXIS) -> the same graph with a dynamic
    first axis on its input and outputs, for an int8 file that cannot be quantized again with the same
    calibration. Nodes, weights, quantization parameters and metadata stay as they are; the shapes of
    intermediate tensors (value_info, which the quantizer records with batch 1) are dropped, for the
    engine to infer. Every node of the graph (Conv, ConvTranspose, BatchNormalization, Relu, Concat,
    Quantize/DequantizeLinear) works per image, so batch-1 outputs stay the same."""
    import onnx

    model = onnx.load(str(src))
    graph = model.graph
    names = tuple(v.name for v in graph.input), tuple(v.name for v in graph.output)
    if names != (BACKBONE_INPUTS, BACKBONE_OUTPUTS):
        raise AgoppError(f"{src}: inputs / outputs {names}, expected {BACKBONE_INPUTS} / {BACKBONE_OUTPUTS}")
    batched = {"Conv", "ConvTranspose", "BatchNormalization", "Relu", "Concat", "QuantizeLinear", "DequantizeLinear"}
    other = sorted({n.op_type for n in graph.node} - batched)
    if other:  # a Reshape or Flatten would carry batch 1 in a constant
        raise AgoppError(f"{src}: has {other} nodes; only a graph of per-image nodes gets a batch axis this way")
    for v in list(graph.input) + list(graph.output):
        dim = v.type.tensor_type.shape.dim[0]
        dim.ClearField("dim_value")
        dim.dim_param = BATCH_AXIS
    del graph.value_info[:]
    with atomic_path(dst) as tmp:
        onnx.save(model, str(tmp))


def torch_outputs(model, features, n_points, pseudo):
    import torch

    with torch.no_grad():
        vectors = model.pillar_net(torch.from_numpy(features), torch.from_numpy(n_points)).numpy()
        maps = model.backbone_head(torch.from_numpy(pseudo))  # (cls, box, dir)
    return vectors, [m.numpy() for m in maps]


def parity(model, cfg: ModelConfig, model_dir: Path, precision: str = "fp32") -> dict[str, float]:
    """Max abs difference between PyTorch and onnxruntime on the same inputs, per output."""
    from agopp.runtime.pipeline.sessions import ModelSessions

    sessions = ModelSessions.open(model_dir, precision, threads=None)
    features, n_points, pseudo = example_inputs(cfg, seed=1)
    want_vec, want_maps = torch_outputs(model, features, n_points, pseudo)
    got_vec = sessions.run_pfn(features, n_points)
    got_maps = sessions.run_backbone_head(pseudo)
    diffs = {"pillar_vectors": float(np.abs(got_vec - want_vec).max())}
    for name, g, w in zip(BACKBONE_OUTPUTS, got_maps, want_maps):
        diffs[name] = float(np.abs(g - w).max())
    return diffs
