"""The numba PFN: weights read back from a PFN by probing it, the kernels against numpy, the mirrored
vectors against the pillars of the mirrored cloud, and the check that keeps onnxruntime for a PFN
that is not affine-relu-max."""

import numpy as np
import pytest

from agopp.runtime.config import GridConfig
from agopp.runtime.pipeline.pillar_net import (
    PfnAffine,
    fast_pfn,
    is_y_symmetric,
    mirror_cells,
    mirror_feature_signs,
    pillar_vectors,
    pillar_vectors_and_mirrored,
    read_pfn_affine,
)
from agopp.runtime.pipeline.pillars import PillarBuffers, pillarize


def numpy_pfn(weight, bias, features, n_points):
    """relu(max over real points of f @ weight + bias) in float64: what pfn.onnx computes."""
    z = np.einsum("pmf,fc->pmc", features.astype(np.float64), np.asarray(weight, np.float64)) + bias
    z[np.arange(features.shape[1])[None, :] >= n_points[:, None]] = -np.inf
    return np.maximum(z.max(axis=1), 0.0)


def random_pillars(rng, P, M, F, scale=1.0):
    n_points = rng.integers(1, M + 1, size=P).astype(np.int32)
    features = rng.normal(0.0, scale, size=(P, M, F)).astype(np.float32)
    features *= (np.arange(M)[None, :] < n_points[:, None])[..., None]
    return features, n_points


def test_read_back_weights_of_a_pfn_with_dead_tiny_and_zero_weights(rng):
    F, C = 10, 12
    weight = rng.normal(0, 1, size=(F, C))
    bias = rng.normal(0, 0.5, size=C)
    weight[:, 3] = 0.0
    bias[3] = -0.4  # dead: never positive
    weight[:, 4] = 0.0
    bias[4] = 0.7  # constant
    weight[2, 5], bias[5] = 3e-4, -0.5  # lit only by a probe of t > 1600
    weight[6, :] = 0.0  # a feature no channel reads

    affine = read_pfn_affine(lambda f, n: numpy_pfn(weight, bias, f, n).astype(np.float32), 16, F)
    want_bias = bias.copy()
    want_bias[3] = 0.0  # any non-positive bias is the same dead channel; the read-back gives 0
    np.testing.assert_allclose(affine.weight, weight, atol=2e-6)
    np.testing.assert_allclose(affine.bias, want_bias, atol=2e-6)


def test_read_back_weights_of_an_exported_pillar_net_are_its_folded_batch_norm(tmp_path, tiny_config):
    torch = pytest.importorskip("torch")
    from agopp.export.onnx import export_fp32
    from agopp.runtime.pipeline.sessions import ModelSessions
    from tiny_models import spread_model

    model = spread_model(tiny_config, seed=3)
    export_fp32(model, tiny_config, tmp_path)
    sessions = ModelSessions.open(tmp_path, "fp32")
    net = model.pillar_net
    with torch.no_grad():
        scale = net.norm.weight / torch.sqrt(net.norm.running_var + net.norm.eps)
        want_weight = (net.linear.weight.T * scale[None, :]).double().numpy()
        want_bias = (net.norm.bias - net.norm.running_mean * scale).double().numpy()
    g, n = tiny_config.grid, tiny_config.network
    affine = read_pfn_affine(sessions.run_pfn, g.max_points_per_pillar, n.n_point_features)
    # the session rounds in float32; a channel's bias is exact only where it is positive
    np.testing.assert_allclose(affine.weight, want_weight, atol=1e-5)
    lit = want_bias > 0
    np.testing.assert_allclose(affine.bias[lit], want_bias[lit], atol=1e-5)
    affine_checked, why = fast_pfn(sessions.run_pfn, g.max_points_per_pillar, n.n_point_features)
    assert why == "numba" and affine_checked is not None


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_pillar_vectors_match_numpy(seed):
    rng = np.random.default_rng(seed)
    F, C, M, P = 10, 32, 16, 300
    affine = PfnAffine(rng.normal(0, 1, (F, C)).astype(np.float32), rng.normal(0, 1, C).astype(np.float32))
    features, n_points = random_pillars(rng, P, M, F)
    out = np.full((P + 7, C), np.nan, np.float32)
    got = pillar_vectors(features, n_points, affine, out)
    assert got.shape == (P, C) and np.shares_memory(got, out)
    np.testing.assert_allclose(got, numpy_pfn(affine.weight, affine.bias, features, n_points), atol=2e-5)


