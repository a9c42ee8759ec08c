"""SECOND and VoxelNet: the voxelizer against its numpy twin, every stage's shapes and values,
the sparse convolutions (forward and gradients) against dense Conv3d, the whole models forward
and backward, ONNX."""

import copy
import dataclasses
import io
import warnings

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from agopp.runtime.config import ModelConfig, VoxelConfig, with_overrides  # noqa: E402
from agopp.runtime.errors import AgoppError  # noqa: E402
from agopp.trainer.detectors import build_model  # noqa: E402
from agopp.trainer.model import BackboneHead  # noqa: E402
from agopp.trainer import sparse_conv  # noqa: E402
from agopp.trainer.sparse_conv import SparseConv3d, conv_rules, strided_output_coords  # noqa: E402
from agopp.trainer.voxel_model import (  # noqa: E402
    DenseMiddle,
    MeanVFE,
    StackedVFE,
    VFELayer,
    VoxelNet,
    dense_middle_macs,
    middle_depth,
    real_point_mask,
    scatter_conv3d,
    scatter_to_voxel_grid,
)
from agopp.trainer.voxels import VoxelBuffers, voxelize  # noqa: E402
from reference import voxels as reference  # noqa: E402

SMALL_VOXEL = ["network.voxel.vfe_channels=[8,16]", "network.voxel.middle_channels=[8,8,16]"]


def voxel_config(tiny_config, variant, **voxel):
    vox = dataclasses.replace(tiny_config.network.voxel, **voxel)
    net = dataclasses.replace(tiny_config.network, variant=variant, voxel=vox)
    return dataclasses.replace(tiny_config, network=net).validate()


def random_points(seed, grid, n=3000):
    rng = np.random.default_rng(seed)
    pts = np.column_stack([rng.uniform(grid.x_range_m[0] - 0.2, grid.x_range_m[1] + 0.2, n),
                           rng.uniform(grid.y_range_m[0] - 0.2, grid.y_range_m[1] + 0.2, n),
                           rng.uniform(grid.z_range_m[0] - 0.2, grid.z_range_m[0] + 1.0, n),
                           rng.uniform(0, 1, n)]).astype(np.float32)
    # a few cells with many points, so some voxels fill past T
    return np.concatenate([pts, np.repeat(pts[:5], 40, axis=0) + 0.001]).astype(np.float32)


def assert_matches_reference(got, points, grid, voxel):
    want = reference.voxelize(points, grid, voxel)
    np.testing.assert_array_equal(got.coords, want[1])
    np.testing.assert_array_equal(got.n_points, want[2])
    np.testing.assert_array_equal(got.points, want[0])
    assert (got.n_dropped_points, got.n_dropped_voxels, got.n_points_in_dropped_voxels,
            got.n_outside_points) == tuple(want[3:])


@pytest.mark.parametrize("seed", range(6))
def test_voxelize_matches_reference(seed, tiny_config):
    voxel = VoxelConfig(max_points_per_voxel=5, max_voxels=4000)
    grid = tiny_config.grid
    points = random_points(seed, grid)
    buffers = VoxelBuffers.allocate(grid, voxel)
    got = voxelize(points, grid, voxel, buffers)
    assert got.n_dropped_points > 0 and got.n_outside_points > 0
    assert_matches_reference(got, points, grid, voxel)
    # the same buffers for a smaller cloud: nothing of the first frame is left in them
    assert_matches_reference(voxelize(points[::7].copy(), grid, voxel, buffers), points[::7], grid, voxel)


