"""int8 static quantization: calibrated on real frames, metadata kept, outputs close to fp32."""

import numpy as np
import pytest

pytest.importorskip("torch")

from agopp.export.onnx import export_fp32  # noqa: E402
from agopp.export.quantize import quantize_model_dir  # noqa: E402
from agopp.runtime.formats.kitti import Calib, write_calib, write_depth_png, write_imageset  # noqa: E402
from agopp.runtime.pipeline.detector import Detector, synthetic_ground_frame  # noqa: E402
from agopp.runtime.pipeline.sessions import ModelSessions  # noqa: E402

from tiny_models import spread_model  # noqa: E402


def ground_dataset(root, n=4):
    frame = synthetic_ground_frame(96, 64)
    ids = [f"{i:06d}" for i in range(n)]
    rng = np.random.default_rng(0)
    for i in ids:
        noisy = np.where(frame.depth > 0, frame.depth + rng.integers(-30, 30, frame.depth.shape), 0).astype(np.uint16)
        write_depth_png(root / "training" / "depth" / f"{i}.png", noisy)
        write_calib(root / "training" / "calib" / f"{i}.txt", Calib(frame.intrinsics, frame.mount, frame.depth_scale))
    write_imageset(root, "train", ids)
    return frame


@pytest.mark.parametrize("activations, quantize_pfn", [("u8", False), ("s8", True)])
def test_int8_model_runs_close_to_fp32(tmp_path, tiny_config, activations, quantize_pfn):
    frame = ground_dataset(tmp_path / "data")
    model = spread_model(tiny_config)
    out = tmp_path / "model"
    export_fp32(model, tiny_config, out)
    quantize_model_dir(out, tiny_config, tmp_path / "data", "train", 4, activations, quantize_pfn)
    s8 = ModelSessions.open(out, "int8")
    assert s8.config == tiny_config
    # the fp32 PFN serves int8 too (no byte copy of it) unless the PFN itself is quantized
    assert sorted(p.name for p in out.iterdir()) == ["backbone_head.int8.onnx", "backbone_head.onnx", "model.json"] \
        + (["pfn.int8.onnx"] if quantize_pfn else []) + ["pfn.onnx"]
    fp32, int8 = Detector(out, "fp32"), Detector(out, "int8")
    pillars = fp32.pillars_of(fp32.points_of(frame))
    v32 = fp32.pillar_vectors(pillars)
    v8 = int8.pillar_vectors(pillars)
    assert np.abs(v8 - v32).max() < 0.05 * np.abs(v32).max()
    pseudo = fp32.pseudo_image(v32, pillars.cells).copy()
    cls32 = fp32.head_maps(pseudo).cls
    cls8 = int8.head_maps(pseudo).cls
    assert np.abs(cls8 - cls32).max() < 0.1 * np.abs(cls32).max()
    assert np.corrcoef(cls8.ravel(), cls32.ravel())[0, 1] > 0.99
    assert len(int8.detect(frame)) > 0
    # the quantized graph keeps the exported batch axis: a batch of two is the two images' calls
    assert s8.max_batch == 2
    pair = np.concatenate([pseudo, pseudo[:, :, ::-1, :]])
    both = s8.run_backbone_head(pair)
    for b in range(2):
        for g, w in zip(both, s8.run_backbone_head(pair[b:b + 1].copy())):
            np.testing.assert_allclose(g[b:b + 1], w, rtol=0, atol=1e-5)


def test_reexport_without_quantize_pfn_drops_the_old_int8_pfn(tmp_path, tiny_config):
    """A pfn.int8.onnx left by an earlier --quantize-pfn export into the same folder would pair the
    old PFN with the new backbone; exported again without the flag, int8 runs pfn.onnx."""
    from agopp.runtime.model_files import model_files

    ground_dataset(tmp_path / "data")
    out = tmp_path / "model"
    export_fp32(spread_model(tiny_config), tiny_config, out)
    pfn8, _ = quantize_model_dir(out, tiny_config, tmp_path / "data", "train", 4, quantize_pfn=True)
    assert pfn8 == out / "pfn.int8.onnx" and pfn8.is_file()
    pfn8, bh8 = quantize_model_dir(out, tiny_config, tmp_path / "data", "train", 4, quantize_pfn=False)
    assert not (out / "pfn.int8.onnx").exists()
    assert (pfn8, bh8) == model_files(out, "int8") == (out / "pfn.onnx", out / "backbone_head.int8.onnx")