def test_mirrored_vectors_are_the_vectors_of_the_y_negated_features(rng):
    F, C, M, P = 10, 16, 16, 200
    affine = PfnAffine(rng.normal(0, 1, (F, C)).astype(np.float32), rng.normal(0, 1, C).astype(np.float32))
    features, n_points = random_pillars(rng, P, M, F)
    signs = mirror_feature_signs(F)
    np.testing.assert_array_equal(np.flatnonzero(signs < 0), [1, 5, 8])  # y, yc, yp
    vec, vec_m = pillar_vectors_and_mirrored(features, n_points, affine, np.empty((P, C), np.float32),
                                             np.empty((P, C), np.float32))
    np.testing.assert_allclose(vec, numpy_pfn(affine.weight, affine.bias, features, n_points), atol=2e-5)
    np.testing.assert_allclose(vec_m, numpy_pfn(affine.weight, affine.bias, features * signs, n_points), atol=2e-5)


@pytest.mark.parametrize("F", [9, 10])
def test_kernels_equal_numpy_exactly_where_float32_sums_are_exact(rng, F):
    """Features and weights on a coarse binary grid (integers, eighths) keep every partial sum exact
    in float32 whatever the order or FMA: the kernels, which spell out each feature (the mirrored one
    splits them into the y-odd 1, 5, 8 and the rest), must then equal numpy to the bit."""
    C, M, P = 40, 16, 500
    weight = (rng.integers(-16, 17, (F, C)) / 8).astype(np.float32)
    bias = (rng.integers(-64, 65, C) / 8).astype(np.float32)
    affine = PfnAffine(weight, bias)
    n_points = rng.integers(1, M + 1, size=P).astype(np.int32)
    features = rng.integers(-20, 21, (P, M, F)).astype(np.float32)
    features *= (np.arange(M)[None, :] < n_points[:, None])[..., None]
    out = pillar_vectors(features, n_points, affine, np.empty((P, C), np.float32))
    vec, vec_m = pillar_vectors_and_mirrored(features, n_points, affine, np.empty((P, C), np.float32),
                                             np.empty((P, C), np.float32))
    want = numpy_pfn(weight, bias, features, n_points)
    np.testing.assert_array_equal(out, want)
    np.testing.assert_array_equal(vec, want)
    np.testing.assert_array_equal(vec_m, numpy_pfn(weight, bias, features * mirror_feature_signs(F), n_points))


@pytest.mark.parametrize("use_zp", [False, True])
def test_mirrored_pillars_are_the_pillars_of_the_mirrored_cloud(rng, use_zp):
    grid = GridConfig(x_range_m=(0.0, 2.56), y_range_m=(-1.28, 1.28), z_range_m=(-0.5, 2.5), pillar_size_m=0.08,
                      max_points_per_pillar=8, max_pillars=400, max_points=5000)
    assert is_y_symmetric(grid)
    ny, nx = grid.shape
    F, C = (10 if use_zp else 9), 8
    # clustered points, so that pillars hold several and some more than M; none on a cell edge
    centres = rng.uniform([0.1, -1.2, -0.4], [2.4, 1.2, 2.0], size=(60, 3))
    pts = centres[rng.integers(0, 60, 3000)] + rng.normal(0, 0.05, (3000, 3))
    cloud = np.concatenate([pts, rng.uniform(0, 1, (3000, 1))], axis=1).astype(np.float32)
    edge = np.abs(((cloud[:, 1] - grid.y_range_m[0]) / grid.pillar_size_m + 0.5) % 1 - 0.5) < 1e-3
    cloud = cloud[~edge & (np.abs(cloud[:, 1]) < 1.27)]
    affine = PfnAffine(rng.normal(0, 1, (F, C)).astype(np.float32), rng.normal(0, 1, C).astype(np.float32))

    first = pillarize(cloud, grid, PillarBuffers.allocate(grid, F), use_zp)
    assert first.n_dropped_points > 0
    vec, vec_m = pillar_vectors_and_mirrored(first.features, first.n_points, affine, np.empty((400, C), np.float32),
                                             np.empty((400, C), np.float32))
    cells_m = mirror_cells(first.cells, ny, np.empty((400, 2), np.int32))

    mirrored = pillarize(cloud * np.float32([1, -1, 1, 1]), grid, PillarBuffers.allocate(grid, F), use_zp)
    want = pillar_vectors(mirrored.features, mirrored.n_points, affine, np.empty((400, C), np.float32))
    np.testing.assert_array_equal(cells_m, mirrored.cells)  # same pillars, same order
    np.testing.assert_array_equal(first.n_points, mirrored.n_points)
    np.testing.assert_allclose(vec_m, want, atol=1e-4)
    assert not np.allclose(vec, vec_m, atol=1e-3)