def test_voxelize_edges_and_capacity(tiny_config):
    grid = tiny_config.grid  # x [0, 2.56), y [-1.28, 1.28), z [-0.5, 2.5); 0.08 x 0.08 x 0.2 voxels
    voxel = VoxelConfig(max_points_per_voxel=2, max_voxels=3)
    buffers = VoxelBuffers.allocate(grid, voxel)
    empty = voxelize(np.zeros((0, 4), np.float32), grid, voxel, buffers)
    assert empty.points.shape == (0, 2, 4) and empty.coords.shape == (0, 3) and empty.n_points.shape == (0,)
    pts = np.array([[0.0, -1.28, -0.5, 0.1],      # the low corner: cell (0, 0, 0)
                    [1.0, 0.0, 2.5, 0.2],         # z at its upper edge (exact in float32): outside
                    [2.5599, 1.2799, 2.4999, 0.3],  # just inside the upper corner: (14, 31, 31)
                    [0.01, -1.27, -0.45, 0.4],    # cell (0, 0, 0) again
                    [0.02, -1.26, -0.40, 0.5],    # a third point there: over T
                    [1.0, 0.0, 0.0, 0.6],         # a third voxel
                    [1.5, 0.0, 0.0, 0.7],         # a fourth: past max_voxels
                    [1.51, 0.01, 0.01, 0.8]],     # in the dropped cell
                   np.float32)
    got = voxelize(pts, grid, voxel, buffers)
    np.testing.assert_array_equal(got.coords, [[0, 0, 0], [14, 31, 31], [2, 16, 12]])
    np.testing.assert_array_equal(got.n_points, [2, 1, 1])
    np.testing.assert_array_equal(got.points[0], pts[[0, 3]])
    assert np.all(got.points[1, 1] == 0)
    assert (got.n_dropped_points, got.n_dropped_voxels, got.n_points_in_dropped_voxels, got.n_outside_points) == (1, 1, 2, 1)
    assert_matches_reference(got, pts, grid, voxel)
    with pytest.raises(ValueError, match="allocate them"):
        voxelize(pts, grid, VoxelConfig(max_points_per_voxel=3, max_voxels=3), buffers)


def test_voxel_config_validation(tiny_config):
    cfg = with_overrides(ModelConfig(), ["network.variant=second"])
    assert cfg.network.voxel.shape(cfg.grid) == (20, 120, 80) and cfg.grid.shape == (120, 80)
    with pytest.raises(AgoppError, match=r"x and y \(0.1, 0.1\) must equal grid.pillar_size_m 0.08"):
        with_overrides(cfg, ["network.voxel.size_m=[0.1,0.1,0.2]"])
    with pytest.raises(AgoppError, match="not a whole number of voxels of 0.3 m"):
        with_overrides(cfg, ["network.voxel.size_m=[0.08,0.08,0.3]"])
    with pytest.raises(AgoppError, match="vfe_channels must be one or more even widths"):
        with_overrides(cfg, ["network.variant=voxelnet", "network.voxel.vfe_channels=[32,63]"])
    # a pillar variant ignores the voxel section: a 10 cm pillar grid stays valid
    pillar = with_overrides(ModelConfig(), ["grid.pillar_size_m=0.1", "grid.y_range_m=[-4.8,4.8]"])
    assert pillar.network.voxel.size_m == (0.08, 0.08, 0.2)
    # a config written before the voxel section existed reads as its default
    d = cfg.to_dict()
    del d["network"]["voxel"]
    assert ModelConfig.from_dict(d) == cfg


def test_mean_vfe_and_stacked_vfe(tiny_config):
    torch.manual_seed(0)
    V, T = 7, 5
    n_points = torch.tensor([1, 2, 5, 3, 4, 1, 2], dtype=torch.int32)
    points = torch.randn(V, T, 4) * real_point_mask(n_points, T)[:, :, None]
    mean = MeanVFE()(points, n_points)
    want = np.stack([points[v, :n_points[v]].numpy().astype(np.float64).mean(axis=0) for v in range(V)])
    np.testing.assert_allclose(mean.numpy(), want, atol=1e-6)
    # garbage in the padded slots changes nothing in VoxelNet's encoder, in training or eval
    garbage = points.clone()
    for v in range(V):
        garbage[v, n_points[v]:] = 50.0
    vfe = StackedVFE((8, 16))
    for mode in (vfe.train, vfe.eval):
        mode()
        assert vfe(points, n_points).shape == (V, 16)
        torch.testing.assert_close(vfe(points, n_points), vfe(garbage, n_points))
    # one VFE layer by hand, eval: each point's relu(bn(linear(x))) beside the voxel's max of them
    layer = VFELayer(7, 6).eval()
    x = torch.randn(V, T, 7)
    is_real = real_point_mask(n_points, T)
    with torch.no_grad():
        got = layer(x, is_real)
        h = torch.relu(layer.norm(layer.linear(x[2])))  # voxel 2 has all 5 points
    torch.testing.assert_close(got[2], torch.cat([h, h.max(dim=0).values.expand(T, 3)], dim=1))
    assert torch.all(got[0, 1:] == 0)


