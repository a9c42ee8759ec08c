"""Shapes of every variant, ECA's kernel size, the PFN's masking, forward + backward."""

import dataclasses
import math

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from agopp.runtime.config import PILLAR_VARIANTS, ModelConfig, NetworkConfig, eca_kernel_size  # noqa: E402
from agopp.runtime.pipeline.pillars import PillarBuffers, pillarize, scatter  # noqa: E402
from agopp.trainer.model import (  # noqa: E402
    ECA,
    EUCB,
    AgoPointPillars,
    BackboneHead,
    PillarNet,
    backbone_head_macs,
    deconv_up,
    scatter_to_pseudo_image,
)


@dataclasses.dataclass
class FakeBatch:
    features: torch.Tensor
    n_points: torch.Tensor
    cells: torch.Tensor
    batch_index: torch.Tensor
    batch_size: int


def make_batch(cfg, seed=0, n_frames=2):
    rng = np.random.default_rng(seed)
    g = cfg.grid
    buf = PillarBuffers.allocate(g, cfg.network.n_point_features)
    parts = []
    for b in range(n_frames):
        pts = np.column_stack([rng.uniform(g.x_range_m[0], g.x_range_m[1], 2000), rng.uniform(*g.y_range_m, 2000),
                               rng.uniform(-0.2, 1.0, 2000), rng.uniform(0, 1, 2000)]).astype(np.float32)
        pil = pillarize(pts, g, buf, cfg.network.use_pillar_z_offset)
        parts.append((pil.features.copy(), pil.cells.copy(), pil.n_points.copy(), np.full(pil.n_pillars, b)))
    cat = [np.concatenate(x) for x in zip(*parts)]
    return FakeBatch(torch.from_numpy(cat[0]), torch.from_numpy(cat[2]), torch.from_numpy(cat[1]),
                     torch.from_numpy(cat[3]), n_frames)


@pytest.mark.parametrize("variant", PILLAR_VARIANTS)
def test_every_variant_forward_backward(variant, tiny_config):
    cfg = dataclasses.replace(tiny_config, network=dataclasses.replace(tiny_config.network, variant=variant))
    torch.manual_seed(0)
    model = AgoPointPillars(cfg).train()
    assert isinstance(model.backbone_head.eca, ECA) == (variant in ("pointpillars+eca", "ago"))
    assert isinstance(model.backbone_head.ups[1], EUCB) == (variant in ("pointpillars+eucb", "ago"))
    maps = model(make_batch(cfg))
    fy, fx = cfg.feature_shape
    A, C = cfg.n_anchors_per_cell, len(cfg.classes)
    assert maps.cls.shape == (2, A * C, fy, fx)
    assert maps.box.shape == (2, A * 7, fy, fx)
    assert maps.dir.shape == (2, A * 2, fy, fx)
    (maps.cls.sum() + maps.box.square().sum() + maps.dir.sum()).backward()
    for name, p in model.named_parameters():
        assert p.grad is not None and torch.isfinite(p.grad).all(), name
    assert model.pillar_net.linear.weight.grad.abs().sum() > 0


def test_default_config_head_shapes_and_macs():
    cfg = ModelConfig()
    head = BackboneHead(cfg).eval()
    ny, nx = cfg.grid.shape
    with torch.no_grad():
        cls, box, dirs = head(torch.zeros(1, 64, ny, nx))
    assert cls.shape == (1, 8, 60, 40) and box.shape == (1, 28, 60, 40) and dirs.shape == (1, 8, 60, 40)
    # block 1 alone: 4 convs 64->64 3x3 on 60x40 = 4 * 60*40*64*64*9 MACs
    assert backbone_head_macs(cfg) > 4 * 60 * 40 * 64 * 64 * 9


@pytest.mark.parametrize("C, gamma, b, k", [(64, 1.0, 2.0, 9), (64, 2.0, 1.0, 3), (256, 2.0, 1.0, 5)])
def test_eca_kernel_from_gamma_and_b(C, gamma, b, k):
    net = NetworkConfig(pfn_channels=C, eca_k=None, eca_gamma=gamma, eca_b=b)
    cfg = ModelConfig(network=net)
    assert eca_kernel_size(C, gamma, b) == k
    assert BackboneHead(cfg).eca.conv.kernel_size == (k,)


