"""The dataset reader: the runtime's preprocessing, labels to vehicle boxes, collate without padding."""

import dataclasses

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from agopp.runtime.config import ModelConfig, with_overrides  # noqa: E402
from agopp.runtime.errors import DataError  # noqa: E402
from agopp.runtime.geometry.anchors import anchor_classes, anchor_grid  # noqa: E402
from agopp.runtime.geometry.frames import vehicle_box_from_label  # noqa: E402
from agopp.runtime.pipeline.backproject import CropRange, backproject_depth  # noqa: E402
from agopp.runtime.formats.kitti import (  # noqa: E402
    read_calib,
    read_depth_png,
    read_labels,
    write_image,
    write_labels,
    write_velodyne,
)
from agopp.runtime.pipeline.pillars import PillarBuffers, pillarize  # noqa: E402
from agopp.trainer.augment import AugmentConfig  # noqa: E402
from agopp.trainer.data import FrameDataset, collate, load_frame  # noqa: E402
from agopp.trainer.targets import assign_targets  # noqa: E402
from synthetic_scenes import write_dataset  # noqa: E402


@pytest.fixture(scope="module")
def root(tmp_path_factory):
    return write_dataset(tmp_path_factory.mktemp("data"), 3, seed=11, width=106, height=60)


@pytest.fixture
def cfg():
    return with_overrides(ModelConfig(), ["grid.pixel_stride=2"])


def test_load_frame_uses_the_runtime_backprojection(root, cfg):
    f = load_frame(root, "000001", cfg)
    t = root / "training"
    calib = read_calib(t / "calib" / "000001.txt")
    want = backproject_depth(read_depth_png(t / "depth" / "000001.png"), calib.intrinsics, calib.depth_scale,
                             calib.mount, stride=2, crop=CropRange.from_grid(cfg.grid)).points
    np.testing.assert_array_equal(f.points, want)
    labels = read_labels(t / "label_2" / "000001.txt")
    want_boxes = vehicle_box_from_label(np.stack([l.hwl_xyz_ry for l in labels]), calib.mount)
    np.testing.assert_allclose(f.gt_boxes, want_boxes, atol=1e-6)
    np.testing.assert_array_equal(f.gt_labels, [cfg.classes.index(l.type) for l in labels])


def test_other_types_are_kept_apart_and_image_gives_intensity(root, cfg, tmp_path):
    import shutil

    r = tmp_path / "copy"
    shutil.copytree(root, r)
    t = r / "training"
    labels = read_labels(t / "label_2" / "000000.txt")
    post = dataclasses.replace(labels[0], type="Pole")
    write_labels(t / "label_2" / "000000.txt", labels + [post])
    depth = read_depth_png(t / "depth" / "000000.png")
    image = np.full((*depth.shape, 3), 200, np.uint8)
    write_image(t / "image_2" / "000000.png", image)
    f = load_frame(r, "000000", cfg)
    assert len(f.gt_boxes) == len(labels) and len(f.other_boxes) == 1
    np.testing.assert_allclose(f.points[:, 3], 200 / 255, atol=1e-6)
    geometry_only = with_overrides(cfg, ["network.use_intensity=false"])  # the image is not read at all
    np.testing.assert_array_equal(load_frame(r, "000000", geometry_only).points[:, 3], 0.0)
    np.testing.assert_array_equal(load_frame(r, "000000", geometry_only).points[:, :3], f.points[:, :3])
    write_image(t / "image_2" / "000000.png", image[:10])
    with pytest.raises(DataError, match="not registered"):
        load_frame(r, "000000", cfg)


def test_velodyne_cache_is_read_and_cropped(root, cfg, tmp_path):
    import shutil

    r = tmp_path / "copy"
    shutil.copytree(root, r)
    pts = np.array([[1.0, 0.0, 0.1, 0.5], [7.0, 0.0, 0.1, 0.5], [2.0, -5.0, 0.0, 0.0], [3.0, 1.0, 3.5, 0.0]], np.float32)
    write_velodyne(r / "training" / "velodyne" / "000002.bin", pts)
    np.testing.assert_array_equal(load_frame(r, "000002", cfg, use_velodyne=True).points, pts[:1])
    geometry_only = with_overrides(cfg, ["network.use_intensity=false"])
    np.testing.assert_array_equal(load_frame(r, "000002", geometry_only, use_velodyne=True).points,
                                  np.array([[1.0, 0.0, 0.1, 0.0]], np.float32))
    assert len(load_frame(r, "000002", cfg, use_velodyne=False).points) > 100


def test_missing_depth_names_the_file(root, cfg, tmp_path):
    import shutil

    r = tmp_path / "copy"
    shutil.copytree(root, r)
    (r / "training" / "depth" / "000000.png").unlink()
    with pytest.raises(DataError, match="000000.png: depth image is missing"):
        load_frame(r, "000000", cfg)