def test_scatter_to_voxel_grid_places_each_vector():
    vectors = torch.arange(12, dtype=torch.float32).reshape(4, 3)
    coords = torch.tensor([[0, 1, 2], [3, 0, 0], [0, 1, 2], [1, 2, 3]], dtype=torch.int32)
    batch_index = torch.tensor([0, 0, 1, 1])
    grid = scatter_to_voxel_grid(vectors, coords, batch_index, 2, (4, 3, 5))
    want = np.zeros((2, 3, 4, 3, 5), np.float32)
    for v, (b, (iz, iy, ix)) in enumerate(zip(batch_index.tolist(), coords.tolist())):
        want[b, :, iz, iy, ix] = vectors[v].numpy()
    np.testing.assert_array_equal(grid.numpy(), want)


@pytest.mark.parametrize("nz, n_stages, depth", [(20, 4, 3), (15, 3, 4), (10, 1, 10), (1, 3, 1)])
def test_middle_depth_is_what_the_convs_give(nz, n_stages, depth):
    assert middle_depth(nz, n_stages) == depth
    middle = DenseMiddle(2, (2,) * n_stages, (nz, 4, 6), 3).eval()
    coords = torch.tensor([[0, 0, 0], [nz - 1, 3, 5]], dtype=torch.int32)
    with torch.no_grad():
        assert middle.net[:-3](torch.zeros(1, 2, nz, 2, 2)).shape[2] == depth
        assert middle(torch.ones(2, 2), coords, torch.zeros(2, dtype=torch.int64), 1).shape == (1, 3, 4, 6)


def random_voxels(generator, batch_size, shape, n, c, dtype=torch.float32):
    """n distinct voxels a frame (fewer where the grid is smaller) with every corner of each frame's
    grid among them, so the conv's zero padding drops taps on all sides: (vectors (V, c), coords
    (V, 3) int32, batch_index (V,) int64), frames interleaved as a batch's voxels need not be."""
    corners = torch.cartesian_prod(*(torch.tensor([0, s - 1]) for s in shape))
    sites = []
    for b in range(batch_size):
        cells = torch.stack([torch.randint(0, s, (n,), generator=generator) for s in shape], 1)
        cells = torch.unique(torch.cat([corners, cells]), dim=0)
        sites.append(torch.cat([torch.full((len(cells), 1), b), cells], 1))
    sites = torch.cat(sites)
    sites = sites[torch.randperm(len(sites), generator=generator)]
    vectors = torch.relu(torch.randn(len(sites), c, generator=generator, dtype=dtype)) + 0.1
    return vectors, sites[:, 1:].to(torch.int32), sites[:, 0]


def test_scatter_conv3d_matches_dense_conv3d():
    """The first conv of VoxelNet's middle from the voxels alone (scatter form) is conv3d of the
    dense grid that is zero but at the voxels, padding 1: in float64 the same output and the same
    gradients of weights and voxel vectors (from a random upstream gradient), with voxels at the
    grid's corners and faces (zero padding), two frames with cells in common and an empty third."""
    gen = torch.Generator().manual_seed(0)
    shape = (5, 6, 7)
    vectors, coords, batch_index = random_voxels(gen, 2, shape, 15, 5, torch.float64)
    assert (coords[:, 0] == 0).any() and (coords[:, 2] == shape[2] - 1).any()
    weight = torch.randn(3, 5, 3, 3, 3, generator=gen, dtype=torch.float64)
    x = vectors.clone().requires_grad_(True)
    w = weight.clone().requires_grad_(True)
    got = scatter_conv3d(x, coords, batch_index, 3, shape, w)
    assert got.shape == (3, 3, *shape) and got.is_contiguous()
    # the reference: the dense grid filled voxel by voxel, then torch's conv3d
    x_d = vectors.clone().requires_grad_(True)
    w_d = weight.clone().requires_grad_(True)
    grid = torch.zeros(3, 5, *shape, dtype=torch.float64)
    for v, (b, (iz, iy, ix)) in enumerate(zip(batch_index.tolist(), coords.tolist())):
        grid[b, :, iz, iy, ix] = x_d[v]
    want = torch.nn.functional.conv3d(grid, w_d, padding=1)
    torch.testing.assert_close(got, want, rtol=0, atol=1e-12)
    # the empty frame stays zero, and so do the cells of the others out of every voxel's reach
    assert torch.all(got[2] == 0) and got[:2].abs().min() == 0 < got[:2].abs().max()
    upstream = torch.randn(want.shape, generator=gen, dtype=torch.float64)
    (got * upstream).sum().backward()
    (want * upstream).sum().backward()
    torch.testing.assert_close(x.grad, x_d.grad, rtol=0, atol=1e-12)
    torch.testing.assert_close(w.grad, w_d.grad, rtol=0, atol=1e-12)
    # no voxels at all: a zero output, zero weight gradient
    w.grad = None
    empty = scatter_conv3d(x[:0], coords[:0], batch_index[:0], 1, shape, w)
    assert empty.shape == (1, 3, *shape) and torch.all(empty == 0)
    (empty * upstream[:1]).sum().backward()
    assert torch.all(w.grad == 0)