def test_eca_explicit_k_is_5_and_scales_channels():
    head = BackboneHead(ModelConfig())
    conv = head.eca.conv
    assert conv.kernel_size == (5,) and conv.padding == (2,) and conv.bias is None
    eca = ECA(3)
    with torch.no_grad():
        eca.conv.weight[:] = torch.tensor([[[0.0, 1.0, 0.0]]])  # identity over channels
    x = torch.randn(2, 6, 4, 5)
    want = x * torch.sigmoid(x.mean(dim=(2, 3)))[:, :, None, None]
    torch.testing.assert_close(eca(x), want)


@pytest.mark.parametrize("stride", [1, 2, 4])
def test_eucb_and_deconv_shapes(stride):
    x = torch.randn(2, 16, 5, 7)
    assert EUCB(16, 8, stride)(x).shape == (2, 8, 5 * stride, 7 * stride)
    assert deconv_up(16, 8, stride)(x).shape == (2, 8, 5 * stride, 7 * stride)
    m = EUCB(16, 8, stride)
    assert m.depthwise.groups == 16 and m.depthwise.kernel_size == (3, 3)


def test_pfn_ignores_padded_slots():
    torch.manual_seed(0)
    pfn = PillarNet(10, 8)
    features = torch.randn(5, 4, 10)
    n_points = torch.tensor([1, 2, 4, 3, 2], dtype=torch.int32)
    garbage = features.clone()
    for p, n in enumerate(n_points):
        garbage[p, n:] = 100.0
    for mode in (pfn.train, pfn.eval):
        mode()
        torch.manual_seed(1)
        a = pfn(features, n_points)
        b = pfn(garbage, n_points)
        torch.testing.assert_close(a, b)
    # eval: per pillar, the max over real points of relu(bn(linear(x)))
    pfn.eval()
    with torch.no_grad():
        y = torch.relu(pfn.norm(pfn.linear(features[2])))
        torch.testing.assert_close(pfn(features, n_points)[2], y.max(dim=0).values)


def test_torch_scatter_equals_runtime_scatter(tiny_config):
    batch = make_batch(tiny_config, n_frames=2)
    vectors = torch.randn(len(batch.cells), 6)
    ny, nx = tiny_config.grid.shape
    got = scatter_to_pseudo_image(vectors, batch.cells, batch.batch_index, 2, ny, nx)
    for b in range(2):
        sel = (batch.batch_index == b).numpy()
        out = np.zeros((1, 6, ny, nx), np.float32)
        scatter(vectors.numpy()[sel], batch.cells.numpy()[sel].astype(np.int32), tiny_config.grid, out)
        np.testing.assert_array_equal(got[b].numpy(), out[0])


def test_cls_bias_starts_at_the_prior(tiny_config):
    head = BackboneHead(tiny_config)
    assert torch.sigmoid(head.conv_cls.bias).allclose(torch.tensor(0.01))
    assert math.isclose(float(head.conv_box.bias.detach().abs().max()), 0.0)


def test_submodules_export_to_onnx_as_they_are(tiny_config):
    """No graph surgery: both submodules export with P the only dynamic axis of pillar_net."""
    pytest.importorskip("onnx")
    ort = pytest.importorskip("onnxruntime")
    import io
    import warnings

    model = AgoPointPillars(tiny_config).eval()
    batch = make_batch(tiny_config, n_frames=1)
    buf = io.BytesIO()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        torch.onnx.export(model.pillar_net, (batch.features[:40], batch.n_points[:40]), buf,
                          input_names=["features", "n_points"], output_names=["vectors"],
                          dynamic_axes={"features": {0: "P"}, "n_points": {0: "P"}, "vectors": {0: "P"}}, dynamo=False)
    sess = ort.InferenceSession(buf.getvalue())
    got = sess.run(None, {"features": batch.features.numpy(), "n_points": batch.n_points.numpy()})[0]
    with torch.no_grad():
        want = model.pillar_net(batch.features, batch.n_points).numpy()
    np.testing.assert_allclose(got, want, atol=1e-5)
    ny, nx = tiny_config.grid.shape
    x = torch.randn(1, tiny_config.network.pfn_channels, ny, nx)
    buf = io.BytesIO()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        torch.onnx.export(model.backbone_head, (x,), buf, input_names=["pseudo_image"],
                          output_names=["cls", "box", "dir"], dynamo=False)
    got = ort.InferenceSession(buf.getvalue()).run(None, {"pseudo_image": x.numpy()})
    with torch.no_grad():
        want = model.backbone_head(x)
    for g, w in zip(got, want):
        np.testing.assert_allclose(g, w.numpy(), atol=1e-4)
