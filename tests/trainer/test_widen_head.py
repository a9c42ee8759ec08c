"""The widened head decodes, per new anchor, exactly the boxes its source anchor decodes, with
the same class and direction logits (checked through the runtime's own box coder)."""

import dataclasses
import math

import numpy as np
import pytest
import torch

from agopp.runtime.config import AnchorSpec, ModelConfig
from agopp.runtime.geometry.anchors import anchor_grid, decode_boxes
from agopp.trainer.model import AgoPointPillars
from agopp.trainer.widen_head import HEAD_CONVS, head_anchors_differ, source_anchor_of, per_anchor_boxes, widen_head


def small_config(anchors) -> ModelConfig:
    cfg = ModelConfig()
    grid = dataclasses.replace(cfg.grid, x_range_m=(0.0, 2.56), y_range_m=(-1.28, 1.28))
    return dataclasses.replace(cfg, grid=grid, anchors=tuple(anchors))


SOURCE_ANCHORS = (
    AnchorSpec("Pothole", (0.57, 0.44, 0.17), -0.05, (0.0, math.pi / 2), 0.5, 0.35),
    AnchorSpec("Tree", (1.3, 1.0, 2.55), 1.27, (0.0, math.pi / 2), 0.5, 0.35),
)
TARGET_ANCHORS = (
    AnchorSpec("Pothole", (0.38, 0.27, 0.135), -0.043, (0.0, math.pi / 2), 0.5, 0.35),
    AnchorSpec("Pothole", (0.93, 0.59, 0.23), -0.059, (0.0, math.pi / 2), 0.5, 0.35),
    AnchorSpec("Tree", (0.21, 0.21, 1.55), 0.8, (0.0, math.pi / 2), 0.5, 0.35),
    AnchorSpec("Tree", (0.82, 0.72, 2.52), 1.28, (0.0, math.pi / 2), 0.5, 0.35),
    AnchorSpec("Tree", (1.54, 1.16, 2.67), 1.36, (0.0,), 0.5, 0.35),
)


def head_outputs(model: AgoPointPillars, pseudo: torch.Tensor, cfg: ModelConfig):
    """(cls (fy, fx, A, C), boxes (fy, fx, A, 7) decoded, dir (fy, fx, A, 2)) of one frame."""
    with torch.no_grad():
        cls, box, dirs = model.backbone_head(pseudo)
    A, C = cfg.n_anchors_per_cell, len(cfg.classes)
    fy, fx = cls.shape[2:]
    cls = cls[0].permute(1, 2, 0).reshape(fy, fx, A, C).double().numpy()
    box = box[0].permute(1, 2, 0).reshape(fy, fx, A, 7).double().numpy()
    dirs = dirs[0].permute(1, 2, 0).reshape(fy, fx, A, 2).double().numpy()
    anchors = anchor_grid(cfg)
    boxes = decode_boxes(box.reshape(-1, 7), anchors.reshape(-1, 7).astype(np.float64)).reshape(fy, fx, A, 7)
    return cls, boxes.astype(np.float64), dirs


def test_widened_anchors_decode_to_their_source_anchors_boxes():
    torch.manual_seed(3)
    src_cfg, dst_cfg = small_config(SOURCE_ANCHORS), small_config(TARGET_ANCHORS)
    src = AgoPointPillars(src_cfg).eval()
    for p in src.backbone_head.parameters():  # a trained-looking head: residuals far from zero
        p.data.normal_(0.0, 0.05)
    dst = AgoPointPillars(dst_cfg).eval()
    state = dst.state_dict()
    state.update({k: v for k, v in src.state_dict().items() if k.split(".")[-2] not in HEAD_CONVS})
    state.update(widen_head(src.state_dict(), src_cfg, dst_cfg))
    dst.load_state_dict(state, strict=True)

    pseudo = torch.randn(1, src_cfg.network.pfn_channels, *src_cfg.grid.shape)
    s_cls, s_box, s_dir = head_outputs(src, pseudo, src_cfg)
    d_cls, d_box, d_dir = head_outputs(dst, pseudo, dst_cfg)
    # the expected source of each target anchor, written out: class, yaw, then nearest size
    expected_source = [0, 1, 0, 1, 2, 3, 2, 3, 2]
    assert [source_anchor_of(per_anchor_boxes(src_cfg), r) for r in per_anchor_boxes(dst_cfg)] == expected_source
    for t, s in enumerate(expected_source):
        np.testing.assert_allclose(d_cls[:, :, t], s_cls[:, :, s], atol=1e-5)
        np.testing.assert_allclose(d_dir[:, :, t], s_dir[:, :, s], atol=1e-5)
        np.testing.assert_allclose(d_box[:, :, t], s_box[:, :, s], rtol=1e-4, atol=1e-4)
    # and the new anchors' boxes are not trivially the anchors themselves
    assert np.abs(d_box[:, :, 4, 3] - 0.21).max() > 0.1


def test_same_anchors_do_not_differ_and_other_classes_are_refused():
    cfg = small_config(SOURCE_ANCHORS)
    assert not head_anchors_differ(cfg, cfg)
    assert head_anchors_differ(cfg, small_config(TARGET_ANCHORS))
    other = dataclasses.replace(cfg, classes=("Tree", "Pothole"))
    with pytest.raises(ValueError, match="classes differ"):
        widen_head(AgoPointPillars(cfg).state_dict(), cfg, other)