def dense_chain(middle, vectors, coords, batch_index, batch_size):
    """DenseMiddle as before scatter_conv3d: the dense grid through every layer in turn."""
    return middle.net(scatter_to_voxel_grid(vectors, coords, batch_index, batch_size, middle.shape))[:, :, 0]


def test_dense_middle_matches_the_plain_chain():
    """DenseMiddle runs its first conv from the voxels and the others in channels-last memory:
    the same maps and gradients (voxel vectors, every parameter), in training mode (batch
    statistics), as its layers run one after another over the dense grid in contiguous memory,
    to float32 rounding against a float64 run, and to 1e-12 in float64."""
    gen = torch.Generator().manual_seed(0)
    torch.manual_seed(0)
    shape = (6, 10, 7)
    middle = DenseMiddle(8, (4, 8, 8), shape, 5).train()
    vectors, coords, batch_index = random_voxels(gen, 2, shape, 120, 8)
    reference = copy.deepcopy(middle).double()
    want_in = vectors.double().requires_grad_(True)
    want = dense_chain(reference, want_in, coords, batch_index, 2)
    upstream = torch.randn(want.shape, generator=gen, dtype=torch.float64)
    (want * upstream).sum().backward()
    for dtype, tol, grad_tol in ((torch.float32, 1e-4, 1e-3), (torch.float64, 1e-12, 1e-12)):
        model = copy.deepcopy(middle).to(dtype)
        got_in = vectors.to(dtype).clone().requires_grad_(True)
        got = model(got_in, coords, batch_index, 2)
        torch.testing.assert_close(got.double(), want, rtol=tol, atol=tol)
        (got * upstream.to(dtype)).sum().backward()
        torch.testing.assert_close(got_in.grad.double(), want_in.grad, rtol=tol, atol=tol)
        for p, q in zip(model.parameters(), reference.parameters()):
            torch.testing.assert_close(p.grad.double(), q.grad, rtol=grad_tol, atol=tol)


def test_dense_middle_macs_count_the_convs():
    cfg = with_overrides(ModelConfig(), ["network.variant=voxelnet"])
    # (20, 120, 80) voxels, VFE 64 -> 16 -> 32 -> 64 -> 64 with z 20, 10, 5, 3, then the collapse to 64
    cells = 120 * 80
    want = cells * 27 * (20 * 16 * 64 + 10 * 32 * 16 + 5 * 64 * 32 + 3 * 64 * 64) + cells * 64 * 64 * 3
    assert dense_middle_macs(cfg) == want


def voxel_batch(cfg, seed=0, n_frames=2):
    from agopp.trainer.data import Sample, collate
    from agopp.trainer.targets import Targets

    buf = VoxelBuffers.allocate(cfg.grid, cfg.network.voxel)
    samples = []
    A = np.zeros(1)
    for b in range(n_frames):
        v = voxelize(random_points(seed + b, cfg.grid), cfg.grid, cfg.network.voxel, buf)
        t = Targets(*(A.copy() for _ in range(5)))
        samples.append(Sample(f"{b:06d}", v.points.copy(), v.coords.copy(), v.n_points.copy(),
                              np.zeros((0, 7), np.float32), np.zeros(0, np.int64), t))
    return collate(samples)


