"""agopp-train: the training loop, its checkpoints, logs and plots.

    agopp-train --data ROOT --out RUN [--variant ago] [--config FILE] [--set k=v ...]
                [--epochs N] [--batch-size B] [--lr LR] [--workers W] [--resume]
                [--eval-every E] [--max-frames N] [--device cpu|cuda] [--init-from PTH [--init-partial]]
                [--keep-epochs]
    torchrun --nproc_per_node 2 -m agopp.trainer.train --data ROOT --out RUN ...

AdamW (Adam with decoupled weight decay, as OpenPCDet's adam_onecycle; lr 3e-4, weight
decay 0.01) under a one-cycle or cosine schedule stepped every batch. After every epoch
RUN/model.pth is written atomically:

    {"model": state_dict, "config": ModelConfig.to_dict(), "train": TrainConfig.to_dict(),
     "optimizer": ..., "scheduler": ..., "epoch": completed epochs, "rng": {"torch": ByteTensor},
     "history": per-epoch log rows, "best_mAP": float or None}

and RUN/best.pth when the val split's mAP (3D AP@0.5, the scorer's in-memory API) is the
best so far; with --keep-epochs also RUN/epoch_NNN.pth (weights and config only: what
agopp-average takes to average a run's last epochs). RUN/log.csv and RUN/loss.png follow the
history. Data order and augmentation are functions of (seed, epoch, index), so --resume
continues exactly where the last completed epoch ended. Ctrl-C leaves the last completed epoch's files as they were.
Multi-process training runs under torchrun: DistributedDataParallel (gloo on CPU, nccl on
CUDA) and a DistributedSampler; rank 0 evaluates and writes.
"""

from __future__ import annotations

import math
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import torch
import torch.distributed as dist
from torch.nn.parallel import DistributedDataParallel
from torch.utils.data import DataLoader, DistributedSampler

from agopp.runtime.config import (
    ModelConfig,
    apply_train_sets,
    load_config,
    require_same_config,
    with_overrides,
)
from agopp.runtime.errors import AgoppError, ConfigMismatch, DataError
from agopp.runtime.formats.kitti import read_imageset

from .checkpoint import checkpoint_dict, read_checkpoint, save_checkpoint, write_log
from .data import FrameDataset, build_gt_database, collate
from .eval.score import load_gt_frames, score_frames
from .losses import detection_losses
from .detectors import build_model
from .options import check_train_options, train_parser
from .plots import plot_losses
from .eval.predict import predict_dataset
from .train_config import RESUMABLE_CHANGES, TrainConfig
from .init_weights import InitWeights, read_init_weights

@dataclass
class RunState:
    """What a run carries from epoch to epoch (and through a checkpoint)."""

    epoch: int = 0  # completed epochs
    history: list[dict] = field(default_factory=list)
    best_map: float | None = None


StepCallback = Callable[[int, int, dict], None]  # (epoch, step, loss floats)


# ---------------------------------------------------------------- distributed


