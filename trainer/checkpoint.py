"""A training run's files: the checkpoint (written atomically, loaded weights_only; load_model gives the model in
eval mode) and the
per-epoch log (RUN/log.csv and RUN/log.json)."""

from __future__ import annotations

import csv
import io
import json
from pathlib import Path

import torch

from agopp.runtime.config import ModelConfig
from agopp.runtime.errors import AgoppError
from agopp.runtime.formats.atomic import atomic_path, write_text_atomic

from .detectors import build_model


def checkpoint_dict(model, cfg, tcfg, optimizer, scheduler, epoch: int, history: list[dict],
                    best_map: float | None) -> dict:
    """Everything a resume needs, in types torch.load(weights_only=True) accepts: tensors,
    numbers, strings, lists and dicts (the RNG states as ByteTensors)."""
    rng = {"torch": torch.get_rng_state()}
    if torch.cuda.is_available():
        rng["cuda"] = torch.cuda.get_rng_state_all()
    return {"model": model.state_dict(), "config": cfg.to_dict(), "train": tcfg.to_dict(),
            "optimizer": optimizer.state_dict(), "scheduler": scheduler.state_dict(), "epoch": epoch,
            "rng": rng, "history": history, "best_mAP": best_map}


def save_checkpoint(path: Path, ckpt: dict) -> None:
    """Atomic: the file is either the previous one or the new one, never a partial write."""
    with atomic_path(path) as tmp:
        torch.save(ckpt, tmp)


def load_checkpoint_file(path: Path) -> dict:
    """torch.load with weights_only=True (a pickle carrying code is refused), errors as AgoppError."""
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:
        raise AgoppError(f"{path}: not a loadable checkpoint ({str(e).splitlines()[0][:200]})") from None


def read_model_checkpoint(path: str | Path) -> tuple[dict, ModelConfig]:
    """A checkpoint that holds weights and their model config (a run's model.pth or best.pth, an
    averaged one) -> (the checkpoint dict, its config)."""
    path = Path(path)
    if not path.is_file():
        raise AgoppError(f"{path}: checkpoint does not exist")
    ckpt = load_checkpoint_file(path)
    if not isinstance(ckpt, dict) or "model" not in ckpt or "config" not in ckpt:
        raise AgoppError(f"{path}: not an agopp checkpoint (it needs 'model' and 'config')")
    return ckpt, ModelConfig.from_dict(ckpt["config"], f"{path} config")


def read_checkpoint(path: Path) -> dict:
    if not path.is_file():
        raise AgoppError(f"{path}: no checkpoint to resume from")
    ckpt = load_checkpoint_file(path)
    missing = [k for k in ("model", "config", "train", "optimizer", "scheduler", "epoch") if k not in ckpt]
    if missing:
        raise AgoppError(f"{path}: not a resumable agopp checkpoint (missing {missing})")
    return ckpt


LOG_FIELDS = ("epoch", "lr", "loss_total", "loss_cls", "loss_box", "loss_dir", "val_mAP", "seconds")


def write_log(run_dir: Path, history: list[dict]) -> None:
    """RUN/log.csv (one row per epoch) and RUN/log.json (the same rows, with the val figures)."""
    extra = sorted({k for row in history for k in row} - set(LOG_FIELDS))
    fields = list(LOG_FIELDS) + extra
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=fields, restval="")
    w.writeheader()
    for row in history:
        w.writerow({k: ("" if v is None else v) for k, v in row.items()})
    write_text_atomic(run_dir / "log.csv", buf.getvalue())
    write_text_atomic(run_dir / "log.json", json.dumps(history, indent=1) + "\n")


def load_model(checkpoint: str | Path, device: str = "cpu") -> tuple[torch.nn.Module, ModelConfig]:
    """RUN/model.pth or RUN/best.pth -> (model in eval mode on device, its config).
    Loaded with weights_only=True; the weights must fit the stored config exactly."""
    path = Path(checkpoint)
    if device.startswith("cuda") and not torch.cuda.is_available():
        raise AgoppError(f"device {device}: no CUDA device is available to torch")
    ckpt, cfg = read_model_checkpoint(path)
    model = build_model(cfg)
    try:
        model.load_state_dict(ckpt["model"], strict=True)
    except RuntimeError as e:
        raise AgoppError(f"{path}: weights do not fit its config: {str(e).splitlines()[0][:300]}") from None
    return model.to(device).eval(), cfg
