"""agopp-eval: score prediction files (--pred) or a checkpoint run over the split (--model) with
the one scorer (score.py), optionally with a bootstrap interval (bootstrap.py)."""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path
from typing import Sequence

from agopp.runtime.post_switches import add_post_switches, post_from_args, post_switches_given
from agopp.runtime.console import add_version, check_ranges, is_torch_missing, needs_torch, ranges_help
from agopp.runtime.errors import AgoppError
from agopp.runtime.formats.atomic import write_text_atomic
from agopp.runtime.model_files import SHIPPED_CHECKPOINT

from .score import load_gt_frames, load_split, score_frames
from .slices import format_slices, score_slices, slices_json


EVAL_RANGES = (("--bootstrap", 0, True, None), ("--bootstrap-seed", 0, True, None))


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="agopp-eval", description="KITTI R40 AP of predictions on a dataset split, "
                                "as DATASET.md's 'How predictions are scored'.", epilog=ranges_help(EVAL_RANGES))
    p.add_argument("--data", required=True, type=Path, help="dataset ROOT (ImageSets/, training/)")
    p.add_argument("--split", default="test", help="ImageSets/<split>.txt (default: test)")
    p.add_argument("--pred", type=Path, help="folder of prediction files ID.txt (16 fields)")
    p.add_argument("--model", type=Path, metavar="CKPT", nargs="?", const=SHIPPED_CHECKPOINT,
                   help="instead of --pred: run this training checkpoint (RUN/model.pth, RUN/best.pth) over the split "
                   f"with PyTorch and score its predictions (needs torch); alone, the shipped model's checkpoint "
                   f"in the repository, {SHIPPED_CHECKPOINT.relative_to(SHIPPED_CHECKPOINT.parents[1])}")
    p.add_argument("--device", choices=("cpu", "cuda"), default="cpu", help="where --model runs (default cpu)")
    add_post_switches(p, prefix="--model: ")
    p.add_argument("--bootstrap", type=int, default=0, metavar="N",
                   help="also give the mAP's 95 %% interval over N draws of the split's frames with replacement "
                        "(JSON key mAP_interval; e.g. 200)")
    p.add_argument("--bootstrap-seed", type=int, default=0, metavar="S", help="seed of the draws (default 0)")
    p.add_argument("--slices", action="store_true",
                   help="also score slices by scene metadata (sensor, mount height and pitch, ground, tree "
                        "architecture, pothole kind, range band; trainer/eval/slices.py), the worst marked (JSON key "
                        "slices)")
    p.add_argument("--compare-pred", type=Path, metavar="DIR2",
                   help="with --bootstrap: also the interval of mAP(--pred or --model) - mAP(DIR2) over the same "
                        "draws (JSON key mAP_difference)")
    p.add_argument("--save-pred", type=Path, metavar="DIR",
                   help="--model: also write its predictions as KITTI prediction files DIR/ID.txt, as agopp-run "
                        "--kitti-out does (for --compare-pred, and for models the runtime does not run)")
    p.add_argument("--json", metavar="OUT", help="write the figures as JSON to OUT ('-': stdout, table to stderr)")
    p.add_argument("--quiet", "--no-progress", dest="no_progress", action="store_true",
                   help="no progress bars (or progress lines, where stderr is not a terminal)")
    add_version(p)
    return p


def check_json_target(path: str) -> None:
    """Refuse, before any scoring, a --json path that cannot be written: a run over a split may
    take minutes, and its figures would be lost at the end."""
    folder = Path(path).absolute().parent
    existing = next(p for p in (folder, *folder.parents) if p.exists())  # the root always exists
    if not existing.is_dir():
        raise AgoppError(f"--json {path}: {existing} is not a folder")
    if not os.access(existing, os.W_OK | os.X_OK):
        raise AgoppError(f"--json {path}: {existing} is not writable")


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        if (args.pred is None) == (args.model is None):
            raise AgoppError("give exactly one of --pred DIR (prediction files) and --model CKPT (a checkpoint to run)")
        for flag in post_switches_given(args):
            if args.model is None:
                raise AgoppError(f"{flag} applies to --model only (prediction files are scored as they are)")
        check_ranges(args, EVAL_RANGES)
        if args.bootstrap and args.bootstrap < 2:
            raise AgoppError(f"--bootstrap needs at least 2 draws, got {args.bootstrap}")
        if args.compare_pred is not None and not args.bootstrap:
            raise AgoppError("--compare-pred needs --bootstrap N (it compares two models' predictions over the same "
                             "draws; agopp-run --kitti-out or agopp-eval --model --save-pred writes a model's)")
        if args.save_pred is not None and args.model is None:
            raise AgoppError("--save-pred applies to --model only (--pred's files are already written)")
        if args.save_pred is not None and args.save_pred.exists() and not args.save_pred.is_dir():
            raise AgoppError(f"--save-pred {args.save_pred}: exists and is not a folder")
        if args.json and args.json != "-":
            check_json_target(args.json)
        if args.model is not None:
            # torch only here: the scorer itself stays numpy
            try:
                from ..checkpoint import read_model_checkpoint
                from .predict import predict_split
            except ModuleNotFoundError as e:
                if not is_torch_missing(e):
                    raise
                raise needs_torch("agopp-eval --model") from None

            _, cfg = read_model_checkpoint(args.model)
            post = post_from_args(cfg.post, args)
            preds = predict_split(args.model, args.data, args.split, post=post, device=args.device,
                                  progress=not args.no_progress)
            gts = load_gt_frames(args.data, [p.frame_id for p in preds], not args.no_progress)
            if args.save_pred is not None:
                from .pred_files import write_pred_files

                write_pred_files(args.data, preds, args.save_pred, progress=not args.no_progress)
        else:
            gts, preds = load_split(args.data, args.split, args.pred, progress=not args.no_progress)
        result = score_frames(gts, preds)
        figures, table = result.to_json_dict(), result.format_table()
        if args.bootstrap:
            from .bootstrap import bootstrap_map

            interval = bootstrap_map(gts, preds, args.bootstrap, args.bootstrap_seed, progress=not args.no_progress)
            figures["mAP_interval"] = interval.to_json_dict()
            table += "\n" + interval.format_line()
        if args.compare_pred is not None:
            from .bootstrap import bootstrap_map_difference

            _, other = load_split(args.data, args.split, args.compare_pred, progress=not args.no_progress)
            diff = bootstrap_map_difference(gts, preds, other, args.bootstrap, args.bootstrap_seed,
                                            progress=not args.no_progress)
            figures["mAP_difference"] = {**diff.to_json_dict(), "against": str(args.compare_pred)}
            table += "\n" + diff.format_line() + f" ({'--pred' if args.pred is not None else '--model'} minus " \
                f"{args.compare_pred})"
        if args.slices:
            by_family = score_slices(args.data, gts, preds)
            figures["slices"] = slices_json(by_family)
            table += "\n\n" + format_slices(by_family)
        text = json.dumps(figures, indent=2) + "\n"
        if args.json == "-":
            print(table, file=sys.stderr)
            sys.stdout.write(text)
        else:
            print(table)
            if args.json:
                try:
                    write_text_atomic(args.json, text)
                except OSError as e:  # checked above; a disk that filled since, or a folder removed
                    raise AgoppError(f"--json {args.json}: cannot write: {e.strerror or e}") from None
    except AgoppError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
