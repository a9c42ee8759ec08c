"""The command lines of agopp-train and agopp-average, with no torch import: trainer/cli.py parses
them before the torch side loads, so --help, --version and a bad option answer in a torch-free
install."""

from __future__ import annotations

import argparse
from pathlib import Path

from agopp.runtime.config import VARIANTS
from agopp.runtime.console import add_version, check_ranges, ranges_help

SCHEDULES = ("onecycle", "cosine")
# (option, lowest, lowest allowed itself?, highest): checked before torch loads (console.check_ranges)
TRAIN_RANGES = (
    ("--epochs", 1, True, None),
    ("--batch-size", 1, True, None),
    ("--lr", 0.0, False, None),
    ("--workers", 0, True, None),
    ("--eval-every", 1, True, None),
    ("--max-frames", 1, True, None),
    ("--seed", 0, True, None),
)


def train_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="agopp-train", description="Train AGO-PointPillars (or an ablation variant) on "
                                "a DATASET.md dataset. Under torchrun it trains with DistributedDataParallel.",
                                epilog=ranges_help(TRAIN_RANGES))
    p.add_argument("--data", required=True, type=Path, help="dataset ROOT (ImageSets/, training/)")
    p.add_argument("--out", required=True, type=Path, help="run folder: model.pth, best.pth, log.csv, loss.png")
    p.add_argument("--variant", choices=VARIANTS, help="network variant (default: the config's, ago)")
    p.add_argument("--config", type=Path, help="model config JSON (default: ModelConfig())")
    p.add_argument("--set", action="append", default=[], metavar="SECTION.FIELD=VALUE",
                   help="override a model config field, e.g. grid.pillar_size_m=0.1 (repeatable)")
    p.add_argument("--train-set", action="append", default=[], metavar="FIELD=VALUE",
                   help="override a training field, e.g. augment.rotation_max_deg=10 or assigner=rotated")
    # no argparse defaults here: a value left out comes from TrainConfig (or, on --resume, the run's own)
    p.add_argument("--epochs", type=int, help="epochs to train (default 80)")
    p.add_argument("--batch-size", type=int, help="frames per batch and rank (default 4)")
    p.add_argument("--lr", type=float, help="peak learning rate of AdamW (default 3e-4)")
    p.add_argument("--schedule", choices=SCHEDULES, help="learning-rate schedule, stepped every batch (default onecycle)")
    p.add_argument("--workers", type=int, help="data-loading processes per rank (default 2)")
    p.add_argument("--eval-every", type=int, help="score the val split every E epochs (and after the last)")
    p.add_argument("--max-frames", type=int, help="use only the first N frames of the train split")
    p.add_argument("--use-velodyne", action="store_true", default=None,
                   help="read training/velodyne/ID.bin where present instead of back-projecting the depth "
                   "(the cache must have been written at the config's grid.pixel_stride to match the runtime)")
    p.add_argument("--no-augment", action="store_true", help="no flips, rotations, scaling or pasted objects")
    p.add_argument("--seed", type=int, help="seed of data order, augmentation and initial weights (default 0)")
    p.add_argument("--resume", action="store_true", help="continue RUN/model.pth with its configs and state")
    p.add_argument("--init-from", type=Path, metavar="PTH",
                   help="start from another run's weights (same model config) with a fresh optimizer and schedule")
    p.add_argument("--init-partial", action="store_true",
                   help="with --init-from: load the tensors whose name and shape fit and leave the rest initialised; "
                   "when only the anchors change (agopp-dataset anchors --out), the head's output convs are widened: "
                   "each new anchor starts as its class's nearest source anchor, decoding to the same box")
    p.add_argument("--keep-epochs", action="store_true",
                   help="also keep each epoch's weights as RUN/epoch_NNN.pth (to average them with agopp-average)")
    p.add_argument("--device", choices=("cpu", "cuda"), default="cpu", help="where to train (default cpu)")
    p.add_argument("--quiet", "--no-progress", dest="no_progress", action="store_true",
                   help="no progress bars (or progress lines, where stderr is not a terminal)")
    add_version(p)
    return p


def average_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="agopp-average",
                                description="One model from the mean of several checkpoints' weights (a model soup).")
    p.add_argument("checkpoints", nargs="+", type=Path, help="two or more checkpoints of one model config")
    p.add_argument("--out", type=Path, required=True, help="the averaged checkpoint to write (atomically)")
    p.add_argument("--set", action="append", default=[], metavar="post.FIELD=VALUE",
                   help="change a post-processing default of the output, e.g. post.mirror_pass=true (repeatable)")
    p.add_argument("--weights", type=weight_list, metavar="W1,W2,...",
                   help="one weight per checkpoint, >= 0, normalised to sum 1 (default: equal); two inputs, "
                        "a fine-tune and its source, make a WiSE-FT interpolation")
    add_version(p)
    return p


def weight_list(text: str) -> list[float]:
    """'0.6,0.4' -> [0.6, 0.4] (argparse type: a bad list is a usage error naming the option)."""
    try:
        return [float(x) for x in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers, got {text!r}") from None


def check_train_options(args: argparse.Namespace) -> None:
    check_ranges(args, TRAIN_RANGES)
