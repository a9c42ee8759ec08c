"""agopp-dataset: tools over the DATASET.md layout.

    agopp-dataset backproject ROOT [--stride S]
    agopp-dataset backproject --depth FILE.png --intrinsics fx,fy,cx,cy --depth-scale S
                              --mount height=1.2,pitch=18,roll=0 --out FILE.bin [--image FILE.png] [--stride S]
    agopp-dataset from-sustech --labels DIR --calib DIR --out ROOT/training/label_2 [--image-size WxH]
    agopp-dataset check ROOT
    agopp-dataset merge ROOT ROOT... --out ROOT [--names N1,N2,...] [--copy]
    agopp-dataset anchors ROOT [--per-class N|N1,N2] [--split train] [--config BASE] [--out CONFIG.json]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
from pathlib import Path
from typing import Sequence

from ..console import add_version
from ..errors import AgoppError
from ..geometry.frames import parse_intrinsics, parse_mount
from .backproject import backproject_dataset, backproject_file
from .check import check_dataset
from .sustech import convert_sustech, parse_image_size


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="agopp-dataset", description="Tools over the DATASET.md layout.")
    add_version(p)
    # --quiet after any subcommand, the same as on every agopp-* command
    quiet = argparse.ArgumentParser(add_help=False)
    quiet.add_argument("--quiet", action="store_true",
                       help="no progress bar (or progress lines, where stderr is not a terminal)")
    sub = p.add_subparsers(dest="command", required=True)
    b = sub.add_parser("backproject", parents=[quiet], help="fill training/velodyne/ from the depth images, or back-project one image")
    b.add_argument("root", nargs="?", type=Path, help="dataset ROOT (or give --depth ... --out for one image)")
    b.add_argument("--stride", type=int, default=1, help="every S-th pixel in each direction (default 1)")
    b.add_argument("--depth", type=Path, help="one 16-bit depth PNG")
    b.add_argument("--intrinsics", help="fx,fy,cx,cy of the depth image")
    b.add_argument("--depth-scale", type=float, help="metres per depth unit (0.001 for millimetres)")
    b.add_argument("--mount", help="height=1.2,pitch=18,roll=0,yaw=0 (metres, degrees)")
    b.add_argument("--image", type=Path, help="registered 8-bit image for the intensity (default: 0)")
    b.add_argument("--out", type=Path, help="the .bin to write")
    s = sub.add_parser("from-sustech", parents=[quiet], help="SUSTechPOINTS JSON labels -> KITTI label_2 files")
    s.add_argument("--labels", required=True, type=Path, help="folder of NNNNNN.json")
    s.add_argument("--calib", required=True, type=Path, help="folder of NNNNNN.txt calib files")
    s.add_argument("--out", required=True, type=Path, help="ROOT/training/label_2")
    s.add_argument("--image-size", help="WxH of the depth image (default: read from ROOT/training/depth/)")
    c = sub.add_parser("check", parents=[quiet], help="validate a dataset against DATASET.md, file by file")
    c.add_argument("root", type=Path, help="dataset ROOT (ImageSets/, training/)")
    m = sub.add_parser("merge", parents=[quiet], help="several dataset roots as one: frames renumbered in order, splits joined")
    m.add_argument("roots", nargs="+", type=Path, help="dataset ROOTs, in the order their frames are numbered")
    m.add_argument("--out", required=True, type=Path, help="the merged ROOT to write (must not exist)")
    m.add_argument("--copy", action="store_true", help="copy the files (default: symbolic links to the sources)")
    m.add_argument("--names", metavar="N1,N2,...",
                   help="one name per root: also write each root's splits alone as ImageSets/NAME_SPLIT.txt")
    a = sub.add_parser("anchors", parents=[quiet], help="anchor sizes per class by k-means on the training labels' (l, w, h)")
    a.add_argument("root", type=Path, help="dataset ROOT whose training labels are clustered")
    a.add_argument("--per-class", default="3", metavar="N|N1,N2",
                   help="sizes per class: one count, or one per class in the config's order (default 3)")
    a.add_argument("--split", default="train", help="ImageSets/<split>.txt whose labels are clustered (default train)")
    a.add_argument("--config", type=Path, help="model config to start from (default: ModelConfig())")
    a.add_argument("--out", type=Path, help="write that config with the chosen anchors (for agopp-train --config)")
    return p


def _run_backproject(args) -> int:
    single = [args.depth, args.intrinsics, args.depth_scale, args.mount, args.out]
    if args.stride < 1:
        raise AgoppError(f"--stride must be >= 1, got {args.stride}")
    if args.root is not None:
        if any(v is not None for v in single + [args.image]):
            raise AgoppError("give either ROOT or --depth/--intrinsics/--depth-scale/--mount/--out, not both")
        n = backproject_dataset(args.root, args.stride, args.quiet)
        print(f"wrote {n} point clouds to {args.root / 'training' / 'velodyne'}")
        return 0
    if any(v is None for v in single):
        raise AgoppError("one image needs --depth, --intrinsics, --depth-scale, --mount and --out (or give ROOT)")
    if not (math.isfinite(args.depth_scale) and args.depth_scale > 0):
        raise AgoppError(f"--depth-scale must be > 0, got {args.depth_scale}")
    n = backproject_file(args.depth, parse_intrinsics(args.intrinsics), args.depth_scale, parse_mount(args.mount),
                         args.out, args.image, args.stride)
    print(f"wrote {n} points to {args.out}")
    return 0


def _run_anchors(args) -> int:
    from ..config import ModelConfig, load_config
    from ..formats.atomic import write_text_atomic
    from .anchors import anchors_from_boxes, format_anchor_table, parse_per_class, training_boxes

    base = load_config(args.config) if args.config else ModelConfig()
    per_class = parse_per_class(args.per_class, base.classes)
    boxes = training_boxes(args.root, args.split, base.classes)
    specs = anchors_from_boxes(boxes, per_class, base)
    cfg = dataclasses.replace(base, anchors=specs).validate()
    print(format_anchor_table(specs, boxes))
    if args.out is not None:
        write_text_atomic(args.out, json.dumps(cfg.to_dict(), indent=2) + "\n")
        print(f"wrote {args.out}: {len(specs)} anchor specs, {cfg.n_anchors_per_cell} anchors per cell")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        if args.command == "backproject":
            return _run_backproject(args)
        if args.command == "merge":
            from .merge import merge_datasets

            counts = merge_datasets(args.roots, args.out, copy=args.copy,
                                    names=None if args.names is None else args.names.split(","))
            splits = ", ".join(f"{s} {n}" for s, n in counts.items() if s != "frames")
            print(f"wrote {args.out}: {counts['frames']} frames from {len(args.roots)} roots ({splits})")
            return 0
        if args.command == "anchors":
            return _run_anchors(args)
        if args.command == "from-sustech":
            size = None if args.image_size is None else parse_image_size(args.image_size)
            n = convert_sustech(args.labels, args.calib, args.out, size, args.quiet)
            print(f"wrote {n} label files to {args.out}")
            return 0
        problems, summary = check_dataset(args.root, args.quiet)
        for line in problems:
            print(line)
        if problems:
            print(f"{len(problems)} problem(s)", file=sys.stderr)
            return 1
        frames = ", ".join(f"{s} {n}" for s, n in summary["frames"].items())
        objects = ", ".join(f"{t} {n}" for t, n in summary["objects"].items()) or "none"
        print(f"ok: {sum(summary['frames'].values())} frames ({frames}); objects: {objects}")
        return 0
    except AgoppError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
