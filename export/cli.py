"""agopp-export: a checkpoint -> pfn.onnx + backbone_head.onnx (+ int8), the config in both.

    agopp-export RUN/model.pth --out MODEL_DIR [--int8 --calib ROOT [--calib-split train]] [--set post.F=V]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from agopp.runtime.config import with_post_overrides
from agopp.runtime.console import add_version, check_ranges, is_torch_missing, needs_torch, ranges_help
from agopp.runtime.errors import AgoppError


EXPORT_RANGES = (("--calib-frames", 1, True, None),)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="agopp-export", description="Export a checkpoint to the runtime's two ONNX graphs.",
                                epilog=ranges_help(EXPORT_RANGES))
    p.add_argument("checkpoint", help="RUN/model.pth or RUN/best.pth")
    p.add_argument("--out", required=True, help="model directory to write")
    p.add_argument("--int8", action="store_true", help="also write statically quantized *.int8.onnx")
    p.add_argument("--calib", help="dataset root whose frames calibrate the int8 graphs")
    p.add_argument("--calib-split", default="train", help="ImageSets/SPLIT.txt of --calib (default train)")
    p.add_argument("--calib-frames", type=int, default=32, help="frames that calibrate the int8 graphs (default 32)")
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
    add_version(p)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        check_ranges(args, EXPORT_RANGES)
        if args.int8 and not args.calib:
            raise AgoppError("--int8 needs --calib ROOT: frames to calibrate the activation ranges on")
        # torch after the command line: --help, --version and a bad option need none
        try:
            from agopp.trainer.checkpoint import load_model, read_model_checkpoint

            from .onnx import export_fp32, parity
            from .quantize import quantize_model_dir
        except ModuleNotFoundError as e:
            if not is_torch_missing(e):
                raise
            raise needs_torch("agopp-export") from None
        _, saved_cfg = read_model_checkpoint(args.checkpoint)
        if saved_cfg.network.is_voxel:
            raise AgoppError(f"{args.checkpoint}: network.variant {saved_cfg.network.variant} is a PyTorch-only "
                             "model; the runtime runs pillar models (pfn.onnx + backbone_head.onnx), see "
                             "docs/voxel-models.md")
        model, cfg = load_model(args.checkpoint)
        cfg = with_post_overrides(cfg, args.set, "an export")
        out = Path(args.out)
        export_fp32(model, cfg, out)
        diffs = parity(model, cfg, out, "fp32")
        print("fp32 parity, max |onnxruntime - torch|: " + ", ".join(f"{k} {v:.2e}" for k, v in diffs.items()))
        if max(diffs.values()) > 1e-3:
            raise AgoppError(f"fp32 ONNX does not match PyTorch (max diff {max(diffs.values()):.3g})")
        if args.int8:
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
