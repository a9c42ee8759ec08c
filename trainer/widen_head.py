"""Widen a trained head to more anchors without forgetting what it learned.

A model trained with one anchor size per class, warm-started into a config with several sizes
per class (`agopp-dataset anchors --per-class N`, `agopp-train --init-partial`), would otherwise
start its head's output convs from scratch: the backbone is kept, but the model forgets every
box it could draw and has to relearn them all. Instead each new anchor starts as a copy of the
source anchor of its class nearest in size, with its box residual channels rescaled so that it
decodes to exactly the box the source anchor decodes to (runtime/geometry/anchors.py's coder):

    dx, dy:  x = r * da_s + xa        -> r' = r * da_s / da_t       (weight and bias scaled)
    dz:      z = r * ha_s + za_s      -> r' = (r * ha_s + za_s - za_t) / ha_t
    dw..dh:  w = exp(r) * wa_s        -> r' = r + log(wa_s / wa_t)   (bias shifted)
    dtheta:  t = r + ta_s             -> r' = r + ta_s - ta_t        (bias shifted)

and the class and direction logits copied. The widened model therefore gives the source
model's detections (each box once per copy, merged by NMS), and training then specializes the
copies to their own sizes. Anchors sit at the cell centre for every spec (anchor_grid), so x
and y need no shift.
"""

from __future__ import annotations

import math

import numpy as np
import torch

from agopp.runtime.config import ModelConfig
from agopp.runtime.geometry.anchors import BOX_CODE_SIZE, N_DIR_BINS

HEAD_PREFIX = "backbone_head."
HEAD_CONVS = ("conv_cls", "conv_box", "conv_dir")


def per_anchor_boxes(cfg: ModelConfig) -> np.ndarray:
    """(A, 8) float64, one row per anchor of a cell in the head's order: class index, spec
    index, yaw, za, wa, la, ha and the diagonal da = hypot(wa, la)."""
    rows = []
    for s, spec in enumerate(cfg.anchors):
        w, l, h = spec.size_m
        for yaw in spec.yaws_rad:
            rows.append((cfg.classes.index(spec.class_name), s, yaw, spec.center_z_m, w, l, h, math.hypot(w, l)))
    return np.array(rows, np.float64)


def source_anchor_of(source: np.ndarray, target_row: np.ndarray) -> int:
    """Index of the source anchor a target anchor starts from: the same class, the nearest
    yaw, then the nearest size (sum of |log| size ratios)."""
    same = np.flatnonzero(source[:, 0] == target_row[0])
    if len(same) == 0:
        raise ValueError(f"the source head has no anchor of class index {int(target_row[0])}")
    yaw_gap = np.abs(np.angle(np.exp(1j * (source[same, 2] - target_row[2]))))
    size_gap = np.abs(np.log(source[same, 4:7] / target_row[4:7])).sum(axis=1)
    order = np.lexsort((size_gap, np.round(yaw_gap, 6)))
    return int(same[order[0]])


def widen_head(source_state: dict, source_cfg: ModelConfig, target_cfg: ModelConfig) -> dict:
    """{name: tensor} for the head's output convs (weight and bias of conv_cls, conv_box,
    conv_dir) of target_cfg's anchors, built from source_state's head of source_cfg's anchors
    (module docstring). The classes must be the same, in the same order."""
    if tuple(source_cfg.classes) != tuple(target_cfg.classes):
        raise ValueError(f"the classes differ: {source_cfg.classes} -> {target_cfg.classes}")
    src, dst = per_anchor_boxes(source_cfg), per_anchor_boxes(target_cfg)
    C = len(target_cfg.classes)
    weight = {name: source_state[f"{HEAD_PREFIX}{name}.weight"].detach().double() for name in HEAD_CONVS}
    bias = {name: source_state[f"{HEAD_PREFIX}{name}.bias"].detach().double() for name in HEAD_CONVS}
    per = {"conv_cls": C, "conv_box": BOX_CODE_SIZE, "conv_dir": N_DIR_BINS}
    out_w = {n: [] for n in HEAD_CONVS}
    out_b = {n: [] for n in HEAD_CONVS}
    for t_row in dst:
        s = source_anchor_of(src, t_row)
        s_row = src[s]
        for name in HEAD_CONVS:
            k = per[name]
            w = weight[name][s * k:(s + 1) * k].clone()
            b = bias[name][s * k:(s + 1) * k].clone()
            if name == "conv_box":
                scale_xy = s_row[7] / t_row[7]
                w[0:2] *= scale_xy
                b[0:2] *= scale_xy
                scale_z = s_row[6] / t_row[6]
                w[2] *= scale_z
                b[2] = (b[2] * s_row[6] + s_row[3] - t_row[3]) / t_row[6]
                b[3:6] += torch.from_numpy(np.log(s_row[4:7] / t_row[4:7]))
                b[6] += s_row[2] - t_row[2]
            out_w[name].append(w)
            out_b[name].append(b)
    dtype = source_state[f"{HEAD_PREFIX}conv_cls.weight"].dtype
    result = {}
    for name in HEAD_CONVS:
        result[f"{HEAD_PREFIX}{name}.weight"] = torch.cat(out_w[name]).to(dtype)
        result[f"{HEAD_PREFIX}{name}.bias"] = torch.cat(out_b[name]).to(dtype)
    return result


def head_anchors_differ(source_cfg: ModelConfig, target_cfg: ModelConfig) -> bool:
    """True when the two configs' anchors (sizes, heights or yaws) are not the same."""
    return per_anchor_boxes(source_cfg).shape != per_anchor_boxes(target_cfg).shape or \
        not np.array_equal(per_anchor_boxes(source_cfg), per_anchor_boxes(target_cfg))


def widened_head_state(state: dict, source_cfg: ModelConfig, target_cfg: ModelConfig) -> tuple[dict, tuple[str, ...]]:
    """(state with its head's output convs widened to target_cfg's anchors, the names widened)
    when the two configs' anchors alone differ (the same classes); else (state, ())."""
    if not head_anchors_differ(source_cfg, target_cfg) or tuple(source_cfg.classes) != tuple(target_cfg.classes):
        return state, ()
    head = widen_head(state, source_cfg, target_cfg)
    return {**state, **head}, tuple(head)