def test_sample_is_pillarize_and_assign_of_the_frame(root, cfg):
    ds = FrameDataset(root, "train", cfg)
    s = ds[1]
    f = load_frame(root, "000001", cfg)
    pil = pillarize(f.points, cfg.grid, PillarBuffers.allocate(cfg.grid, 10), True)
    np.testing.assert_array_equal(s.features, pil.features)
    np.testing.assert_array_equal(s.cells, pil.cells)
    anchors = anchor_grid(cfg).reshape(-1, 7)
    t = assign_targets(anchors, np.tile(anchor_classes(cfg), len(anchors) // 4), f.gt_boxes, f.gt_labels, cfg)
    np.testing.assert_array_equal(s.targets.labels, t.labels)
    np.testing.assert_array_equal(s.targets.residuals, t.residuals)


def test_mirrored_dataset_is_the_frame_with_y_negated_unaugmented(root, cfg):
    ds = FrameDataset(root, "train", cfg, augment=AugmentConfig(), seed=3)
    m = ds.mirrored()
    assert m.mirror_y and m.augment is None and not ds.mirror_y and ds.augment is not None
    f = load_frame(root, "000001", cfg)
    flipped = f.points * np.float32([1, -1, 1, 1])
    pil = pillarize(flipped, cfg.grid, PillarBuffers.allocate(cfg.grid, 10), True)
    s = m[1]
    np.testing.assert_array_equal(s.features, pil.features)
    np.testing.assert_array_equal(s.cells, pil.cells)
    np.testing.assert_allclose(s.gt_boxes[:, 1], -f.gt_boxes[:, 1])
    np.testing.assert_allclose(np.sin(s.gt_boxes[:, 6]), -np.sin(f.gt_boxes[:, 6]), atol=1e-6)
    np.testing.assert_array_equal(s.gt_boxes[:, [0, 2, 3, 4, 5]], f.gt_boxes[:, [0, 2, 3, 4, 5]])


def test_collate_concatenates_with_a_batch_index(root, cfg):
    ds = FrameDataset(root, "train", cfg)
    samples = [ds[0], ds[2]]
    b = collate(samples)
    P0, P1 = len(samples[0].cells), len(samples[1].cells)
    assert b.features.shape == (P0 + P1, cfg.grid.max_points_per_pillar, 10) and b.batch_size == 2
    np.testing.assert_array_equal(b.batch_index.numpy(), [0] * P0 + [1] * P1)
    np.testing.assert_array_equal(b.cells.numpy()[P0:], samples[1].cells)
    assert b.targets.labels.shape == (2, len(anchor_grid(cfg).reshape(-1, 7)))
    assert b.targets.labels.dtype == torch.int64 and b.targets.residuals.dtype == torch.float32
    # ground truth stays per frame, unpadded
    assert [len(g) for g in b.gt_boxes] == [len(s.gt_boxes) for s in samples]
    assert b.frame_ids == ("000000", "000002")


def test_augmentation_depends_on_seed_epoch_and_index_only(root, cfg):
    aug = AugmentConfig(sample_counts=(0, 0))
    a = FrameDataset(root, "train", cfg, augment=aug, seed=3)
    b = FrameDataset(root, "train", cfg, augment=aug, seed=3)
    np.testing.assert_array_equal(a[1].gt_boxes, b[1].gt_boxes)
    first = a[1].gt_boxes
    a.set_epoch(1)
    assert not np.array_equal(a[1].gt_boxes, first)
    a.set_epoch(0)
    np.testing.assert_array_equal(a[1].gt_boxes, first)


def test_boxes_leaving_the_grid_are_dropped(root, tmp_path):
    import shutil

    r = tmp_path / "copy"
    shutil.copytree(root, r)
    t = r / "training"
    labels = read_labels(t / "label_2" / "000000.txt")
    far = dataclasses.replace(labels[0], z=9.0)  # rect z is vehicle x: 9 m ahead, outside the 6.4 m grid
    write_labels(t / "label_2" / "000000.txt", labels + [far])
    cfg = ModelConfig()
    assert len(load_frame(r, "000000", cfg).gt_boxes) == len(labels) + 1
    assert len(FrameDataset(r, "train", cfg)[0].gt_boxes) == len(labels)


def test_sensor_augmentation_only_on_the_frames_of_its_split(root, cfg):
    from agopp.trainer.augment_sensor import SensorAugmentConfig

    # every sensor step certain, so a frame that gets it cannot come out as without it
    sensor = SensorAugmentConfig(depth_noise_probability=1.0, dropout_probability=1.0, dropout_max_fraction=0.5)
    full = AugmentConfig(sample_counts=(0, 0), sensor=sensor)
    plain = AugmentConfig(sample_counts=(0, 0), sensor=None)
    ids = FrameDataset(root, "train", cfg).frame_ids
    mixed = FrameDataset(root, "train", cfg, augment=full, seed=5, sensor_frame_ids=frozenset(ids[:1]))
    with_sensor = FrameDataset(root, "train", cfg, augment=full, seed=5)
    without = FrameDataset(root, "train", cfg, augment=plain, seed=5)
    np.testing.assert_array_equal(mixed[0].features, with_sensor[0].features)
    for i in range(1, len(ids)):
        np.testing.assert_array_equal(mixed[i].features, without[i].features)
        np.testing.assert_array_equal(mixed[i].gt_boxes, without[i].gt_boxes)
    assert len(with_sensor[1].features) != len(without[1].features) or \
        not np.array_equal(with_sensor[1].features, without[1].features)
