"""agopp-train and agopp-average as installed commands: the command line is parsed first, with no
torch (trainer/options.py), so --help, --version and a bad option answer in a torch-free install;
then the torch side loads, or one line says it needs the train extra, exit 2."""

from __future__ import annotations

import importlib
import sys

from agopp.runtime.console import is_torch_missing, needs_torch
from agopp.runtime.errors import AgoppError

from .options import average_parser, check_train_options, train_parser


def run_with_torch(module: str, command: str, args) -> int:
    """Import the torch side `module` (a sibling of this one) and run its run_parsed(args); without
    torch, one error line naming `command`, exit 2."""
    try:
        run_parsed = importlib.import_module(f".{module}", __package__).run_parsed
    except ModuleNotFoundError as e:
        if not is_torch_missing(e):
            raise
        print(f"error: {needs_torch(command)}", file=sys.stderr)
        return 2
    return run_parsed(args)


def train_main(argv: list[str] | None = None) -> int:
    args = train_parser().parse_args(argv)
    try:
        check_train_options(args)  # before torch: a bad value is refused in any install
    except AgoppError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return run_with_torch("train", "agopp-train", args)


def average_main(argv: list[str] | None = None) -> int:
    return run_with_torch("weight_average", "agopp-average", average_parser().parse_args(argv))