def _dist_env(device: str) -> tuple[int, int, int]:
    """(rank, world size, local rank); starts the process group under torchrun."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world == 1:
        return 0, 1, 0
    if not dist.is_initialized():
        dist.init_process_group("nccl" if device == "cuda" else "gloo")
    local = int(os.environ.get("LOCAL_RANK", "0"))
    if device == "cuda":
        torch.cuda.set_device(local)
    return dist.get_rank(), world, local


def _barrier(world: int) -> None:
    if world > 1:
        dist.barrier()


# ---------------------------------------------------------------- the loop


def _make_scheduler(optimizer, tcfg: TrainConfig, steps_per_epoch: int):
    total = tcfg.epochs * steps_per_epoch
    if tcfg.schedule == "onecycle":
        # OpenPCDet's adam_onecycle: 40 % warm-up from lr/10, cosine down, beta1 0.95 -> 0.85 -> 0.95
        return torch.optim.lr_scheduler.OneCycleLR(optimizer, max_lr=tcfg.lr, total_steps=total, pct_start=0.4,
                                                   div_factor=10.0, base_momentum=0.85, max_momentum=0.95)
    return torch.optim.lr_scheduler.CosineAnnealingLR(optimizer, T_max=total, eta_min=tcfg.lr * 0.01)


def _evaluate(model, cfg, val_ds, gt_frames, tcfg, device, progress) -> dict:
    preds = predict_dataset(model, cfg, val_ds, device=device, batch_size=tcfg.batch_size,
                            score_threshold=tcfg.eval_score_threshold, progress=progress)
    result = score_frames(gt_frames, preds, cfg.classes)
    d = result.to_json_dict()
    row = {"val_mAP": d["mAP"]}
    for name in cfg.classes:
        for key in ("3d@0.5", "bev@0.5", "3d@0.25"):
            row[f"val_{name}_{key}"] = d[name][key]
    return row


def _split_exists(root: Path, split: str) -> bool:
    try:
        return len(read_imageset(root, split)) > 0
    except DataError:
        return False


def run_training(data_root: str | Path, run_dir: str | Path, cfg: ModelConfig, tcfg: TrainConfig, *,
                 resume_from: dict | None = None, init_from: InitWeights | None = None, device: str = "cpu",
                 progress: bool = True, on_step: StepCallback | None = None,
                 keep_epochs: bool = False) -> torch.nn.Module:
    """Train cfg's model on data_root's train split into run_dir; returns the (unwrapped) model.

    resume_from: a checkpoint dict (read_checkpoint) whose config and train config equal
    cfg and tcfg; training continues after its last completed epoch.
    init_from: weights of an earlier run of the same model config to start from (a warm
    start: the optimizer, schedule and epoch count start afresh); with init_from.skipped
    (--init-partial) only the tensors that fit, the skipped ones left as initialised.
    keep_epochs: also write each epoch's weights to RUN/epoch_NNN.pth (for agopp-average); a resumed
    run whose checkpoint was written with it keeps doing so without being asked again.
    """
    if resume_from is not None and init_from is not None:
        raise AgoppError("a run either resumes its own checkpoint or starts from another's weights, not both")
    keep_epochs = keep_epochs or bool(resume_from is not None and resume_from.get("keep_epochs"))
    from agopp.runtime.console import progress as progress_bar

    data_root, run_dir = Path(data_root), Path(run_dir)
    rank, world, local = _dist_env(device)
    is_main = rank == 0
    dev = torch.device(f"cuda:{local}" if device == "cuda" else "cpu")
    torch.manual_seed(tcfg.seed)

    # 1. Data: the ground-truth database, the train split with augmentation, the val split without.
    database = None
    if tcfg.augment is not None and any(tcfg.augment.sample_counts):
        database = build_gt_database(data_root, tcfg.train_split, cfg, tcfg.use_velodyne, tcfg.max_frames,
                                     progress and is_main)
    sensor_ids = (None if tcfg.sensor_augment_split is None
                  else frozenset(read_imageset(data_root, tcfg.sensor_augment_split)))
    train_ds = FrameDataset(data_root, tcfg.train_split, cfg, augment=tcfg.augment, database=database,
                            use_velodyne=tcfg.use_velodyne, max_frames=tcfg.max_frames, assigner=tcfg.assigner,
                            seed=tcfg.seed, cache_frames=tcfg.cache_frames, sensor_frame_ids=sensor_ids)
    if tcfg.cache_frames:  # loaded here once, so every epoch's forked workers inherit them
        for i in range(len(train_ds)):
            train_ds.frame(i)
    sampler = DistributedSampler(train_ds, num_replicas=world, rank=rank, shuffle=True, seed=tcfg.seed)
    loader = DataLoader(train_ds, batch_size=tcfg.batch_size, sampler=sampler, num_workers=tcfg.workers,
                        collate_fn=collate, drop_last=len(train_ds) // world > tcfg.batch_size)
    if len(loader) == 0:
        raise AgoppError(f"split {tcfg.train_split!r} of {data_root} gives no batch of {tcfg.batch_size} frames")
    has_val = is_main and _split_exists(data_root, tcfg.val_split)
    val_ds = gt_frames = None
    if has_val:
        val_ds = FrameDataset(data_root, tcfg.val_split, cfg, use_velodyne=tcfg.use_velodyne)
        gt_frames = load_gt_frames(data_root, val_ds.frame_ids, progress)

    # 2. Model, optimizer, schedule; state from the checkpoint when resuming.
    model = build_model(cfg).to(dev)
    state = RunState()
    if resume_from is not None:
        model.load_state_dict(resume_from["model"], strict=True)
    elif init_from is not None and init_from.skipped is None:
        model.load_state_dict(init_from.state_dict, strict=True)
    elif init_from is not None:
        missing = model.load_state_dict(init_from.state_dict, strict=False).missing_keys
        if len(missing) != len(init_from.skipped):  # the config changed between reading and building
            raise AgoppError(f"{init_from.path}: {len(missing)} tensors left initialised, "
                             f"{len(init_from.skipped)} expected")
    net = DistributedDataParallel(model, device_ids=[local] if device == "cuda" else None) if world > 1 else model
    optimizer = torch.optim.AdamW(model.parameters(), lr=tcfg.lr, weight_decay=tcfg.weight_decay, betas=(0.9, 0.99))
    scheduler = _make_scheduler(optimizer, tcfg, len(loader))
    if resume_from is not None:
        optimizer.load_state_dict(resume_from["optimizer"])
        scheduler.load_state_dict(resume_from["scheduler"])
        state = RunState(int(resume_from["epoch"]), list(resume_from.get("history", [])), resume_from.get("best_mAP"))
        rng = resume_from.get("rng", {})
        if "torch" in rng:
            torch.set_rng_state(rng["torch"])
        if "cuda" in rng and torch.cuda.is_available():
            torch.cuda.set_rng_state_all(rng["cuda"])
    n_classes = len(cfg.classes)
    # where the weights came from, carried through resumes: {"path", "epochs"[, "skipped"]} or None
    started_from = resume_from.get("init_from") if resume_from is not None else (
        init_from.provenance() if init_from is not None else None)

    # 3. Epochs: train, then (rank 0) evaluate, log and checkpoint.
    for epoch in range(state.epoch, tcfg.epochs):
        t0 = time.perf_counter()
        train_ds.set_epoch(epoch)
        sampler.set_epoch(epoch)
        net.train()
        sums = torch.zeros(5, dtype=torch.float64)  # total, cls, box, dir, batches
        bar = progress_bar(loader, desc=f"epoch {epoch + 1}/{tcfg.epochs}", unit="batch",
                           disable=not (progress and is_main))
        for step, batch in enumerate(bar):
            batch = batch.to(dev)
            terms = detection_losses(net(batch), batch.targets, n_classes)
            optimizer.zero_grad(set_to_none=True)
            terms.total.backward()
            torch.nn.utils.clip_grad_norm_(model.parameters(), tcfg.grad_clip_norm)
            optimizer.step()
            scheduler.step()
            parts = terms.as_floats()
            if not math.isfinite(parts["total"]):
                raise AgoppError(f"epoch {epoch + 1} step {step}: the loss is {parts['total']}; lower --lr")
            sums += torch.tensor([parts["total"], parts["cls"], parts["box"], parts["dir"], 1.0], dtype=torch.float64)
            bar.set_postfix(loss=f"{parts['total']:.3f}", cls=f"{parts['cls']:.3f}", box=f"{parts['box']:.3f}",
                            dir=f"{parts['dir']:.3f}")
            if on_step is not None:
                on_step(epoch, step, parts)
        if world > 1:
            dist.all_reduce(sums)
        means = (sums[:4] / sums[4]).tolist()
        row = {"epoch": epoch + 1, "lr": scheduler.get_last_lr()[0], "loss_total": means[0], "loss_cls": means[1],
               "loss_box": means[2], "loss_dir": means[3], "val_mAP": None}
        state.epoch = epoch + 1
        if is_main:
            is_eval_epoch = (epoch + 1) % tcfg.eval_every == 0 or epoch + 1 == tcfg.epochs
            if has_val and is_eval_epoch:
                row.update(_evaluate(model, cfg, val_ds, gt_frames, tcfg, dev, progress))
            row["seconds"] = round(time.perf_counter() - t0, 2)
            state.history.append(row)
            is_best = row["val_mAP"] is not None and (state.best_map is None or row["val_mAP"] > state.best_map)
            if is_best:
                state.best_map = row["val_mAP"]
            ckpt = checkpoint_dict(model, cfg, tcfg, optimizer, scheduler, state.epoch, state.history, state.best_map)
            if started_from is not None:
                ckpt["init_from"] = started_from
            if keep_epochs:
                ckpt["keep_epochs"] = True
            save_checkpoint(run_dir / "model.pth", ckpt)
            if keep_epochs:
                save_checkpoint(run_dir / f"epoch_{state.epoch:03d}.pth",
                                {"model": ckpt["model"], "config": ckpt["config"], "epoch": state.epoch})
            if is_best:
                save_checkpoint(run_dir / "best.pth", ckpt)
            write_log(run_dir, state.history)
            plot_losses(state.history, run_dir / "loss.png")
        else:
            state.history.append(row)
        _barrier(world)
    return model


# ---------------------------------------------------------------- CLI


def _train_overrides(args) -> dict:
    d = {k: getattr(args, k) for k in ("epochs", "batch_size", "lr", "schedule", "workers", "eval_every",
                                         "max_frames", "use_velodyne", "seed") if getattr(args, k) is not None}
    if args.no_augment:
        d["augment"] = None
    return d


def configs_from_args(args) -> tuple[ModelConfig, TrainConfig, dict | None, InitWeights | None]:
    """(model config, train config, checkpoint to resume or None, weights to start from or None)
    from the command line."""
    run_dir: Path = args.out

    def model_config(base: ModelConfig) -> ModelConfig:
        cfg = load_config(args.config) if args.config else base
        if args.set:
            cfg = with_overrides(cfg, args.set)
        if args.variant:
            cfg = with_overrides(cfg, [f"network.variant={args.variant}"])
        return cfg

    overrides = _train_overrides(args)
    init_from = getattr(args, "init_from", None)
    if args.resume and init_from is not None:
        raise AgoppError("--resume continues RUN/model.pth; --init-from starts a new run: pass one of them")
    partial = getattr(args, "init_partial", False)
    if partial and init_from is None:
        raise AgoppError("--init-partial goes with --init-from PTH")
    if args.resume:
        ckpt = read_checkpoint(run_dir / "model.pth")
        saved_cfg = ModelConfig.from_dict(ckpt["config"], f"{run_dir / 'model.pth'} config")
        # model flags on a resume may only restate the checkpoint's config
        require_same_config(saved_cfg, model_config(saved_cfg), str(run_dir / "model.pth"), "the command line")
        saved = TrainConfig.from_dict(ckpt["train"], f"{run_dir / 'model.pth'} train")
        d = apply_train_sets(saved.to_dict(), args.train_set)
        d.update(overrides)
        tcfg = TrainConfig.from_dict(d, "the command line")
        for k, v in saved.to_dict().items():
            if tcfg.to_dict()[k] != v and k not in RESUMABLE_CHANGES:
                raise ConfigMismatch(f"{run_dir / 'model.pth'} was trained with {k}={v}, the command line asks "
                                     f"for {tcfg.to_dict()[k]}; a resumed run keeps its training settings")
        return saved_cfg, tcfg, ckpt, None
    if (run_dir / "model.pth").exists():
        raise AgoppError(f"{run_dir / 'model.pth'} exists: pass --resume to continue it, or choose another --out")
    d = apply_train_sets(TrainConfig().to_dict(), args.train_set)
    d.update(overrides)
    tcfg = TrainConfig.from_dict(d, "the command line")
    if init_from is not None:
        cfg, weights = read_init_weights(init_from, model_config, partial)
        if partial:
            print(f"--init-partial: loaded {len(weights.state_dict)} tensors of {init_from}; left initialised "
                  f"{len(weights.skipped)}: {', '.join(weights.skipped) or 'none'}", file=sys.stderr)
            if weights.widened:
                print(f"--init-partial: the head's output convs widened to {cfg.n_anchors_per_cell} anchors per "
                      "cell, each a copy of its class's nearest source anchor that decodes to the same box",
                      file=sys.stderr)
        return cfg, tcfg, None, weights
    return model_config(ModelConfig()), tcfg, None, None


def main(argv: list[str] | None = None) -> int:
    """agopp-train in-process (and under torchrun); the installed command is trainer/cli.py's,
    which parses before torch is imported."""
    return run_parsed(train_parser().parse_args(argv))


def run_parsed(args) -> int:
    try:
        check_train_options(args)
        if args.device == "cuda" and not torch.cuda.is_available():
            raise AgoppError("--device cuda: no CUDA device is available to torch")
        cfg, tcfg, ckpt, init_weights = configs_from_args(args)
        if ckpt is not None and ckpt["epoch"] >= tcfg.epochs:
            print(f"{args.out / 'model.pth'} already completed {ckpt['epoch']} of {tcfg.epochs} epochs", file=sys.stderr)
            return 0
        try:
            args.out.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            # e.g. a dangling symlink, or a file where the run folder should be
            raise AgoppError(f"{args.out}: cannot create the run folder: {e.strerror}") from None
        run_training(args.data, args.out, cfg, tcfg, resume_from=ckpt, init_from=init_weights, device=args.device,
                     progress=not args.no_progress, keep_epochs=args.keep_epochs)
    except KeyboardInterrupt:
        print(f"\ninterrupted: {args.out / 'model.pth'} holds the last completed epoch; --resume continues it",
              file=sys.stderr)
        return 130
    except AgoppError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    finally:
        if dist.is_available() and dist.is_initialized():
            dist.destroy_process_group()
    return 0


if __name__ == "__main__":
    sys.exit(main())
