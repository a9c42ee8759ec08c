"""The weights a warm-started run begins from (agopp-train --init-from [--init-partial]): read
from another run's checkpoint, checked against this run's model, widened where only the anchors
changed (widen_head.py)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from agopp.runtime.config import ModelConfig, require_same_config
from agopp.runtime.errors import AgoppError, ConfigMismatch

from .checkpoint import read_model_checkpoint
from .detectors import build_model
from .widen_head import widened_head_state

@dataclass(frozen=True)
class InitWeights:
    """The weights a warm-started run begins from: a state_dict and where it came from."""

    state_dict: dict  # with `skipped`, only the tensors that fit the run's model
    path: str
    epochs: int  # epochs the source run had completed
    # --init-partial: "name (source shape -> model shape)" of each tensor left initialised
    skipped: tuple[str, ...] | None = None
    # --init-partial into other anchors: the head tensors built by widen_head from the source's
    widened: tuple[str, ...] = ()

    def provenance(self) -> dict:
        d = {"path": self.path, "epochs": self.epochs}
        if self.skipped is not None:
            d["skipped"] = list(self.skipped)
        if self.widened:
            d["widened"] = list(self.widened)
        return d


# --init-partial refuses a source that fills less than this share of the model's weights
# (elements): below it the run is a fresh one with a few borrowed layers, not a fine-tune.
MIN_PARTIAL_SHARE = 0.5


def partial_weights(source: dict, target: dict, path: str) -> tuple[dict, tuple[str, ...], float]:
    """(the source's tensors whose name and shape fit target, what was skipped, the share of
    target's elements filled). Refuses (AgoppError) below MIN_PARTIAL_SHARE."""
    fit = {k: v for k, v in source.items() if k in target and tuple(v.shape) == tuple(target[k].shape)}
    skipped = tuple(f"{k} ({'absent' if k not in source else tuple(source[k].shape)} -> {tuple(v.shape)})"
                    for k, v in target.items() if k not in fit)
    total = sum(v.numel() for v in target.values())
    share = sum(target[k].numel() for k in fit) / max(total, 1)
    if share < MIN_PARTIAL_SHARE:
        raise AgoppError(f"{path}: --init-partial: only {100 * share:.1f} % of the model's weights fit "
                         f"(at least {100 * MIN_PARTIAL_SHARE:.0f} % needed); train from scratch instead")
    return fit, skipped, share


def read_init_weights(path: Path, cfg_from_args: Callable[[ModelConfig], ModelConfig],
                      partial: bool = False) -> tuple[ModelConfig, InitWeights]:
    """(the run's model config, the weights) from a checkpoint to start from. The run takes the
    checkpoint's model config with the command line's changes (--config, --set, --variant),
    which may change anything but the shapes of the weights (a fine-tune may, say, switch off
    the intensity input; it may not widen a layer). With `partial` the shapes may change too:
    the tensors that fit are loaded, the others start as a fresh model's (see partial_weights),
    but for the head's output convs when only the anchors changed, which are widened from the
    source's (widen_head.py) so the run starts from the source's detections."""
    ckpt, saved_cfg = read_model_checkpoint(path)
    cfg = cfg_from_args(saved_cfg)
    target = build_model(cfg).state_dict()
    if partial:
        # new anchor sizes: the head starts as the source's, copied per size (widen_head.py)
        source, widened = widened_head_state(dict(ckpt["model"]), saved_cfg, cfg)
        fit, skipped, _ = partial_weights(source, target, str(path))
        return cfg, InitWeights(fit, str(path), int(ckpt.get("epoch", 0)), skipped, widened)
    want = {k: tuple(v.shape) for k, v in target.items()}
    have = {k: tuple(v.shape) for k, v in ckpt["model"].items()}
    if want != have:
        try:
            require_same_config(saved_cfg, cfg, str(path), "the command line")
        except ConfigMismatch as e:
            raise ConfigMismatch(f"{e}: its weights do not fit this run's model "
                                 "(--init-partial loads the tensors that do)") from None
        key = sorted(set(want) ^ set(have) or {k for k in want if want[k] != have[k]})[0]
        raise AgoppError(f"{path}: its weights do not fit its own config's model ({key})")
    return cfg, InitWeights(ckpt["model"], str(path), int(ckpt.get("epoch", 0)))
