"""Where a model's files are, and the post-processing the CLIs build once from their switches."""

import dataclasses

import pytest

from agopp.runtime.config import PostprocessConfig
from agopp.runtime.config_plain import apply_assignments
from agopp.runtime.post_switches import post_from_flags
from agopp.runtime.errors import AgoppError
from agopp.runtime.model_files import default_precision, model_files


def test_int8_takes_pfn_onnx_when_the_directory_has_no_int8_pfn(tmp_path):
    for name in ("pfn.onnx", "backbone_head.onnx"):
        (tmp_path / name).write_bytes(b"x")
    assert default_precision(tmp_path) == "fp32"
    (tmp_path / "backbone_head.int8.onnx").write_bytes(b"x")
    assert model_files(tmp_path, "int8") == (tmp_path / "pfn.onnx", tmp_path / "backbone_head.int8.onnx")
    assert default_precision(tmp_path) == "int8"
    (tmp_path / "pfn.int8.onnx").write_bytes(b"x")
    assert model_files(tmp_path, "int8") == (tmp_path / "pfn.int8.onnx", tmp_path / "backbone_head.int8.onnx")
    assert model_files(tmp_path, "fp32") == (tmp_path / "pfn.onnx", tmp_path / "backbone_head.onnx")
    with pytest.raises(AgoppError, match="precision must be one of"):
        model_files(tmp_path, "fp16")


def test_post_from_flags_changes_only_what_a_switch_names():
    post = PostprocessConfig(score_threshold=0.3, box_fusion=True, mirror_pass=True, pothole_heights_from_points=True)
    assert post_from_flags(post) == post
    assert post_from_flags(post, score_threshold=0.1, raw_heights=True, no_box_fusion=True, mirror_pass=False) == \
        dataclasses.replace(post, score_threshold=0.1, pothole_heights_from_points=False, box_fusion=False,
                            mirror_pass=False)
    assert post_from_flags(post, mirror_pass=None).mirror_pass is True


def test_one_assignment_parser_words_each_flag():
    d = {"epochs": 3, "augment": {"flip": True}}
    assert apply_assignments(d, ["epochs=5", "augment.flip=false"], "--train-set", "training", "field=value") == \
        {"epochs": 5, "augment": {"flip": False}}
    with pytest.raises(AgoppError, match=r"--train-set 'epochs': expected field=value"):
        apply_assignments(d, ["epochs"], "--train-set", "training", "field=value")
    with pytest.raises(AgoppError, match=r"--set 'epochs.x=1': no config section 'epochs'"):
        apply_assignments(d, ["epochs.x=1"])
    with pytest.raises(AgoppError, match=r"--set 'nope=1': no config field 'nope'"):
        apply_assignments(d, ["nope=1"])