@pytest.mark.parametrize("variant", ["second", "voxelnet"])
def test_whole_model_forward_backward(variant, tiny_config):
    cfg = voxel_config(tiny_config, variant, vfe_channels=(8, 16), middle_channels=(8, 8, 16))
    torch.manual_seed(0)
    model = build_model(cfg).train()
    assert type(model).__name__ == {"second": "Second", "voxelnet": "VoxelNet"}[variant]
    assert isinstance(model.backbone_head, BackboneHead)
    # the paper's baselines take the PointPillars backbone: transposed convs, no ECA
    assert isinstance(model.backbone_head.eca, torch.nn.Identity)
    assert isinstance(model.backbone_head.ups[1][0], torch.nn.ConvTranspose2d)
    batch = voxel_batch(cfg)
    ny, nx = cfg.grid.shape
    # stage by stage: VFE (V, C), middle (B, pfn_channels, ny, nx), head (B, ., fy, fx)
    vectors = model.vfe(batch.features, batch.n_points)
    assert vectors.shape == (len(batch.n_points), 4 if variant == "second" else 16)
    if variant == "voxelnet":
        assert model.shape == model.middle.shape == (15, ny, nx)
    bev = model.middle(vectors, batch.cells, batch.batch_index, 2)
    assert bev.shape == (2, cfg.network.pfn_channels, ny, nx)
    maps = model(batch)
    fy, fx = cfg.feature_shape
    A, C = cfg.n_anchors_per_cell, len(cfg.classes)
    assert maps.cls.shape == (2, A * C, fy, fx) and maps.box.shape == (2, A * 7, fy, fx)
    assert maps.dir.shape == (2, A * 2, fy, fx)
    (maps.cls.sum() + maps.box.square().sum() + maps.dir.sum()).backward()
    for name, p in model.named_parameters():
        assert p.grad is not None and torch.isfinite(p.grad).all(), name
    first = model.middle.subm[0][0] if variant == "second" else model.middle.net[0]
    assert first.weight.grad.abs().sum() > 0
    # the frames are independent: frame 1 alone gives frame 1's maps (eval: no batch statistics)
    model.eval()
    with torch.no_grad():
        both = model(batch)
        sel = batch.batch_index == 1
        one = dataclasses.replace(batch, features=batch.features[sel], n_points=batch.n_points[sel],
                                  cells=batch.cells[sel], batch_index=batch.batch_index[sel] * 0, batch_size=1)
        torch.testing.assert_close(model(one).cls[0], both.cls[1], atol=1e-5, rtol=1e-5)


@pytest.mark.parametrize("mode", ["train", "eval"])
def test_voxelnet_matches_its_dense_first_conv(mode, tiny_config):
    """The whole VoxelNet, its first middle conv from the voxels, against the same weights with
    the dense grid through the plain chain of layers (as before scatter_conv3d): the same maps
    and, in training mode, the same gradients of every parameter, in float64 to 1e-10."""
    cfg = voxel_config(tiny_config, "voxelnet", vfe_channels=(8, 16), middle_channels=(8, 8, 16))
    torch.manual_seed(0)
    model = build_model(cfg).double()
    getattr(model, mode)()
    batch = voxel_batch(cfg, seed=4)
    batch = dataclasses.replace(batch, features=batch.features.double())
    reference = copy.deepcopy(model)

    def dense_forward(m):
        bev = dense_chain(m.middle, m.vfe(batch.features, batch.n_points), batch.cells, batch.batch_index, 2)
        return m.backbone_head(bev)

    with torch.set_grad_enabled(mode == "train"):
        got, want = model(batch), dense_forward(reference)
        for g, w in zip((got.cls, got.box, got.dir), want):
            torch.testing.assert_close(g, w, rtol=1e-10, atol=1e-10)
    if mode == "train":
        upstream = [torch.randn(w.shape, dtype=torch.float64) for w in want]
        sum((g * u).sum() for g, u in zip((got.cls, got.box, got.dir), upstream)).backward()
        sum((w * u).sum() for w, u in zip(want, upstream)).backward()
        for (name, p), q in zip(model.named_parameters(), reference.parameters()):
            torch.testing.assert_close(p.grad, q.grad, rtol=1e-10, atol=1e-10, msg=name)
        assert model.middle.net[0].weight.grad.abs().max() > 0


