"""The network of a config's variant: the one place that maps network.variant to a model class.

    pointpillars, pointpillars+eca, pointpillars+eucb, ago   AgoPointPillars (trainer/model.py)
    second                                                   Second (trainer/voxel_model.py)
    voxelnet                                                 VoxelNet (trainer/voxel_model.py)

Every model's forward takes a trainer/data.py Batch and returns HeadMaps.
"""

from __future__ import annotations

from torch import nn

from agopp.runtime.config import ModelConfig

from .model import AgoPointPillars
from .voxel_model import Second, VoxelNet


def build_model(cfg: ModelConfig) -> nn.Module:
    """A freshly initialised model of cfg.network.variant."""
    if cfg.network.variant == "second":
        return Second(cfg)
    if cfg.network.variant == "voxelnet":
        return VoxelNet(cfg)
    return AgoPointPillars(cfg)
