"""agopp-average: one model from the mean of several checkpoints' weights (a "model soup").

Checkpoints of one lineage (a run and the warm starts that grew from it) lie in one basin of the
loss, and the mean of their weights tends to score better than any one of them (Wortsman et al.,
"Model soups", 2022; Izmailov et al.'s SWA averages along one run the same way). The shipped model
is such a mean (docs/model-history.md). The inputs must share the model config: grid, anchors, classes
and network (the post-processing section may differ; the first checkpoint's is kept, changed by
`--set post.FIELD=VALUE`, e.g. post.mirror_pass=true). Every
floating-point tensor, BatchNorm running statistics included, is the plain mean over the inputs,
computed in float64; the integer BatchNorm step counters are the first input's. Recomputing the
running statistics from training frames instead (SWA's last step) scored lower on val here.

`--weights` makes it a weighted mean (normalised to sum 1). With two inputs, a fine-tuned model
and the model it was fine-tuned from, that is WiSE-FT (Wortsman et al., "Robust fine-tuning of
zero-shot models", 2022): the interpolation keeps much of the source's figure on its own data
and of the fine-tune's on the new. A source whose head has other anchors than the first input's
(the same classes; `agopp-train --init-partial` widened it into the fine-tune) is widened the same
way first (widen_head.py: each anchor starts as its class's nearest source anchor, decoding to
the same boxes), so it can be averaged with the run that grew from it.

    agopp-average runs/big2/epoch_004.pth runs/big2/epoch_005.pth runs/big2/epoch_006.pth --out runs/big2/mean_4_6.pth
    agopp-average runs/wide/epoch_005.pth models/shipped.pth --weights 0.6,0.4 --out runs/wide/wise_60.pth

The output loads wherever a checkpoint does (agopp-eval --model, agopp-export, agopp-train
--init-from); it holds no optimizer state, so it cannot be --resume'd.
"""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path
from typing import Sequence

import torch

from agopp.runtime.config import ModelConfig, require_same_config, with_post_overrides
from agopp.runtime.errors import AgoppError, ConfigMismatch

from .checkpoint import read_model_checkpoint, save_checkpoint
from .options import average_parser
from .widen_head import widened_head_state


def checked_weights(weights: Sequence[float] | None, n: int) -> list[float]:
    """n weights, as given (the mean divides by their sum): all 1 when None; else non-negative,
    one per input, sum > 0."""
    if weights is None:
        return [1.0] * n
    w = [float(x) for x in weights]
    if len(w) != n:
        raise AgoppError(f"--weights: {len(w)} weights for {n} checkpoints")
    if any(not x >= 0 for x in w) or not sum(w) > 0:
        raise AgoppError(f"--weights: each must be >= 0 and their sum > 0, got {w}")
    return w


def average_state_dicts(state_dicts: Sequence[dict], names: Sequence[str] | None = None,
                        weights: Sequence[float] | None = None) -> dict:
    """The element-wise mean (weighted by `weights`, normalised; equal when None) of
    floating-point tensors of the same keys and shapes; other tensors (integer step counters) are
    the first's. names: how errors call each state dict."""
    if len(state_dicts) < 2:
        raise AgoppError(f"averaging needs at least two sets of weights, got {len(state_dicts)}")
    w = checked_weights(weights, len(state_dicts))
    names = list(names) if names is not None else [f"weights {i + 1}" for i in range(len(state_dicts))]
    first = state_dicts[0]
    for name, sd in zip(names[1:], state_dicts[1:]):
        if sd.keys() != first.keys():
            extra = sorted(set(sd) ^ set(first))[:3]
            raise AgoppError(f"{name}: its weights have other tensors than {names[0]}'s (e.g. {extra})")
        for key, value in first.items():
            if sd[key].shape != value.shape or sd[key].dtype != value.dtype:
                raise AgoppError(f"{name}: {key} is {sd[key].dtype} {tuple(sd[key].shape)}, "
                                 f"{names[0]} has {value.dtype} {tuple(value.shape)}")
    out = {}
    for key, value in first.items():
        if value.is_floating_point():
            total = torch.zeros(value.shape, dtype=torch.float64)
            for wi, sd in zip(w, state_dicts):
                total += wi * sd[key].to(torch.float64)  # x * 1.0 is exact: equal weights are the plain mean
            out[key] = (total / sum(w)).to(value.dtype)
        else:
            out[key] = value.clone()
    return out


def average_checkpoints(paths: Sequence[str | Path], post_overrides: Sequence[str] = (),
                        weights: Sequence[float] | None = None) -> dict:
    """Checkpoint files (loaded weights_only) -> a checkpoint dict of their (weighted) mean
    weights, with the first one's config (its post.* fields changed by post_overrides,
    "post.FIELD=VALUE" each) and "averaged_from": [{"path", "epoch", "weight"}] naming the
    inputs. An input whose anchors alone differ from the first's is widened to them first."""
    paths = [Path(p) for p in paths]
    if len(paths) < 2:
        raise AgoppError(f"averaging needs at least two checkpoints, got {len(paths)}")
    ckpts, cfgs = [], []
    for path in paths:
        ckpt, cfg = read_model_checkpoint(path)
        ckpts.append(ckpt)
        cfgs.append(cfg)
    w = checked_weights(weights, len(paths))
    states = [ckpts[0]["model"]]
    for path, ckpt, cfg in zip(paths[1:], ckpts[1:], cfgs[1:]):
        state, widened = widened_head_state(ckpt["model"], cfg, cfgs[0])
        # post-processing may differ, and anchors where the head was widened: compare the rest
        same = dataclasses.replace(cfg, post=cfgs[0].post, anchors=cfgs[0].anchors if widened else cfg.anchors)
        try:
            require_same_config(cfgs[0], same, str(paths[0]), str(path))
        except ConfigMismatch as e:
            raise AgoppError(f"{path}: only checkpoints of one model can be averaged ({e})") from None
        states.append(state)
    config: ModelConfig = with_post_overrides(cfgs[0], list(post_overrides), "an averaged checkpoint")
    averaged = average_state_dicts(states, [str(p) for p in paths], w)
    return {"model": averaged, "config": config.to_dict(),
            "averaged_from": [{"path": str(p), "epoch": int(c.get("epoch", 0)), "weight": wi / sum(w)}
                              for p, c, wi in zip(paths, ckpts, w)]}


def main(argv: list[str] | None = None) -> int:
    """agopp-average in-process; the installed command is trainer/cli.py's, which parses before
    torch is imported."""
    return run_parsed(average_parser().parse_args(argv))


def run_parsed(args) -> int:
    try:
        if not args.out.parent.is_dir():  # before reading and averaging every input
            raise AgoppError(f"{args.out.parent}: folder does not exist")
        save_checkpoint(args.out, average_checkpoints(args.checkpoints, args.set, args.weights))
    except AgoppError as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    kind = "weighted mean" if args.weights is not None else "mean"
    print(f"{args.out}: the {kind} of {len(args.checkpoints)} checkpoints' weights", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