def test_default_grid_bird_eye_map_fits_the_backbone():
    """At the shipped grid both middles end on the (64, 120, 80) map the pillar variants' scatter gives."""
    cfg = with_overrides(ModelConfig(), ["network.variant=voxelnet", *SMALL_VOXEL])
    model = VoxelNet(cfg).eval()
    batch = voxel_batch(cfg, n_frames=1)
    with torch.no_grad():
        vectors = model.vfe(batch.features, batch.n_points)
        assert model.middle.shape == (20, 120, 80) and vectors.shape[1] == 16
        assert model.middle(vectors, batch.cells, batch.batch_index, 1).shape == (1, 64, 120, 80)
        assert model(batch).cls.shape == (1, 8, 60, 40)
    second = build_model(with_overrides(cfg, ["network.variant=second"])).eval()
    with torch.no_grad():
        vectors = second.vfe(batch.features, batch.n_points)
        assert second.middle(vectors, batch.cells, batch.batch_index, 1).shape == (1, 64, 120, 80)
        assert second(batch).cls.shape == (1, 8, 60, 40)


def dense_grid(features, sites, shape):
    """(N, C) at (N, 4) sites of one frame -> (1, C, nz, ny, nx), differentiable in features."""
    flat = (sites[:, 1] * shape[1] + sites[:, 2]) * shape[2] + sites[:, 3]
    grid = features.new_zeros(shape[0] * shape[1] * shape[2], features.shape[1]).index_put((flat,), features)
    return grid.view(1, *shape, -1).permute(0, 4, 1, 2, 3)


@pytest.mark.parametrize("chunk_values", [None, 60])
@pytest.mark.parametrize("kind", ["submanifold", "strided", "collapse"])
def test_sparse_conv_matches_dense_conv3d(kind, chunk_values, monkeypatch):
    """A submanifold conv is a dense Conv3d read at the input sites; a strided sparse conv a dense
    strided Conv3d read at the output sites, which are exactly the cells its receptive field
    finds active (a max-pool of the occupancy); the gradients of features and weights agree.
    chunk_values 60: gathered blocks of one to three rows, so the rows cross many block edges."""
    if chunk_values is not None:
        monkeypatch.setattr(sparse_conv, "CHUNK_VALUES", chunk_values)
    torch.manual_seed(0)
    shape = (6, 9, 7)
    kernel, stride, padding = {"submanifold": ((3, 3, 3), (1, 1, 1), (1, 1, 1)),
                               "strided": ((3, 3, 3), (2, 1, 1), (1, 1, 1)),
                               "collapse": ((6, 1, 1), (6, 1, 1), (0, 0, 0))}[kind]
    cells = torch.unique(torch.stack([torch.randint(0, n, (120,)) for n in shape], 1), dim=0)
    sites = torch.cat([torch.zeros(len(cells), 1, dtype=torch.int64), cells], 1)
    feats = torch.randn(len(cells), 3, dtype=torch.float64, requires_grad=True)
    conv = SparseConv3d(3, 4, kernel).double()
    out_sites = None if kind == "submanifold" else strided_output_coords(sites, shape, kernel, stride, padding)
    rules = conv_rules(sites, shape, 1, kernel, stride, padding, out_sites)
    got = conv(feats, rules)
    # the dense reference: Conv3d weight (out, in, kz, ky, kx) from the taps' z-major order
    weight = conv.weight.detach().reshape(*kernel, 3, 4).permute(4, 3, 0, 1, 2).clone().requires_grad_(True)
    feats_d = feats.detach().clone().requires_grad_(True)
    grid = dense_grid(feats_d, sites, shape)
    dense = torch.nn.functional.conv3d(grid, weight, stride=stride, padding=padding)
    occupied = torch.nn.functional.max_pool3d((grid.detach().abs().sum(1, keepdim=True) > 0).double(), kernel,
                                              stride, padding)
    if kind == "submanifold":
        assert torch.equal(rules.out_coords, sites)
    else:
        active = occupied[0, 0].nonzero()
        assert torch.equal(rules.out_coords, torch.cat([torch.zeros_like(active[:, :1]), active], 1))
    assert rules.out_shape == tuple(dense.shape[2:])
    at = rules.out_coords
    want = dense[0][:, at[:, 1], at[:, 2], at[:, 3]].T
    torch.testing.assert_close(got, want)
    upstream = torch.randn_like(want)
    (got * upstream).sum().backward()
    (want * upstream).sum().backward()
    torch.testing.assert_close(feats.grad, feats_d.grad)
    torch.testing.assert_close(conv.weight.grad.reshape(*kernel, 3, 4).permute(4, 3, 0, 1, 2), weight.grad)


