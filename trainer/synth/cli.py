"""agopp-synth: write a simulated orchard dataset (DATASET.md layout), or preview one.

    agopp-synth --out ROOT --frames N --seed S [--camera gemini335l|oakd] [--resolution WxH] [--split 8:1:1]
                [--workers W] [--velodyne full|grid|none] [--overwrite]
    agopp-synth preview ROOT [--frames 000000,000003] [--out DIR]
"""

from __future__ import annotations

import argparse
import sys
import time
from collections import Counter
from pathlib import Path

from agopp.runtime.console import add_version, check_ranges, notice_first_compile, ranges_help
from agopp.runtime.errors import AgoppError
from agopp.runtime.sources.live import parse_resolution

from .cameras import CAMERAS, camera_by_name
from .scenario import SCENARIOS, TREE_KINDS, make_scenario


# (option, lowest, lowest allowed itself?, highest): checked before the output folder is looked at
SYNTH_RANGES = (("--frames", 1, True, None), ("--seed", 0, True, None), ("--workers", 1, True, None))


def _generate_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="agopp-synth", description="Simulate labelled orchard depth frames.",
                                epilog="agopp-synth preview ROOT [--frames IDS] [--out DIR]: depth images with the "
                                       "projected boxes and a bird's-eye view, as PNGs (agopp-synth preview --help). "
                                       + ranges_help(SYNTH_RANGES))
    p.add_argument("--out", required=True, help="dataset root to write (DATASET.md layout): a new or empty folder, "
                                                "unless --overwrite")
    p.add_argument("--overwrite", action="store_true",
                   help="write into a folder that is not empty: frames of the same ids and the ImageSets are "
                        "replaced, every other file is left as it is (an older, longer dataset keeps its later "
                        "frames under training/, outside the new ImageSets)")
    p.add_argument("--frames", type=int, required=True, help="number of frames")
    p.add_argument("--seed", type=int, required=True, help="frame i is drawn from (seed, i)")
    p.add_argument("--camera", default="gemini335l", choices=sorted(CAMERAS),
                   help="classic: the sensor simulated (default gemini335l, 848x480)")
    p.add_argument("--resolution", metavar="WxH", help="render at this size instead of the camera's own "
                   "(same field of view; e.g. 1280x800, the Gemini 335L's other depth mode)")
    p.add_argument("--split", default="8:1:1", help="train:val:test ratios, frames in order (default 8:1:1)")
    p.add_argument("--workers", type=int, default=None, help="worker processes (default: CPU cores)")
    p.add_argument("--velodyne", default="grid", choices=("full", "grid", "none"),
                   help="point-cloud cache: whole image, cropped to the default grid (default), or none")
    p.add_argument("--quiet", action="store_true", help="no progress bar (or progress lines, where stderr is not a "
                                                        "terminal)")
    add_version(p)
    p.add_argument("--scenario", default="classic", choices=SCENARIOS,
                   help="classic: the released models' simulator (one tree form, --camera); wide: sensor, mount, "
                        "tree architecture and ground drawn per frame from real orchards' ranges (default: classic)")
    p.add_argument("--tree-kinds", metavar="A,B", help=f"wide: draw only these architectures ({', '.join(TREE_KINDS)})")
    p.add_argument("--exclude-tree-kinds", metavar="A,B", help="wide: leave these architectures out")
    p.add_argument("--cameras", metavar="A,B", help="wide: draw each frame's sensor from these (default: all)")
    p.add_argument("--exclude-cameras", metavar="A,B", help="wide: leave these sensors out")
    p.add_argument("--mount-height", metavar="LO:HI", help="wide: camera height above the ground, m (default 0.2:2.0)")
    p.add_argument("--mount-pitch", metavar="LO:HI", help="wide: camera pitch, degrees down (default -5:40)")
    return p


def _preview_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="agopp-synth preview",
                                description="Depth image with projected boxes, and a bird's-eye view, as PNGs.")
    p.add_argument("root", help="dataset root")
    p.add_argument("--frames", default=None, help="comma-separated frame ids (default: all)")
    p.add_argument("--out", default=None, help="folder for the PNGs (default: ROOT/preview)")
    add_version(p)
    return p


def check_out_folder(out: Path, overwrite: bool) -> None:
    """A new or empty folder, or --overwrite: writing frames 000000.. into an existing dataset
    would replace its frames and ImageSets without a word."""
    if out.exists() and not out.is_dir():
        raise AgoppError(f"--out {out} is a file, not a folder")
    if out.is_dir() and not overwrite and any(out.iterdir()):
        raise AgoppError(f"--out {out} is not empty: give a new or empty folder, or --overwrite to write its "
                         f"frames and ImageSets over the ones there")


def _run_generate(argv: list[str]) -> int:
    from .generate import generate_dataset, parse_split

    args = _generate_parser().parse_args(argv)
    check_ranges(args, SYNTH_RANGES)
    check_out_folder(Path(args.out), args.overwrite)
    camera = camera_by_name(args.camera)
    if args.resolution:
        camera = camera.resized(*parse_resolution(args.resolution))
    split = parse_split(args.split)
    scenario = make_scenario(args.scenario, args.tree_kinds, args.exclude_tree_kinds, args.cameras,
                             args.exclude_cameras, args.mount_height, args.mount_pitch, tuple(sorted(CAMERAS)))
    from .render import kernel_is_cached

    notice_first_compile(kernel_is_cached(), args.quiet)
    t0 = time.perf_counter()
    summaries = generate_dataset(args.out, args.frames, args.seed, camera, split, args.workers, args.velodyne,
                                 progress=not args.quiet, scenario=scenario)
    dt = time.perf_counter() - t0
    counts = Counter()
    for s in summaries:
        counts.update(s.n_labels)
    per = ", ".join(f"{k} {v}" for k, v in sorted(counts.items()))
    print(f"wrote {len(summaries)} frames to {args.out} in {dt:.1f} s ({len(summaries) / dt:.2f} frames/s); "
          f"labels: {per}", file=sys.stderr)
    return 0


def _run_preview(argv: list[str]) -> int:
    from .preview import write_previews

    args = _preview_parser().parse_args(argv)
    ids = None if args.frames is None else [f.strip() for f in args.frames.split(",") if f.strip()]
    paths = write_previews(args.root, ids, args.out)
    print(f"wrote {len(paths)} preview image(s) to {paths[0].parent if paths else args.out}", file=sys.stderr)
    return 0


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        if argv and argv[0] == "preview":
            return _run_preview(argv[1:])
        if argv and argv[0] == "generate":
            argv = argv[1:]
        return _run_generate(argv)
    except AgoppError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