def test_mirror_cells_and_grid_symmetry():
    cells = np.array([[0, 3], [5, 0], [9, 9]], np.int32)
    np.testing.assert_array_equal(mirror_cells(cells, 10, np.empty((5, 2), np.int32)), [[9, 3], [4, 0], [0, 9]])
    assert is_y_symmetric(GridConfig())
    assert not is_y_symmetric(GridConfig(y_range_m=(-4.8, 4.0)))


def test_a_pfn_that_is_not_affine_relu_max_keeps_onnxruntime(rng):
    F, C, M = 10, 8, 16
    weight, bias = rng.normal(0, 1, (F, C)), rng.normal(0, 1, C)

    def mean_pooled(features, n_points):  # a mean over the points, not a max
        z = np.maximum(np.einsum("pmf,fc->pmc", features, weight) + bias, 0.0)
        z *= (np.arange(M)[None, :] < n_points[:, None])[..., None]
        return (z.sum(axis=1) / n_points[:, None]).astype(np.float32)

    def quantized(features, n_points):  # int8 weights: the read-back is close, not equal
        return numpy_pfn(np.round(weight * 20) / 20, bias, np.round(features * 20) / 20, n_points).astype(np.float32)

    for pfn in (mean_pooled, quantized):
        affine, why = fast_pfn(pfn, M, F)
        assert affine is None and why.startswith("the PFN is not an affine-relu-max net"), why
    affine, why = fast_pfn(lambda f, n: np.zeros((len(n), 3, 2), np.float32), M, F)
    assert affine is None and "could not be read back" in why


def test_pillar_vectors_refuse_bad_buffers(rng):
    affine = PfnAffine(np.zeros((10, 4), np.float32), np.zeros(4, np.float32))
    features, n_points = random_pillars(rng, 5, 16, 10)
    with pytest.raises(ValueError, match="out must be"):
        pillar_vectors(features, n_points, affine, np.empty((4, 4), np.float32))
    with pytest.raises(ValueError, match="features must be"):
        pillar_vectors(features[:, :, :9], n_points, affine, np.empty((5, 4), np.float32))
    with pytest.raises(ValueError, match="n_points must be"):
        pillar_vectors(features, np.zeros(5, np.int32), affine, np.empty((5, 4), np.float32))
    with pytest.raises(ValueError, match="9 or 10 point features"):
        pillar_vectors(np.zeros((5, 16, 11), np.float32), n_points,
                       PfnAffine(np.zeros((11, 4), np.float32), np.zeros(4, np.float32)), np.empty((5, 4), np.float32))


SLEEPING_WORKERS = """
import os, sys, time
import numba
import numpy as np
from agopp.runtime.pipeline.pillar_net import PfnAffine, pillar_vectors, start_numba_threads

n_threads = start_numba_threads()
assert "OMP_WAIT_POLICY" not in os.environ or sys.argv[1] == "asked"  # put back for later OpenMP libraries
rng = np.random.default_rng(0)
P, M, F, C = 4000, 16, 10, 32
n_points = rng.integers(1, M + 1, size=P).astype(np.int32)
features = rng.normal(size=(P, M, F)).astype(np.float32)
affine = PfnAffine(rng.normal(size=(F, C)).astype(np.float32), rng.normal(size=C).astype(np.float32))
out = np.empty((P, C), np.float32)
cpu_ms = []
for _ in range(7):
    pillar_vectors(features, n_points, affine, out)
    t0 = time.process_time()
    time.sleep(0.05)  # the main thread waits: any CPU time now is the pool's workers
    cpu_ms.append((time.process_time() - t0) * 1e3)
print(n_threads, numba.threading_layer(), float(np.median(cpu_ms)))
"""


def test_numba_workers_sleep_between_loops():
    """After a PFN loop the pool's workers take no core while the process waits. With libgomp's
    defaults (the control: GOMP_SPINCOUNT at its default, so the runtime leaves the policy alone)
    each worker spun 4-7 ms of a core after every loop, beside the backbone's threads."""
    import os
    import subprocess
    import sys

    def cpu_after_loop(env_extra: dict, mode: str) -> tuple[int, str, float]:
        env = {k: v for k, v in os.environ.items() if k not in ("OMP_WAIT_POLICY", "GOMP_SPINCOUNT")}
        r = subprocess.run([sys.executable, "-c", SLEEPING_WORKERS, mode], env={**env, **env_extra},
                           capture_output=True, text=True, check=True)
        n, layer, ms = r.stdout.split()
        return int(n), layer, float(ms)

    n_threads, layer, passive_ms = cpu_after_loop({}, "default")
    assert passive_ms < 0.5
    if n_threads >= 2 and layer == "omp":
        _, _, spinning_ms = cpu_after_loop({"GOMP_SPINCOUNT": "300000"}, "asked")
        assert spinning_ms > 1.0  # the check would see spinning workers
