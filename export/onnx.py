"""agopp-export: a checkpoint -> pfn.onnx + backbone_head.onnx (+ int8), the config in both.

    agopp-export RUN/model.pth --out MODEL_DIR [--int8 --calib ROOT [--calib-split train]]

The two submodules are exported as they are, no graph surgery: `model.pillar_net`
(features (P, M, F), n_points (P,) -> pillar_vectors (P, C), P the only dynamic axis) and
`model.backbone_head` (pseudo_image (1, C, ny, nx) -> cls, box, dir). The exporter is
torch's TorchScript-based one (dynamo=False): it needs no onnxscript, gives plain opset-17
graphs that onnxruntime's static quantizer handles, and is deterministic.
"""

from __future__ import annotations

import argparse
import json
import sys
import warnings
from pathlib import Path

import numpy as np

from agopp.runtime.atomic_files import atomic_path, write_text_atomic
from agopp.runtime.config import ModelConfig, with_post_overrides
from agopp.runtime.errors import AgoppError
from agopp.runtime.sessions import (
    BACKBONE_INPUTS,
    BACKBONE_OUTPUTS,
    CONFIG_KEY,
    PFN_INPUTS,
    PFN_OUTPUTS,
    model_files,
)

OPSET = 17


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
                dynamo=False,
            )
            add_config_metadata(tmp, cfg)
    write_text_atomic(out_dir / "model.json", json.dumps(cfg.to_dict(), indent=2) + "\n")
    return pfn_path, bh_path


def torch_outputs(model, features, n_points, pseudo):
    import torch

    with torch.no_grad():
        vectors = model.pillar_net(torch.from_numpy(features), torch.from_numpy(n_points)).numpy()
        maps = model.backbone_head(torch.from_numpy(pseudo))  # (cls, box, dir)
    return vectors, [m.numpy() for m in maps]


def parity(model, cfg: ModelConfig, model_dir: Path, precision: str = "fp32") -> dict[str, float]:
    """Max abs difference between PyTorch and onnxruntime on the same inputs, per output."""
    from agopp.runtime.sessions import ModelSessions

    sessions = ModelSessions.open(model_dir, precision, threads=None)
    features, n_points, pseudo = example_inputs(cfg, seed=1)
    want_vec, want_maps = torch_outputs(model, features, n_points, pseudo)
    got_vec = sessions.run_pfn(features, n_points)
    got_maps = sessions.run_backbone_head(pseudo)
    diffs = {"pillar_vectors": float(np.abs(got_vec - want_vec).max())}
    for name, g, w in zip(BACKBONE_OUTPUTS, got_maps, want_maps):
        diffs[name] = float(np.abs(g - w).max())
    return diffs


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="agopp-export", description="Export a checkpoint to the runtime's two ONNX graphs.")
    p.add_argument("checkpoint", help="RUN/model.pth or RUN/best.pth")
    p.add_argument("--out", required=True, help="model directory to write")
    p.add_argument("--int8", action="store_true", help="also write statically quantized *.int8.onnx")
    p.add_argument("--calib", help="dataset root whose frames calibrate the int8 graphs")
    p.add_argument("--calib-split", default="train")
    p.add_argument("--calib-frames", type=int, default=32)
    p.add_argument("--activations", choices=("u8", "s8"), default="u8",
                   help="int8 activation signedness (weights are always s8); u8 is faster on most x86 CPUs")
    p.add_argument("--quantize-pfn", action="store_true",
                   help="quantize the pillar net too (default: int8 backbone_head, fp32 pillar net, which is faster)")
    p.add_argument("--quantize-head", action="store_true",
                   help="quantize the head's output convolutions too (default: they stay fp32, which is more accurate)")
    p.add_argument("--quantize-upsampling", action="store_true",
                   help="quantize the up branches' transposed convolutions and the concat too (default: they stay "
                        "fp32; onnxruntime has no int8 ConvTranspose, so quantizing them only adds conversions)")
    p.add_argument("--set", action="append", default=[], metavar="post.FIELD=VALUE",
                   help="change a post-processing default in the exported model's config, e.g. post.mirror_pass=true "
                        "(repeatable; only post.*: the other sections must match the weights)")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        if args.int8 and not args.calib:
            raise AgoppError("--int8 needs --calib ROOT: frames to calibrate the activation ranges on")
        from agopp.trainer.predict import load_model

        model, cfg = load_model(args.checkpoint)
        cfg = with_post_overrides(cfg, args.set, "an export")
        out = Path(args.out)
        export_fp32(model, cfg, out)
        diffs = parity(model, cfg, out, "fp32")
        print("fp32 parity, max |onnxruntime - torch|: " + ", ".join(f"{k} {v:.2e}" for k, v in diffs.items()))
        if max(diffs.values()) > 1e-3:
            raise AgoppError(f"fp32 ONNX does not match PyTorch (max diff {max(diffs.values()):.3g})")
        if args.int8:
            from .quantize import quantize_model_dir

            quantize_model_dir(out, cfg, args.calib, args.calib_split, args.calib_frames, args.activations,
                               args.quantize_pfn, args.quantize_head, args.quantize_upsampling)
            d8 = parity(model, cfg, out, "int8")
            print("int8 vs torch, max abs diff: " + ", ".join(f"{k} {v:.2e}" for k, v in d8.items()))
        print(f"wrote {out}")
        return 0
    except AgoppError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
