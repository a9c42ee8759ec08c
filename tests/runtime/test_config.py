"""The one model description: strict round trip, overrides, mismatches named."""

import json

import pytest

from agopp.runtime.config import (
    ModelConfig,
    eca_kernel_size,
    require_same_config,
    with_overrides,
)
from agopp.runtime.errors import AgoppError, ConfigMismatch


def test_round_trip():
    cfg = ModelConfig().validate()
    again = ModelConfig.from_json(json.dumps(cfg.to_dict()))
    assert again == cfg


def test_derived_shapes():
    cfg = ModelConfig()
    ny, nx = cfg.grid.shape
    assert (ny, nx) == (round(9.6 / 0.08), round(6.4 / 0.08))
    assert cfg.n_anchors_per_cell == 4  # two classes at two yaws
    assert cfg.feature_shape == (ny // 2, nx // 2)


def test_unknown_and_missing_keys_refused():
    d = ModelConfig().to_dict()
    d["grid"]["pilar_size_m"] = 0.05
    with pytest.raises(AgoppError, match="unknown key.*pilar_size_m"):
        ModelConfig.from_dict(d)
    d = ModelConfig().to_dict()
    del d["post"]["nms_iou"]
    with pytest.raises(AgoppError, match="missing key.*nms_iou"):
        ModelConfig.from_dict(d)
    d = ModelConfig().to_dict()
    d["grid"]["max_pillars"] = "many"
    with pytest.raises(AgoppError, match="grid.max_pillars: expected an integer"):
        ModelConfig.from_dict(d)


def test_a_format_1_file_without_later_fields_takes_their_defaults():
    d = ModelConfig().to_dict()
    del d["network"]["use_intensity"]  # written before the field existed
    assert ModelConfig.from_dict(d).network.use_intensity is True
    off = with_overrides(ModelConfig(), ["network.use_intensity=false"])
    assert ModelConfig.from_json(off.to_json()).network.use_intensity is False
    with pytest.raises(ConfigMismatch, match="network.use_intensity=True, .* has False"):
        require_same_config(ModelConfig(), off, "a", "b")
    del d["network"]["use_pillar_z_offset"]  # only the listed late fields may be absent
    with pytest.raises(AgoppError, match="missing key.*use_pillar_z_offset"):
        ModelConfig.from_dict(d)


def test_overrides():
    cfg = with_overrides(ModelConfig(), ["grid.pillar_size_m=0.04", "network.variant=pointpillars"])
    assert cfg.grid.pillar_size_m == 0.04 and cfg.network.variant == "pointpillars"
    assert cfg.grid.shape == (240, 160)
    with pytest.raises(AgoppError, match="no config field"):
        with_overrides(ModelConfig(), ["grid.size=1"])
    with pytest.raises(AgoppError, match="variant must be one of"):
        with_overrides(ModelConfig(), ["network.variant=resnet"])
    with pytest.raises(AgoppError, match="not a whole number of pillars"):
        with_overrides(ModelConfig(), ["grid.pillar_size_m=0.07"])


def test_mismatch_names_field_and_both_values():
    a = ModelConfig()
    b = with_overrides(a, ["grid.pillar_size_m=0.04"])
    with pytest.raises(ConfigMismatch, match=r"backbone_head.onnx has grid.pillar_size_m=0.08, pfn.onnx has 0.04"):
        require_same_config(a, b, "backbone_head.onnx", "pfn.onnx")
    require_same_config(a, ModelConfig(), "x", "y")


@pytest.mark.parametrize("C, gamma, b, k", [(64, 1, 2, 9), (64, 2, 1, 3), (256, 2, 1, 5), (128, 2, 1, 5), (512, 2, 1, 5)])
def test_eca_kernel_size(C, gamma, b, k):
    assert eca_kernel_size(C, gamma, b) == k


def test_eca_k_explicit_default_is_5():
    assert ModelConfig().network.eca_kernel_size == 5
    cfg = with_overrides(ModelConfig(), ["network.eca_k=null"])
    assert cfg.network.eca_kernel_size == 9


def test_pixel_stride_travels_with_the_config_and_is_checked():
    cfg = with_overrides(ModelConfig(), ["grid.pixel_stride=3"])
    assert cfg.grid.pixel_stride == 3
    assert ModelConfig.from_json(cfg.to_json()).grid.pixel_stride == 3
    with pytest.raises(AgoppError, match="grid.pixel_stride must be >= 1"):
        with_overrides(ModelConfig(), ["grid.pixel_stride=0"])
    # the default capacity holds a whole 848x480 frame at the default stride
    g = ModelConfig().grid
    assert -(-480 // g.pixel_stride) * -(-848 // g.pixel_stride) <= g.max_points