@pytest.mark.parametrize("quantize_head", [False, True])
def test_head_output_convolutions_stay_fp32_unless_asked(tmp_path, tiny_config, quantize_head):
    import onnx

    ground_dataset(tmp_path / "data")
    out = tmp_path / "model"
    export_fp32(spread_model(tiny_config), tiny_config, out)
    quantize_model_dir(out, tiny_config, tmp_path / "data", "train", 4, quantize_head=quantize_head)
    graph = onnx.load(str(out / "backbone_head.int8.onnx")).graph
    made_by = {o: n for n in graph.node for o in n.output}
    initializers = {i.name for i in graph.initializer}

    def writer(tensor):  # the computing node behind a tensor, past any Q/DQ pair
        node = made_by[tensor]
        while node.op_type in ("QuantizeLinear", "DequantizeLinear"):
            node = made_by[node.input[0]]
        return node

    heads = [writer(o.name) for o in graph.output]
    assert sorted(n.op_type for n in heads) == ["Conv", "Conv", "Conv"]  # cls, box, dir
    for conv in heads:
        weight = conv.input[1]
        if quantize_head:
            assert made_by[weight].op_type == "DequantizeLinear"
        else:
            assert weight in initializers and weight not in made_by  # the fp32 weights themselves
    # the backbone's convolutions are quantized either way
    body = [n for n in graph.node if n.op_type == "Conv" and n not in heads]
    assert body and all(made_by[n.input[1]].op_type == "DequantizeLinear" for n in body)


@pytest.mark.parametrize("quantize_upsampling", [False, True])
def test_transposed_up_branches_stay_fp32_unless_asked(tmp_path, tiny_config, quantize_upsampling):
    """PointPillars' up branches (ConvTranspose + ReLU) and the Concat joining them: fp32 weights and
    float inputs by default (onnxruntime has no int8 ConvTranspose); Q/DQ around them when asked."""
    import dataclasses

    import onnx

    from agopp.export.quantize import upsampling_node_names

    cfg = dataclasses.replace(tiny_config, network=dataclasses.replace(tiny_config.network, variant="pointpillars"))
    ground_dataset(tmp_path / "data")
    out = tmp_path / "model"
    export_fp32(spread_model(cfg), cfg, out)
    fp32_graph = onnx.load(str(out / "backbone_head.onnx")).graph
    names = upsampling_node_names(out / "backbone_head.onnx")
    ops = sorted(n.op_type for n in fp32_graph.node if n.name in names)
    # two transposed branches (strides 2 and 4), each with its BN and ReLU, and the one Concat
    assert ops == ["BatchNormalization", "BatchNormalization", "Concat", "ConvTranspose", "ConvTranspose",
                   "Relu", "Relu"]
    quantize_model_dir(out, cfg, tmp_path / "data", "train", 4, quantize_upsampling=quantize_upsampling)
    graph = onnx.load(str(out / "backbone_head.int8.onnx")).graph
    made_by = {o: n for n in graph.node for o in n.output}
    initializers = {i.name for i in graph.initializer}
    deconvs = [n for n in graph.node if n.op_type == "ConvTranspose"]
    concat = [n for n in graph.node if n.op_type == "Concat"]
    assert len(deconvs) == 2 and len(concat) == 1
    for node in deconvs:
        weight = node.input[1]
        if quantize_upsampling:
            assert made_by[weight].op_type == "DequantizeLinear"
        else:
            assert weight in initializers and weight not in made_by
    # the Concat's inputs: dequantized int8 tensors when quantized; fp32 ReLU outputs of the transposed
    # branches (and one dequantized stride-1 branch, a quantized 1x1 conv) when not
    writers = sorted(made_by[i].op_type for i in concat[0].input)
    if quantize_upsampling:
        assert writers == ["DequantizeLinear"] * 3
    else:
        assert writers == ["DequantizeLinear", "Relu", "Relu"]
    # the down blocks are quantized either way
    body = [n for n in graph.node if n.op_type == "Conv" and n.name.startswith("/blocks")]
    assert body and all(made_by[n.input[1]].op_type == "DequantizeLinear" for n in body)
    # and the int8 graph still agrees with fp32 on the class map
    fp32, int8 = Detector(out, "fp32"), Detector(out, "int8")
    frame = synthetic_ground_frame(96, 64)
    pillars = fp32.pillars_of(fp32.points_of(frame))
    pseudo = fp32.pseudo_image(fp32.pillar_vectors(pillars), pillars.cells).copy()
    assert np.corrcoef(int8.head_maps(pseudo).cls.ravel(), fp32.head_maps(pseudo).cls.ravel())[0, 1] > 0.99


def test_upsampling_names_need_a_concat(tmp_path):
    import onnx
    from onnx import TensorProto, helper

    from agopp.export.quantize import upsampling_node_names
    from agopp.runtime.errors import AgoppError

    w = helper.make_tensor("w", TensorProto.FLOAT, [2, 2, 2, 2], [0.1] * 16)
    node = helper.make_node("ConvTranspose", ["x", "w"], ["y"], name="up", strides=[2, 2])
    graph = helper.make_graph([node], "g", [helper.make_tensor_value_info("x", TensorProto.FLOAT, [1, 2, 4, 4])],
                              [helper.make_tensor_value_info("y", TensorProto.FLOAT, [1, 2, 8, 8])], [w])
    path = tmp_path / "g.onnx"
    onnx.save(helper.make_model(graph), str(path))
    with pytest.raises(AgoppError, match="reach no Concat"):
        upsampling_node_names(path)