def test_sparse_rules_keep_frames_apart():
    """Two frames with the same cells: each output reads its own frame only."""
    sites = torch.tensor([[0, 1, 1, 1], [1, 1, 1, 1], [1, 1, 1, 2]])
    rules = conv_rules(sites, (3, 3, 3), 2, (3, 3, 3), (1, 1, 1), (1, 1, 1))
    pairs = sorted((i, o) for i, _, o in rules.pairs().tolist())
    assert pairs == [(0, 0), (1, 1), (1, 2), (2, 1), (2, 2)]



def onnx_session(wrapped, args):
    """onnxruntime on the TorchScript export of `wrapped`, the voxel axis V dynamic."""
    ort = pytest.importorskip("onnxruntime")
    buf = io.BytesIO()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        torch.onnx.export(wrapped, args, buf, input_names=["points", "n_points", "coords", "batch_index"],
                          dynamic_axes={k: {0: "V"} for k in ("points", "n_points", "coords", "batch_index")},
                          dynamo=False)
    return ort.InferenceSession(buf.getvalue())

def test_onnx_voxelnet_exports_second_only_for_its_example(tiny_config):
    """VoxelNet's whole forward traces to one ONNX graph that onnxruntime runs to the same maps, for
    any number of voxels; SECOND's only for the frame it was traced on."""
    pytest.importorskip("onnxruntime")
    pytest.importorskip("onnx")

    class Tensors(torch.nn.Module):
        """The model over plain tensors, one frame (the tracer takes no dataclass)."""

        def __init__(self, model):
            super().__init__()
            self.model = model

        def forward(self, points, n_points, coords, batch_index):
            maps = self.model(dataclasses.replace(batch, features=points, n_points=n_points, cells=coords,
                                                  batch_index=batch_index, batch_size=1))
            return maps.cls, maps.box, maps.dir

    cfg = voxel_config(tiny_config, "voxelnet", vfe_channels=(8, 16), middle_channels=(8, 8, 16))
    batch = voxel_batch(cfg, n_frames=1)
    args = (batch.features, batch.n_points, batch.cells, batch.batch_index)
    wrapped = Tensors(build_model(cfg)).eval()
    sess = onnx_session(wrapped, args)
    other = voxel_batch(cfg, seed=3, n_frames=1)  # another V: the voxel axis is dynamic
    for b in (batch, other):
        feed = {"points": b.features.numpy(), "n_points": b.n_points.numpy(), "coords": b.cells.numpy(),
                "batch_index": b.batch_index.numpy()}
        got = sess.run(None, feed)
        with torch.no_grad():
            want = wrapped(b.features, b.n_points, b.cells, b.batch_index)
        for g, w in zip(got, want):
            np.testing.assert_allclose(g, w.numpy(), atol=1e-4)
    # SECOND traces too, but not as a model: its sparse convs are a custom autograd Function
    # (trainer/sparse_conv.py) whose output the tracer keeps as a constant of the example frame,
    # so the graph no longer reads the points at all; it gives the example's maps for any frame
    cfg = voxel_config(tiny_config, "second", middle_channels=(8, 8, 16))
    wrapped = Tensors(build_model(cfg)).eval()
    sess = onnx_session(wrapped, args)
    assert {i.name for i in sess.get_inputs()} == {"coords", "batch_index"}
    with torch.no_grad():
        want = wrapped(*args)
    for g, w in zip(sess.run(None, {"coords": batch.cells.numpy(), "batch_index": batch.batch_index.numpy()}), want):
        np.testing.assert_allclose(g, w.numpy(), atol=1e-4)
